"""ZenohClient and ZenohStream against the real service's Zenoh transport on loopback."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from client_testlib import free_port
from terrain_client import (
    BadRequest,
    DeadlineExceeded,
    HttpClient,
    NotFound,
    RetryPolicy,
    StreamResult,
    TransportError,
    Unprocessable,
    ZenohClient,
    ZenohStream,
)
from terrain_client._wire import zenoh_error


@pytest.fixture(scope="module")
def zclient(service):
    with ZenohClient(connect=[service.zenoh_endpoint], timeout_s=60, retry=RetryPolicy.none()) as c:
        yield c


def test_zenoh_predict_matches_the_http_answers_shape_model_and_version(zclient, service, scan):
    pred = zclient.predict(scan)
    with HttpClient(service.url, timeout_s=60) as http:
        ref = http.predict(scan)
    assert pred.transport == "zenoh"
    assert (pred.model, pred.version) == (ref.model, ref.version)
    assert pred.predicted_xyz.shape[1] == 3 and pred.confidence.shape == (pred.n_predicted,)
    assert abs(pred.n_predicted - ref.n_predicted) <= max(5, ref.n_predicted // 10)
    assert None not in (pred.timing.queue_ms, pred.timing.preprocess_ms, pred.timing.inference_ms,
                        pred.timing.total_ms)
    assert pred.timing.total_ms <= pred.latency_ms + 1.0


def test_zenoh_extended_output_and_xyz_input(zclient, scan):
    served_xyz = zclient.predict(scan[:, :3]).version  # the highest version that takes x, y, z (latest_xyz)
    assert served_xyz <= zclient.predict(scan).version
    pred = zclient.predict(scan[:, :3], output="extended", version=served_xyz)
    n = scan.shape[0]
    assert pred.extended_xyz.shape == (n + pred.n_predicted, 3)
    assert not pred.is_predicted[:n].any() and pred.is_predicted[n:].all()
    np.testing.assert_array_equal(pred.extended_xyz[:n], scan[:, :3])


def test_zenoh_errors_are_the_same_typed_exceptions_as_http(zclient, scan):
    with pytest.raises(Unprocessable) as info:
        zclient.predict(scan[:10])
    assert info.value.code == "too_few_points" and info.value.transport == "zenoh"
    with pytest.raises(NotFound) as info:
        zclient.predict(scan, model="no-such-model")
    assert info.value.code == "unknown_model"
    with pytest.raises(NotFound) as info:
        zclient.predict(scan, version=999)
    assert info.value.code == "unknown_version"
    with pytest.raises(DeadlineExceeded):
        zclient.predict(scan, deadline_ms=0.001)


def test_raw_bad_payloads_map_through_zenoh_error(zclient, scan):
    """Queries the library never sends, answered by the real service's reply_err."""
    cases = [("terrain/pointr-terrain/predict", b"\0" * 17, BadRequest, "bad_length"),
             ("terrain/pointr-terrain/predict?output=everything", scan.tobytes(), Unprocessable, "bad_parameter")]
    for selector, payload, cls, code in cases:
        replies = list(zclient.session.get(selector, payload=payload, timeout=30))
        assert len(replies) == 1 and replies[0].err is not None, selector
        err = zenoh_error(replies[0].err.payload.to_bytes(), selector=selector)
        assert type(err) is cls and err.code == code and err.status == json.loads(
            replies[0].err.payload.to_bytes())["status"]


def test_no_router_at_the_endpoint_is_a_transport_error():
    with pytest.raises(TransportError, match="cannot open a Zenoh session"):
        ZenohClient(connect=[f"tcp/127.0.0.1:{free_port()}"])


def test_stream_publishes_scans_and_receives_predictions_with_seq_echoed(service, scan):
    got: list[StreamResult] = []
    done = threading.Event()

    def on_result(res: StreamResult) -> None:
        got.append(res)
        done.set()

    with ZenohStream("test-robot", on_result=on_result, connect=[service.zenoh_endpoint]) as stream:
        threading.Event().wait(0.3)  # the subscription has to reach the service first
        stamp = stream.publish(scan, seq=41)
        assert done.wait(30), "no prediction published on robot/test-robot/terrain/predicted"
    res = got[0]
    assert res.seq == 41 and res.stamp == pytest.approx(stamp)
    assert res.key == "robot/test-robot/terrain/predicted" and res.source_key == "robot/test-robot/lidar/points"
    assert res.prediction.model == "pointr-terrain" and res.prediction.timing.total_ms is not None


def test_zenoh_request_threshold_is_applied_and_reported(zclient, scan):
    everything = zclient.predict(scan, threshold=0.0)
    strict = zclient.predict(scan, threshold=0.9)
    assert (everything.threshold, strict.threshold) == (0.0, 0.9)
    assert everything.n_predicted >= strict.n_predicted and np.all(strict.confidence >= 0.9)
    assert strict.n_predicted == int(np.count_nonzero(everything.confidence >= 0.9))
