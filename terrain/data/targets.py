"""Training targets of the seed method: X (what the scan sees), G (all road), Y = G minus X.

X = traversable scan points inside the voxel volume; G = centroids of traversable voxels;
Y = the points of G farther than d_y from every point of X (k-d tree query), so the network is asked
only for road the scan does not already cover. Masks cluster the BEV image of Y (see `masks`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from terrain.data.bev import rasterize
from terrain.data.ground_truth import grid_to_points
from terrain.data.labels import DEFAULT_TRAVERSABLE, is_traversable
from terrain.data.masks import Segmenter, make_segmenter
from terrain.data.voxels import GRID_SHAPE
from terrain_spec.grid import inside_volume


@dataclass(frozen=True)
class TargetConfig:
    """How targets are built; saved into every cache manifest."""

    d_y_m: float = 1.0  # buffer: no target closer than this to X
    traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE
    segmenter: str = "morphology"
    segmenter_options: dict[str, Any] = field(default_factory=lambda: {"closing_radius_px": 3})
    max_later_frames: int | None = 50  # no voxel labels: later frames aggregated into G (50 = ~5 s of driving)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["traversable"] = list(self.traversable)
        return d

    def make_segmenter(self) -> Segmenter:
        return make_segmenter(self.segmenter, **self.segmenter_options)


@dataclass(frozen=True)
class Targets:
    x_xyz: np.ndarray  # (Nx, 3) float32
    g_xyz: np.ndarray  # (Ng, 3) float32
    y_xyz: np.ndarray  # (Ny, 3) float32
    mask_bev: np.ndarray  # (256, 256) int32 cluster ids, 0 = none
    g_bev: np.ndarray  # (256, 256) bool


def remove_covered(g_xyz: np.ndarray, x_xyz: np.ndarray, d_y_m: float) -> np.ndarray:
    """Points of G whose nearest X point is at least d_y away (all of G when X is empty)."""
    if len(x_xyz) == 0 or len(g_xyz) == 0:
        return g_xyz.copy()
    dist, _ = cKDTree(x_xyz).query(g_xyz, k=1, distance_upper_bound=d_y_m)
    return g_xyz[dist >= d_y_m]


def build_targets(
    scan_xyzi: np.ndarray,
    scan_label: np.ndarray,
    g_grid: np.ndarray,
    config: TargetConfig | None = None,
    segmenter: Segmenter | None = None,
) -> Targets:
    """X, G, Y and masks of one frame from its scan, per-point labels and (256, 256, 32) G grid."""
    config = config or TargetConfig()
    if g_grid.shape != GRID_SHAPE:
        raise ValueError(f"g_grid must have shape {GRID_SHAPE}, got {g_grid.shape}")
    if scan_label.shape[0] != scan_xyzi.shape[0]:
        raise ValueError(f"{scan_label.shape[0]} labels for {scan_xyzi.shape[0]} points")
    xyz = np.asarray(scan_xyzi[:, :3], dtype=np.float32)
    x_xyz = xyz[is_traversable(scan_label, config.traversable) & inside_volume(xyz)]
    g_xyz = grid_to_points(g_grid)
    y_xyz = remove_covered(g_xyz, x_xyz, config.d_y_m)
    seg = segmenter or config.make_segmenter()
    return Targets(
        x_xyz=x_xyz,
        g_xyz=g_xyz,
        y_xyz=y_xyz.astype(np.float32),
        mask_bev=seg.segment(rasterize(y_xyz)).astype(np.int32),
        g_bev=np.asarray(g_grid.any(axis=2), dtype=bool),
    )
