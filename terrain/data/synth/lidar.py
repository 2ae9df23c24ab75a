"""A Velodyne HDL-64E-like sensor model: beam elevations, azimuth columns, range, noise, dropout."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import numpy as np

# Median elevation (deg) of each of the 64 laser rings of the real SemanticKITTI scans (mini set, 32 frames of
# sequences 00-07): a KITTI .bin stores the points ring by ring, so a ring is a run of points between two azimuth
# wraps; the median elevation of its returns beyond 3.5 m is the beam's elevation as the data sees it (the
# lasers' vertical offsets and the mount's small pitch included). Upper block about 1/3 deg apart, lower about
# 1/2 deg; the spread of a ring's median over frames is 0.05-0.18 deg.
KITTI_ELEVATIONS_DEG: tuple[float, ...] = (
    2.46, 2.29, 1.99, 1.63, 1.27, 0.91, 0.57, 0.25, -0.11, -0.47, -0.84, -1.15, -1.49, -1.84, -2.18, -2.5,
    -2.81, -3.13, -3.46, -3.77, -4.11, -4.43, -4.77, -5.1, -5.46, -5.81, -6.12, -6.4, -6.73, -7.09, -7.35, -7.68,
    -8.14, -8.69, -9.19, -9.61, -10.05, -10.55, -11.12, -11.56, -11.99, -12.42, -12.92, -13.42, -13.96, -14.44,
    -14.9, -15.31, -15.86, -16.47, -17.0, -17.51, -18.06, -18.48, -18.88, -19.4, -19.93, -20.45, -21.0, -21.45,
    -21.85, -22.4, -22.96, -23.48,
)  # fmt: skip
INTENSITY_MODELS = ("default", "kitti")


@dataclass(frozen=True)
class LidarConfig:
    """Defaults follow the HDL-64E S2 as mounted on the KITTI car (10 Hz, 1.73 m above the road).

    Upper block: 32 beams from +2.0 deg down in 1/3 deg steps; lower block: 32 beams from -8.83 to
    -24.9 deg (about 1/2 deg apart). 0.1728 deg azimuth step -> 2083 columns per revolution.
    """

    n_upper: int = 32
    n_lower: int = 32
    upper_top_deg: float = 2.0
    upper_step_deg: float = 1.0 / 3.0
    lower_top_deg: float = -8.83
    lower_bottom_deg: float = -24.9
    n_columns: int = 2083
    mount_height_m: float = 1.73
    min_range_m: float = 2.5
    max_range_m: float = 120.0
    range_noise_m: float = 0.02
    dropout: float = 0.03  # fraction of returns lost at random
    far_dropout: float = 0.25  # extra loss probability reached at max range (weak far returns)
    elevations_deg: tuple[float, ...] | None = None  # explicit beam table (top first); None: the two blocks above
    intensity: str = "default"  # remission model: "default" (one value per class) or "kitti" (fitted to KITTI)

    def __post_init__(self) -> None:
        if self.intensity not in INTENSITY_MODELS:
            raise ValueError(f"intensity model must be one of {INTENSITY_MODELS}, got {self.intensity!r}")
        if self.elevations_deg is not None and len(self.elevations_deg) != self.n_upper + self.n_lower:
            raise ValueError(
                f"elevations_deg has {len(self.elevations_deg)} beams, expected n_upper + n_lower = "
                f"{self.n_upper + self.n_lower}"
            )
        if not 0.0 <= self.dropout < 1.0 or not 0.0 <= self.far_dropout < 1.0 or self.range_noise_m < 0:
            raise ValueError("dropout and far_dropout must be in [0, 1) and range_noise_m >= 0")

    @classmethod
    def kitti(cls) -> LidarConfig:
        """The HDL-64E as the real KITTI scans see it: the measured beam table and the KITTI-fitted remission."""
        return cls(elevations_deg=KITTI_ELEVATIONS_DEG, intensity="kitti")

    @classmethod
    def reduced(cls, n_beams: int = 16, n_columns: int = 512) -> LidarConfig:
        """A cheap sensor for tests: same field of view, fewer beams and columns."""
        return cls(
            n_upper=n_beams // 2,
            n_lower=n_beams - n_beams // 2,
            n_columns=n_columns,
            upper_step_deg=(2.0 + 8.33) / max(n_beams // 2 - 1, 1),
        )

    @cached_property
    def elevations_rad(self) -> np.ndarray:
        """(n_beams,) beam elevations, top beam first."""
        if self.elevations_deg is not None:
            return np.deg2rad(np.asarray(self.elevations_deg, dtype=np.float64))
        upper = self.upper_top_deg - self.upper_step_deg * np.arange(self.n_upper)
        lower = np.linspace(self.lower_top_deg, self.lower_bottom_deg, self.n_lower)
        return np.deg2rad(np.concatenate([upper, lower]))

    @cached_property
    def azimuths_rad(self) -> np.ndarray:
        """(n_columns,) column azimuths in [-pi, pi): column c covers [-pi + c step, -pi + (c+1) step)."""
        return -np.pi + (np.arange(self.n_columns) + 0.5) * (2 * np.pi / self.n_columns)

    @cached_property
    def directions(self) -> np.ndarray:
        """(n_beams, n_columns, 3) unit ray directions in the sensor frame."""
        el = self.elevations_rad[:, None]
        az = self.azimuths_rad[None, :]
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1)

    @property
    def n_beams(self) -> int:
        return self.n_upper + self.n_lower

    def column_of(self, azimuth_rad: np.ndarray) -> np.ndarray:
        step = 2 * np.pi / self.n_columns
        return np.floor((np.asarray(azimuth_rad) + np.pi) / step).astype(np.int64) % self.n_columns

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
