"""Binary point cloud codec: KITTI `.bin` rows of little-endian float32.

A scan on the wire (HTTP body, Zenoh payload) and on disk (`velodyne/NNNNNN.bin`) is the same thing:
rows of `n_fields` float32 values, little-endian, no header. KITTI rows are (x, y, z, remission);
a client may also send (x, y, z) rows.
"""

from __future__ import annotations

import numpy as np

SCAN_FIELDS_XYZI: tuple[str, ...] = ("x", "y", "z", "remission")
SCAN_FIELDS_XYZ: tuple[str, ...] = ("x", "y", "z")
SCAN_LAYOUTS: dict[str, tuple[str, ...]] = {"xyzi": SCAN_FIELDS_XYZI, "xyz": SCAN_FIELDS_XYZ}  # by layout name
_F32_LE = np.dtype("<f4")


class ScanFormatError(ValueError):
    """The bytes are not a whole number of float32 rows of the expected width."""


def decode_scan(buf: bytes | bytearray | memoryview, n_fields: int = 4) -> np.ndarray:
    """Decode `buf` into an (N, n_fields) float32 array (a copy, native byte order).

    Raises ScanFormatError naming the expected row size and the actual byte count when the length
    is not a multiple of `4 * n_fields`.
    """
    if n_fields not in (3, 4):
        raise ScanFormatError(f"n_fields must be 3 (x,y,z) or 4 (x,y,z,remission), got {n_fields}")
    row_bytes = 4 * n_fields
    n_bytes = len(buf)
    if n_bytes % row_bytes:
        raise ScanFormatError(
            f"scan body is {n_bytes} bytes, not a multiple of the point size {row_bytes} bytes "
            f"({n_fields} float32 fields per point); expected {n_bytes // row_bytes * row_bytes} "
            f"or {(n_bytes // row_bytes + 1) * row_bytes} bytes"
        )
    rows = np.frombuffer(buf, dtype=_F32_LE).reshape(-1, n_fields)
    return rows.astype(np.float32, copy=True)


def encode_scan(points: np.ndarray) -> bytes:
    """Encode an (N, F) array as little-endian float32 rows (F = 3 or 4 for scans; any F for outputs)."""
    arr = np.asarray(points)
    if arr.ndim != 2:
        raise ScanFormatError(f"expected an (N, F) array, got shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=_F32_LE).tobytes()
