"""Zenoh's own security mechanisms as session configuration: user/password, TLS / mutual TLS, access control.

Nothing here is home-made: the settings map onto zenoh 1.x's `transport.auth.usrpwd`,
`transport.link.tls` and `access_control` sections, so Zenoh refuses an unauthenticated session
before any query or sample reaches the service. `check_security` is the settings' validator
(service/config.py); `security_conf` builds the config sections (service/zenoh_transport.py).
See docs/zenoh.md, "Security".
"""

from __future__ import annotations

import ipaddress
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.config import Settings

TLS_PROTOCOLS = frozenset({"tls", "quic"})  # the link protocols that use transport.link.tls
NETWORK_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})  # reachable from other hosts


def endpoint_protocol(endpoint: str) -> str:
    return endpoint.partition("/")[0]


def endpoint_is_exposed(endpoint: str) -> bool:
    """Whether other hosts can reach `endpoint`: a network protocol on an address that is not loopback."""
    proto, _, addr = endpoint.partition("/")
    if proto not in NETWORK_PROTOCOLS:
        return False  # unixsock-stream, vsock, ...: local by construction
    host = addr.split("#", 1)[0].split("?", 1)[0].rpartition(":")[0].strip("[]")
    if host == "localhost":
        return False
    try:
        return not ipaddress.ip_address(host).is_loopback
    except ValueError:
        return True  # a host name other than localhost: assume it is reachable


def check_dictionary_file(path: Path) -> None:
    """Zenoh's usrpwd dictionary: one `user:password` per line. Errors name the line, never its content."""
    if not path.is_file():
        raise ValueError(f"TERRAIN_ZENOH_DICTIONARY_FILE {str(path)!r} is not a file")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"TERRAIN_ZENOH_DICTIONARY_FILE {str(path)!r} cannot be read: {exc}") from None
    entries = 0
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ValueError(
                f"TERRAIN_ZENOH_DICTIONARY_FILE {str(path)!r} line {number}: expected 'user:password' "
                "(a non-empty user, a colon, a non-empty password)"
            )
        entries += 1
    if entries == 0:
        raise ValueError(f"TERRAIN_ZENOH_DICTIONARY_FILE {str(path)!r} holds no 'user:password' line")


def parse_acl(value: str) -> dict[str, Any]:
    """TERRAIN_ZENOH_ACL: inline JSON (starts with `{`) or the path of a JSON file; Zenoh's `access_control`.

    `enabled` defaults to true (writing rules means wanting them). The keys and values are checked by
    Zenoh's own schema; whether the policies refer to existing rules and subjects is checked when the
    session opens.
    """
    text = value.strip()
    source = "TERRAIN_ZENOH_ACL"
    if not text.startswith("{"):
        path = Path(text)
        if not path.is_file():
            raise ValueError(f"TERRAIN_ZENOH_ACL must be inline JSON ('{{...}}') or a JSON file, {text!r} is neither")
        source = f"TERRAIN_ZENOH_ACL file {text!r}"
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{source} cannot be read: {exc}") from None
    try:
        acl = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source} is not valid JSON: {exc}") from None
    if not isinstance(acl, dict):
        raise ValueError(f"{source} must be a JSON object (Zenoh's access_control section), got {type(acl).__name__}")
    acl.setdefault("enabled", True)
    import zenoh  # the schema lives in Zenoh; imported here so config.py stays cheap to import

    try:
        zenoh.Config().insert_json5("access_control", json.dumps(acl))
    except zenoh.ZError as exc:
        raise ValueError(f"{source} is not a valid Zenoh access_control section: {exc}") from None
    return acl


def _existing(path: Path | None, setting: str) -> None:
    if path is not None and not path.is_file():
        raise ValueError(f"{setting} {str(path)!r} is not a file")


