"""The Zenoh wire protocol's pure parts (contracts.md, Zenoh section) and the latest-only scheduler."""

from __future__ import annotations

import asyncio
import json
import threading

import pytest

from service.contract import PredictRequest
from service.errors import ServiceError
from service.zenoh_protocol import (
    derived_key,
    error_payload,
    is_own_output,
    model_from_key,
    parse_error_payload,
    parse_query_params,
    parse_stream_meta,
    queryable_key,
)
from service.zenoh_streams import LatestOnlyScheduler, StreamFrame


def _params(**kw: str):
    return parse_query_params(kw.get)


def test_query_params_defaults_and_values() -> None:
    p = _params()
    assert (p.output, p.fields, p.version, p.deadline_ms) == ("predicted", "xyzi", None, None)
    assert p.request("m", 10.0) == PredictRequest("m", None, ("predicted",), "xyzi", None, 10.0)
    p = _params(output="extended", fields="xyz", version="2", deadline_ms="500", unknown="x", _anyke="")
    assert (p.output, p.fields, p.version, p.deadline_ms) == ("extended", "xyz", 2, 500.0)
    assert p.request("m", 10.0) == PredictRequest("m", 2, ("extended",), "xyz", pytest.approx(10.5), 10.0)
    assert _params(version="0").version == 0  # like HTTP's /versions/0/: a 404 unknown_version later, not a 422
    assert _params(threshold="0.25").request("m", 10.0).threshold == 0.25  # None (absent): the model's own


@pytest.mark.parametrize(
    ("params", "detail"),
    [
        ({"output": "both"}, "output: Input should be 'predicted' or 'extended' (got 'both')"),
        ({"fields": "rgb"}, "fields: Input should be 'xyzi' or 'xyz' (got 'rgb')"),
        (
            {"version": "two"},
            "version: Input should be a valid integer, unable to parse string as an integer (got 'two')",
        ),
        ({"deadline_ms": "-1"}, "deadline_ms: Input should be greater than 0 (got '-1')"),
        ({"deadline_ms": "4000000"}, "deadline_ms: Input should be less than or equal to 3600000 (got '4000000')"),
        ({"threshold": "1.5"}, "threshold: Input should be less than or equal to 1 (got '1.5')"),
        (
            {"output": "both", "deadline_ms": "soon"},
            "output: Input should be 'predicted' or 'extended' (got 'both'); "
            "deadline_ms: Input should be a valid number, unable to parse string as a number (got 'soon')",
        ),
    ],
)
def test_bad_query_params_are_422_with_the_http_validation_detail(params: dict[str, str], detail: str) -> None:
    with pytest.raises(ServiceError) as ei:
        parse_query_params(params.get)
    assert (ei.value.status, ei.value.code, ei.value.detail) == (422, "bad_parameter", detail)


def test_model_from_key() -> None:
    assert queryable_key("terrain") == "terrain/*/predict"
    assert model_from_key("terrain/pointr-terrain/predict", "terrain") == "pointr-terrain"
    assert model_from_key("site/a/m1/predict", "site/a") == "m1"
    for bad in ("terrain/*/predict", "terrain/a/b/predict", "other/m/predict", "terrain/$*x/predict"):
        with pytest.raises(ServiceError) as ei:
            model_from_key(bad, "terrain")
        assert ei.value.status == 422


def test_error_payload_round_trip_carries_http_status() -> None:
    exc = ServiceError(503, "queue_full", "queue holds 64 requests", retry_after_s=1.0)
    d = json.loads(error_payload(exc))
    assert d == {"status": 503, "code": "queue_full", "detail": "queue holds 64 requests", "retry_after_s": 1.0}
    back = parse_error_payload(error_payload(exc))
    assert (back.status, back.code, back.detail) == (503, "queue_full", "queue holds 64 requests")
    assert back.retry_after_s == 1.0
    assert parse_error_payload(error_payload(ServiceError(422, "bad_length", "x"))).retry_after_s is None


