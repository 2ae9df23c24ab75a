"""Zenoh queryable and streams against the real service (`python -m service`) on loopback.

One service subprocess (HTTP and Zenoh on random free ports, a tiny TorchScript model in a
tmp model store) and a second Zenoh session as the client, like a robot on the network. Replies
are compared with the HTTP endpoint's answers for the same real SemanticKITTI scan: the two
transports must give the same rows and the same errors.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh
from service_proc import ServiceProcess
from svc_testlib import FIXTURE_MODEL, N_PREDICTED, open_zenoh_client, wait_for, write_version

REPO = Path(__file__).resolve().parents[2]
SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"
MODEL = FIXTURE_MODEL
pytestmark = pytest.mark.timeout(120)


class Service(ServiceProcess):
    """`python -m service` in a subprocess (service_proc), failing the test when it does not start."""

    def __init__(self, store: Path, log_path: Path, **env: str) -> None:
        try:
            super().__init__(store, log_path, timeout_s=60, **env)
        except RuntimeError as exc:
            pytest.fail(str(exc))
        self.http = self.url

    def log(self) -> str:
        return self.log_path.read_text()[-3000:]

    def metric(self, name: str, **labels: str) -> float:
        """Sum of the samples of `name` whose labels include `labels` (0 when none)."""
        text = httpx.get(f"{self.http}/metrics", timeout=10).text
        total = 0.0
        for line in text.splitlines():
            if not line.startswith(name + "{") and not line.startswith(name + " "):
                continue
            head, _, value = line.rpartition(" ")
            if all(f'{k}="{v}"' in head for k, v in labels.items()):
                total += float(value)
        return total


def open_client(endpoint: str) -> zenoh.Session:
    """A second session, a peer that connects to the service's listen endpoint (scouting off), like a robot;
    returned once the service's queryable is declared to it."""
    try:
        return open_zenoh_client(endpoint, queryable_key=f"terrain/{MODEL}/predict")
    except AssertionError as exc:
        pytest.fail(str(exc))


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    tmp = tmp_path_factory.mktemp("zenoh_service")
    store = tmp / "model_store"
    write_version(store, 1, seed=1)
    write_version(store, 2, seed=2)  # the serving (latest) version; v1 gives different rows
    svc = Service(store, tmp / "service.log", TERRAIN_VERSION_POLICY="all", TERRAIN_MAX_QUEUE_DELAY_MS="2")
    try:
        yield svc
    finally:
        svc.stop()


@pytest.fixture(scope="module")
def client(service: Service) -> Iterator[zenoh.Session]:
    session = open_client(service.zenoh_endpoint)
    yield session
    session.close()


@pytest.fixture(scope="module")
def scan_bytes() -> bytes:
    return SCAN.read_bytes()


def zget(session: zenoh.Session, selector: str, payload: bytes) -> zenoh.Reply:
    replies = list(session.get(selector, payload=payload, timeout=30))
    assert len(replies) == 1, f"expected exactly one reply to {selector}, got {len(replies)}"
    return replies[0]


def http_predict(
    service: Service, body: bytes, path: str = f"/v1/models/{MODEL}/predict", **params: str
) -> httpx.Response:
    return httpx.post(
        service.http + path,
        content=body,
        params=params,
        headers={"Content-Type": "application/octet-stream"},
        timeout=30,
    )


@pytest.mark.parametrize("output", ["predicted", "extended"])
def test_queryable_returns_the_same_rows_as_http(
    service: Service, client: zenoh.Session, scan_bytes: bytes, output: str
) -> None:
    reply = zget(client, f"terrain/{MODEL}/predict?output={output}", scan_bytes)
    assert reply.ok is not None, reply.err.payload.to_bytes() if reply.err else None
    sample = reply.ok
    assert str(sample.key_expr) == f"terrain/{MODEL}/predict"
    att = json.loads(sample.attachment.to_bytes())
    rows = np.frombuffer(sample.payload.to_bytes(), dtype="<f4").reshape(att["points"], 4)

    http = http_predict(service, scan_bytes, output=output)
    assert http.status_code == 200, http.text
    http_rows = np.frombuffer(http.content, dtype="<f4").reshape(-1, 4)
    np.testing.assert_array_equal(rows, http_rows)
    assert att["fields"] == http.headers["X-Fields"].split(",")
    assert (att["model"], att["version"]) == (MODEL, 2)
    assert att["version"] == int(http.headers["X-Model-Version"])
    assert att["dropped_nonfinite"] == 0
    assert set(att["timing_ms"]) >= {"queue", "preprocess", "inference", "total"}
    n_scan = len(scan_bytes) // 16
    if output == "predicted":
        assert att["fields"] == ["x", "y", "z", "confidence"]
        assert 0 < att["points"] <= N_PREDICTED
        assert (rows[:, 3] >= 0.5).all() and (rows[:, 3] <= 1.0).all()
    else:
        assert att["fields"] == ["x", "y", "z", "predicted"]
        assert att["points"] > n_scan
        np.testing.assert_array_equal(rows[:n_scan, :3], np.frombuffer(scan_bytes, "<f4").reshape(-1, 4)[:, :3])
        assert (rows[:n_scan, 3] == 0).all() and (rows[n_scan:, 3] == 1).all()


