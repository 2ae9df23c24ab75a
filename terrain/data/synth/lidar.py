"""A Velodyne HDL-64E-like sensor model: beam elevations, azimuth columns, range, noise, dropout."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import numpy as np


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
