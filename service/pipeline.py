"""The request path both transports share: decode -> validate -> preprocess -> batch -> forward -> filter.

HTTP and Zenoh only translate their wire format into a `PredictRequest` and a `PredictResult` /
`ServiceError` back. Everything that decides an answer lives here, so both transports give the same
answers, the same errors and the same metrics.

Threads: preprocessing (crop + farthest point sampling) runs in a small thread pool, TorchScript
forwards run on the batcher's one inference thread; the event loop only awaits.

Non-finite input rows (NaN/inf in x, y or z) are dropped before preprocessing and counted in
`PredictResult.dropped_nonfinite` (HTTP `X-Dropped-Nonfinite`); they never reach the output.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import logging
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import torch

from service.batcher import Batcher, Pending
from service.config import Settings
from service.errors import ServiceError, bad_parameter
from service.metrics import UNKNOWN_MODEL_LABEL, Metrics
from service.model_store import LoadedModel, ModelStore
from terrain_spec import PreprocessError, ScanFormatError, decode_scan, preprocess

__all__ = [
    "FIELDS",
    "OUTPUTS",
    "Pipeline",
    "PredictRequest",
    "PredictResult",
    "ServiceError",
    "decode_points",
]

log = logging.getLogger("service.pipeline")
OUTPUTS = ("predicted", "extended")
FIELDS: dict[str, tuple[str, ...]] = {
    "predicted": ("x", "y", "z", "confidence"),
    "extended": ("x", "y", "z", "predicted"),
}
SCAN_FIELDS = {"xyzi": 4, "xyz": 3}
_ADMITTED: contextvars.ContextVar[bool] = contextvars.ContextVar("terrain_admitted", default=False)


@dataclass
class PredictRequest:
    points: np.ndarray  # (N, 3) or (N, 4) float32, already decoded
    model: str
    version: int | None = None  # None = the serving (latest) version
    output: str = "predicted"  # "predicted" | "extended"
    deadline: float | None = None  # absolute time.monotonic() seconds
    transport: str = "http"  # metric label: "http" | "zenoh" | "zenoh_stream" | "v2"
    received_at: float | None = None  # time.monotonic() when the transport got it (latency start); None = now


@dataclass
class PredictResult:
    rows: np.ndarray  # (K, 4) float32: x,y,z,confidence or x,y,z,predicted
    fields: tuple[str, ...]
    model: str
    version: int
    dropped_nonfinite: int
    timing_ms: dict[str, float] = field(default_factory=dict)  # keys: queue, preprocess, inference, total


def decode_points(
    buf: bytes | bytearray | memoryview, fields: str = "xyzi", *, max_points: int | None = None
) -> np.ndarray:
    """Scan bytes (float32 LE rows) -> (N, 4) or (N, 3) float32; raises ServiceError like the HTTP API.

    A `bytearray` is taken over without a copy (the array views it: do not reuse the buffer); other
    buffers are copied.

    400 bad_length (not a whole number of rows), 413 too_large (more than `max_points` rows),
    422 bad_parameter (fields not "xyzi"/"xyz"), 422 too_few_points (no rows at all).
    """
    n_fields = SCAN_FIELDS.get(fields)
    if n_fields is None:
        raise bad_parameter("fields", "'xyzi' (x,y,z,remission rows) or 'xyz' (x,y,z rows)", fields)
    row_bytes = 4 * n_fields
    if max_points is not None and len(buf) > max_points * row_bytes:
        raise ServiceError(
            413, "too_large",
            f"scan of {len(buf)} bytes holds more than the maximum of {max_points} points "
            f"({max_points * row_bytes} bytes at {row_bytes} bytes per point)",
        )
    try:
        if isinstance(buf, bytearray) and len(buf) % row_bytes == 0 and sys.byteorder == "little":
            # the transport's own buffer: a zero-copy float32 view instead of decode_scan's copy (MBs per scan)
            points = np.frombuffer(buf, dtype=np.float32).reshape(-1, n_fields)
        else:
            points = decode_scan(buf, n_fields)
    except ScanFormatError as exc:
        raise ServiceError(400, "bad_length", f"{exc} (fields={fields})") from exc
    if points.shape[0] == 0:
        raise ServiceError(422, "too_few_points", "the scan holds no points")
    return points


@dataclass
class _Prepared:
    points_xyz: np.ndarray  # (n_points, 3): the network input
    input_xyz: np.ndarray | None  # (N', 3) finite input rows, for output=extended
    dropped_nonfinite: int


def _prepare(points: np.ndarray, lm: LoadedModel, keep_input: bool) -> _Prepared:
    """Worker-thread half of the request: preprocessing from the manifest."""
    try:
        pre = preprocess(points, lm.manifest.preprocess)
    except PreprocessError as exc:
        raise ServiceError(422, "too_few_points", f"{exc} (model {lm.name!r} version {lm.version})") from exc
    input_xyz = None
    if keep_input:
        xyz = points[:, :3]
        input_xyz = xyz[np.isfinite(xyz).all(axis=1)] if pre.n_nonfinite else xyz
    return _Prepared(pre.points_xyz, input_xyz, pre.n_nonfinite)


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
            on_thread_start=lambda: torch.set_num_threads(settings.torch_threads),
        )
        self._pool: ThreadPoolExecutor | None = None
        # Admission control: requests between body receipt and answer (preprocessing, queued, running).
        # Bounding them bounds memory too (each holds a scan of up to max_body_bytes).
        self.max_inflight = settings.max_queue + settings.max_batch_size + settings.preprocess_workers
        self.inflight = 0

    @contextlib.contextmanager
    def admission(self) -> Iterator[None]:
        """Reserve a place for one request, or raise 503 queue_full; `predict` inside it does not reserve again.

        Transports enter it before reading a body they would otherwise buffer for nothing; `predict`
        enters it itself when called outside one. Event-loop only (no lock needed).
        """
        if _ADMITTED.get():
            yield
            return
        if self.inflight >= self.max_inflight:
            raise ServiceError(
                503, "queue_full",
                f"the service holds its maximum of {self.max_inflight} requests in flight; retry later",
                retry_after_s=self.batcher.retry_after_s(),
            )
        self.inflight += 1
        self.metrics.inflight.set(self.inflight)
        token = _ADMITTED.set(True)
        try:
            yield
        finally:
            _ADMITTED.reset(token)
            self.inflight -= 1
            self.metrics.inflight.set(self.inflight)

    def start(self) -> None:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.settings.preprocess_workers, thread_name_prefix="preprocess")
        self.batcher.start()

    def stop(self) -> None:
        """Finish what was queued, then stop the threads (blocking: call via asyncio.to_thread)."""
        self.batcher.stop()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # --- inference thread ---
    def run_batch(self, batch: list[Pending]) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
        """Stack a batch of one model version, forward once, split: (pred, conf, queue_s, inference_s) each."""
        lm: LoadedModel = batch[0].payload[0]
        x = np.stack([p.payload[1] for p in batch])  # (B, n_points, 3)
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

    # --- event loop ---
    def _validate(self, req: PredictRequest) -> None:
        if req.output not in OUTPUTS:
            raise bad_parameter("output", "'predicted' or 'extended'", req.output)
        pts = req.points
        if not isinstance(pts, np.ndarray) or pts.ndim != 2 or pts.shape[1] not in (3, 4):
            shape = getattr(pts, "shape", type(pts).__name__)
            raise ServiceError(400, "bad_shape", f"points must be an (N, 3) or (N, 4) float32 array, got {shape}")
        if pts.dtype != np.float32:
            raise ServiceError(400, "bad_dtype", f"points must be float32, got {pts.dtype}")
        if pts.shape[0] > self.settings.max_points:
            raise ServiceError(
                413, "too_large", f"scan has {pts.shape[0]} points; the maximum is {self.settings.max_points}"
            )
        if pts.shape[0] == 0:
            raise ServiceError(422, "too_few_points", "the scan holds no points")

    @staticmethod
    def _check_deadline(deadline: float | None, stage: str, t0: float) -> None:
        if deadline is not None and time.monotonic() >= deadline:
            raise ServiceError(
                504, "deadline_exceeded",
                f"the request's deadline passed {stage} ({1000 * (time.monotonic() - t0):.1f} ms after receipt)",
            )

    async def predict(self, req: PredictRequest) -> PredictResult:
        return (await self.predict_outputs(req, (req.output,)))[0]

    async def predict_outputs(self, req: PredictRequest, outputs: tuple[str, ...]) -> list[PredictResult]:
        """One inference, several output formats (the v2 endpoint may ask for both)."""
        t0 = req.received_at if req.received_at is not None else time.monotonic()
        model_label, version_label = UNKNOWN_MODEL_LABEL, ""
        try:
            with self.admission():
                return await self._predict_outputs(req, outputs, t0)
        except ServiceError as err:
            self.metrics.observe_error(req.transport, err, time.monotonic() - t0, model_label, version_label)
            raise

    async def _predict_outputs(self, req: PredictRequest, outputs: tuple[str, ...], t0: float) -> list[PredictResult]:
        model_label, version_label = UNKNOWN_MODEL_LABEL, ""
        try:
            lm = self.store.get(req.model, req.version)
            model_label, version_label = lm.name, str(lm.version)
            for out in outputs:
                self._validate(PredictRequest(req.points, req.model, req.version, out))
            deadline = req.deadline
            if deadline is None and self.settings.default_deadline_ms is not None:
                deadline = t0 + self.settings.default_deadline_ms / 1000.0
            self._check_deadline(deadline, "before preprocessing", t0)
            if self._pool is None:
                raise ServiceError(503, "not_ready", "the pipeline is not started", retry_after_s=1.0)
            loop = asyncio.get_running_loop()
            t_pre0 = time.monotonic()
            prep: _Prepared = await loop.run_in_executor(self._pool, _prepare, req.points, lm, "extended" in outputs)
            t_pre = time.monotonic()
            self.metrics.preprocess.labels(model_label, version_label).observe(t_pre - t_pre0)
            self._check_deadline(deadline, "during preprocessing", t0)
            fut = self.batcher.submit((lm.name, lm.version), (lm, prep.points_xyz), deadline)
            pred, conf, queue_s, inference_s = await asyncio.wrap_future(fut)
            thr = lm.manifest.confidence_threshold
            rows = [format_rows(out, pred, conf, thr, prep.input_xyz) for out in outputs]
        except ServiceError as err:
            self.metrics.observe_error(req.transport, err, time.monotonic() - t0, model_label, version_label)
            raise
        total_s = time.monotonic() - t0
        timing_ms = {
            "queue": 1000 * queue_s,
            "preprocess": 1000 * (t_pre - t_pre0),
            "inference": 1000 * inference_s,
            "total": 1000 * total_s,
        }
        self.metrics.observe_request(req.transport, model_label, version_label, "ok", total_s)
        return [
            PredictResult(r, FIELDS[out], lm.name, lm.version, prep.dropped_nonfinite, dict(timing_ms))
            for out, r in zip(outputs, rows, strict=True)
        ]