def test_pinned_version_and_xyz_fields(service: Service, client: zenoh.Session, scan_bytes: bytes) -> None:
    xyz = np.frombuffer(scan_bytes, "<f4").reshape(-1, 4)[:, :3].tobytes()
    reply = zget(client, f"terrain/{MODEL}/predict?version=1;fields=xyz;deadline_ms=20000", xyz)
    assert reply.ok is not None, reply.err.payload.to_bytes() if reply.err else None
    att = json.loads(reply.ok.attachment.to_bytes())
    assert att["version"] == 1
    rows_v1 = np.frombuffer(reply.ok.payload.to_bytes(), "<f4")
    http = http_predict(service, xyz, f"/v1/models/{MODEL}/versions/1/predict", fields="xyz")
    np.testing.assert_array_equal(rows_v1, np.frombuffer(http.content, "<f4"))
    latest = zget(client, f"terrain/{MODEL}/predict?fields=xyz", xyz).ok
    assert latest is not None and json.loads(latest.attachment.to_bytes())["version"] == 2
    assert latest.payload.to_bytes() != rows_v1.tobytes(), "the pinned version must really answer"


def _too_few_points() -> bytes:
    return np.tile(np.array([[5.0, 0.0, -1.0, 0.1]], dtype="<f4"), (10, 1)).tobytes()


@pytest.mark.parametrize(
    ("key", "params", "body", "status", "code"),
    [
        (MODEL, "", b"\x00" * 10, 400, "bad_length"),
        (MODEL, "fields=xyz", b"\x00" * 16, 400, "bad_length"),
        (MODEL, "", "too_few", 422, "too_few_points"),
        (MODEL, "", "too_many", 413, "too_large"),
        ("no-such-model", "", "scan", 404, "unknown_model"),
        (MODEL, "version=99", "scan", 404, "unknown_version"),
        (MODEL, "version=0", "scan", 404, "unknown_version"),
        (MODEL, "version=two", "scan", 422, "bad_parameter"),
        (MODEL, "output=both", "scan", 422, "bad_parameter"),
        (MODEL, "fields=rgb;deadline_ms=-1", "scan", 422, "bad_parameter"),
    ],
)
def test_bad_inputs_answer_reply_err_like_http(
    service: Service,
    client: zenoh.Session,
    scan_bytes: bytes,
    key: str,
    params: str,
    body: object,
    status: int,
    code: str,
) -> None:
    named = {"scan": scan_bytes, "too_few": _too_few_points(), "too_many": b"\x00" * (16 * 400_001)}
    payload = named[body] if isinstance(body, str) else body
    assert isinstance(payload, bytes)
    reply = zget(client, f"terrain/{key}/predict" + (f"?{params}" if params else ""), payload)
    assert reply.err is not None, "expected reply_err"
    err = json.loads(reply.err.payload.to_bytes())
    assert (err["status"], err["code"]) == (status, code), err

    http_params = dict(p.split("=") for p in params.split(";") if p)
    version = http_params.pop("version", None)
    path = f"/v1/models/{key}" + (f"/versions/{version}" if version else "") + "/predict"
    http = http_predict(service, payload, path, **http_params)
    assert http.status_code == status
    assert http.json() == {"code": err["code"], "detail": err["detail"]}


