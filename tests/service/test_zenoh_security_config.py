"""The Zenoh security settings: validators that name what is wrong, and the session config they produce.

The sessions themselves (who gets an answer and who does not) are tested live in test_zenoh_security.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError
from terrain_client import InvalidInput, ZenohSecurity

from service.config import Settings
from service.zenoh_security import endpoint_is_exposed
from service.zenoh_transport import zenoh_config

KEY = "k" * 32
ACL = {
    "default_permission": "deny",
    "rules": [
        {
            "id": "q",
            "messages": ["query", "reply"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["terrain/*/predict"],
        }
    ],
    "subjects": [{"id": "robots", "usernames": ["robot1"]}],
    "policies": [{"rules": ["q"], "subjects": ["robots"]}],
}


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    out = {name: tmp_path / name for name in ("ca.pem", "cert.pem", "key.pem", "acl.json")}
    for path in out.values():
        path.write_text("x")
    out["acl.json"].write_text(json.dumps(ACL))
    out["dict"] = tmp_path / "dict.txt"
    out["dict"].write_text("robot1:s3cret-one\n\nrobot2:s3cret-two\n")
    return out


def settings(tmp_path: Path, **kw: object) -> Settings:
    return Settings(model_store=tmp_path, **kw)


@pytest.mark.parametrize(
    ("endpoint", "exposed"),
    [
        ("tcp/127.0.0.1:7447", False),
        ("tcp/localhost:7447", False),
        ("tcp/[::1]:7447", False),
        ("tls/127.0.0.2:7447#iface=lo", False),
        ("tcp/0.0.0.0:7447", True),
        ("tcp/[::]:7447", True),
        ("tls/10.0.0.5:7447", True),
        ("quic/zenoh-router:7447", True),
        ("unixsock-stream//tmp/z.sock", False),
    ],
)
def test_exposed_endpoints(endpoint: str, exposed: bool) -> None:
    assert endpoint_is_exposed(endpoint) is exposed


def test_incomplete_or_missing_security_settings_are_refused_with_the_setting_named(
    tmp_path: Path, files: dict[str, Path]
) -> None:
    cases: list[tuple[dict[str, object], str]] = [
        ({"zenoh_password": "pw"}, "TERRAIN_ZENOH_PASSWORD is set without TERRAIN_ZENOH_USER"),
        ({"zenoh_user": "svc"}, "TERRAIN_ZENOH_USER is set without TERRAIN_ZENOH_PASSWORD"),
        ({"zenoh_dictionary_file": tmp_path / "nope.txt"}, "TERRAIN_ZENOH_DICTIONARY_FILE .*nope.txt.* is not a file"),
        (
            {"zenoh_dictionary_file": files["dict"], "zenoh_mode": "client", "zenoh_connect": ["tcp/10.0.0.1:7447"]},
            "in client mode it does not listen",
        ),
        ({"zenoh_tls_root_ca": tmp_path / "missing-ca.pem"}, "TERRAIN_ZENOH_TLS_ROOT_CA .*missing-ca.pem"),
        ({"zenoh_tls_cert": files["cert.pem"]}, "TERRAIN_ZENOH_TLS_CERT and TERRAIN_ZENOH_TLS_KEY go together"),
        ({"zenoh_listen": ["tls/127.0.0.1:7447"]}, "TLS endpoints .*tls/127.0.0.1:7447.*TERRAIN_ZENOH_TLS_CERT"),
        ({"zenoh_tls_mtls": True, "zenoh_tls_root_ca": files["ca.pem"]}, "applies to tls/ and quic/ endpoints"),
        (
            {
                "zenoh_tls_mtls": True,
                "zenoh_listen": ["tls/127.0.0.1:7447"],
                "zenoh_tls_cert": files["cert.pem"],
                "zenoh_tls_key": files["key.pem"],
            },
            "needs TERRAIN_ZENOH_TLS_ROOT_CA",
        ),
        ({"zenoh_acl": "{not json"}, "TERRAIN_ZENOH_ACL is not valid JSON"),
        ({"zenoh_acl": "[1, 2]"}, "inline JSON .* or a JSON file"),
        ({"zenoh_acl": str(tmp_path / "acl-missing.json")}, "or a JSON file, .*acl-missing.json.* is neither"),
        ({"zenoh_acl": json.dumps({"enabled": True, "rulez": []})}, "not a valid Zenoh access_control.*rulez"),
        (
            {"zenoh_acl": json.dumps({**ACL, "rules": [{**ACL["rules"][0], "messages": ["pot"]}]})},  # type: ignore[dict-item]
            "not a valid Zenoh access_control.*pot",
        ),
    ]
    for kw, match in cases:
        with pytest.raises(ValidationError, match=match):
            settings(tmp_path, **kw)


def test_a_malformed_dictionary_line_is_named_without_its_content(tmp_path: Path) -> None:
    bad = tmp_path / "dict.txt"
    bad.write_text("robot1:fine-password\nrobot2-hunter2\n")
    with pytest.raises(ValidationError, match="line 2: expected 'user:password'") as info:
        settings(tmp_path, zenoh_dictionary_file=bad)
    assert "hunter2" not in str(info.value)
    bad.write_text("\n\n")
    with pytest.raises(ValidationError, match="holds no 'user:password' line"):
        settings(tmp_path, zenoh_dictionary_file=bad)


def test_an_api_key_beside_a_zenoh_open_to_the_network_is_refused(tmp_path: Path, files: dict[str, Path]) -> None:
    exposed = {"api_key": KEY, "zenoh_listen": ["tcp/0.0.0.0:7447"]}
    with pytest.raises(ValidationError, match=r"TERRAIN_API_KEY protects HTTP only.*tcp/0\.0\.0\.0:7447"):
        settings(tmp_path, **exposed)
    mtls = {
        "zenoh_tls_mtls": True,
        "zenoh_tls_root_ca": files["ca.pem"],
        "zenoh_tls_cert": files["cert.pem"],
        "zenoh_tls_key": files["key.pem"],
    }
    with pytest.raises(ValidationError, match=r"anyone on \['tcp/0\.0\.0\.0:7447'\]"):  # mTLS does not cover tcp/
        settings(tmp_path, **{**exposed, **mtls, "zenoh_listen": ["tls/0.0.0.0:7448", "tcp/0.0.0.0:7447"]})
    # each way out: authentication, loopback only, Zenoh off, an explicit opt-out, no Zenoh listener (client)
    settings(tmp_path, **exposed, zenoh_dictionary_file=files["dict"])
    settings(tmp_path, **{**exposed, **mtls, "zenoh_listen": ["tls/0.0.0.0:7448"]})
    settings(tmp_path, api_key=KEY, zenoh_listen=["tcp/127.0.0.1:7447"])
    settings(tmp_path, **exposed, zenoh_enabled=False)
    settings(tmp_path, **exposed, zenoh_allow_anonymous=True)
    settings(tmp_path, **exposed, zenoh_mode="client", zenoh_connect=["tcp/10.0.0.1:7447"])
    settings(tmp_path, zenoh_listen=["tcp/0.0.0.0:7447"])  # no API key: allowed, with a warning at start


def test_security_settings_become_zenohs_own_config_sections(
    tmp_path: Path, files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    plain = zenoh_config(settings(tmp_path))  # nothing set: Zenoh's defaults, no authentication
    assert json.loads(plain.get_json("transport/auth/usrpwd")) == {
        "user": None,
        "password": None,
        "dictionary_file": None,
    }
    assert json.loads(plain.get_json("access_control/enabled")) is False
    for name, value in {
        "USER": "svc",
        "PASSWORD": "svc-password",
        "DICTIONARY_FILE": str(files["dict"]),
        "TLS_ROOT_CA": str(files["ca.pem"]),
        "TLS_CERT": str(files["cert.pem"]),
        "TLS_KEY": str(files["key.pem"]),
        "TLS_MTLS": "true",
        "ACL": str(files["acl.json"]),
        "LISTEN": '["tls/127.0.0.1:7447"]',
    }.items():
        monkeypatch.setenv(f"TERRAIN_ZENOH_{name}", value)
    s = Settings(model_store=tmp_path)
    assert "svc-password" not in repr(s) and "svc-password" not in str(s.model_dump())
    conf = zenoh_config(s)

    def get(key: str) -> object:
        return json.loads(conf.get_json(key))

    assert get("transport/auth/usrpwd") == {
        "user": "svc",
        "password": "svc-password",
        "dictionary_file": str(files["dict"]),
    }
    tls = get("transport/link/tls")
    assert isinstance(tls, dict)
    assert {k: v for k, v in tls.items() if v is not None} == {
        "root_ca_certificate": str(files["ca.pem"]),
        "listen_certificate": str(files["cert.pem"]),
        "listen_private_key": str(files["key.pem"]),
        "connect_certificate": str(files["cert.pem"]),
        "connect_private_key": str(files["key.pem"]),
        "enable_mtls": True,
    }
    acl = get("access_control")
    assert isinstance(acl, dict)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"  # enabled: true unless said otherwise
    assert [r["id"] for r in acl["rules"]] == ["q"] and acl["subjects"][0]["usernames"] == ["robot1"]
    inline = zenoh_config(settings(tmp_path, zenoh_acl=json.dumps({**ACL, "enabled": False})))
    assert json.loads(inline.get_json("access_control/enabled")) is False


def test_client_security_is_checked_and_maps_to_zenohs_keys(files: dict[str, Path]) -> None:
    with pytest.raises(InvalidInput, match="user and password go together"):
        ZenohSecurity(user="robot1")
    with pytest.raises(InvalidInput, match="user and password go together"):
        ZenohSecurity(password="pw")
    with pytest.raises(InvalidInput, match="tls_cert and tls_key go together"):
        ZenohSecurity(tls_cert=files["cert.pem"])
    with pytest.raises(InvalidInput, match="tls_root_ca .*nope.pem.* is not a file"):
        ZenohSecurity(tls_root_ca="/nonexistent/nope.pem")
    sec = ZenohSecurity(
        user="robot1",
        password="s3cret",
        tls_root_ca=files["ca.pem"],
        tls_cert=files["cert.pem"],
        tls_key=files["key.pem"],
    )
    assert "s3cret" not in repr(sec)
    assert dict(sec.config_items()) == {
        "transport/auth/usrpwd/user": '"robot1"',
        "transport/auth/usrpwd/password": '"s3cret"',
        "transport/link/tls/root_ca_certificate": json.dumps(str(files["ca.pem"])),
        "transport/link/tls/connect_certificate": json.dumps(str(files["cert.pem"])),
        "transport/link/tls/connect_private_key": json.dumps(str(files["key.pem"])),
        "transport/link/tls/enable_mtls": "true",
    }
    assert ZenohSecurity.from_env({}) is None
    env = {"TERRAIN_ZENOH_USER": "robot1", "TERRAIN_ZENOH_PASSWORD": "s3cret", "TERRAIN_ZENOH_TLS_ROOT_CA": ""}
    assert ZenohSecurity.from_env(env) == ZenohSecurity(user="robot1", password="s3cret")
