"""HttpClient / AsyncHttpClient against a real `python -m service` on loopback, including the typed
errors for the service's real bad-input answers."""

from __future__ import annotations

import asyncio

import httpx
import numpy as np
import pytest
from client_testlib import API_KEY, MAX_BODY_BYTES
from terrain_client import (
    AsyncHttpClient,
    BadRequest,
    DeadlineExceeded,
    HttpClient,
    InvalidInput,
    NotFound,
    Overloaded,
    PayloadTooLarge,
    RetryPolicy,
    TransportError,
    Unauthorized,
    Unprocessable,
    UnsupportedMediaType,
    save_points,
)
from terrain_client._wire import http_error

NO_RETRY = RetryPolicy.none()


@pytest.fixture(scope="module")
def client(service):
    with HttpClient(service.url, timeout_s=60, retry=NO_RETRY) as c:
        yield c


def test_predict_returns_points_confidence_model_and_server_timing(client, scan):
    pred = client.predict(scan)
    info = client.model_info()
    assert pred.model == "pointr-terrain" and pred.version == info.latest
    assert pred.predicted_xyz.dtype == np.float32 and pred.predicted_xyz.shape == (pred.n_predicted, 3)
    assert 0 <= pred.n_predicted <= info.max_points  # a model may find no terrain to add
    assert pred.confidence.shape == (pred.n_predicted,)
    assert np.all(pred.confidence >= info.confidence_threshold) and np.all(pred.confidence <= 1)
    assert np.isfinite(pred.predicted_xyz).all()
    t = pred.timing
    assert None not in (t.queue_ms, t.preprocess_ms, t.inference_ms, t.total_ms)
    assert 0 < t.inference_ms <= t.total_ms <= pred.latency_ms + 1.0
    assert pred.dropped_nonfinite == 0 and pred.transport == "http" and pred.attempts == 1


def test_extended_output_is_the_input_then_the_prediction(client, scan):
    pred = client.predict(scan, output="extended")
    n = scan.shape[0]
    assert pred.extended_xyz.shape == (n + pred.n_predicted, 3)
    assert not pred.is_predicted[:n].any() and pred.is_predicted[n:].all()
    np.testing.assert_array_equal(pred.extended_xyz[:n], scan[:, :3])
    assert pred.confidence is None


def test_xyz_arrays_and_every_file_format_are_accepted(client, scan, scan_path, tmp_path):
    (m,) = (m for m in client.models() if m.name == "pointr-terrain")
    # x, y, z rows go to the highest version that takes them (v14 while the default v15 needs intensities)
    assert client.predict(scan[:, :3]).version == m.latest_xyz
    for path in (scan_path, save_points(tmp_path / "s.npy", scan), save_points(tmp_path / "s.pcd", scan)):
        pred = client.predict(path)  # x, y, z, intensity rows in every format: the latest version
        assert pred.version == m.latest and pred.predicted_xyz.shape == (pred.n_predicted, 3), path
    xyz_file = client.predict(save_points(tmp_path / "s3.pcd", scan[:, :3]))
    assert xyz_file.version == m.latest_xyz


def test_nonfinite_rows_are_reported_dropped(client, scan):
    bad = np.vstack([scan, np.full((7, 4), np.nan, np.float32)])
    assert client.predict(bad).dropped_nonfinite == 7


def test_models_and_model_info_list_the_shipped_model(client):
    models = client.models()
    names = [m.name for m in models]
    assert "pointr-terrain" in names
    m = models[names.index("pointr-terrain")]
    assert m.latest in m.versions and m.n_points > 0 and 0 <= m.confidence_threshold <= 1
    info = client.model_info("pointr-terrain")
    assert info.versions == m.versions and isinstance(info.metrics, dict)


def test_health_is_live_and_ready(client):
    h = client.health()
    assert h.live and h.ready


# --- the service's real error answers, as typed exceptions -------------------------------------------


def test_too_few_points_is_unprocessable_with_the_servers_detail(client, scan):
    with pytest.raises(Unprocessable) as info:
        client.predict(scan[:10])
    assert info.value.status == 422 and info.value.code == "too_few_points"
    assert "points" in info.value.detail


def test_unknown_model_and_version_are_not_found(client, scan):
    with pytest.raises(NotFound) as info:
        client.predict(scan, model="no-such-model")
    assert info.value.code == "unknown_model" and "no-such-model" in info.value.detail
    with pytest.raises(NotFound) as info:
        client.predict(scan, version=999)
    assert info.value.code == "unknown_version"
    with pytest.raises(NotFound):
        client.model_info("no-such-model")


