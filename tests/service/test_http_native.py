"""The native binary HTTP API against a real uvicorn server on loopback: results, headers, every bad input."""

import socket
import threading
from pathlib import Path

import httpx
import numpy as np
import pytest
from svc_testlib import FIXTURE_MODEL, gate_inference, make_settings, serve, wait_for

OCTET = {"Content-Type": "application/octet-stream"}
PREDICT = f"/v1/models/{FIXTURE_MODEL}/predict"


def post(url: str, body: bytes, params: dict | None = None, headers: dict | None = None,
         path: str = PREDICT) -> httpx.Response:
    headers = OCTET if headers is None else headers
    return httpx.post(url + path, content=body, params=params, headers=headers, timeout=60)


def assert_error(r: httpx.Response, status: int, code: str, *in_detail: str) -> None:
    assert r.status_code == status, r.text
    body = r.json()
    assert body["code"] == code, body
    for text in in_detail:
        assert text in body["detail"], body


@pytest.fixture
def server(store: Path):
    with serve(make_settings(store, max_points=200_000)) as srv:
        yield srv


def test_real_scan_predicted_and_extended(server, real_scan: np.ndarray) -> None:
    r = post(server.url, real_scan.tobytes())
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    rows = np.frombuffer(r.content, dtype="<f4").reshape(-1, 4)
    assert int(r.headers["X-Points"]) == rows.shape[0] > 0
    assert r.headers["X-Fields"] == "x,y,z,confidence" and r.headers["X-Model-Name"] == FIXTURE_MODEL
    assert r.headers["X-Model-Version"] == "1" and r.headers["X-Dropped-Nonfinite"] == "0"
    timing = dict(part.strip().split(";dur=") for part in r.headers["Server-Timing"].split(","))
    assert set(timing) == {"queue", "preprocess", "inference", "total"} and all(float(v) >= 0 for v in timing.values())
    assert (rows[:, 3] >= 0.5).all()

    r = post(server.url, real_scan.tobytes(), params={"output": "extended"})
    ext = np.frombuffer(r.content, dtype="<f4").reshape(-1, 4)
    assert r.headers["X-Fields"] == "x,y,z,predicted" and ext.shape[0] == real_scan.shape[0] + rows.shape[0]
    assert np.array_equal(ext[: real_scan.shape[0], :3], real_scan[:, :3])
    assert np.allclose(ext[real_scan.shape[0]:, :3], rows[:, :3])

    xyz = np.ascontiguousarray(real_scan[:, :3])
    pinned = f"/v1/models/{FIXTURE_MODEL}/versions/1/predict"
    r3 = post(server.url, xyz.tobytes(), params={"fields": "xyz"}, path=pinned)
    assert r3.status_code == 200 and np.allclose(np.frombuffer(r3.content, "<f4").reshape(-1, 4), rows)


def test_nonfinite_coordinates_are_dropped_and_counted(server, real_scan: np.ndarray) -> None:
    scan = real_scan[:5000].copy()
    scan[:3, 1] = np.nan
    scan[3, 0] = -np.inf
    r = post(server.url, scan.tobytes(), params={"output": "extended"})
    assert r.status_code == 200 and r.headers["X-Dropped-Nonfinite"] == "4"
    assert np.isfinite(np.frombuffer(r.content, "<f4")).all()


def test_model_listing(server) -> None:
    models = httpx.get(server.url + "/v1/models").json()["models"]
    assert models == [{"name": FIXTURE_MODEL, "versions": [1], "latest": 1, "latest_xyz": 1, "n_points": 256,
                       "n_predicted": 64, "max_points": 64, "confidence_threshold": 0.5, "fusion": None}]
    one = httpx.get(server.url + f"/v1/models/{FIXTURE_MODEL}").json()
    assert one["metrics"] == {"fixture": True} and "fixture" in one["description"] and one["latest"] == 1
    assert_error(httpx.get(server.url + "/v1/models/nope"), 404, "unknown_model")


def test_bad_inputs_are_answered_as_specified(server, real_scan: np.ndarray) -> None:
    url = server.url
    assert_error(post(url, b"\0" * 17), 400, "bad_length", "17 bytes", "point size 16 bytes")
    assert_error(post(url, b"\0" * 16, params={"fields": "xyz"}), 400, "bad_length", "16 bytes", "point size 12")
    assert_error(post(url, b"\0" * 16, headers={"Content-Type": "text/plain"}), 415, "unsupported_media_type",
                 "application/octet-stream", "text/plain")
    assert_error(post(url, b"\0" * 16, headers={}), 415, "unsupported_media_type")
    assert_error(post(url, np.zeros((10, 4), np.float32).tobytes()), 422, "too_few_points", "at least 32")
    assert_error(post(url, b""), 422, "too_few_points")
    assert_error(post(url, b"\0" * 16, params={"output": "both"}), 422, "bad_parameter", "output")
    assert_error(post(url, b"\0" * 16, params={"fields": "rgb"}), 422, "bad_parameter", "fields")
    assert_error(post(url, b"\0" * 16, params={"deadline_ms": "-5"}), 422, "bad_parameter", "deadline_ms")
    assert_error(post(url, b"\0" * 16, path="/v1/models/nope/predict"), 404, "unknown_model", "nope")
    assert_error(post(url, b"\0" * 16, path=f"/v1/models/{FIXTURE_MODEL}/versions/4/predict"), 404,
                 "unknown_version", "4")
    assert_error(post(url, b"\0" * 16, path=f"/v1/models/{FIXTURE_MODEL}/versions/x/predict"), 422, "bad_parameter")
    scan = real_scan[:20000].tobytes()
    assert_error(post(url, scan, params={"deadline_ms": "0.001"}), 504, "deadline_exceeded")
    assert_error(post(url, scan, headers={**OCTET, "X-Deadline-Ms": "0.001"}), 504, "deadline_exceeded")
    too_many = np.zeros((200_001, 4), np.float32).tobytes()
    assert_error(post(url, too_many), 413, "too_large", "3200016 bytes", "200000 points")


