"""The geometric baseline's settings (terrain_spec/baseline.py), apart from its code so that a manifest
can name them without loading scipy."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class BaselineConfig:
    n_points: int = 2048  # M: at most this many predicted points (the model's M, for a fair comparison)
    d_y_m: float = 1.0  # no prediction within this BEV distance of a visible road point (as Y)
    ground_band_m: float = 0.15  # |height above the ground plane| of a ground point
    obstacle_min_m: float = 0.3  # a column with a point this high above ground is not road
    obstacle_max_m: float = 3.0  # ... unless the point is higher than this (tree canopy, overhangs)
    closing_radius_px: int = 15  # 3 m: bridges gaps up to ~6 m (far lidar rings, cars on the road)
    window_px: int = 41  # box (8.2 m) of the local road centroid that tells a road's end from its side
    end_cos: float = 0.5  # cos between a ray's direction and (pixel - local centroid): at an end, not a side
    # rays along: "global" (orientation histogram peaks), "local" (edge structure tensor), "both"; "none":
    # no rays, the closed visible road only (v11's fusion)
    directions: str = "local"
    max_directions: int = 3  # dominant road directions (orientation histogram peaks)
    local_sigma_px: float = 15.0  # 3 m: scale of the local edge direction
    min_coherence: float = 0.5
    direction_bin_deg: float = 5.0
    min_direction_share: float = 0.35  # a peak needs this share of the strongest one
    min_strip_radius_px: int = 2  # extensions narrower than ~2 r + 1 px are dropped (morphological opening)
    max_extension_m: float | None = 15.0  # a straight continuation is trusted this far (None: to the edge)
    sensor_height_m: tuple[float, float] = (0.5, 3.0)  # a ground plane must lie this far below the sensor
    ransac_iters: int = 60
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
