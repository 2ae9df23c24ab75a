"""Scan rows on the wire: little-endian float32, no header (the KITTI `.bin` layout).

A copy of the contract's codec kept inside the client so the client installs without the service's
packages; `tests/clients/test_codec.py` checks it against the bytes the contract describes.
"""

from __future__ import annotations

import numpy as np

from ._exceptions import InvalidInput

F32_LE = np.dtype("<f4")


def as_scan_array(points: object) -> np.ndarray:
    """Return `points` as a C-contiguous (N, 3) or (N, 4) float32 array; InvalidInput otherwise."""
    try:
        arr = np.asarray(points)
    except Exception as exc:  # ragged lists and the like
        raise InvalidInput(f"points must be an (N, 3) or (N, 4) array, could not convert: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] not in (3, 4):
        raise InvalidInput(f"points must be an (N, 3) or (N, 4) array (x, y, z[, remission]), got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise InvalidInput(f"points must be numeric, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float32)


def encode_rows(points: np.ndarray) -> bytes:
    """(N, F) array -> float32 LE bytes."""
    return np.ascontiguousarray(points, dtype=F32_LE).tobytes()


def decode_rows(buf: bytes | bytearray | memoryview, n_fields: int) -> np.ndarray:
    """float32 LE bytes -> (N, n_fields) float32; ValueError if the length is not whole rows."""
    row_bytes = 4 * n_fields
    if len(buf) % row_bytes:
        raise ValueError(f"body is {len(buf)} bytes, not a multiple of {row_bytes} ({n_fields} float32 per row)")
    return np.frombuffer(buf, dtype=F32_LE).reshape(-1, n_fields).astype(np.float32, copy=True)
