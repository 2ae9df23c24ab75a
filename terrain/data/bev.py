"""Bird's-eye-view grid (`terrain_spec.grid`): pixel (i, j) is voxel column (i, j) of the scene-completion grid.

Pixel (i, j) covers x in [0.2 i, 0.2 i + 0.2), y in [-25.6 + 0.2 j, -25.6 + 0.2 j + 0.2) (sensor frame).
Masks live on this grid, so "a point is inside a mask" means "its BEV pixel carries a cluster id".
"""

from __future__ import annotations

import numpy as np

from terrain_spec.grid import BEV_PIXEL_M, BEV_SHAPE, VOLUME_MIN_M, bev_pixels, rasterize

__all__ = ["BEV_PIXEL_M", "BEV_SHAPE", "bev_pixels", "in_mask", "mask_ids", "pixel_centers", "rasterize"]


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
    x = VOLUME_MIN_M[0] + BEV_PIXEL_M * (np.asarray(i) + 0.5)
    y = VOLUME_MIN_M[1] + BEV_PIXEL_M * (np.asarray(j) + 0.5)
    return np.stack([x, y], axis=1).astype(np.float32)
