"""The scene-completion volume and its bird's-eye-view grid: the one definition every module uses.

SemanticKITTI's volume in the scan's sensor frame (x forward, y left, z up; metres): 256 x 256 x 32
voxels of 0.2 m over x in [0, 51.2), y in [-25.6, 25.6), z in [-2, 4.4); C order [x, y, z]. The BEV
grid is its 256 x 256 voxel columns: pixel (i, j) covers x in [0.2 i, 0.2 i + 0.2),
y in [-25.6 + 0.2 j, -25.6 + 0.2 j + 0.2). Ground truth, targets, masks, metrics, the loss, the
network's anchor grid and the default region of interest all live on it (docs/contracts.md).
numpy only, so the service can import it without torch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

VOXEL_M = 0.2
GRID_SHAPE: tuple[int, int, int] = (256, 256, 32)
VOLUME_MIN_M: tuple[float, float, float] = (0.0, -25.6, -2.0)
VOLUME_MAX_M: tuple[float, float, float] = (51.2, 25.6, 4.4)
BEV_SHAPE: tuple[int, int] = (GRID_SHAPE[0], GRID_SHAPE[1])
BEV_PIXEL_M = VOXEL_M
BEV_EXTENT_M = BEV_SHAPE[0] * BEV_PIXEL_M  # 51.2 m: the side of the square BEV grid
BEV_ORIGIN_XY_M: tuple[float, float] = (VOLUME_MIN_M[0], VOLUME_MIN_M[1])  # (x, y) of pixel (0, 0)'s corner


def bev_pixels(points_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, >=2) points -> ((N,) int64 i, (N,) int64 j, (N,) bool inside the 256 x 256 grid).

    i and j are clipped into the grid so that they can index an image directly; `inside` says
    which points really fall on it."""
    pts = np.asarray(points_xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"expected (N, 2) or (N, 3) points, got shape {pts.shape}")
    i = np.floor((pts[:, 0] - VOLUME_MIN_M[0]) / BEV_PIXEL_M).astype(np.int64)
    j = np.floor((pts[:, 1] - VOLUME_MIN_M[1]) / BEV_PIXEL_M).astype(np.int64)
    inside = (i >= 0) & (i < BEV_SHAPE[0]) & (j >= 0) & (j < BEV_SHAPE[1])
    return np.clip(i, 0, BEV_SHAPE[0] - 1), np.clip(j, 0, BEV_SHAPE[1] - 1), inside


def rasterize(points_xyz: np.ndarray) -> np.ndarray:
    """(256, 256) bool image: the pixels holding at least one of the points."""
    return pixels_image(*bev_pixels(points_xyz))


def on_bev_mask(points_xyz: np.ndarray, mask_bev: np.ndarray) -> np.ndarray:
    """(N,) bool: the point's BEV pixel is inside the grid and `mask_bev` (256, 256) is true there."""
    mask = np.asarray(mask_bev)
    if mask.shape != BEV_SHAPE:
        raise ValueError(f"mask_bev must have shape {BEV_SHAPE}, got {mask.shape}")
    i, j, inside = bev_pixels(points_xyz)
    hit = np.zeros(i.shape[0], dtype=bool)
    hit[inside] = mask[i[inside], j[inside]].astype(bool)
    return hit


def pixels_image(i: np.ndarray, j: np.ndarray, on: np.ndarray) -> np.ndarray:
    """(256, 256) bool image of the pixels (i, j) of `bev_pixels` where `on` (e.g. its `inside`)."""
    img = np.zeros(BEV_SHAPE, dtype=bool)
    img[i[on], j[on]] = True
    return img


def inside_volume(points_xyz: np.ndarray) -> np.ndarray:
    """(N,) bool: the point lies in the half-open volume [VOLUME_MIN_M, VOLUME_MAX_M)."""
    p = np.asarray(points_xyz)[:, :3]
    return np.all((p >= np.asarray(VOLUME_MIN_M, p.dtype)) & (p < np.asarray(VOLUME_MAX_M, p.dtype)), axis=1)


def describe() -> dict[str, Any]:
    """The grid as JSON (written into cache manifests)."""
    return {"shape": list(GRID_SHAPE), "voxel_m": VOXEL_M, "min_m": list(VOLUME_MIN_M), "max_m": list(VOLUME_MAX_M)}
