"""The operator view's hub (service/operator_view.py) and its event stream /ui/events on a real server.

The hub keeps the latest result per source and nothing else; a page that does not read gets no
backlog (the frames published meanwhile are skipped, not queued); the stream needs the API key.
"""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from svc_testlib import make_settings, serve, wait_for, write_version

from service.contract import PredictResult
from service.operator_view import MAX_INPUT_POINTS, VIEW_X_M, VIEW_Y_M, OperatorView, build_frame

REPO = Path(__file__).resolve().parents[2]
SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"
KEY = "operator-view-test-key"
pytestmark = pytest.mark.timeout(120)


def _result(rows: np.ndarray, fields: tuple[str, ...] = ("x", "y", "z", "confidence")) -> PredictResult:
    timing = {"queue": 1.0, "preprocess": 2.0, "inference": 3.0, "total": 6.5}
    return PredictResult(rows.astype(np.float32), fields, "pointr-terrain", 7, 0, timing)


def _cm(b64: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), "<i2").reshape(-1, 2)


@pytest.fixture(scope="module")
def scan() -> np.ndarray:
    return np.fromfile(SCAN, "<f4").reshape(-1, 4)


def _reference_bev(xy: np.ndarray, max_points: int) -> np.ndarray:
    """Slow reference: every `first`-th point (about 4 per drawn one), the in-view ones of those one by one,
    then an even stride, in centimetres."""
    first = max(1, len(xy) // (4 * max_points))
    inside = [p for p in xy[::first] if VIEW_X_M[0] <= p[0] <= VIEW_X_M[1] and VIEW_Y_M[0] <= p[1] <= VIEW_Y_M[1]]
    step = max(1, -(-len(inside) // max_points))
    return np.array([[round(float(p[0]) * 100), round(float(p[1]) * 100)] for p in inside[::step]]).reshape(-1, 2)


def test_frame_crops_and_decimates_the_scan_like_the_reference(scan: np.ndarray) -> None:
    pred = np.array([[10.0, 2.0, 0.0, 0.9], [20.5, -3.25, 0.1, 0.7], [400.0, 0.0, 0.0, 0.8]])  # last: out of view
    frame = build_frame("robot/r1/lidar/points", "zenoh", 3, scan.tobytes(), "xyzi", _result(pred), 1.0, [0.0, 0.1])
    got = _cm(frame["input_cm"])
    assert 0 < got.shape[0] <= MAX_INPUT_POINTS < scan.shape[0]
    np.testing.assert_allclose(got, _reference_bev(scan[:, :2], MAX_INPUT_POINTS), atol=1)  # rounding at .5 cm
    np.testing.assert_array_equal(_cm(frame["predicted_cm"]), [[1000, 200], [2050, -325]])
    assert (frame["n_input"], frame["n_predicted"], frame["seq"], frame["version"]) == (scan.shape[0], 3, 3, 7)
    assert frame["timing_ms"] == {"queue": 1.0, "preprocess": 2.0, "inference": 3.0, "total": 6.5}
    assert frame["rate_hz"] == pytest.approx(10.0)
    json.dumps(frame)  # what the page gets: plain JSON


def test_frame_of_extended_rows_shows_only_the_predicted_ones(scan: np.ndarray) -> None:
    rows = np.array(
        [[5.0, 1.0, 0.0, 0.0], [6.0, 1.0, 0.0, 0.0], [7.0, -1.0, 0.0, 1.0]]
    )  # measured, measured, predicted
    xyz = scan[:, :3].copy()
    xyz[0] = np.nan  # a non-finite row is not drawn
    frame = build_frame("/r2/lidar/points", "ros2", 1, xyz, "xyz", _result(rows, ("x", "y", "z", "predicted")), 0, [])
    np.testing.assert_array_equal(_cm(frame["predicted_cm"]), [[700, -100]])
    assert frame["n_predicted"] == 1 and frame["rate_hz"] == 0.0
    assert np.isfinite(_cm(frame["input_cm"])).all()


def test_hub_keeps_only_the_latest_result_per_source(scan: np.ndarray) -> None:
    view = OperatorView(max_sources=3)
    payload = scan.tobytes()
    result = _result(np.zeros((64, 4)))
    view.offer("robot/r0/lidar/points", "zenoh", payload, "xyzi", result)
    for i in range(498):  # a page that never reads: nothing piles up
        view.offer(f"robot/r{1 + i % 3}/lidar/points", "zenoh", payload, "xyzi", result)
    assert view.sequences() == {f"robot/r{i}/lidar/points": 166 for i in (1, 2, 3)}  # r0 evicted (least recent)
    assert view.retained_bytes() == 3 * (len(payload) + result.rows.nbytes)
    assert view.built == 0  # no page asked: no frame was built
    view.close()
    view.offer("robot/r9/lidar/points", "zenoh", payload, "xyzi", result)
    assert view.sequences() == {} and view.retained_bytes() == 0


def test_a_frame_is_built_once_per_result_for_all_pages(scan: np.ndarray) -> None:
    async def main() -> None:
        view = OperatorView()
        view.offer("robot/r1/lidar/points", "zenoh", scan.tobytes(), "xyzi", _result(np.zeros((4, 4))))
        a, b = await asyncio.gather(view.frame("robot/r1/lidar/points"), view.frame("robot/r1/lidar/points"))
        c = await view.frame("robot/r1/lidar/points")
        assert a is not None and b is not None and a.data == b.data and c is (a if view.built == 1 else b)
        assert view.built <= 2 and a.sse.startswith("event: frame\ndata: {")
        assert await view.frame("robot/nobody/lidar/points") is None
        view.close()

    asyncio.run(main())


# ------------------------------------------------------------------ /ui/events on a real server


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("operator_view") / "model_store"
    write_version(path, 1)
    return path


def _frames(text: str) -> list[dict[str, object]]:
    return [json.loads(line[5:]) for line in text.splitlines() if line.startswith("data:")]


def test_event_stream_needs_the_key_when_one_is_set(store: Path, scan: np.ndarray) -> None:
    with serve(make_settings(store, api_key=KEY)) as srv:
        assert httpx.get(srv.url + "/ui", timeout=10).status_code == 200  # the page itself loads
        for params, headers in [({}, {}), ({"key": "wrong-key-wrong-key"}, {}), ({}, {"X-API-Key": KEY[:-1]})]:
            r = httpx.get(srv.url + "/ui/events", params=params, headers=headers, timeout=10)
            assert r.status_code == 401, r.text
            assert r.json()["code"] == "unauthorized" and "?key=" in r.json()["detail"]
        srv.runtime.view.offer("robot/r1/lidar/points", "zenoh", scan.tobytes(), "xyzi", _result(np.ones((8, 4))))
        for params, headers in [({"key": KEY}, {}), ({}, {"X-API-Key": KEY}), ({}, {"Authorization": f"Bearer {KEY}"})]:
            with httpx.stream("GET", srv.url + "/ui/events", params=params, headers=headers, timeout=10) as r:
                assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
                text = ""
                for chunk in r.iter_text():
                    text += chunk
                    if _frames(text):
                        break
            (frame,) = _frames(text)
            assert frame["source"] == "robot/r1/lidar/points" and frame["seq"] == 1


def test_no_key_configured_means_an_open_stream(store: Path) -> None:
    with serve(make_settings(store)) as srv:
        with httpx.stream("GET", srv.url + "/ui/events", timeout=10) as r:
            assert r.status_code == 200


def _open_paused_page(url: str) -> socket.socket:
    """A page that asks for the stream and then reads nothing (a tiny receive buffer: it fills at once)."""
    host, port = url.removeprefix("http://").split(":")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, int(port)))
    sock.sendall(f"GET /ui/events?key={KEY} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())  # one chunk per event
    return sock


def _read_all(sock: socket.socket, until: bytes, timeout_s: float = 30.0) -> bytes:
    sock.settimeout(timeout_s)
    data = b""
    while until not in data or not data.endswith(b"\n\n\r\n"):  # the event with `until` and its chunk, to the end
        chunk = sock.recv(1 << 16)
        assert chunk, "the stream ended"
        data += chunk
    return data


def test_a_paused_page_builds_no_backlog(store: Path, scan: np.ndarray) -> None:
    n_offers = 400
    with serve(make_settings(store, api_key=KEY)) as srv:
        view = srv.runtime.view
        sock = _open_paused_page(srv.url)
        wait_for(lambda: view.pages == 1, "the paused page to subscribe")
        rows = np.random.default_rng(0).uniform(0, 20, (2000, 4))
        for _ in range(n_offers):  # what 10 s of four robots at 10 Hz bring, offered while the page reads nothing
            view.offer("robot/r1/lidar/points", "zenoh", scan.tobytes(), "xyzi", _result(rows))
            time.sleep(0.002)
        assert view.retained_bytes() == scan.nbytes + rows.astype(np.float32).nbytes  # one scan, whatever happened
        built_while_paused = view.built
        data = _read_all(sock, f'"seq":{n_offers},'.encode())  # the page resumes: it gets the newest frame
        sock.close()
    seqs = [f["seq"] for f in _frames(data.decode().split("\r\n\r\n", 1)[1])]
    assert seqs[-1] == n_offers and seqs == sorted(seqs)
    # what the connection's (small, server.py) buffers held while it was paused, plus the newest
    assert len(seqs) < n_offers / 10, f"{len(seqs)} of {n_offers} frames reached a page that was not reading"
    assert built_while_paused < n_offers / 10


def test_an_open_page_does_not_hold_the_server_on_shutdown(store: Path) -> None:
    with serve(make_settings(store)) as srv:
        got_end = threading.Event()

        def page() -> None:
            with httpx.stream("GET", srv.url + "/ui/events", timeout=30) as r:
                for _ in r.iter_raw():
                    pass
            got_end.set()

        thread = threading.Thread(target=page, daemon=True)
        thread.start()
        wait_for(lambda: srv.runtime.view.pages == 1, "the page to subscribe")
        t0 = time.monotonic()
    assert got_end.wait(10), "the page's stream did not end when the server stopped"
    assert time.monotonic() - t0 < srv.runtime.settings.graceful_timeout_s, "shutdown waited for the open page"
