"""The wire formats and error bodies, byte for byte, against a golden file recorded from the service.

One in-process service (HTTP and Zenoh on free loopback ports, the tiny fixture model) answers a fixed
list of requests: native predict bodies and headers, OIP v2 JSON and binary responses, the error
bodies of every status, Zenoh replies, `reply_err` payloads and stream samples, and the rejection
counters they leave in `/metrics`. Only timings vary between runs: they are masked (`T`) before the
comparison; everything else must be identical to `golden/wire.json`.

Re-record after an intended wire change: `TERRAIN_GOLDEN_RECORD=1 pytest tests/service/test_golden_wire.py`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh
from svc_testlib import FIXTURE_MODEL, free_port, make_settings, open_zenoh_client, serve, wait_for, write_version

GOLDEN = Path(__file__).parent / "golden" / "wire.json"
RECORD = os.environ.get("TERRAIN_GOLDEN_RECORD") == "1"
MODEL = FIXTURE_MODEL
OCTET = {"Content-Type": "application/octet-stream"}
pytestmark = pytest.mark.timeout(120)

_TIMING_JSON = re.compile(r'("(?:timing_[a-z]+_ms|queue|preprocess|inference|total)":)-?[0-9.e+-]+')
_TIMING_HEADER = re.compile(r"dur=[0-9.]+")
# the scrape's values that depend on time (latency sums and buckets) are not compared
_METRIC_LINES = ("terrain_rejections_total{", "terrain_request_duration_seconds_count{")


def scan(n: int = 3000, seed: int = 7, n_nan: int = 3) -> np.ndarray:
    """A deterministic (n, 4) float32 scan inside the fixture model's region of interest, with NaN rows."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack([
        rng.uniform(1.0, 40.0, n), rng.uniform(-20.0, 20.0, n), rng.uniform(-1.8, 0.5, n), rng.uniform(0, 1, n)
    ]).astype("<f4")
    pts[:n_nan, 0] = np.nan
    return pts


def _mask(text: str) -> str:
    return _TIMING_HEADER.sub("dur=T", _TIMING_JSON.sub(r"\1T", text))


def _digest(data: bytes) -> str:
    return f"{len(data)} bytes sha256:{hashlib.sha256(data).hexdigest()}"


def _http(r: httpx.Response) -> dict[str, Any]:
    """Status, the headers we set, and the body: JSON as text (timings masked), binary as a digest."""
    keep = ("content-type", "retry-after", "www-authenticate", "inference-header-content-length")
    headers = {k: v for k, v in r.headers.items() if k.startswith("x-") or k in keep or k == "server-timing"}
    out: dict[str, Any] = {"status": r.status_code, "headers": {k: _mask(v) for k, v in sorted(headers.items())}}
    if "inference-header-content-length" in r.headers:
        n = int(r.headers["inference-header-content-length"])
        out["headers"].pop("inference-header-content-length")
        out["json"], out["binary"] = _mask(r.content[:n].decode()), _digest(r.content[n:])
    elif r.headers.get("content-type", "").startswith("application/json"):
        out["json"] = _mask(r.text)
    else:
        out["binary"] = _digest(r.content)
    return out


def _zenoh(reply: zenoh.Reply) -> dict[str, Any]:
    if reply.ok is None:
        return {"reply_err": reply.err.payload.to_bytes().decode()}
    att = reply.ok.attachment
    return {
        "key": str(reply.ok.key_expr),
        "payload": _digest(reply.ok.payload.to_bytes()),
        "attachment": _mask(att.to_bytes().decode()) if att is not None else None,
    }