class _Collector:
    """Subscriber callback storing (key, rows, attachment) of every sample, signalling each arrival."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, np.ndarray, dict[str, object]]] = []
        self.cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        att = json.loads(sample.attachment.to_bytes()) if sample.attachment is not None else {}
        rows = np.frombuffer(sample.payload.to_bytes(), "<f4").reshape(-1, 4)
        with self.cv:
            self.samples.append((str(sample.key_expr), rows, att))
            self.cv.notify_all()

    def wait_for(self, pred, timeout_s: float = 30.0) -> bool:  # type: ignore[no-untyped-def]
        with self.cv:
            return self.cv.wait_for(lambda: pred(self.samples), timeout=timeout_s)


def wait_matching(pub: zenoh.Publisher, timeout_s: float = 10.0) -> None:
    """Wait until the service's stream subscription matches `pub`. Our own subscriber needs no wait: its
    declaration travels on the same link before the put, so the service knows it when the scan arrives."""
    wait_for(lambda: pub.matching_status.matching, f"a subscriber of the service matching {pub.key_expr}", timeout_s)


def test_stream_publishes_predicted_and_extended(service: Service, client: zenoh.Session, scan_bytes: bytes) -> None:
    got = _Collector()
    sub = client.declare_subscriber("robot/r1/terrain/*", got)
    pub = client.declare_publisher("robot/r1/lidar/points", congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        wait_matching(pub)
        pub.put(scan_bytes, attachment=json.dumps({"seq": 41, "stamp": 1234.5}).encode())
        assert got.wait_for(lambda s: len(s) >= 2), f"got {[k for k, _, _ in got.samples]}"
    finally:
        sub.undeclare()
        pub.undeclare()
    by_key = {k: (rows, att) for k, rows, att in got.samples}
    assert set(by_key) == {"robot/r1/terrain/predicted", "robot/r1/terrain/extended"}
    pred_rows, pred_att = by_key["robot/r1/terrain/predicted"]
    ext_rows, ext_att = by_key["robot/r1/terrain/extended"]
    for att in (pred_att, ext_att):
        assert (att["seq"], att["stamp"], att["source_key"]) == (41, 1234.5, "robot/r1/lidar/points")
        assert (att["model"], att["version"]) == (MODEL, 2)
    assert pred_att["fields"] == ["x", "y", "z", "confidence"] and ext_att["fields"] == ["x", "y", "z", "predicted"]
    assert pred_att["points"] == pred_rows.shape[0] and ext_att["points"] == ext_rows.shape[0]
    http = http_predict(service, scan_bytes)
    np.testing.assert_array_equal(pred_rows, np.frombuffer(http.content, "<f4").reshape(-1, 4))
    np.testing.assert_array_equal(ext_rows[-pred_rows.shape[0] :, :3], pred_rows[:, :3])


def test_stream_drops_stale_scans_and_survives_bad_frames(
    service: Service, client: zenoh.Session, scan_bytes: bytes
) -> None:
    stale_before = service.metric("terrain_stream_frames_dropped_total", reason="stale")
    bad_before = service.metric("terrain_stream_frames_dropped_total", reason="bad_length")
    got = _Collector()
    sub = client.declare_subscriber("robot/r2/terrain/predicted", got)
    pub = client.declare_publisher("robot/r2/lidar/points", congestion_control=zenoh.CongestionControl.BLOCK)
    n = 30
    try:
        wait_matching(pub)
        pub.put(b"\x00" * 10)  # a bad frame: counted, logged, and the stream goes on
        wait_for(
            lambda: service.metric("terrain_stream_frames_dropped_total", reason="bad_length") > bad_before,
            "the bad frame to be counted",
            10,
        )
        for seq in range(n):  # far faster than inference: at most one in flight plus one waiting
            pub.put(scan_bytes, attachment=json.dumps({"seq": seq}).encode())
        # the newest scan is never dropped: its prediction must arrive
        assert got.wait_for(lambda s: any(att.get("seq") == n - 1 for _, _, att in s)), got.samples
    finally:
        sub.undeclare()
        pub.undeclare()
    seqs = [att["seq"] for _, _, att in got.samples]
    assert seqs == sorted(seqs), "predictions of one stream are published in order"
    stale = service.metric("terrain_stream_frames_dropped_total", reason="stale") - stale_before
    assert stale >= 1, "publishing 30 scans back to back must drop stale ones"
    assert len(seqs) + stale == n, (seqs, stale)
    assert service.metric("terrain_stream_frames_dropped_total", reason="bad_length") - bad_before == 1
    assert service.proc.poll() is None


def test_sigterm_answers_every_query_in_flight(tmp_path: Path, scan_bytes: bytes) -> None:
    """Queries the service has accepted when SIGTERM arrives are all answered with their result, none left hanging."""
    write_version(tmp_path / "store", 1)
    # a partial batch waits 1.5 s: the queries are certainly still in the batcher when SIGTERM arrives
    svc = Service(tmp_path / "store", tmp_path / "service.log", TERRAIN_WARMUP="false",
                  TERRAIN_MAX_QUEUE_DELAY_MS="1500", TERRAIN_MAX_BATCH_SIZE="16",
                  TERRAIN_MAX_QUEUE_WAIT_MS="0")  # no wait budget: the 1.5 s batches are on purpose
    session = open_client(svc.zenoh_endpoint)
    try:
        warm = zget(session, f"terrain/{MODEL}/predict", scan_bytes)
        assert warm.ok is not None
        pending = [session.get(f"terrain/{MODEL}/predict", payload=scan_bytes, timeout=30) for _ in range(8)]
        wait_for(lambda: svc.metric("terrain_queue_depth") == 8, "8 accepted queries waiting in the batcher")
        svc.proc.terminate()
        outcomes = []
        for handler in pending:
            replies = list(handler)
            assert len(replies) == 1, "every query in flight gets exactly one reply"
            r = replies[0]
            outcomes.append("ok" if r.ok is not None else json.loads(r.err.payload.to_bytes())["code"])
        returncode = svc.stop()
    finally:
        session.close()
        svc.stop()
    assert outcomes == ["ok"] * 8, outcomes
    assert returncode in (0, -15), svc.log()  # uvicorn re-raises SIGTERM after a clean shutdown
    assert "zenoh transport closed" in svc.log()
