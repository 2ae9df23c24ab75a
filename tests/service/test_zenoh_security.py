"""Zenoh with authentication on, against the real service (`python -m service`) on loopback.

usrpwd: a session without credentials, or with a wrong password, is refused by Zenoh itself, so its
query gets no answer and its scans never reach the service; with the right credentials the answers
are those of HTTP. Access control: a user allowed only to watch results gets no answer to a query.
TLS with mutual authentication: a robot without a certificate signed by the service's CA is refused.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh
from service_proc import ServiceProcess, free_port
from svc_testlib import FIXTURE_MODEL, write_version
from terrain_client import StreamResult, TransportError, ZenohClient, ZenohSecurity, ZenohStream

REPO = Path(__file__).resolve().parents[2]
SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"
API_KEY = "test-api-key-0123456789"
ROBOT = ZenohSecurity(user="robot1", password="robot1-password")
VIEWER = ZenohSecurity(user="viewer", password="viewer-password")
# Robots query and stream; the viewer may only watch the predictions. Everything else is denied.
ACL = {
    "enabled": True,
    "default_permission": "deny",
    "rules": [
        {
            "id": "predict",
            "messages": ["query", "reply", "declare_queryable"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["terrain/*/predict"],
        },
        {
            "id": "scans",
            "messages": ["put", "declare_subscriber"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["robot/*/lidar/points"],
        },
        {
            "id": "results",
            "messages": ["put", "declare_subscriber"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["robot/*/terrain/**"],
        },
    ],
    "subjects": [{"id": "robots", "usernames": ["robot1"]}, {"id": "viewers", "usernames": ["viewer"]}],
    "policies": [
        {"rules": ["predict", "scans", "results"], "subjects": ["robots"]},
        {"rules": ["results"], "subjects": ["viewers"]},
    ],
}
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def scan_bytes() -> bytes:
    if not SCAN.is_file():
        pytest.skip(f"real scan {SCAN} not available")
    return SCAN.read_bytes()


def scan_array(body: bytes) -> np.ndarray:
    return np.frombuffer(body, "<f4").reshape(-1, 4)


def start(tmp: Path, **env: str) -> ServiceProcess:
    store = tmp / "model_store"
    write_version(store, 1, seed=1)
    try:
        return ServiceProcess(store, tmp / "service.log", timeout_s=60, TERRAIN_API_KEY=API_KEY, **env)
    except RuntimeError as exc:
        pytest.fail(str(exc))


def http_rows(svc: ServiceProcess, body: bytes) -> np.ndarray:
    r = httpx.post(
        f"{svc.url}/v1/models/{FIXTURE_MODEL}/predict",
        content=body,
        timeout=30,
        headers={"Content-Type": "application/octet-stream", "X-API-Key": API_KEY},
    )
    assert r.status_code == 200, r.text
    return np.frombuffer(r.content, "<f4").reshape(-1, 4)


def metric(svc: ServiceProcess, name: str, **labels: str) -> float:
    total = 0.0
    for line in httpx.get(f"{svc.url}/metrics", timeout=10).text.splitlines():
        head, _, value = line.rpartition(" ")
        if head.split("{")[0] == name and all(f'{k}="{v}"' in head for k, v in labels.items()):
            total += float(value)
    return total


def peer(endpoint: str, security: ZenohSecurity | None = None) -> zenoh.Session:
    """A peer session (robots often run as peers): it opens even when the service refuses it, then hears nothing."""
    conf = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "connect": {"endpoints": [endpoint]},
                "listen": {"endpoints": []},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    for key, value in security.config_items() if security is not None else ():
        conf.insert_json5(key, value)
    return zenoh.open(conf)


@pytest.fixture(scope="module")
def usrpwd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    tmp = tmp_path_factory.mktemp("zenoh_usrpwd")
    (tmp / "users.txt").write_text(f"{ROBOT.user}:{ROBOT.password}\n{VIEWER.user}:{VIEWER.password}\n")
    svc = start(tmp, TERRAIN_ZENOH_DICTIONARY_FILE=str(tmp / "users.txt"), TERRAIN_ZENOH_ACL=json.dumps(ACL))
    try:
        yield svc
    finally:
        svc.stop()


def test_without_credentials_or_with_a_wrong_password_zenoh_refuses_the_session(
    usrpwd: ServiceProcess, scan_bytes: bytes
) -> None:
    wrong = ZenohSecurity(user="robot1", password="not-the-password")
    for security in (None, wrong):  # client mode: refused at open, with the reason a robot can act on
        with pytest.raises(TransportError, match="cannot open a Zenoh session"):
            ZenohClient(connect=[usrpwd.zenoh_endpoint], security=security, timeout_s=2)
    for security in (None, wrong):  # peer mode: the session opens but no link is made; nothing comes back
        with peer(usrpwd.zenoh_endpoint, security) as session:
            # the query waits its 1.5 s for an answer; a link made in that time would show in peers_zid
            assert list(session.get(f"terrain/{FIXTURE_MODEL}/predict", payload=scan_bytes, timeout=1.5)) == []
            assert list(session.info.peers_zid()) == []


def test_unauthenticated_scans_never_reach_the_service_and_its_predictions_are_not_heard(
    usrpwd: ServiceProcess, scan_bytes: bytes
) -> None:
    heard: list[str] = []
    results: list[StreamResult] = []
    done = threading.Event()

    def on_result(result: StreamResult) -> None:
        results.append(result)
        done.set()

    streamed = metric(usrpwd, "terrain_request_duration_seconds_count", transport="zenoh_stream")
    with peer(usrpwd.zenoh_endpoint) as anon:
        anon.declare_subscriber("robot/**", lambda s: heard.append(str(s.key_expr)))
        anon.put("robot/intruder/lidar/points", scan_bytes)
        with ZenohStream("r1", on_result=on_result, connect=[usrpwd.zenoh_endpoint], security=ROBOT) as stream:
            deadline = time.monotonic() + 20
            while not done.is_set():  # the logged-in robot's stream works (its subscriber may need a moment)
                assert time.monotonic() < deadline, "the authenticated robot got no prediction"
                stream.publish(scan_array(scan_bytes), seq=len(results))
                done.wait(1.0)
            # every stream answer the service counted is one r1 received: the intruder's scan, put before any
            # of r1's, was never answered (were it, the count would stay one ahead of r1's answers)
            deadline = time.monotonic() + 20
            while metric(usrpwd, "terrain_request_duration_seconds_count", transport="zenoh_stream") - streamed != len(
                results
            ):
                assert time.monotonic() < deadline, "the service answered a stream scan r1 did not send"
                done.wait(0.05)
        assert list(anon.info.peers_zid()) == []  # no link was ever made: nothing could reach the intruder
    # only its own put, delivered inside its own session: nothing of r1's scans or predictions
    assert heard == ["robot/intruder/lidar/points"], "a session without credentials received stream samples"
    assert results[0].key == "robot/r1/terrain/predicted"
    rows = np.column_stack([results[0].prediction.predicted_xyz, results[0].prediction.confidence])
    np.testing.assert_array_equal(rows, http_rows(usrpwd, scan_bytes))


def test_with_credentials_the_answer_is_the_http_answer(usrpwd: ServiceProcess, scan_bytes: bytes) -> None:
    with ZenohClient(connect=[usrpwd.zenoh_endpoint], security=ROBOT, timeout_s=30) as client:
        pred = client.predict(scan_array(scan_bytes))
    expected = http_rows(usrpwd, scan_bytes)
    np.testing.assert_array_equal(np.column_stack([pred.predicted_xyz, pred.confidence]), expected)
    assert (pred.model, pred.version, pred.transport) == (FIXTURE_MODEL, 1, "zenoh")
    with peer(usrpwd.zenoh_endpoint, ROBOT) as session:  # a raw zenoh-python robot: the same bytes as HTTP
        deadline = time.monotonic() + 10
        while not list(session.info.peers_zid()):
            assert time.monotonic() < deadline, "the authenticated peer did not connect"
            time.sleep(0.05)
        while not (replies := list(session.get(f"terrain/{FIXTURE_MODEL}/predict", payload=scan_bytes, timeout=30))):
            assert time.monotonic() < deadline, "the service's queryable did not reach the authenticated peer"
        (reply,) = replies
        assert reply.ok is not None
        np.testing.assert_array_equal(np.frombuffer(reply.ok.payload.to_bytes(), "<f4").reshape(-1, 4), expected)


def test_access_control_lets_a_viewer_watch_but_not_query(usrpwd: ServiceProcess, scan_bytes: bytes) -> None:
    with ZenohClient(connect=[usrpwd.zenoh_endpoint], security=VIEWER, timeout_s=2) as viewer:
        with pytest.raises(TransportError, match="no Zenoh queryable answered"):  # ACL: the query is dropped
            viewer.predict(scan_array(scan_bytes))
        watched: list[str] = []
        viewer.session.declare_subscriber("robot/*/terrain/predicted", lambda s: watched.append(str(s.key_expr)))
        with ZenohStream("r2", on_result=lambda r: None, connect=[usrpwd.zenoh_endpoint], security=ROBOT) as stream:
            deadline = time.monotonic() + 20
            while not watched:
                assert time.monotonic() < deadline, "the viewer did not see the robot's predictions"
                stream.publish(scan_array(scan_bytes))
                time.sleep(0.5)
    assert set(watched) == {"robot/r2/terrain/predicted"}


def test_the_cli_logs_in_with_the_user_flag_and_the_password_from_the_environment(
    usrpwd: ServiceProcess,
    scan_bytes: bytes,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from terrain_client.cli import main

    argv = [
        "predict",
        str(SCAN),
        "--out",
        str(tmp_path / "pred.npy"),
        "--transport",
        "zenoh",
        "--zenoh-connect",
        usrpwd.zenoh_endpoint,
        "--zenoh-user",
        "robot1",
        "--timeout",
        "5",
        "--retries",
        "1",
    ]
    monkeypatch.setenv("TERRAIN_ZENOH_PASSWORD", "wrong-password")
    assert main(argv) == 3 and "cannot open a Zenoh session" in capsys.readouterr().err
    monkeypatch.setenv("TERRAIN_ZENOH_PASSWORD", str(ROBOT.password))
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["transport"] == "zenoh"
    rows = np.load(tmp_path / "pred.npy")
    np.testing.assert_array_equal(rows, http_rows(usrpwd, scan_bytes))


# ---------------------------------------------------------------------------------------------- TLS


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=30)


def make_ca(folder: Path, name: str) -> tuple[Path, Path]:
    ca, key = folder / f"{name}.pem", folder / f"{name}.key"
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-days",
        "2",
        "-subj",
        f"/CN={name}",
        "-keyout",
        str(key),
        "-out",
        str(ca),
    )
    return ca, key


def make_cert(folder: Path, name: str, ca: tuple[Path, Path], ext: str) -> tuple[Path, Path]:
    """A certificate signed by `ca` (v3, with `ext`: rustls refuses v1 certificates)."""
    cert, key, csr, extfile = (folder / f"{name}{s}" for s in (".pem", ".key", ".csr", ".ext"))
    extfile.write_text(ext)
    _openssl(
        "req",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-subj",
        f"/CN={name}",
        "-keyout",
        str(key),
        "-out",
        str(csr),
    )
    _openssl(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca[0]),
        "-CAkey",
        str(ca[1]),
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        str(extfile),
        "-out",
        str(cert),
    )
    return cert, key


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is needed to make the test certificates")
    tmp = tmp_path_factory.mktemp("pki")
    ca = make_ca(tmp, "ca")
    server = make_cert(tmp, "localhost", ca, "subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    robot = make_cert(tmp, "robot-1", ca, "basicConstraints=CA:FALSE\nextendedKeyUsage=clientAuth\n")
    rogue = make_cert(tmp, "rogue", make_ca(tmp, "other-ca"), "basicConstraints=CA:FALSE\n")
    return {
        "ca": ca[0],
        "server": server[0],
        "server_key": server[1],
        "robot": robot[0],
        "robot_key": robot[1],
        "rogue": rogue[0],
        "rogue_key": rogue[1],
    }


@pytest.fixture(scope="module")
def mtls(tmp_path_factory: pytest.TempPathFactory, pki: dict[str, Path]) -> Iterator[tuple[ServiceProcess, str]]:
    endpoint = f"tls/localhost:{free_port()}"
    svc = start(
        tmp_path_factory.mktemp("zenoh_mtls"),
        TERRAIN_ZENOH_LISTEN=json.dumps([endpoint]),
        TERRAIN_ZENOH_TLS_ROOT_CA=str(pki["ca"]),
        TERRAIN_ZENOH_TLS_CERT=str(pki["server"]),
        TERRAIN_ZENOH_TLS_KEY=str(pki["server_key"]),
        TERRAIN_ZENOH_TLS_MTLS="true",
    )
    try:
        yield svc, endpoint
    finally:
        svc.stop()


def test_mutual_tls_answers_a_robot_with_a_certificate_of_the_ca(
    mtls: tuple[ServiceProcess, str], pki: dict[str, Path], scan_bytes: bytes
) -> None:
    svc, endpoint = mtls
    robot = ZenohSecurity(tls_root_ca=pki["ca"], tls_cert=pki["robot"], tls_key=pki["robot_key"])
    with ZenohClient(connect=[endpoint], security=robot, timeout_s=30) as client:
        pred = client.predict(scan_array(scan_bytes))
    np.testing.assert_array_equal(np.column_stack([pred.predicted_xyz, pred.confidence]), http_rows(svc, scan_bytes))


def test_mutual_tls_refuses_no_certificate_a_foreign_one_and_plain_tcp(
    mtls: tuple[ServiceProcess, str], pki: dict[str, Path]
) -> None:
    _, endpoint = mtls
    port = endpoint.rpartition(":")[2]
    refused = {
        "server verified, no client certificate": ([endpoint], ZenohSecurity(tls_root_ca=pki["ca"])),
        "a certificate of another CA": (
            [endpoint],
            ZenohSecurity(tls_root_ca=pki["ca"], tls_cert=pki["rogue"], tls_key=pki["rogue_key"]),
        ),
        "plain tcp to the TLS port": ([f"tcp/127.0.0.1:{port}"], None),
    }
    for what, (connect, security) in refused.items():
        with pytest.raises(TransportError, match="cannot open a Zenoh session"):
            ZenohClient(connect=connect, security=security, timeout_s=2).close()
            pytest.fail(f"{what}: the session was accepted")
