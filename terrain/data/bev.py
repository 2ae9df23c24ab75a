"""Bird's-eye-view grid: pixel (i, j) is voxel column (i, j) of the scene-completion grid.

Pixel (i, j) covers x in [0.2 i, 0.2 i + 0.2), y in [-25.6 + 0.2 j, -25.6 + 0.2 j + 0.2) (sensor frame).
Masks live on this grid, so "a point is inside a mask" means "its BEV pixel carries a cluster id".
"""

from __future__ import annotations

import numpy as np

from terrain.data.voxels import GRID_MIN_M, GRID_SHAPE, VOXEL_SIZE_M

BEV_SHAPE: tuple[int, int] = (GRID_SHAPE[0], GRID_SHAPE[1])
BEV_PIXEL_M = VOXEL_SIZE_M


def bev_pixels(points_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, >=2) points -> ((N,) int64 i, (N,) int64 j, (N,) bool inside the 256 x 256 grid).

    i and j are clipped into the grid so they can index an image directly; use `inside` to know
    which points really fall on it.
    """
    pts = np.asarray(points_xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"expected (N, 2) or (N, 3) points, got shape {pts.shape}")
    i = np.floor((pts[:, 0] - GRID_MIN_M[0]) / BEV_PIXEL_M).astype(np.int64)
    j = np.floor((pts[:, 1] - GRID_MIN_M[1]) / BEV_PIXEL_M).astype(np.int64)
    inside = (i >= 0) & (i < BEV_SHAPE[0]) & (j >= 0) & (j < BEV_SHAPE[1])
    return np.clip(i, 0, BEV_SHAPE[0] - 1), np.clip(j, 0, BEV_SHAPE[1] - 1), inside


def rasterize(points_xyz: np.ndarray) -> np.ndarray:
    """(256, 256) bool image: pixels holding at least one of the points."""
    i, j, inside = bev_pixels(points_xyz)
    img = np.zeros(BEV_SHAPE, dtype=bool)
    img[i[inside], j[inside]] = True
    return img


def in_mask(points_xyz: np.ndarray, mask_bev: np.ndarray) -> np.ndarray:
    """(N,) bool: the point's BEV pixel has a nonzero cluster id in `mask_bev` (256, 256)."""
    if mask_bev.shape != BEV_SHAPE:
        raise ValueError(f"mask_bev must have shape {BEV_SHAPE}, got {mask_bev.shape}")
    i, j, inside = bev_pixels(points_xyz)
    return inside & (mask_bev[i, j] != 0)


def mask_ids(points_xyz: np.ndarray, mask_bev: np.ndarray) -> np.ndarray:
    """(N,) int32 cluster id of each point's pixel (0 outside the grid or outside every mask)."""
    i, j, inside = bev_pixels(points_xyz)
    return np.where(inside, mask_bev[i, j], 0).astype(np.int32)


def pixel_centers(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Integer pixel indices -> (N, 2) float32 (x, y) pixel centres in metres."""
    x = GRID_MIN_M[0] + BEV_PIXEL_M * (np.asarray(i) + 0.5)
    y = GRID_MIN_M[1] + BEV_PIXEL_M * (np.asarray(j) + 0.5)
    return np.stack([x, y], axis=1).astype(np.float32)
