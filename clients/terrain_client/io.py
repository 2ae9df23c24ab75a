"""Reading and writing point clouds: KITTI `.bin`, `.npy` and `.pcd` (pypcd4, optional extra `pcd`)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._codec import F32_LE, as_scan_array
from ._exceptions import InvalidInput

__all__ = ["PointsLike", "load_points", "save_points"]

PointsLike = np.ndarray | str | os.PathLike[str]

_PCD_INTENSITY = ("intensity", "remission", "reflectance", "i")


def load_points(points: PointsLike) -> np.ndarray:
    """Return an (N, 3) or (N, 4) float32 array from an array or a `.bin` / `.npy` / `.pcd` path.

    `.bin` files are KITTI rows (x, y, z, remission) of float32 LE; `.npy` holds an (N, 3|4) array;
    `.pcd` keeps x, y, z and, when present, the intensity field as the fourth column.
    """
    if isinstance(points, np.ndarray):
        return as_scan_array(points)
    if not isinstance(points, (str, os.PathLike)):
        return as_scan_array(points)
    path = Path(points)
    if not path.is_file():
        raise InvalidInput(f"scan file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        raw = path.read_bytes()
        if len(raw) % 16:
            raise InvalidInput(f"{path}: {len(raw)} bytes is not a whole number of KITTI rows (16 bytes: x,y,z,i)")
        return np.frombuffer(raw, dtype=F32_LE).reshape(-1, 4).astype(np.float32)
    if suffix == ".npy":
        return as_scan_array(np.load(path, allow_pickle=False))
    if suffix == ".pcd":
        return _load_pcd(path)
    raise InvalidInput(f"{path}: unknown scan format {suffix!r}; expected .bin (KITTI), .npy or .pcd")


def _load_pcd(path: Path) -> np.ndarray:
    try:
        from pypcd4 import PointCloud
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise InvalidInput("reading .pcd needs pypcd4: pip install 'terrain-client[pcd]'") from exc
    cloud = PointCloud.from_path(path)
    fields = list(cloud.fields)
    if not {"x", "y", "z"} <= set(fields):
        raise InvalidInput(f"{path}: a .pcd needs fields x, y, z; it has {fields}")
    wanted = ["x", "y", "z"] + [f for f in _PCD_INTENSITY if f in fields][:1]
    return as_scan_array(cloud.numpy(wanted))


def save_points(path: str | os.PathLike[str], points: np.ndarray) -> Path:
    """Write an (N, F) array to `.bin` (float32 LE rows), `.npy` or `.pcd` (F = 3 or 4); returns the path."""
    out = Path(path)
    arr = np.ascontiguousarray(points, dtype=np.float32)
    suffix = out.suffix.lower()
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".bin":
        out.write_bytes(arr.astype(F32_LE).tobytes())
    elif suffix == ".npy":
        np.save(out, arr)
    elif suffix == ".pcd":
        from pypcd4 import PointCloud

        if arr.shape[1] == 3:
            PointCloud.from_xyz_points(arr).save(out)
        elif arr.shape[1] == 4:
            PointCloud.from_xyzi_points(arr).save(out)
        else:
            raise InvalidInput(f"a .pcd output needs 3 or 4 columns, got {arr.shape[1]}")
    else:
        raise InvalidInput(f"{out}: unknown output format {suffix!r}; expected .bin, .npy or .pcd")
    return out
