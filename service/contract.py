"""The request contract every transport translates its wire format into, and the results back.

HTTP native, OIP v2, the Zenoh queryable and the Zenoh streams each parse their wire format into a
`PredictRequest` plus the scan (float32 LE bytes, or an array for v2's tensors), hand both to
`Pipeline.predict`, and write each `PredictResult` back with `PredictResult.encode()`. The rules a
request must meet (outputs, row layouts, the deadline range, the body limit, the codec) are said
here once; the transports only name their own parameters.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from service.errors import ServiceError, bad_parameter
from terrain_spec import ScanFormatError, decode_scan, encode_scan
from terrain_spec.scan import SCAN_LAYOUTS

OUTPUTS = ("predicted", "extended")
FIELDS: dict[str, tuple[str, ...]] = {  # output -> its row fields
    "predicted": ("x", "y", "z", "confidence"),
    "extended": ("x", "y", "z", "predicted"),
}
SCAN_FIELDS = {name: len(fields) for name, fields in SCAN_LAYOUTS.items()}  # row layout -> float32 per row
MAX_DEADLINE_MS = 3_600_000


@dataclass(frozen=True)
class PredictRequest:
    """What a transport asks, whatever its wire format; the scan travels beside it."""

    model: str
    version: int | None = None  # None = the serving (latest) version
    outputs: tuple[str, ...] = ("predicted",)  # one inference, one result per output, in this order
    fields: str = "xyzi"  # row layout of scan bytes: "xyzi" | "xyz"
    deadline: float | None = None  # absolute time.monotonic() seconds
    received_at: float = field(default_factory=time.monotonic)  # when the transport got it: latency start
    # keep the points with confidence >= this, in [0, 1]; None = the model version's own threshold
    threshold: float | None = None


@dataclass
class PredictResult:
    rows: np.ndarray  # (K, 4) float32: x,y,z,confidence or x,y,z,predicted
    fields: tuple[str, ...]
    model: str
    version: int
    dropped_nonfinite: int
    timing_ms: dict[str, float] = field(default_factory=dict)  # queue, preprocess, inference, total (+ baseline)
    threshold: float | None = None  # the confidence threshold the rows were cut at

    def encode(self) -> bytes:
        """The rows on the wire: little-endian float32, 4 per point (every transport's body/payload)."""
        return encode_scan(self.rows)


def deadline_at(deadline_ms: float | None, received_at: float) -> float | None:
    """A relative budget in ms -> absolute time.monotonic() seconds; 422 outside (0, MAX_DEADLINE_MS]."""
    if deadline_ms is None:
        return None
    if not 0 < deadline_ms <= MAX_DEADLINE_MS:
        raise ServiceError(422, "bad_parameter", f"deadline_ms must be in (0, {MAX_DEADLINE_MS}] ms, got {deadline_ms}")
    return received_at + deadline_ms / 1000.0


def too_large(n_bytes: int, max_bytes: int, limit_text: str) -> ServiceError:
    return ServiceError(413, "too_large", f"body is {n_bytes} bytes; the maximum is {max_bytes} bytes ({limit_text})")


def body_limit(fields: str, max_points: int, max_body_bytes: int) -> tuple[int, str]:
    """The most bytes a scan body of `fields` rows may have (the tighter of the point and byte limits),
    and how to name that limit in a 413."""
    row_bytes = 4 * check_fields(fields)
    limit_text = f"{max_points} points of {row_bytes} bytes, {max_body_bytes} bytes"
    return min(max_body_bytes, max_points * row_bytes), limit_text


def check_fields(fields: str) -> int:
    """The float32 values per row of layout `fields`; 422 for an unknown layout."""
    n_fields = SCAN_FIELDS.get(fields)
    if n_fields is None:
        raise bad_parameter("fields", "'xyzi' (x,y,z,remission rows) or 'xyz' (x,y,z rows)", fields)
    return n_fields


def decode_points(buf: bytes | bytearray | memoryview, fields: str = "xyzi") -> np.ndarray:
    """Scan bytes (float32 LE rows) -> (N, 4) or (N, 3) float32; raises ServiceError like the HTTP API.

    A `bytearray` is taken over without a copy (the array views it: do not reuse the buffer); other
    buffers are copied.

    400 bad_length (not a whole number of rows), 422 bad_parameter (fields not "xyzi"/"xyz"),
    422 too_few_points (no rows at all).
    """
    n_fields = check_fields(fields)
    try:
        if isinstance(buf, bytearray) and len(buf) % (4 * n_fields) == 0 and sys.byteorder == "little":
            # the transport's own buffer: a zero-copy float32 view instead of decode_scan's copy (MBs per scan)
            points = np.frombuffer(buf, dtype=np.float32).reshape(-1, n_fields)
        else:
            points = decode_scan(buf, n_fields)
    except ScanFormatError as exc:
        raise ServiceError(400, "bad_length", f"{exc} (fields={fields})") from exc
    if points.shape[0] == 0:
        raise ServiceError(422, "too_few_points", "the scan holds no points")
    return points
