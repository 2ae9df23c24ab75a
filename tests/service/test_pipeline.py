"""The shared core, in process: check, decode, preprocess, batch, filter, format."""

import asyncio
from pathlib import Path

import numpy as np
import pytest
from svc_testlib import FIXTURE_MODEL, gate_inference, make_settings

from service.contract import PredictRequest, decode_points
from service.errors import ServiceError
from service.runtime import ServiceRuntime
from terrain_spec import encode_scan


def test_decode_points_errors_name_expected_and_actual() -> None:
    with pytest.raises(ServiceError) as exc:
        decode_points(b"\0" * 17, "xyzi")
    assert (exc.value.status, exc.value.code) == (400, "bad_length")
    assert "17 bytes" in exc.value.detail and "16 bytes" in exc.value.detail
    with pytest.raises(ServiceError) as exc:
        decode_points(b"\0" * 16, "xyz")
    assert exc.value.code == "bad_length" and "point size 12" in exc.value.detail
    with pytest.raises(ServiceError) as exc:
        decode_points(b"", "xyzi")
    assert (exc.value.status, exc.value.code) == (422, "too_few_points")
    with pytest.raises(ServiceError) as exc:
        decode_points(b"\0" * 16, "xyzrgb")
    assert (exc.value.status, exc.value.code) == (422, "bad_parameter")
    pts = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert np.array_equal(decode_points(encode_scan(pts), "xyzi"), pts)


def run(store: Path, coro_fn, **overrides):
    async def main():
        rt = ServiceRuntime(make_settings(store, **overrides))
        await rt.start()
        try:
            return await coro_fn(rt)
        finally:
            await rt.stop()

    return asyncio.run(main())


def test_predicted_and_extended_outputs(store: Path, real_scan: np.ndarray) -> None:
    async def go(rt: ServiceRuntime):
        (pred,) = await rt.pipeline.predict(PredictRequest(FIXTURE_MODEL), real_scan)
        both = await rt.pipeline.predict(PredictRequest(FIXTURE_MODEL, outputs=("extended", "predicted")), real_scan)
        assert np.array_equal(both[1].rows, pred.rows)  # one inference, both formats
        return pred, both[0], rt.store.get(FIXTURE_MODEL).manifest.confidence_threshold

    pred, ext, thr = run(store, go)
    assert pred.fields == ("x", "y", "z", "confidence") and pred.model == FIXTURE_MODEL and pred.version == 1
    assert pred.rows.dtype == np.float32 and pred.rows.shape[1] == 4 and 0 < pred.rows.shape[0] <= 64
    assert (pred.rows[:, 3] >= thr).all()
    assert set(pred.timing_ms) == {"queue", "preprocess", "inference", "total"}
    assert ext.fields == ("x", "y", "z", "predicted")
    n = real_scan.shape[0]
    assert ext.rows.shape == (n + pred.rows.shape[0], 4)
    assert np.array_equal(ext.rows[:n, :3], real_scan[:, :3]) and (ext.rows[:n, 3] == 0).all()
    assert np.allclose(ext.rows[n:, :3], pred.rows[:, :3]) and (ext.rows[n:, 3] == 1).all()


def test_nonfinite_rows_are_dropped_and_counted(store: Path, real_scan: np.ndarray) -> None:
    bad = real_scan[:2000].copy()
    bad[[3, 10, 50], 0] = np.nan
    bad[7, 2] = np.inf

    async def go(rt: ServiceRuntime):
        (res,) = await rt.pipeline.predict(PredictRequest(FIXTURE_MODEL, outputs=("extended",)), bad)
        return res

    res = run(store, go)
    assert res.dropped_nonfinite == 4
    assert np.isfinite(res.rows).all() and (res.rows[:, 3] == 0).sum() == 2000 - 4


@pytest.mark.parametrize(
    ("points", "kwargs", "status", "code"),
    [
        (np.zeros((0, 4), np.float32), {}, 422, "too_few_points"),
        (np.full((500, 4), -100, np.float32), {}, 422, "too_few_points"),  # none inside the region of interest
        (np.zeros((10, 5), np.float32), {}, 400, "bad_shape"),
        (np.zeros((10, 4), np.float64), {}, 400, "bad_dtype"),
        (np.zeros((10, 4), np.float32), {"model": "nope"}, 404, "unknown_model"),
        (np.zeros((10, 4), np.float32), {"version": 9}, 404, "unknown_version"),
        (np.zeros((10, 4), np.float32), {"outputs": ("both",)}, 422, "bad_parameter"),
        (np.zeros((10, 4), np.float32), {"outputs": ()}, 422, "bad_parameter"),
        (np.zeros((10, 4), np.float32), {"deadline": 0.0}, 504, "deadline_exceeded"),
        (b"\0" * 17, {}, 400, "bad_length"),
        (b"\0" * 16, {"fields": "rgb"}, 422, "bad_parameter"),
        (b"\0" * 16 * 400_001, {}, 413, "too_large"),
    ],
)
def test_bad_requests_raise_service_errors(store: Path, points, kwargs, status: int, code: str) -> None:
    async def go(rt: ServiceRuntime):
        with pytest.raises(ServiceError) as exc:
            await rt.pipeline.predict(PredictRequest(**{"model": FIXTURE_MODEL, **kwargs}), points)
        rejected = [m for m in rt.metrics.registry.collect() if m.name == "terrain_rejections"][0].samples
        return exc.value, rejected

    err, rejected = run(store, go)
    assert (err.status, err.code) == (status, code) and err.detail
    assert not rejected, "the pipeline records no outcome: the transport that answers does, once"


