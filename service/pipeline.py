"""The request path every transport shares: check -> decode -> preprocess -> batch -> forward -> filter
(-> fuse, for a version whose manifest declares a fusion with the geometric baseline).

Transports translate their wire format into a `PredictRequest` and the scan (service/contract.py),
and the `PredictResult`s or the `ServiceError` back. Everything that decides an answer lives here, so
every transport gives the same answers and the same errors; each transport records the outcome of
its requests once, where it answers (the pipeline records only its stages: preprocess, queue,
inference, batch size).

Threads: preprocessing (crop + farthest point sampling, and a fused version's baseline) runs in a
small thread pool (or, with `preprocess_processes`, a pool of worker processes: fpsample holds the
GIL), TorchScript forwards run on the batcher's one inference thread; the event loop only awaits.

Non-finite input rows (NaN/inf in x, y or z) are dropped before preprocessing and counted in
`PredictResult.dropped_nonfinite` (HTTP `X-Dropped-Nonfinite`); they never reach the output.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np
import torch

from service.admission import Admission
from service.batcher import Batcher, Pending
from service.config import Settings
from service.contract import (
    FIELDS,
    OUTPUTS,
    PredictRequest,
    PredictResult,
    body_limit,
    check_fields,
    decode_points,
    too_large,
)
from service.errors import ServiceError, bad_parameter
from service.metrics import Metrics
from service.model_store import LoadedModel, ModelStore, takes_xyz
from terrain_spec import Preprocessed, PreprocessError, fuse, preprocess
from terrain_spec.fusion import timed_baseline
from terrain_spec.preprocess import intensity_informative

__all__ = ["Pipeline"]

log = logging.getLogger("service.pipeline")
_ADMITTED: contextvars.ContextVar[bool] = contextvars.ContextVar("terrain_admitted", default=False)
Scan = bytes | bytearray | memoryview | np.ndarray  # float32 LE rows of `PredictRequest.fields`, or (N, 3|4) float32


@dataclass
class _Prepared:
    network_input: np.ndarray  # (n_points, 3 | 4): x, y, z[, relative intensity] (Preprocessed.network_input)
    input_xyz: np.ndarray | None  # (N', 3) finite input rows, for output=extended
    dropped_nonfinite: int


def _finish(points: np.ndarray, pre: Preprocessed, keep_input: bool) -> _Prepared:
    input_xyz = None
    if keep_input:
        xyz = points[:, :3]
        input_xyz = xyz[np.isfinite(xyz).all(axis=1)] if pre.n_nonfinite else xyz
    return _Prepared(pre.network_input, input_xyz, pre.n_nonfinite)


def format_rows(output: str, pred_xyz: np.ndarray, conf: np.ndarray, threshold: float,
                input_xyz: np.ndarray | None) -> np.ndarray:
    """(M, 3) predictions + (M,) confidence -> the (K, 4) output rows of `output`."""
    keep = conf >= threshold
    if output == "predicted":
        return np.concatenate([pred_xyz[keep], conf[keep, None]], axis=1).astype(np.float32, copy=False)
    assert input_xyz is not None
    measured = np.zeros((input_xyz.shape[0], 4), dtype=np.float32)
    measured[:, :3] = input_xyz
    predicted = np.ones((int(keep.sum()), 4), dtype=np.float32)
    predicted[:, :3] = pred_xyz[keep]
    return np.concatenate([measured, predicted], axis=0)


class Pipeline:
    """The shared core. `await predict(req)` from any asyncio loop; raises ServiceError."""

    def __init__(self, store: ModelStore, settings: Settings, metrics: Metrics) -> None:
        self.store = store
        self.settings = settings
        self.metrics = metrics
        self.batcher = Batcher(
            self.run_batch,
            max_batch_size=settings.max_batch_size,
            max_delay_s=settings.max_queue_delay_s,
            max_queue=settings.max_queue,
            metrics=metrics,
            on_thread_start=lambda: self._set_threads(settings.torch_threads),
            workers=settings.inference_workers,
        )
        self._threads_now = threading.local()  # .n: torch threads of this inference thread, as last set
        self._threads_idle = settings.torch_threads_idle or settings.torch_threads
        self._pool: Executor | None = None
        # Requests between admission and answer (preprocessing, queued, running). The count bounds memory
        # (each holds a decoded scan); the wait budget keeps accepted requests answerable in time.
        self.admission_control = Admission(
            settings.max_queue + settings.inference_workers * settings.max_batch_size + settings.preprocess_workers,
            settings.max_queue_wait_s,
            # enough in flight to keep every preprocessing worker and the inference thread busy; above
            # that, a request waits for others and the budget decides
            min_inflight=settings.preprocess_workers + 1,
            on_change=metrics.inflight.set,
        )

    @property
    def max_inflight(self) -> int:
        return self.admission_control.max_inflight

    @property
    def inflight(self) -> int:
        return self.admission_control.inflight

    def refuse_early(self) -> None:
        """503 now if a new request would be refused at admission: transports call it before reading a body."""
        err = self.admission_control.refusal()
        if err is not None:
            raise err

    @contextlib.contextmanager
    def admission(self) -> Iterator[None]:
        """Reserve a place for one request, or raise 503 queue_full; `predict` inside it does not reserve again.

        `predict` enters it itself; a transport may enter it around more of its own work (a v2 JSON
        parse). Event-loop only (no lock needed).
        """
        if _ADMITTED.get():
            yield
            return
        with self.admission_control.enter():
            token = _ADMITTED.set(True)
            try:
                yield
            finally:
                _ADMITTED.reset(token)

    @property
    def ready(self) -> bool:
        """A model is loaded (verified, warmed up) and the pipeline runs."""
        return self._pool is not None and self.store.ready

    def start(self) -> None:
        if self._pool is None:
            self._pool = self._new_pool()
        self.batcher.start()

    def _new_pool(self) -> Executor:
        n = self.settings.preprocess_workers
        if not self.settings.preprocess_processes:
            return ThreadPoolExecutor(n, thread_name_prefix="preprocess")
        # Not fork: a forked child would inherit torch's threads and the event loop. Forked from a fork
        # server instead, each worker imports the main module as multiprocessing does (torch with it).
        pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("forkserver"))
        for f in [pool.submit(os.getpid) for _ in range(n)]:  # every worker started now, not on a request's time
            f.result()
        return pool

    def stop(self) -> None:
        """Finish what was queued, then stop the threads (blocking: call via asyncio.to_thread)."""
        self.batcher.stop()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # --- inference thread ---
    def _set_threads(self, n: int) -> None:
        # per inference thread: ATen keeps OpenMP's thread count per calling thread once it has run an op
        if n != getattr(self._threads_now, "n", 0):
            torch.set_num_threads(n)
            self._threads_now.n = n

    def threads_for(self, batch_size: int) -> int:
        """Torch threads for a batch: all of `torch_threads_idle` when nothing else is in flight (no request
        preprocessing or waiting needs a core), else `torch_threads`. Read from the inference thread: the
        count it reads may be a request old, which only picks the other setting for one batch."""
        alone = self.admission_control.inflight <= batch_size
        return self._threads_idle if alone else self.settings.torch_threads

    def run_batch(self, batch: list[Pending]) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
        """Stack a batch of one model version, forward once, split: (pred, conf, queue_s, inference_s) each."""
        lm: LoadedModel = batch[0].payload[0]
        x = np.stack([p.payload[1] for p in batch])  # (B, n_points, 3 | 4)
        self._set_threads(self.threads_for(len(batch)))
        t0 = time.perf_counter()
        pred, conf = lm.forward(x)  # (B, M, 3), (B, M)
        inference_s = time.perf_counter() - t0
        labels = (lm.name, str(lm.version))
        self.metrics.inference.labels(*labels).observe(inference_s)
        self.metrics.batch_size.labels(*labels).observe(len(batch))
        out = []
        for i, p in enumerate(batch):
            queue_s = (p.started_at or p.enqueued_at) - p.enqueued_at
            self.metrics.queue_wait.labels(*labels).observe(queue_s)
            out.append((pred[i], conf[i], queue_s, inference_s))
        return out

    # --- the contract, on the event loop ---
    def check(self, req: PredictRequest, n_columns: int | None = None) -> LoadedModel:
        """What can be refused before a body is read: 404 model/version, 422 outputs or fields. Returns the
        version that answers: a scan of x, y, z rows (`req.fields` "xyz", or `n_columns` 3 for an array)
        with no version pinned goes to the highest that takes them (ModelStore.get)."""
        xyz_only = n_columns == 3 if n_columns is not None else req.fields == "xyz"
        lm = self.store.get(req.model, req.version, xyz_only=xyz_only)
        bad = [out for out in req.outputs if out not in OUTPUTS]
        if bad or not req.outputs:
            raise bad_parameter("output", "'predicted' or 'extended'", bad[0] if bad else req.outputs)
        check_fields(req.fields)
        return lm

    def body_limit(self, fields: str) -> tuple[int, str]:
        """The most bytes a scan body of `fields` rows may have, and its name for the 413 detail."""
        return body_limit(fields, self.settings.max_points, self.settings.max_body_bytes)

    def decode(self, req: PredictRequest, scan: Scan) -> np.ndarray:
        """Scan bytes or array -> (N, 3|4) float32 points: 413, 400, 422 (in that order) when they do not fit."""
        if not isinstance(scan, np.ndarray):
            max_bytes, limit = self.body_limit(req.fields)
            if len(scan) > max_bytes:
                raise too_large(len(scan), max_bytes, limit)
            return decode_points(scan, req.fields)
        if scan.ndim != 2 or scan.shape[1] not in (3, 4):
            raise ServiceError(400, "bad_shape", f"points must be an (N, 3) or (N, 4) float32 array, got {scan.shape}")
        if scan.dtype != np.float32:
            raise ServiceError(400, "bad_dtype", f"points must be float32, got {scan.dtype}")
        if scan.shape[0] > self.settings.max_points:
            raise ServiceError(
                413, "too_large", f"scan has {scan.shape[0]} points; the maximum is {self.settings.max_points}"
            )
        if scan.shape[0] == 0:
            raise ServiceError(422, "too_few_points", "the scan holds no points")
        return scan

    @staticmethod
    def _check_deadline(deadline: float | None, stage: str, t0: float) -> None:
        if deadline is not None and time.monotonic() >= deadline:
            raise ServiceError(
                504, "deadline_exceeded",
                f"the request's deadline passed {stage} ({1000 * (time.monotonic() - t0):.1f} ms after receipt)",
            )

    async def predict(self, req: PredictRequest, scan: Scan) -> list[PredictResult]:
        """One inference, one result per `req.outputs`; raises ServiceError. Admits the request itself
        unless the transport already did (to refuse with 503 before reading a body)."""
        lm = self.check(req)
        points = self.decode(req, scan)
        # unpinned, for a version that needs intensities: a scan whose intensities tell nothing (an (N, 3)
        # array whatever `req.fields` says, or a constant column: a driver that sends zeros) is answered as
        # one of x, y, z (ModelStore.get)
        if req.version is None and not takes_xyz(lm.manifest) and (
            points.shape[1] == 3 or not intensity_informative(points[:, 3])
        ):
            lm = self.check(req, n_columns=3)
        # A caller that passes its only reference (HTTP's body) lets the scan go once it is preprocessed
        # (output "predicted" needs only the sample): under load, queued requests then hold 48 kB, not 2 MB.
        del scan
        with self.admission():
            pending = self._predict(req, lm, points)
            del points
            return await pending

    async def _predict(self, req: PredictRequest, lm: LoadedModel, points: np.ndarray) -> list[PredictResult]:
        t0 = req.received_at
        labels = (lm.name, str(lm.version))
        deadline = req.deadline
        if deadline is None and self.settings.default_deadline_ms is not None:
            deadline = t0 + self.settings.default_deadline_ms / 1000.0
        self._check_deadline(deadline, "before preprocessing", t0)
        if self._pool is None:
            raise ServiceError(503, "not_ready", "the pipeline is not started", retry_after_s=1.0)
        loop = asyncio.get_running_loop()
        t_pre0 = time.monotonic()
        pool = self._pool
        fusion = lm.manifest.fusion
        # A fused version's baseline needs only the raw scan: it runs beside the preprocessing, the queue
        # and the forward, and is awaited after them. In pool threads it shares the GIL with the
        # preprocessing; starting it later was measured no better (docs/performance.md).
        base_fut = None if fusion is None else loop.run_in_executor(pool, timed_baseline, points, fusion)
        try:
            try:
                pre: Preprocessed = await loop.run_in_executor(pool, preprocess, points, lm.manifest.preprocess)
            except PreprocessError as exc:
                raise ServiceError(422, exc.code, f"{exc} (model {lm.name!r} version {lm.version})") from exc
            except BrokenProcessPool as exc:  # a worker process died (killed, out of memory): a new pool, then retry
                log.error("a preprocessing process died (%s); starting new ones", exc)
                if self._pool is pool:  # the first to notice replaces it; meanwhile others are told not_ready
                    self._pool = None
                    pool.shutdown(wait=False)
                    self._pool = await asyncio.to_thread(self._new_pool)
                raise ServiceError(503, "preprocess_unavailable", "a preprocessing worker died; retry",
                                   retry_after_s=1.0) from exc
            prep = _finish(points, pre, "extended" in req.outputs)
            del points  # `prep` keeps the input only for "extended" (predict() explains why this matters)
            t_pre = time.monotonic()
            self.metrics.preprocess.labels(*labels).observe(t_pre - t_pre0)
            self._check_deadline(deadline, "during preprocessing", t0)
            fut = self.batcher.submit((lm.name, lm.version), (lm, prep.network_input), deadline)
            pred, conf, queue_s, inference_s = await asyncio.wrap_future(fut)
            thr = req.threshold if req.threshold is not None else lm.manifest.confidence_threshold
            baseline_s = None
            if base_fut is not None and fusion is not None:
                base_xyz, veto_bev, baseline_s = await base_fut
                self.metrics.baseline.labels(*labels).observe(baseline_s)
                pred, conf = fuse(pred, conf, thr, base_xyz, fusion.gap_m, veto_bev)
        finally:
            if base_fut is not None and not base_fut.done():
                base_fut.cancel()  # an error answered first: its baseline is not wanted
        rows = [format_rows(out, pred, conf, thr, prep.input_xyz) for out in req.outputs]
        timing_ms = {
            "queue": 1000 * queue_s,
            "preprocess": 1000 * (t_pre - t_pre0),
            "inference": 1000 * inference_s,
            "total": 1000 * (time.monotonic() - t0),  # receipt to answer: the one total every transport reports
        }
        if baseline_s is not None:  # a fused version: its baseline's own run time, beside the stages above
            timing_ms["baseline"] = 1000 * baseline_s
        return [
            PredictResult(r, FIELDS[out], lm.name, lm.version, prep.dropped_nonfinite, dict(timing_ms), thr)
            for out, r in zip(req.outputs, rows, strict=True)
        ]