def test_derived_keys() -> None:
    assert derived_key("robot/r1/lidar/points", "predicted") == "robot/r1/terrain/predicted"
    assert derived_key("fleet/a/robot/r2/lidar/points", "extended") == "fleet/a/robot/r2/terrain/extended"
    assert derived_key("car/velodyne", "predicted") == "car/velodyne/terrain/predicted"
    assert is_own_output("robot/r1/terrain/extended") and not is_own_output("robot/r1/lidar/points")


def test_stream_meta() -> None:
    assert parse_stream_meta(None).fields == "xyzi"
    m = parse_stream_meta(b'{"fields": "xyz", "seq": 7, "stamp": 12.5}')
    assert (m.fields, m.echo()) == ("xyz", {"seq": 7, "stamp": 12.5})
    for bad in (b"not json", b"[1]", b'{"fields": 3}', b'{"seq": "7"}', b'{"stamp": true}'):
        with pytest.raises(ServiceError) as ei:
            parse_stream_meta(bad)
        assert ei.value.status == 422


@pytest.mark.parametrize(
    "attachment",
    [b"[" * 100_000 + b"]" * 100_000, b'{"seq": ' + b"1" * 5000 + b"}"],
    ids=["nested_too_deep", "int_over_4300_digits"],
)
def test_stream_meta_refuses_json_bombs_as_bad_parameter(attachment: bytes) -> None:
    # found by the fuzzer (tests/reliability/test_fuzz.py): these raised RecursionError / ValueError past
    # the JSON error handler, and the scan was dropped as internal_error
    with pytest.raises(ServiceError) as ei:
        parse_stream_meta(attachment)
    assert (ei.value.status, ei.value.code) == (422, "bad_parameter")
    assert "UTF-8 JSON" in ei.value.detail


def _run_scheduler(frames: list[StreamFrame], max_streams: int = 8) -> tuple[list[str], list[str]]:
    """Offer the first frame of each source, wait until it is in flight, then offer the rest at once."""
    processed: list[str] = []
    dropped: list[str] = []

    async def main() -> None:
        release = asyncio.Event()
        started: list[str] = []
        loop = asyncio.get_running_loop()

        async def process(frame: StreamFrame) -> None:
            started.append(frame.key)
            await release.wait()
            processed.append(frame.payload.decode())

        sched = LatestOnlyScheduler(loop, process, dropped.append, max_streams=max_streams)
        firsts = list({f.key: f for f in reversed(frames)}.values())[::-1]
        rest = [f for f in frames if f not in firsts]
        for f in firsts:
            sched.offer(f)
        n_first = min(len(firsts), max_streams)
        while len(started) < n_first:
            await asyncio.sleep(0.001)
        offering = threading.Thread(target=lambda: [sched.offer(f) for f in rest])  # Zenoh's side: another thread
        offering.start()
        await asyncio.to_thread(offering.join)
        release.set()
        assert await asyncio.to_thread(sched.wait_idle, 5.0)
        assert sched.active_streams == 0
        sched.close()
        sched.offer(frames[0])

    asyncio.run(main())
    return processed, dropped


def test_latest_only_keeps_first_and_newest_drops_the_rest_per_source() -> None:
    frames = [StreamFrame("robot/r1/lidar/points", f"r1-{i}".encode(), None) for i in range(5)]
    frames += [StreamFrame("robot/r2/lidar/points", f"r2-{i}".encode(), None) for i in range(2)]
    processed, dropped = _run_scheduler(frames)
    # r1: 0 was in flight, 1..3 were each replaced by a newer scan, 4 is the newest; r2: nothing stale.
    assert sorted(processed) == ["r1-0", "r1-4", "r2-0", "r2-1"]
    assert processed.index("r1-0") < processed.index("r1-4")
    assert dropped == ["stale"] * 3 + ["shutdown"]


def test_latest_only_bounds_the_number_of_streams() -> None:
    frames = [StreamFrame(f"robot/r{i}/lidar/points", b"x", None) for i in range(3)]
    processed, dropped = _run_scheduler(frames, max_streams=2)
    assert len(processed) == 2
    assert dropped == ["too_many_streams", "shutdown"]
