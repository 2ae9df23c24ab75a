"""The geometric baseline's settings (terrain_spec/baseline.py), apart from its code so that a manifest
can name them without loading scipy."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

DIRECTIONS = ("global", "local", "both", "none")  # where the rays come from; "none": no rays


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

    def __post_init__(self) -> None:
        """Every setting checked here, so that a manifest's `fusion.baseline` with a wrong type or range is
        refused when it is read, naming the setting, not later inside the baseline's numpy code."""
        ints = {
            "n_points": (1, 1 << 20),
            "closing_radius_px": (0, 64),
            "window_px": (1, 255),
            "max_directions": (0, 16),
            "min_strip_radius_px": (0, 16),
            "ransac_iters": (1, 10_000),
            "seed": (0, 2**32 - 1),
        }
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"fusion.baseline.{name} must be an integer in [{lo}, {hi}], got {v!r}")
        floats = {
            "d_y_m": (0.0, 10.0),
            "ground_band_m": (0.01, 1.0),
            "obstacle_min_m": (0.0, 10.0),
            "obstacle_max_m": (0.0, 50.0),
            "end_cos": (-1.0, 1.0),
            "local_sigma_px": (0.5, 64.0),
            "min_coherence": (0.0, 1.0),
            "direction_bin_deg": (0.5, 90.0),
            "min_direction_share": (0.0, 1.0),
        }
        for name, (flo, fhi) in floats.items():
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, int | float) or not flo <= x <= fhi:
                raise ValueError(f"fusion.baseline.{name} must be a number in [{flo}, {fhi}], got {x!r}")
        if self.obstacle_min_m >= self.obstacle_max_m:
            raise ValueError(
                f"fusion.baseline.obstacle_min_m ({self.obstacle_min_m}) must be below "
                f"obstacle_max_m ({self.obstacle_max_m})"
            )
        if self.directions not in DIRECTIONS:
            raise ValueError(f"fusion.baseline.directions must be one of {DIRECTIONS}, got {self.directions!r}")
        ext = self.max_extension_m
        if ext is not None and (isinstance(ext, bool) or not isinstance(ext, int | float) or not 0 < ext <= 100):
            raise ValueError(f"fusion.baseline.max_extension_m must be null or a distance in (0, 100] m, got {ext!r}")
        h = self.sensor_height_m
        if (
            not isinstance(h, tuple)
            or len(h) != 2
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in h)
            or not 0 <= h[0] < h[1] <= 10
        ):
            raise ValueError(
                f"fusion.baseline.sensor_height_m must be [low, high] metres with 0 <= low < high <= 10, got {h!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
