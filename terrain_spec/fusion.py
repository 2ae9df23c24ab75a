"""Baseline agreement: the network's confident points plus the geometric baseline's points it confirms.

On real streets the network and the label-free baseline (terrain_spec/baseline.py) are good at
different things: the network is precise where it is confident, the baseline covers the visible
road's straight continuation. Where they agree, both are usually right; where only the baseline
predicts, it is often wrong (docs/model.md, v10: keeping the baseline's points far from the network's
loses precision; keeping those near them wins every metric). So a fused answer is

    kept      = the network's points with confidence >= threshold
    confirmed = the baseline's points within `gap_m` (bird's-eye view) of a kept point
    answer    = kept + confirmed; a confirmed point carries its nearest kept point's confidence,

so a client that raises the threshold on the answer drops a confirmed point with the point that
confirmed it. With `veto: "seen-nonroad"` (v12), no point of the answer, the network's or the
baseline's, lies on a pixel where the scan itself sees something that is not road (a return off the
baseline's road region, or one above its ground band: a parked car, a hedge, a curb's top): road cannot
be where the scan sees a car standing. A vetoed network point is dropped before it confirms anything.
The baseline's segmentation finds those pixels in its own run, so the veto costs a fraction of a
millisecond (docs/model.md, v12: most of the answer's errors on judged columns were there).

Declared by a manifest's `fusion` (absent: the network's points alone) and run by the service and by
`terrain-model eval` alike. numpy + scipy, no torch; scipy loads on the first fused answer, not on import.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from terrain_spec.baseline_config import BaselineConfig

FUSION_KINDS = ("baseline-agreement",)
# "none": the network's points are kept by confidence alone; "seen-nonroad": no answer point on a pixel
# where the scan sees something that is not road (GeometricBaseline.predict_with_nonroad)
VETOES = ("none", "seen-nonroad")


@dataclass(frozen=True)
class FusionSpec:
    """How a version fuses the network's points with the baseline's. Stored in its manifest."""

    kind: str = "baseline-agreement"
    gap_m: float = 1.6  # a baseline point is confirmed by a kept network point this close (x, y), metres
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    veto: str = "none"  # VETOES: the pixels where no point of the answer may lie

    def __post_init__(self) -> None:
        if self.kind not in FUSION_KINDS:
            raise ValueError(f"fusion kind must be one of {FUSION_KINDS}, got {self.kind!r}")
        if not 0.0 < self.gap_m <= 10.0:
            raise ValueError(f"fusion gap_m must be a distance in (0, 10] metres, got {self.gap_m}")
        if self.veto not in VETOES:
            raise ValueError(f"fusion veto must be one of {VETOES}, got {self.veto!r}")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind, "gap_m": self.gap_m, "baseline": self.baseline.to_dict()}
        if self.veto != "none":  # a version without a veto (v10, v11) writes the manifest it always did
            d["veto"] = self.veto
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FusionSpec:
        if not isinstance(d, dict):
            raise ValueError(f"fusion must be a JSON object, got {type(d).__name__}")
        allowed = sorted(f.name for f in fields(cls))
        unknown_keys = sorted(set(d) - set(allowed))
        if unknown_keys:
            raise ValueError(f"fusion has unknown keys {unknown_keys}; expected some of {allowed}")
        raw = d.get("baseline", {})
        if not isinstance(raw, dict):
            raise ValueError(f"fusion.baseline must be a JSON object, got {type(raw).__name__}")
        names = {f.name for f in fields(BaselineConfig)}
        unknown = sorted(set(raw) - names)
        if unknown:
            raise ValueError(f"fusion.baseline has unknown settings {unknown}; expected some of {sorted(names)}")
        known = dict(raw)
        if isinstance(known.get("sensor_height_m"), list):  # JSON's array; BaselineConfig checks its values
            known["sensor_height_m"] = tuple(known["sensor_height_m"])
        # absent keys take the dataclass defaults; __post_init__ checks the veto
        return cls(
            kind=str(d.get("kind", cls.kind)),
            gap_m=float(d.get("gap_m", cls.gap_m)),
            baseline=BaselineConfig(**known),
            veto=d.get("veto", cls.veto),
        )


def baseline_evidence(scan: np.ndarray, spec: FusionSpec) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3+) raw scan -> ((K, 3) float32 baseline points, K <= spec.baseline.n_points; the (256, 256) bool
    veto pixels, or None when `spec.veto` is "none"). Deterministic."""
    from terrain_spec.baseline import GeometricBaseline

    baseline = GeometricBaseline(spec.baseline)
    if spec.veto == "none":  # no veto image to build
        return baseline.predict(scan), None
    return baseline.predict_with_nonroad(scan)


def baseline_points(scan: np.ndarray, spec: FusionSpec) -> np.ndarray:
    """(N, 3+) raw scan -> (K, 3) float32 baseline points, K <= spec.baseline.n_points (deterministic)."""
    return baseline_evidence(scan, spec)[0]


def timed_baseline(scan: np.ndarray, spec: FusionSpec) -> tuple[np.ndarray, np.ndarray | None, float]:
    """`baseline_evidence` and its run time in seconds, measured where it runs (the service's pool worker,
    a process of its own when preprocessing runs in processes: this module imports no torch)."""
    t0 = time.perf_counter()
    points, veto_bev = baseline_evidence(scan, spec)
    return points, veto_bev, time.perf_counter() - t0


def vetoed(points_xyz: np.ndarray, veto_bev: np.ndarray) -> np.ndarray:
    """(M,) bool: the points of (M, 3) whose bird's-eye-view pixel is set in the (256, 256) `veto_bev`.
    Points outside the grid are never vetoed (nothing there is known)."""
    from terrain_spec.grid import on_bev_mask

    return on_bev_mask(points_xyz, veto_bev)


def fuse(
    pred_xyz: np.ndarray,
    conf: np.ndarray,
    threshold: float,
    baseline_xyz: np.ndarray,
    gap_m: float,
    veto_bev: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) network points, (M,) confidences, the (K, 3) baseline points -> (kept + confirmed points
    (M', 3) float32, their (M',) confidences), every confidence >= threshold. The kept network points
    come first, in their order. `veto_bev` ((256, 256) bool, `baseline_evidence`): no point on a set
    pixel is in the answer, and a vetoed network point confirms nothing. `gap_m` 0: the kept points alone."""
    from scipy.spatial import cKDTree

    keep = conf >= threshold
    if veto_bev is not None:
        keep &= ~vetoed(pred_xyz, veto_bev)
        baseline_xyz = baseline_xyz[~vetoed(baseline_xyz, veto_bev)]
    kept_xyz, kept_conf = pred_xyz[keep], conf[keep]
    if kept_xyz.shape[0] == 0 or baseline_xyz.shape[0] == 0 or gap_m <= 0:
        return kept_xyz.astype(np.float32, copy=False), kept_conf.astype(np.float32, copy=False)
    dist, nearest = cKDTree(kept_xyz[:, :2].astype(np.float64)).query(
        baseline_xyz[:, :2].astype(np.float64), distance_upper_bound=gap_m + 1e-9
    )
    ok = dist <= gap_m
    xyz = np.concatenate([kept_xyz, baseline_xyz[ok]]).astype(np.float32, copy=False)
    return xyz, np.concatenate([kept_conf, kept_conf[nearest[ok]]]).astype(np.float32, copy=False)


__all__ = [
    "FUSION_KINDS",
    "VETOES",
    "FusionSpec",
    "baseline_evidence",
    "baseline_points",
    "fuse",
    "timed_baseline",
    "vetoed",
]