def check_security(s: Settings) -> None:
    """Refuse security settings that are incomplete, point at missing files, or leave Zenoh open beside an API key."""
    if s.zenoh_password is not None and not s.zenoh_user:
        raise ValueError("TERRAIN_ZENOH_PASSWORD is set without TERRAIN_ZENOH_USER: usrpwd needs both")
    if s.zenoh_user and s.zenoh_password is None:
        raise ValueError("TERRAIN_ZENOH_USER is set without TERRAIN_ZENOH_PASSWORD: usrpwd needs both")
    if s.zenoh_dictionary_file is not None:
        if s.zenoh_mode == "client":
            raise ValueError(
                "TERRAIN_ZENOH_DICTIONARY_FILE checks who connects to this service, but in client mode it does not "
                "listen: put the dictionary in the router's config and give the service TERRAIN_ZENOH_USER/PASSWORD"
            )
        check_dictionary_file(s.zenoh_dictionary_file)
    _existing(s.zenoh_tls_root_ca, "TERRAIN_ZENOH_TLS_ROOT_CA")
    _existing(s.zenoh_tls_cert, "TERRAIN_ZENOH_TLS_CERT")
    _existing(s.zenoh_tls_key, "TERRAIN_ZENOH_TLS_KEY")
    if (s.zenoh_tls_cert is None) != (s.zenoh_tls_key is None):
        raise ValueError("TERRAIN_ZENOH_TLS_CERT and TERRAIN_ZENOH_TLS_KEY go together: set both or neither")
    listen = _listen(s)
    tls_listen = [ep for ep in listen if endpoint_protocol(ep) in TLS_PROTOCOLS]
    tls_connect = [ep for ep in s.zenoh_connect if endpoint_protocol(ep) in TLS_PROTOCOLS]
    if tls_listen and s.zenoh_tls_cert is None:
        raise ValueError(
            f"TERRAIN_ZENOH_LISTEN has TLS endpoints {tls_listen}: set TERRAIN_ZENOH_TLS_CERT and "
            "TERRAIN_ZENOH_TLS_KEY (the service's certificate and private key, PEM)"
        )
    if s.zenoh_tls_mtls:
        if not (tls_listen or tls_connect):
            raise ValueError(
                "TERRAIN_ZENOH_TLS_MTLS=true applies to tls/ and quic/ endpoints, and TERRAIN_ZENOH_LISTEN/CONNECT "
                f"have none (listen {listen}, connect {s.zenoh_connect})"
            )
        if s.zenoh_tls_root_ca is None:
            raise ValueError(
                "TERRAIN_ZENOH_TLS_MTLS=true needs TERRAIN_ZENOH_TLS_ROOT_CA, the CA that signs the "
                "robots' certificates"
            )
        if s.zenoh_tls_cert is None:
            raise ValueError("TERRAIN_ZENOH_TLS_MTLS=true needs TERRAIN_ZENOH_TLS_CERT and TERRAIN_ZENOH_TLS_KEY")
    if s.zenoh_acl is not None:
        parse_acl(s.zenoh_acl)
    exposed = open_endpoints(s)
    if s.api_key and s.zenoh_enabled and exposed and not s.zenoh_allow_anonymous:
        raise ValueError(
            f"TERRAIN_API_KEY protects HTTP only, and Zenoh would answer anyone on {exposed}: set "
            "TERRAIN_ZENOH_DICTIONARY_FILE (user/password) or TERRAIN_ZENOH_TLS_MTLS=true (client certificates), "
            "listen on loopback only, set TERRAIN_ZENOH_ENABLED=false, or TERRAIN_ZENOH_ALLOW_ANONYMOUS=true"
        )


def _listen(s: Settings) -> list[str]:
    return list(s.zenoh_listen) if s.zenoh_mode != "client" else []  # a client does not listen


def open_endpoints(s: Settings) -> list[str]:
    """The listen endpoints other hosts can reach that accept a session without credentials.

    The usrpwd dictionary covers every link; mTLS only tls/ and quic/ ones (a tcp/ endpoint beside
    them is still open).
    """
    if s.zenoh_dictionary_file is not None:
        return []
    exposed = [ep for ep in _listen(s) if endpoint_is_exposed(ep)]
    return [ep for ep in exposed if not (s.zenoh_tls_mtls and endpoint_protocol(ep) in TLS_PROTOCOLS)]


def security_conf(s: Settings) -> dict[str, Any]:
    """The `transport` and `access_control` sections of the session config (empty when nothing is set)."""
    conf: dict[str, Any] = {}
    usrpwd: dict[str, str] = {}
    if s.zenoh_user and s.zenoh_password is not None:  # presented when the service connects (router, peers)
        usrpwd |= {"user": s.zenoh_user, "password": s.zenoh_password.get_secret_value()}
    if s.zenoh_dictionary_file is not None:  # required from whoever connects to the service
        usrpwd["dictionary_file"] = str(s.zenoh_dictionary_file)
    if usrpwd:
        conf.setdefault("transport", {})["auth"] = {"usrpwd": usrpwd}
    tls: dict[str, Any] = {}
    if s.zenoh_tls_root_ca is not None:
        tls["root_ca_certificate"] = str(s.zenoh_tls_root_ca)
    if s.zenoh_tls_cert is not None and s.zenoh_tls_key is not None:
        tls |= {"listen_certificate": str(s.zenoh_tls_cert), "listen_private_key": str(s.zenoh_tls_key)}
        if s.zenoh_tls_mtls:  # the same identity when the service connects to an mTLS router
            tls |= {"connect_certificate": str(s.zenoh_tls_cert), "connect_private_key": str(s.zenoh_tls_key)}
    if s.zenoh_tls_mtls:
        tls["enable_mtls"] = True
    if tls:
        conf.setdefault("transport", {})["link"] = {"tls": tls}
    if s.zenoh_acl is not None:
        conf["access_control"] = parse_acl(s.zenoh_acl)
    return conf
