"""The I/O-free protocol layer: requests built, answers and errors parsed, as docs/contracts.md says."""

from __future__ import annotations

import email.utils
import json

import numpy as np
import pytest
from terrain_client import (
    BadRequest,
    DeadlineExceeded,
    InvalidInput,
    NotFound,
    Overloaded,
    PayloadTooLarge,
    ServerError,
    TerrainError,
    TimeoutError,
    TransportError,
    Unauthorized,
    Unprocessable,
    UnsupportedMediaType,
)
from terrain_client._wire import (
    http_error,
    http_predict_request,
    make_call,
    parse_http_prediction,
    parse_retry_after,
    parse_server_timing,
    parse_zenoh_prediction,
    zenoh_error,
    zenoh_selector,
)


def _rows(*cols: np.ndarray) -> bytes:
    return np.column_stack(cols).astype("<f4").tobytes()


def test_server_timing_header_of_the_contract_is_parsed_in_ms():
    t = parse_server_timing("queue;dur=1.2, preprocess;dur=18.0, inference;dur=25.0, total;dur=45.3")
    assert (t.queue_ms, t.preprocess_ms, t.inference_ms, t.total_ms) == (1.2, 18.0, 25.0, 45.3)
    assert t.other == {} and t.baseline_ms is None


def test_a_fused_versions_baseline_timing_is_its_own_phase():
    t = parse_server_timing("queue;dur=1.2, preprocess;dur=18.0, inference;dur=25.0, baseline;dur=21.5, total;dur=47.1")
    assert t.baseline_ms == 21.5 and t.other == {}
    assert list(t.as_dict()) == ["queue", "preprocess", "inference", "baseline", "total"]


def test_server_timing_keeps_unknown_phases_and_skips_malformed_ones():
    t = parse_server_timing('decode;desc="x";dur=0.5, cache, total;dur=abc, encode;dur="2"')
    assert t.other == {"decode": 0.5, "encode": 2.0}
    assert t.total_ms is None
    assert parse_server_timing(None).as_dict() == {}


def test_retry_after_accepts_seconds_and_http_dates():
    assert parse_retry_after("3") == 3.0
    assert parse_retry_after(" 0.5 ") == 0.5
    assert parse_retry_after(None) is None
    assert parse_retry_after("soon") is None
    date = email.utils.formatdate(1_000_010.0, usegmt=True)
    assert parse_retry_after(date, now_s=1_000_000.0) == pytest.approx(10.0)


def test_predict_request_uses_contract_path_params_and_headers():
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    call = make_call(pts, model="m", version=2, output="extended", deadline_ms=250)
    req = http_predict_request(call, api_key="k" * 16)
    assert req.method == "POST" and req.path == "/v1/models/m/versions/2/predict"
    assert req.params == {"fields": "xyz", "output": "extended", "deadline_ms": "250"}
    assert req.headers["Content-Type"] == "application/octet-stream"
    assert req.headers["X-Deadline-Ms"] == "250" and req.headers["X-API-Key"] == "k" * 16
    assert req.content == pts.astype("<f4").tobytes()
    latest = http_predict_request(make_call(np.zeros((2, 4)), model="m", version=None, output="predicted",
                                            deadline_ms=None))
    assert latest.path == "/v1/models/m/predict" and latest.params == {"fields": "xyzi", "output": "predicted"}


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"output": "everything"}, "output must be one of"),
        ({"model": "a/b"}, "plain name"),
        ({"version": 0}, "positive int"),
        ({"deadline_ms": -1}, "deadline_ms"),
    ],
)
def test_make_call_refuses_bad_options_before_sending(kwargs, needle):
    base = {"model": "m", "version": None, "output": "predicted", "deadline_ms": None}
    with pytest.raises(InvalidInput, match=needle):
        make_call(np.zeros((3, 3)), **{**base, **kwargs})


@pytest.mark.parametrize("shape", [(5,), (5, 2), (5, 5), (2, 3, 4)])
def test_make_call_refuses_wrong_shapes(shape):
    with pytest.raises(InvalidInput, match=r"\(N, 3\) or \(N, 4\)"):
        make_call(np.zeros(shape), model="m", version=None, output="predicted", deadline_ms=None)


def test_predicted_answer_becomes_points_and_confidence():
    call = make_call(np.zeros((10, 4)), model="m", version=None, output="predicted", deadline_ms=None)
    xyz = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    conf = np.linspace(0.5, 1, 7, dtype=np.float32)
    headers = {"X-Points": "7", "X-Fields": "x,y,z,confidence", "X-Model-Name": "m", "X-Model-Version": "3",
               "X-Dropped-Nonfinite": "2", "Server-Timing": "queue;dur=1, total;dur=9"}
    pred = parse_http_prediction(call, headers, _rows(xyz, conf), latency_ms=12.5)
    np.testing.assert_array_equal(pred.predicted_xyz, xyz)
    np.testing.assert_array_equal(pred.confidence, conf)
    assert pred.extended_xyz is None and pred.is_predicted is None
    assert (pred.model, pred.version, pred.dropped_nonfinite, pred.n_predicted) == ("m", 3, 2, 7)
    assert pred.timing.total_ms == 9.0 and pred.latency_ms == 12.5 and pred.transport == "http"
    assert pred.threshold is None  # a server that does not say
    said = parse_http_prediction(call, {**headers, "X-Confidence-Threshold": "0.35"}, _rows(xyz, conf))
    assert said.threshold == 0.35
    for name, bad, what in (("X-Confidence-Threshold", "high", "a number"), ("X-Model-Version", "3.5", "an integer")):
        with pytest.raises(TerrainError, match=f"{name.lower()} header that is not {what}: '{bad}'"):
            parse_http_prediction(call, {**headers, name: bad}, _rows(xyz, conf))


