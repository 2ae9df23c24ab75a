"""The operator view's hub: the latest prediction of each robot stream, for the `/ui` page.

The transports offer every published stream result here (`offer`, on the event loop, right after
the prediction is published). An offer only swaps a reference under a lock: the scan bytes and the
result rows the transport already holds. Nothing is decoded, copied or queued on the inference path.

The page's frames are built later, on the hub's own single thread and only when a page is open
(`frame`): the scan cropped to the bird's-eye view and decimated to at most `MAX_INPUT_POINTS`,
the predicted points to at most `MAX_PREDICTED_POINTS`, both as int16 centimetres in base64 (about
16 kB of JSON for a 120k-point KITTI scan). A frame is built once per scan and shared by all pages.

Latest only: the hub keeps one entry per source (at most `MAX_SOURCES`, least recently updated
evicted), whatever the pages do. A page that reads slowly is sent the newest frame when it is ready
for one; the frames it missed were never kept (`skipped`). Memory is bounded by `MAX_SOURCES`
scans plus one built frame each.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import threading
import time
from collections import OrderedDict, deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.contract import SCAN_FIELDS, PredictResult
from terrain_spec.grid import VOLUME_MAX_M, VOLUME_MIN_M

__all__ = ["MAX_INPUT_POINTS", "MAX_PREDICTED_POINTS", "MAX_SOURCES", "VIEW_X_M", "VIEW_Y_M", "OperatorView"]

MAX_SOURCES = 64  # robot streams shown at once
MAX_INPUT_POINTS = 4000  # per frame, after cropping: enough to see the scene, ~8 kB
MAX_PREDICTED_POINTS = 4000
VIEW_X_M = (-12.8, VOLUME_MAX_M[0])  # forward (up on the page): the model's volume and a little behind
VIEW_Y_M = (VOLUME_MIN_M[1], VOLUME_MAX_M[1])  # left (left on the page)
_RATE_WINDOW = 20  # results per source used for the rate
_CM = 100.0  # int16 centimetres: +-327 m, far beyond the view
_PRESTRIDE = 4  # rows kept per drawn point before the crop: a KITTI scan has about half its points in view
_BUILDER_NICE = 10  # the hub's thread yields the CPU to inference (Linux: niceness per thread)


@dataclass(frozen=True)
class PageFrame:
    """One source's latest result as the page gets it: `data` (build_frame) and the server-sent event text."""

    seq: int
    data: dict[str, Any]
    sse: str


@dataclass
class _Latest:
    """What one source published last (references only) and the page frame built from it."""

    source: str
    kind: str  # "zenoh" or "ros2"
    seq: int = 0
    scan: Any = None  # bytes of float32 rows, or an (N, 3|4) float32 array
    fields: str = "xyzi"
    result: PredictResult | None = None
    published_s: float = 0.0  # time.time() of the publication
    arrivals_s: deque[float] = field(default_factory=lambda: deque(maxlen=_RATE_WINDOW))  # monotonic
    built: PageFrame | None = None  # the page frame of `seq`, once built


class OperatorView:
    """Latest-only store of robot stream results plus the page frames built from them (module docstring)."""

    def __init__(self, max_sources: int = MAX_SOURCES) -> None:
        if max_sources < 1:
            raise ValueError(f"max_sources must be >= 1, got {max_sources}")
        self._max_sources = max_sources
        self._lock = threading.Lock()
        self._latest: OrderedDict[str, _Latest] = OrderedDict()
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        # page work off the loop, and below inference: a page must never slow the robots' answers
        self._builder = ThreadPoolExecutor(1, thread_name_prefix="operator-view", initializer=_lower_priority)
        self._closed = False
        self.offered = 0  # results offered in all
        self.built = 0  # frames built (at most one per offered result, only while a page is open)

    # ------------------------------------------------------------------ transports (any thread)

    def offer(self, source: str, kind: str, scan: Any, fields: str, result: PredictResult) -> None:
        """Keep `result` (and the scan it answers) as `source`'s latest; returns at once, never raises."""
        now = time.monotonic()
        with self._lock:
            if self._closed:
                return
            entry = self._latest.get(source)
            if entry is None:
                entry = self._latest[source] = _Latest(source, kind)
                while len(self._latest) > self._max_sources:
                    self._latest.popitem(last=False)
            else:
                self._latest.move_to_end(source)
            entry.seq += 1
            entry.scan, entry.fields, entry.result = scan, fields, result
            entry.published_s = time.time()
            entry.arrivals_s.append(now)
            entry.built = None  # the old frame is stale; a page builds the new one when it wants it
            self.offered += 1
            waiters = list(self._waiters)
        for loop, event in waiters:
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # that page's loop is closed: it is gone
                pass

    # ------------------------------------------------------------------ pages (the event loop)

    def subscribe(self) -> asyncio.Event:
        """An event set whenever a source has a newer result; `unsubscribe` it when the page goes.

        It starts set: a page that just opened is sent what the hub holds at once, not after the next result."""
        event = asyncio.Event()
        event.set()
        with self._lock:
            self._waiters.add((asyncio.get_running_loop(), event))
        return event

    def unsubscribe(self, event: asyncio.Event) -> None:
        with self._lock:
            self._waiters = {w for w in self._waiters if w[1] is not event}

    def sequences(self) -> dict[str, int]:
        """Each source's latest result number (1, 2, ...), least recently updated first."""
        with self._lock:
            return {s: e.seq for s, e in self._latest.items()}

    async def frame(self, source: str) -> PageFrame | None:
        """The page frame of `source`'s latest result (built on the hub's thread, once); None if gone."""
        with self._lock:
            entry = self._latest.get(source)
            if entry is None:
                return None
            if entry.built is not None and entry.built.seq == entry.seq:
                return entry.built
            snapshot = (entry.seq, entry.scan, entry.fields, entry.result, entry.published_s, list(entry.arrivals_s))
        seq, scan, fields, result, published_s, arrivals = snapshot
        loop = asyncio.get_running_loop()
        try:
            built = await loop.run_in_executor(
                self._builder, _page_frame, source, entry.kind, seq, scan, fields, result, published_s, arrivals
            )
        except RuntimeError:  # the builder is shut down: the server is going away
            return None
        with self._lock:
            self.built += 1
            if entry.seq == seq:
                entry.built = built
        return built

    @property
    def pages(self) -> int:
        """Event streams subscribed now."""
        with self._lock:
            return len(self._waiters)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Wake and end every page's event stream (the server is going down); later offers are ignored."""
        with self._lock:
            self._closed = True
            waiters = list(self._waiters)
            self._latest.clear()
        for loop, event in waiters:
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:
                pass
        self._builder.shutdown(wait=False)  # a frame being built finishes (milliseconds); its page then ends

    def retained_bytes(self) -> int:
        """Bytes of scans and result rows the hub holds now (for tests and the docs' memory bound)."""
        with self._lock:
            total = 0
            for e in self._latest.values():
                total += e.scan.nbytes if isinstance(e.scan, np.ndarray) else len(e.scan or b"")
                total += e.result.rows.nbytes if e.result is not None else 0
            return total


