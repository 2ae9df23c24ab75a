"""Latest-only scheduling of robot scan streams.

A robot publishing at 10 Hz onto a service that needs 150 ms per scan must not build a backlog:
a prediction for a scan that is a second old is worthless, and an unbounded queue of 2 MB scans
would eat the memory. So per source key there is at most one scan in flight and at most one
waiting; a newer scan replaces the waiting one, which is dropped and counted as `stale`. Memory
is bounded by `max_streams * 2` scans whatever the robots do.

Scans are offered from Zenoh's callback thread (`offer` only takes a lock and never waits for
inference); the processing runs as one coroutine per active stream on the service's asyncio loop.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from typing import Any

from service.contract import PredictRequest, PredictResult
from service.errors import ServiceError
from service.zenoh_protocol import derived_key, parse_stream_meta, result_attachment

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StreamFrame:
    """One scan received on a stream key."""

    key: str  # the concrete source key, e.g. robot/r1/lidar/points
    payload: bytes  # float32 LE rows
    attachment: bytes | None  # optional UTF-8 JSON {"fields", "seq", "stamp"}
    received_s: float = field(default_factory=time.monotonic)  # time.monotonic() at receipt


@dataclass
class _Slot:
    pending: StreamFrame | None = None


class LatestOnlyScheduler:
    """Runs `process(frame)` on `loop` for the newest frame of each source key, dropping stale ones.

    `on_drop(reason)` is called (on the offering thread) for every frame that is not processed:
    `stale` (replaced by a newer scan of the same source before it started), `too_many_streams`
    (more than `max_streams` sources active at once) or `shutdown` (offered after `close`).
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        process: Callable[[StreamFrame], Awaitable[None]],
        on_drop: Callable[[str], None],
        max_streams: int = 256,
    ) -> None:
        if max_streams < 1:
            raise ValueError(f"max_streams must be >= 1, got {max_streams}")
        self._loop = loop
        self._process = process
        self._on_drop = on_drop
        self._max_streams = max_streams
        self._lock = threading.Lock()
        self._slots: dict[str, _Slot] = {}  # only active sources: a slot is removed when it runs dry
        self._workers: set[Future[None]] = set()
        self._closed = False

    @property
    def active_streams(self) -> int:
        with self._lock:
            return len(self._slots)

    def offer(self, frame: StreamFrame) -> None:
        """Hand over a frame; returns at once. Thread-safe."""
        dropped: str | None = None
        start: _Slot | None = None
        with self._lock:
            if self._closed:
                dropped = "shutdown"
            else:
                slot = self._slots.get(frame.key)
                if slot is None:
                    if len(self._slots) >= self._max_streams:
                        dropped = "too_many_streams"
                    else:
                        slot = start = self._slots[frame.key] = _Slot(pending=frame)
                else:
                    if slot.pending is not None:
                        dropped = "stale"
                    slot.pending = frame
        if dropped is not None:
            self._on_drop(dropped)
        if start is not None:
            try:
                worker = asyncio.run_coroutine_threadsafe(self._drain(frame.key, start), self._loop)
            except RuntimeError:  # the loop is closed: the service is going down
                with self._lock:
                    self._slots.pop(frame.key, None)
                self._on_drop("shutdown")
                return
            with self._lock:
                self._workers.add(worker)
            worker.add_done_callback(self._forget)

    def _forget(self, worker: Future[None]) -> None:
        with self._lock:
            self._workers.discard(worker)

    async def _drain(self, key: str, slot: _Slot) -> None:
        while True:
            with self._lock:
                frame, slot.pending = slot.pending, None
                if frame is None:
                    del self._slots[key]
                    return
            try:
                await self._process(frame)
            except asyncio.CancelledError:
                with self._lock:
                    self._slots.pop(key, None)
                raise
            except Exception:  # process() reports its own errors; this is the last line of defence
                log.exception("stream %s: unexpected error processing a scan", key)

    def close(self) -> None:
        """Refuse new frames; the ones already accepted still run (see `wait_idle`)."""
        with self._lock:
            self._closed = True

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until every accepted frame is processed (not from the loop's own thread)."""
        end = time.monotonic() + timeout_s
        while True:
            with self._lock:
                workers = list(self._workers)
            if not workers:
                return True
            remaining = end - time.monotonic()
            if remaining <= 0:
                return False
            try:
                workers[0].result(timeout=remaining)
            except Exception:  # noqa: BLE001 - errors were logged in _drain; we only wait here
                pass


class StreamWorker:
    """Turns one stream scan into its published predictions (`process` is the scheduler's callback).

    The network runs once per scan for all configured outputs (one `Pipeline.predict`), so
    publishing both `predicted` and `extended` costs one forward.
    Each scan is recorded once: `on_result` when published, `on_error(exc, received_s, xyz_only)` when refused
    (`xyz_only`: the scan came as x, y, z rows, so its error is labelled with the version it would have gone to).
    `on_published(frame, fields, result)`, when given, gets each published scan and its first result
    (the operator view's hub: it only keeps references, service/operator_view.py).
    Bad scans and refused requests are logged (at most once per source and second) and counted in
    `terrain_stream_frames_dropped_total{reason=<error code>}`; they never stop the stream.
    """

    def __init__(
        self,
        *,
        pipeline: Any,
        model: str,
        outputs: tuple[str, ...],
        publish: Callable[[str, bytes, bytes], None],
        io: Executor,
        on_drop: Callable[[str], None],
        on_result: Callable[[PredictResult], None],
        on_error: Callable[[ServiceError, float, bool], None],
        on_published: Callable[[StreamFrame, str, PredictResult], None] | None = None,
    ) -> None:
        self._pipeline = pipeline
        self._model = model
        self._outputs = outputs
        self._publish = publish
        self._io = io
        self._on_drop = on_drop
        self._on_result = on_result
        self._on_error = on_error
        self._on_published = on_published
        self._last_log: dict[str, float] = {}

    async def process(self, frame: StreamFrame) -> None:
        xyz_only = False  # until the attachment says otherwise
        try:
            meta = parse_stream_meta(frame.attachment)
            xyz_only = meta.fields == "xyz"
            req = PredictRequest(self._model, outputs=self._outputs, fields=meta.fields, received_at=frame.received_s)
            results = await self._pipeline.predict(req, frame.payload)
        except ServiceError as exc:  # recorded as a request, counted as a dropped frame
            self._on_error(exc, frame.received_s, xyz_only)
            self._drop(frame, exc.code, exc.detail)
            return
        except Exception as exc:  # noqa: BLE001 - one broken scan must not end the stream
            log.exception("stream %s: unexpected error in the pipeline", frame.key)
            self._drop(frame, "internal_error", f"{type(exc).__name__}: {exc}")
            return
        self._on_result(results[0])
        extra = {**meta.echo(), "source_key": frame.key}
        messages = []
        for output, out in zip(self._outputs, results, strict=True):  # total counts from receipt: waiting included
            att = json.dumps(result_attachment(out, extra), separators=(",", ":")).encode()
            messages.append((derived_key(frame.key, output), out.encode(), att))
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(self._io, self._publish_all, messages)
        except Exception as exc:  # noqa: BLE001 - a failed put (session closing) loses this scan only
            self._drop(frame, "publish_failed", repr(exc))
            return
        if self._on_published is not None:
            self._on_published(frame, meta.fields, results[0])

    def _publish_all(self, messages: list[tuple[str, bytes, bytes]]) -> None:
        for key, rows, att in messages:
            self._publish(key, rows, att)

    def _drop(self, frame: StreamFrame, reason: str, detail: str) -> None:
        self._on_drop(reason)
        now = time.monotonic()
        if now - self._last_log.get(frame.key, -1e9) >= 1.0:
            self._last_log[frame.key] = now
            if len(self._last_log) > 4096:  # bounded, like everything else per source
                self._last_log.clear()
            log.warning("stream %s: scan dropped (%s): %s", frame.key, reason, detail)