def test_extended_answer_splits_measured_and_predicted_rows():
    call = make_call(np.zeros((3, 3)), model="m", version=None, output="extended", deadline_ms=None)
    xyz = np.arange(15, dtype=np.float32).reshape(5, 3)
    flags = np.array([0, 0, 0, 1, 1], dtype=np.float32)
    pred = parse_http_prediction(call, {"x-points": "5", "x-fields": "x,y,z,predicted", "x-model-name": "m",
                                        "x-model-version": "1"}, _rows(xyz, flags))
    np.testing.assert_array_equal(pred.extended_xyz, xyz)
    np.testing.assert_array_equal(pred.is_predicted, flags.astype(bool))
    np.testing.assert_array_equal(pred.predicted_xyz, xyz[3:])
    assert pred.confidence is None


def test_answers_that_disagree_with_their_headers_are_errors():
    call = make_call(np.zeros((3, 3)), model="m", version=None, output="predicted", deadline_ms=None)
    body = _rows(np.zeros((2, 3)), np.ones(2))
    with pytest.raises(TerrainError, match="announced 5 points but sent 2"):
        parse_http_prediction(call, {"X-Points": "5", "X-Fields": "x,y,z,confidence"}, body)
    with pytest.raises(TerrainError, match="not a multiple of 16"):
        parse_http_prediction(call, {"X-Fields": "x,y,z,confidence"}, body[:-4])
    with pytest.raises(TerrainError, match="unexpected answer fields"):
        parse_http_prediction(call, {"X-Fields": "x,y,z,w"}, body)


@pytest.mark.parametrize(
    ("status", "code", "cls"),
    [
        (400, "bad_length", BadRequest),
        (401, "unauthorized", Unauthorized),
        (404, "unknown_model", NotFound),
        (413, "too_large", PayloadTooLarge),
        (415, "unsupported_media_type", UnsupportedMediaType),
        (422, "too_few_points", Unprocessable),
        (503, "queue_full", Overloaded),
        (504, "deadline_exceeded", DeadlineExceeded),
        (500, "internal", ServerError),
    ],
)
def test_http_errors_map_to_typed_exceptions_with_the_servers_words(status, code, cls):
    body = json.dumps({"code": code, "detail": f"expected this, got that ({status})"}).encode()
    err = http_error(status, {"Retry-After": "2"} if status == 503 else {}, body)
    assert type(err) is cls
    assert (err.status, err.code, err.detail) == (status, code, f"expected this, got that ({status})")
    assert err.transport == "http"
    assert (err.retry_after_s == 2.0) if status == 503 else (err.retry_after_s is None)
    assert code in str(err) and str(status) in str(err)


def test_http_errors_without_our_json_still_carry_a_message():
    plain = http_error(502, {}, b"<html>bad gateway</html>")
    assert type(plain) is ServerError and "bad gateway" in plain.detail and plain.code == "http_502"
    fastapi = http_error(422, {}, json.dumps({"detail": [{"loc": ["query", "x"], "msg": "bad"}]}).encode())
    assert isinstance(fastapi, Unprocessable) and "bad" in fastapi.detail
    nested = http_error(404, {}, json.dumps({"detail": {"code": "unknown_model", "detail": "no m"}}).encode())
    assert nested.code == "unknown_model" and nested.detail == "no m"


def test_zenoh_selector_carries_the_options_as_parameters():
    call = make_call(np.zeros((3, 4)), model="m", version=2, output="extended", deadline_ms=500.0)
    assert zenoh_selector(call) == "terrain/m/predict?output=extended;fields=xyzi;version=2;deadline_ms=500"
    plain = make_call(np.zeros((3, 3)), model="m", version=None, output="predicted", deadline_ms=None)
    assert zenoh_selector(plain, prefix="site/a/") == "site/a/m/predict?output=predicted;fields=xyz"


def test_zenoh_reply_attachment_gives_model_version_and_timing():
    call = make_call(np.zeros((3, 4)), model="m", version=None, output="predicted", deadline_ms=None)
    att = json.dumps({"model": "m", "version": 4, "fields": ["x", "y", "z", "confidence"], "points": 2,
                      "dropped_nonfinite": 1, "timing_ms": {"queue": 0.5, "preprocess": 3, "inference": 20,
                                                            "total": 24}}).encode()
    pred = parse_zenoh_prediction(call, _rows(np.ones((2, 3)), np.full(2, 0.9)), att)
    assert (pred.version, pred.dropped_nonfinite, pred.transport) == (4, 1, "zenoh")
    assert pred.timing.as_dict() == {"queue": 0.5, "preprocess": 3.0, "inference": 20.0, "total": 24.0}
    with pytest.raises(TerrainError, match="not UTF-8 JSON"):
        parse_zenoh_prediction(call, b"", b"\xff\xfe")


def test_zenoh_errors_map_like_http_and_zenoh_timeouts_are_timeouts():
    err = zenoh_error(json.dumps({"status": 503, "code": "queue_full", "detail": "full", "retry_after_s": 1}).encode())
    assert isinstance(err, Overloaded) and err.retry_after_s == 1.0 and err.transport == "zenoh"
    err = zenoh_error(json.dumps({"status": 404, "code": "unknown_model", "detail": "no such"}).encode())
    assert isinstance(err, NotFound) and err.detail == "no such"
    assert isinstance(zenoh_error(b"Timeout", selector="terrain/m/predict"), TimeoutError)
    other = zenoh_error(b"session closed")
    assert type(other) is TransportError and "session closed" in str(other)