@pytest.fixture(scope="module")
def running(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    store = tmp_path_factory.mktemp("golden") / "model_store"
    write_version(store, 1, seed=1)
    write_version(store, 2, seed=2)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = make_settings(
        store, version_policy="all", max_points=5000, max_body_bytes=64_000, zenoh_enabled=True,
        zenoh_listen=[endpoint], max_queue_delay_ms=0,
    )
    with serve(settings) as srv:
        yield srv.url, endpoint


def _client_session(endpoint: str) -> zenoh.Session:
    return open_zenoh_client(endpoint, queryable_key=f"terrain/{FIXTURE_MODEL}/predict")


def _record_http(url: str) -> dict[str, Any]:
    body = scan().tobytes()
    xyz = scan()[:, :3].tobytes()
    few = np.tile(np.array([[5.0, 0.0, -1.0, 0.1]], "<f4"), (10, 1)).tobytes()
    native = f"{url}/v1/models/{MODEL}"
    v2 = f"{url}/v2/models/{MODEL}"
    points = scan(200, seed=3, n_nan=0)
    v2_json = {"id": "golden-1", "inputs": [{"name": "points", "datatype": "FP32", "shape": [200, 4],
                                             "data": points.reshape(-1).tolist()}]}
    head = json.dumps({"inputs": [{"name": "points", "datatype": "FP32", "shape": [200, 4],
                                   "parameters": {"binary_data_size": 200 * 16}}],
                       "outputs": [{"name": "predicted", "parameters": {"binary_data": True}}]}).encode()
    cases: dict[str, httpx.Response] = {}
    with httpx.Client(timeout=30) as c:
        post = c.post
        cases["native predicted"] = post(f"{native}/predict", content=body, headers=OCTET)
        cases["native extended v1"] = post(f"{native}/versions/1/predict?output=extended", content=body, headers=OCTET)
        cases["native xyz deadline"] = post(f"{native}/predict?fields=xyz&deadline_ms=60000", content=xyz,
                                            headers=OCTET)
        cases["v2 json"] = post(f"{v2}/infer", json=v2_json)
        cases["v2 binary predicted v1"] = post(f"{v2}/versions/1/infer", content=head + points.tobytes(),
                                               headers={"Inference-Header-Content-Length": str(len(head))})
        cases["400 bad_length"] = post(f"{native}/predict", content=b"\x00" * 10, headers=OCTET)
        cases["404 unknown_model"] = post(f"{url}/v1/models/nope/predict", content=body, headers=OCTET)
        cases["404 unknown_version"] = post(f"{native}/versions/9/predict", content=body, headers=OCTET)
        cases["413 too_large"] = post(f"{native}/predict", content=b"\x00" * 16 * 5001, headers=OCTET)
        cases["415 unsupported_media_type"] = post(f"{native}/predict", content=body,
                                                   headers={"Content-Type": "text/plain"})
        cases["422 too_few_points"] = post(f"{native}/predict", content=few, headers=OCTET)
        cases["422 bad output"] = post(f"{native}/predict?output=both", content=body, headers=OCTET)
        cases["422 bad deadline"] = post(f"{native}/predict?deadline_ms=0", content=body, headers=OCTET)
        cases["422 bad deadline header"] = post(f"{native}/predict", content=body,
                                                headers={**OCTET, "X-Deadline-Ms": "soon"})
        cases["v2 404 unknown_model"] = post(f"{url}/v2/models/nope/infer", json=v2_json)
        cases["v2 400 bad json"] = post(f"{v2}/infer", content=b"{not json")
        cases["v2 413 too_large"] = post(f"{v2}/infer", json={"inputs": [
            {"name": "points", "datatype": "FP32", "shape": [6000, 4], "data": []}]})
        cases["v2 400 unknown output"] = post(f"{v2}/infer", json={**v2_json, "outputs": [{"name": "x"}]})
        cases["v2 422 too_few_points"] = post(f"{v2}/infer", json={"inputs": [
            {"name": "points", "datatype": "FP32", "shape": [10, 4],
             "data": np.frombuffer(few, "<f4").tolist()}]})
        metrics = c.get(f"{url}/metrics").text
    out = {name: _http(r) for name, r in cases.items()}
    out["metrics after HTTP"] = sorted(line for line in metrics.splitlines() if line.startswith(_METRIC_LINES))
    return out


def _record_zenoh(url: str, endpoint: str) -> dict[str, Any]:
    body = scan().tobytes()
    q = f"terrain/{MODEL}/predict"
    queries = {
        "predicted": (q, body),
        "extended v1 xyz": (f"{q}?output=extended;version=1;fields=xyz", scan()[:, :3].tobytes()),
        "400 bad_length": (q, b"\x00" * 10),
        "404 unknown_model": ("terrain/nope/predict", body),
        "413 too_large": (q, b"\x00" * 16 * 5001),
        "422 bad_parameter": (f"{q}?output=both;deadline_ms=-1", body),
        "422 too_few_points": (q, np.tile(np.array([[5.0, 0.0, -1.0, 0.1]], "<f4"), (10, 1)).tobytes()),
    }
    session = _client_session(endpoint)
    out: dict[str, Any] = {}
    try:
        for name, (selector, payload) in queries.items():
            replies = list(session.get(selector, payload=payload, timeout=30))
            assert len(replies) == 1, name
            out[f"query {name}"] = _zenoh(replies[0])
        samples: dict[str, dict[str, Any]] = {}
        arrived = threading.Condition()

        def on_sample(sample: zenoh.Sample) -> None:
            att = sample.attachment
            with arrived:
                samples[str(sample.key_expr)] = {
                    "payload": _digest(sample.payload.to_bytes()),
                    "attachment": _mask(att.to_bytes().decode()) if att is not None else None,
                }
                arrived.notify_all()

        sub = session.declare_subscriber("robot/golden/terrain/*", on_sample)
        pub = session.declare_publisher("robot/golden/lidar/points")
        try:
            wait_for(lambda: pub.matching_status.matching, "the service's stream subscriber", 10)
            pub.put(body, attachment=json.dumps({"seq": 5, "stamp": 12.5}).encode())
            with arrived:
                assert arrived.wait_for(lambda: len(samples) == 2, timeout=30), samples
        finally:
            sub.undeclare()
            pub.undeclare()
        out.update({f"stream {k}": v for k, v in sorted(samples.items())})
    finally:
        session.close()
    metrics = httpx.get(f"{url}/metrics", timeout=30).text
    out["metrics after Zenoh"] = sorted(line for line in metrics.splitlines() if line.startswith(_METRIC_LINES))
    return out


def test_wire_formats_and_error_bodies_match_the_golden_file(running: tuple[str, str]) -> None:
    url, endpoint = running
    got = {"http": _record_http(url), "zenoh": _record_zenoh(url, endpoint)}
    if RECORD:
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        pytest.skip(f"recorded {GOLDEN}")
    want = json.loads(GOLDEN.read_text())
    for transport in ("http", "zenoh"):
        for name in sorted(set(want[transport]) | set(got[transport])):
            assert got[transport].get(name) == want[transport].get(name), f"{transport} {name!r} changed"