def test_concurrent_requests_are_batched_and_equal_single_calls(store: Path, real_scan: np.ndarray) -> None:
    scans = [real_scan[i::8].copy() for i in range(8)]  # 8 different ~15k-point scans

    async def go(rt: ServiceRuntime):
        singles = [(await rt.pipeline.predict(PredictRequest(FIXTURE_MODEL), s))[0] for s in scans]
        gate = gate_inference(rt)  # hold the first forward so that the other 7 meet in the queue
        tasks = [asyncio.ensure_future(rt.pipeline.predict(PredictRequest(FIXTURE_MODEL), s)) for s in scans]
        while not (gate.entered.is_set() and gate.batch_sizes[0] + rt.pipeline.batcher.depth == 8):
            await asyncio.sleep(0.005)
        gate.release.set()
        batched = [r[0] for r in await asyncio.gather(*tasks)]
        labels = {"model": FIXTURE_MODEL, "version": "1"}
        sizes = rt.metrics.registry.get_sample_value("terrain_batch_size_sum", labels)
        count = rt.metrics.registry.get_sample_value("terrain_batch_size_count", labels)
        return singles, batched, gate.batch_sizes, sizes, count

    singles, batched, batch_sizes, size_sum, count = run(store, go, max_batch_size=8)
    assert sum(batch_sizes) == 8 and max(batch_sizes) > 1
    assert (count, size_sum) == (8 + len(batch_sizes), 16)  # the metric: 16 requests in fewer than 16 forwards
    for s, b in zip(singles, batched, strict=True):
        assert s.rows.shape == b.rows.shape
        np.testing.assert_allclose(b.rows, s.rows, rtol=1e-5, atol=1e-5)


def test_admission_bounds_requests_in_flight(store: Path, real_scan: np.ndarray) -> None:
    async def go(rt: ServiceRuntime):
        p = rt.pipeline
        # max_queue + inference_workers x max_batch_size + preprocess_workers (the tests' one worker)
        assert p.max_inflight == 64 + 1 * 2 + 2
        with p.admission():
            assert p.inflight == 1
            await p.predict(PredictRequest(FIXTURE_MODEL), real_scan)  # admitted once, not twice
            assert p.inflight == 1
        assert p.inflight == 0
        p.admission_control.inflight = p.max_inflight  # as if that many requests were being served
        with pytest.raises(ServiceError) as exc:
            await p.predict(PredictRequest(FIXTURE_MODEL), real_scan)
        p.admission_control.inflight = 0
        return exc.value

    err = run(store, go)
    assert (err.status, err.code) == (503, "queue_full") and "in flight" in err.detail and err.retry_after_s


def test_decode_points_takes_over_a_bytearray_and_copies_bytes() -> None:
    pts = np.arange(24, dtype=np.float32).reshape(6, 4)
    owned = bytearray(encode_scan(pts))
    view = decode_points(owned, "xyzi")
    assert np.array_equal(view, pts) and np.shares_memory(view, np.frombuffer(owned, np.float32))
    copied = decode_points(bytes(owned), "xyzi")
    assert np.array_equal(copied, pts) and copied.flags.writeable


def test_a_batch_alone_in_flight_runs_on_the_idle_threads(store: Path, real_scan: np.ndarray) -> None:
    """One client: the forward gets every core (torch_threads_idle); with others in flight, torch_threads."""
    import torch

    async def go(rt: ServiceRuntime):
        p = rt.pipeline
        seen: list[int] = []
        inner = p.batcher.run_batch

        def spy(batch):
            out = inner(batch)
            seen.append(torch.get_num_threads())  # as run_batch set them for this batch
            return out

        p.batcher.run_batch = spy
        await p.predict(PredictRequest(FIXTURE_MODEL), real_scan)
        p.admission_control.inflight = 5  # as if four more requests were preprocessing or queued
        try:
            await p.predict(PredictRequest(FIXTURE_MODEL), real_scan)
        finally:
            p.admission_control.inflight = 0
        return seen, p.threads_for(1)

    seen, now = run(store, go, torch_threads=1, torch_threads_idle=2, max_queue_wait_ms=0)
    assert seen == [2, 1] and now == 2
    seen, _ = run(store, go, torch_threads=1, torch_threads_idle=0, max_queue_wait_ms=0)  # 0: torch_threads
    assert seen == [1, 1]


def test_a_scan_handed_over_is_released_once_preprocessed(store: Path, real_scan: np.ndarray) -> None:
    """Queued requests hold their 4096-point sample, not the whole scan, unless the output needs the input."""
    import gc
    import weakref

    async def go(rt: ServiceRuntime) -> list[tuple[str, bool]]:
        seen: list[tuple[str, bool]] = []
        submit = rt.pipeline.batcher.submit

        def spy(key, item, deadline):  # the batcher's queue: preprocessing is done
            gc.collect()
            seen.append((output, ref() is None))
            return submit(key, item, deadline)

        rt.pipeline.batcher.submit = spy
        for output in ("predicted", "extended"):
            holder = [real_scan.copy()]
            ref = weakref.ref(holder[0])
            (result,) = await rt.pipeline.predict(PredictRequest(FIXTURE_MODEL, outputs=(output,)), holder.pop())
            assert result.rows.shape[0] > 0
        return seen

    assert run(store, go) == [("predicted", True), ("extended", False)]