def test_too_large_is_refused_from_content_length_before_reading(server) -> None:
    """A client announcing 1 GB gets 413 at once: the server never waits for the body."""
    host, port = server.url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=30) as s:
        s.sendall(
            f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
            f"Content-Length: 1000000000\r\n\r\n".encode() + b"\0" * 1024
        )
        head = s.recv(65536).decode(errors="replace")
    assert head.startswith("HTTP/1.1 413") and "too_large" in head and "1000000000 bytes" in head


def test_too_large_chunked_body_is_refused_while_streaming(server) -> None:
    def chunks():  # no Content-Length: the limit must be enforced while counting
        for _ in range(1000):  # 16 MB, far past the 3.2 MB limit
            yield b"\0" * 16384

    try:
        r = httpx.post(server.url + PREDICT, content=chunks(), headers=OCTET, timeout=60)
    except httpx.HTTPError:  # the server may close the connection after its 413 while we still send
        r = None
    if r is not None:
        assert_error(r, 413, "too_large", "exceeds the maximum of 3200000 bytes", "stopped reading")
    text = httpx.get(server.url + "/metrics").text
    assert 'terrain_rejections_total{reason="too_large",transport="http"} 1.0' in text


def test_queue_full_is_503_with_retry_after(store: Path, real_scan: np.ndarray) -> None:
    with serve(make_settings(store, max_batch_size=1, max_queue=1)) as srv:
        gate = gate_inference(srv.runtime)
        body = real_scan[:20000].tobytes()
        results: list[httpx.Response] = []
        workers = [threading.Thread(target=lambda: results.append(post(srv.url, body))) for _ in range(2)]
        workers[0].start()
        wait_for(gate.entered.is_set, "the first request to reach the inference thread")
        workers[1].start()
        wait_for(lambda: srv.runtime.pipeline.batcher.depth == 1, "the second request to wait in the queue")
        r = post(srv.url, body)
        gate.release.set()
        for w in workers:
            w.join(60)
        assert_error(r, 503, "queue_full", "maximum of 1")
        assert int(r.headers["Retry-After"]) >= 1
        assert [x.status_code for x in results] == [200, 200]
        metrics = httpx.get(srv.url + "/metrics").text
        assert 'terrain_rejections_total{reason="queue_full",transport="http"} 1.0' in metrics


def test_api_key_required_except_health_and_metrics(store: Path, real_scan: np.ndarray) -> None:
    key = "k" * 24
    with serve(make_settings(store, api_key=key)) as srv:
        body = real_scan[:20000].tobytes()
        assert_error(post(srv.url, body), 401, "unauthorized")
        assert_error(post(srv.url, body, headers={**OCTET, "X-API-Key": "wrong" * 5}), 401, "unauthorized")
        assert post(srv.url, body, headers={**OCTET, "X-API-Key": key}).status_code == 200
        assert post(srv.url, body, headers={**OCTET, "Authorization": f"Bearer {key}"}).status_code == 200
        assert httpx.get(srv.url + "/v1/models").status_code == 401
        assert httpx.get(srv.url + "/v2/models/" + FIXTURE_MODEL).status_code == 401
        assert httpx.get(srv.url + "/v2/health/ready").status_code == 200
        assert httpx.get(srv.url + "/v2/health/live").status_code == 200
        assert httpx.get(srv.url + "/metrics").status_code == 200


def test_metrics_expose_the_request_path(server, real_scan: np.ndarray) -> None:
    post(server.url, real_scan.tobytes())
    post(server.url, b"\0" * 17)
    text = httpx.get(server.url + "/metrics").text
    for name in ("terrain_request_duration_seconds_bucket", "terrain_queue_wait_seconds_bucket",
                 "terrain_preprocess_seconds_bucket", "terrain_inference_seconds_bucket",
                 "terrain_batch_size_bucket", "terrain_queue_depth", "terrain_stream_frames_dropped_total",
                 "terrain_model_versions_refused_total"):
        assert name in text or name.removesuffix("_total") in text, name
    assert 'outcome="ok",transport="http",version="1"' in text
    assert 'terrain_rejections_total{reason="bad_length",transport="http"} 1.0' in text


def test_slow_body_times_out_with_408(store: Path) -> None:
    with serve(make_settings(store, body_timeout_s=0.2)) as srv:
        host, port = srv.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=30) as s:
            s.sendall(f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                      "Content-Length: 1600\r\n\r\n".encode() + b"\0" * 16)  # and then nothing
            head = s.recv(65536).decode(errors="replace")
        assert head.startswith("HTTP/1.1 408") and "request_timeout" in head and "16 body bytes" in head
        assert srv.runtime.pipeline.inflight == 0  # the slot was given back


def test_full_service_refuses_before_reading_the_body(server) -> None:
    p = server.runtime.pipeline
    p.admission_control.inflight = p.max_inflight  # as if every slot were taken by requests in flight
    try:
        host, port = server.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=30) as s:
            s.sendall(f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                      "Content-Length: 1600000\r\n\r\n".encode())  # no body sent: it must not be awaited
            head = s.recv(65536).decode(errors="replace")
    finally:
        p.admission_control.inflight = 0
    assert head.startswith("HTTP/1.1 503") and "queue_full" in head and "retry-after:" in head.lower()