def _lower_priority() -> None:
    """Raise this thread's niceness to `_BUILDER_NICE` (always allowed); a no-op where threads have none."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), _BUILDER_NICE)
    except (AttributeError, OSError):  # not Linux, or a sandbox without setpriority: run at normal priority
        pass


def _page_frame(source: str, kind: str, seq: int, *args: Any) -> PageFrame:
    """The hub thread's work: the frame and its event text (JSON encoding too stays off the loop)."""
    data = build_frame(source, kind, seq, *args)
    return PageFrame(seq, data, sse_event("frame", data))


def sse_event(name: str, data: object) -> str:
    """One server-sent event, `data` as one line of JSON."""
    return f"event: {name}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


def rate_hz(arrivals_s: list[float]) -> float:
    """Results per second over the window of arrival times (0 with fewer than two)."""
    if len(arrivals_s) < 2 or arrivals_s[-1] <= arrivals_s[0]:
        return 0.0
    return (len(arrivals_s) - 1) / (arrivals_s[-1] - arrivals_s[0])


def bev_points(xy: np.ndarray, max_points: int) -> np.ndarray:
    """(N, 2) float metres -> at most `max_points` rows inside the view, evenly strided, as (K, 2) int16 cm.

    A first even stride leaves about `_PRESTRIDE` x `max_points` rows (non-finite ones dropped after it),
    so that a 120k-point scan costs the crop about 16k rows, not all of them (1.2 against 7.5 ms a frame here)."""
    first = max(1, xy.shape[0] // (_PRESTRIDE * max_points))
    xy = xy[::first]
    xy = xy[np.isfinite(xy).all(axis=1)]
    x, y = xy[:, 0], xy[:, 1]
    inside = (x >= VIEW_X_M[0]) & (x <= VIEW_X_M[1]) & (y >= VIEW_Y_M[0]) & (y <= VIEW_Y_M[1])
    kept = xy[inside]
    if kept.shape[0] > max_points:
        step = -(-kept.shape[0] // max_points)  # ceil: an even stride keeps the scan's structure visible
        kept = kept[::step]
    return np.round(kept * _CM).astype("<i2")


def _b64(points_cm: np.ndarray) -> str:
    return base64.b64encode(points_cm.tobytes()).decode("ascii")


def build_frame(
    source: str,
    kind: str,
    seq: int,
    scan: Any,
    fields: str,
    result: PredictResult,
    published_s: float,
    arrivals_s: list[float],
) -> dict[str, Any]:
    """The JSON the page draws: decimated bird's-eye points (int16 cm, x then y, base64) and the numbers."""
    if isinstance(scan, np.ndarray):
        points = scan
    else:
        points = np.frombuffer(scan, dtype="<f4").reshape(-1, SCAN_FIELDS[fields])
    rows = result.rows
    if "predicted" in result.fields:  # extended rows: the measured points (0) then the predicted ones (1)
        rows = rows[rows[:, 3] >= 0.5]
    pred_cm = bev_points(rows[:, :2], MAX_PREDICTED_POINTS)
    input_cm = bev_points(points[:, :2], MAX_INPUT_POINTS)
    return {
        "source": source,
        "kind": kind,
        "seq": seq,
        "model": result.model,
        "version": result.version,
        "timing_ms": {k: round(float(v), 2) for k, v in result.timing_ms.items()},
        "rate_hz": round(rate_hz(arrivals_s), 2),
        "published_s": published_s,
        "n_input": int(points.shape[0]),
        "n_predicted": int(rows.shape[0]),
        "view_x_m": list(VIEW_X_M),
        "view_y_m": list(VIEW_Y_M),
        "input_cm": _b64(input_cm),
        "predicted_cm": _b64(pred_cm),
    }