def test_too_large_body_is_payload_too_large(client):
    big = np.zeros((MAX_BODY_BYTES // 16 + 1000, 4), np.float32)
    with pytest.raises(PayloadTooLarge) as info:
        client.predict(big)
    assert info.value.status == 413 and info.value.code == "too_large"


def test_a_spent_deadline_is_deadline_exceeded(client, scan):
    with pytest.raises(DeadlineExceeded) as info:
        client.predict(scan, deadline_ms=0.001)
    assert info.value.status == 504 and info.value.code == "deadline_exceeded"


def test_raw_bad_answers_map_to_the_same_exceptions(service, scan):
    """Bodies the library never sends (wrong length, wrong type, bad parameter), sent raw with httpx:
    `http_error` must still turn the service's answer into the right class with its detail."""
    url = service.url + "/v1/models/pointr-terrain/predict"
    cases = [
        (dict(content=b"\0" * 17, headers={"Content-Type": "application/octet-stream"}), BadRequest, "bad_length"),
        (dict(content=b"1 2 3", headers={"Content-Type": "text/plain"}), UnsupportedMediaType,
         "unsupported_media_type"),
        (dict(content=scan.tobytes(), headers={"Content-Type": "application/octet-stream"},
              params={"output": "everything"}), Unprocessable, "bad_parameter"),
    ]
    for kwargs, cls, code in cases:
        r = httpx.post(url, timeout=30, **kwargs)
        err = http_error(r.status_code, r.headers, r.content)
        assert type(err) is cls and err.code == code and err.detail, (r.status_code, r.text)


def test_nothing_listening_is_a_transport_error():
    from client_testlib import free_port

    with HttpClient(f"http://127.0.0.1:{free_port()}", timeout_s=2, retry=NO_RETRY) as c:
        with pytest.raises(TransportError, match="cannot reach"):
            c.health()


def test_async_twin_predicts_concurrently(service, scan):
    async def go():
        async with AsyncHttpClient(service.url, timeout_s=60, retry=NO_RETRY) as c:
            health = await c.health()
            preds = await asyncio.gather(*(c.predict(scan[i::2]) for i in range(2)))
            models = await c.models()
            return health, preds, models

    health, preds, models = asyncio.run(go())
    assert health.ready and models
    assert all(p.model == "pointr-terrain" and p.confidence.shape == (p.n_predicted,) for p in preds)


# --- API key and overload (the guarded service: a queue of one) ---------------------------------------


def test_api_key_is_required_and_accepted(guarded_service, scan):
    with HttpClient(guarded_service.url, timeout_s=60, retry=NO_RETRY) as anon:
        with pytest.raises(Unauthorized) as info:
            anon.predict(scan)
        assert info.value.status == 401 and info.value.code == "unauthorized"
        assert anon.health().ready  # health needs no key
    with HttpClient(guarded_service.url, timeout_s=60, retry=NO_RETRY, api_key=API_KEY) as keyed:
        assert keyed.predict(scan).model == "pointr-terrain"


def test_full_queue_is_overloaded_with_retry_after_and_retries_get_through(guarded_service, scan):
    async def burst(retry):
        async with AsyncHttpClient(guarded_service.url, timeout_s=60, retry=retry, api_key=API_KEY) as c:
            return await asyncio.gather(*(c.predict(scan) for _ in range(8)), return_exceptions=True)

    results = asyncio.run(burst(NO_RETRY))
    refused = [r for r in results if isinstance(r, Overloaded)]
    assert refused, f"8 concurrent requests into a queue of 1 were all accepted: {results}"
    assert all(e.code == "queue_full" and e.retry_after_s is not None for e in refused)
    assert all(isinstance(r, Overloaded) or r.model == "pointr-terrain" for r in results)

    patient = RetryPolicy(max_attempts=20, backoff_s=0.05, backoff_max_s=0.5, retry_after_max_s=0.5)
    results = asyncio.run(burst(patient))
    assert all(not isinstance(r, Exception) for r in results), results
    assert max(r.attempts for r in results) > 1


def test_a_request_threshold_replaces_the_models_and_is_reported(client, scan):
    """`threshold=` cuts the same prediction elsewhere: lower keeps more points, every kept point is at
    or above it, and the answer says which threshold it used; out of [0, 1] is refused on both sides."""
    info = client.model_info()
    default = client.predict(scan)
    everything = client.predict(scan, threshold=0.0)
    strict = client.predict(scan, threshold=0.9)
    assert default.threshold == pytest.approx(info.confidence_threshold)
    assert (everything.threshold, strict.threshold) == (0.0, 0.9)
    # nothing cut: all M points (and a fused version's baseline points that one of them confirms)
    assert info.n_predicted <= everything.n_predicted <= info.max_points
    assert everything.n_predicted >= default.n_predicted >= strict.n_predicted
    assert np.all(strict.confidence >= 0.9)
    # the points of a higher threshold are among the lower one's; unfused, exactly its points above it
    everything_xyz = {tuple(p) for p in everything.predicted_xyz.tolist()}
    assert all(tuple(p) in everything_xyz for p in strict.predicted_xyz.tolist())
    if info.fusion is None:
        assert everything.n_predicted == info.n_predicted
        keep = everything.confidence >= 0.9
        assert np.array_equal(np.sort(everything.confidence[keep]), np.sort(strict.confidence))
    with pytest.raises(InvalidInput, match=r"threshold must be a confidence in \[0, 1\]"):
        client.predict(scan, threshold=1.5)
    for bad in ("2", "-0.1", "nan", "high"):
        r = httpx.post(
            f"{client.url}/v1/models/pointr-terrain/predict",
            params={"threshold": bad},
            content=np.asarray(scan, "<f4").tobytes(),
            headers={"Content-Type": "application/octet-stream"},
            timeout=30,
        )
        assert r.status_code == 422 and r.json()["code"] == "bad_parameter", (bad, r.text)
