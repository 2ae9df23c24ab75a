"""Scan -> network input: region-of-interest crop, then farthest point sampling to a fixed size.

This is the one preprocessing function. Training calls it to build the network's inputs and the
service calls it on every request, with the `PreprocessSpec` stored in the model's manifest, so the
two cannot drift apart.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from terrain_spec.grid import VOLUME_MAX_M, VOLUME_MIN_M

SAMPLERS = ("bucket_fps_kdline", "naive_fps")
MISSING_INTENSITY = ("refuse", "ones")


class PreprocessError(ValueError):
    """The scan cannot be turned into a network input (e.g. too few points in the region of interest).
    `code` names the reason for an API's error answer."""

    code = "too_few_points"


class MissingIntensityError(PreprocessError):
    """The model takes each point's intensity and the scan has rows of x, y, z only."""

    code = "needs_intensity"


@dataclass(frozen=True)
class PreprocessSpec:
    """How a raw scan becomes the network's (n_points, 3) input. Stored in every manifest.

    The default region of interest is the SemanticKITTI scene-completion volume in the sensor frame
    (x forward, y left, z up; metres): the volume where the ground truth exists and predictions live.
    """

    roi_min_m: tuple[float, float, float] = VOLUME_MIN_M
    roi_max_m: tuple[float, float, float] = VOLUME_MAX_M
    n_points: int = 2048  # N_in: the network's fixed input size
    min_points: int = 256  # fewer points than this in the ROI -> PreprocessError (HTTP 422)
    sampler: str = "bucket_fps_kdline"  # fpsample's bucket FPS; "naive_fps" is the slow reference
    bucket_height: int = 7  # kd-tree height of the bucket sampler (fpsample's `h`)
    # > 0: before sampling, keep the first point (in scan order) of every voxel of this edge, in metres.
    # Far fewer points go into FPS (62,724 -> 26,109 at 0.1 m on a KITTI scan): preprocessing 8 % faster,
    # thinning included (bench/results/sampler.json); 0 = off, the sampler sees every ROI point (v1-v4)
    voxel_m: float = 0.0
    # True: the network also takes every sampled point's intensity relative to the mean of the sampled
    # points' (a 4th input column; the scan must carry intensities). Relative, so that a lidar with another
    # intensity scale reads the same; a scan whose intensities are all 0 reads 1 everywhere (no information)
    intensity: bool = False
    # what a scan of x, y, z alone gets when `intensity` is on: "refuse" (MissingIntensityError, HTTP 422
    # needs_intensity), or "ones" (relative intensity 1 everywhere: a network trained with intensity dropout,
    # TrainConfig.intensity_dropout, has learnt to answer that)
    missing_intensity: str = "refuse"
    extra: dict[str, Any] = field(default_factory=dict)  # reserved for forward-compatible options

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if self.missing_intensity not in MISSING_INTENSITY:
            raise ValueError(f"missing_intensity must be one of {MISSING_INTENSITY}, got {self.missing_intensity!r}")
        if not 1 <= self.min_points <= self.n_points:
            raise ValueError(f"need 1 <= min_points <= n_points, got {self.min_points}, {self.n_points}")
        if len(self.roi_min_m) != 3 or len(self.roi_max_m) != 3:  # a manifest written by hand may hold two
            raise ValueError(
                f"roi_min_m and roi_max_m must each be 3 values (x, y, z in metres), "
                f"got {list(self.roi_min_m)} and {list(self.roi_max_m)}"
            )
        if any(lo >= hi for lo, hi in zip(self.roi_min_m, self.roi_max_m, strict=True)):
            raise ValueError(f"empty ROI: min {self.roi_min_m} max {self.roi_max_m}")
        if not (self.voxel_m == 0.0 or 0.01 <= self.voxel_m <= 10.0):
            raise ValueError(f"voxel_m must be 0 (off) or a voxel edge of 0.01-10 m, got {self.voxel_m}")
        if self.voxel_m > 0:  # a grid too fine for voxel_first's keys fails here, not on every scan
            voxel_grid(self.voxel_m, self.roi_min_m, self.roi_max_m)

    @property
    def n_inputs(self) -> int:
        """Columns of a network input point: x, y, z and, with `intensity`, the relative intensity."""
        return 4 if self.intensity else 3

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PreprocessSpec:
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        for key in ("roi_min_m", "roi_max_m"):
            if key in known:
                known[key] = tuple(float(v) for v in known[key])
        return cls(**known)


@dataclass(frozen=True)
class Preprocessed:
    points_xyz: np.ndarray  # (n_points, 3) float32, sensor frame, metres
    n_in_roi: int  # finite points inside the ROI before sampling
    n_nonfinite: int  # rows dropped because a coordinate was NaN or inf
    intensity_rel: np.ndarray | None = None  # (n_points,) float32 when the spec asks for intensity

    @property
    def network_input(self) -> np.ndarray:
        """(n_points, 3) float32 x, y, z, or (n_points, 4) with the relative intensity as the 4th column."""
        if self.intensity_rel is None:
            return self.points_xyz
        return np.ascontiguousarray(np.column_stack([self.points_xyz, self.intensity_rel]), dtype=np.float32)


def roi_mask(points_xyz: np.ndarray, spec: PreprocessSpec) -> np.ndarray:
    """(N,) bool: the rows of (N, 3) `points_xyz` inside the half-open box [roi_min_m, roi_max_m).

    NaN and inf rows are never inside (every comparison with NaN is false). Compared column by
    column: about 3x faster than a broadcast (N, 3) comparison reduced along axis 1.
    """
    inside = np.ones(points_xyz.shape[0], dtype=bool)
    for axis, (lo, hi) in enumerate(zip(spec.roi_min_m, spec.roi_max_m, strict=True)):
        col = points_xyz[:, axis]
        inside &= col >= np.float32(lo)
        inside &= col < np.float32(hi)
    return inside


def crop_roi(points_xyz: np.ndarray, spec: PreprocessSpec) -> np.ndarray:
    """Rows of (N, 3) `points_xyz` inside the half-open box [roi_min_m, roi_max_m) (`roi_mask`)."""
    return points_xyz[roi_mask(points_xyz, spec)]


def intensity_informative(intensity: np.ndarray) -> bool:
    """Whether an (N,) intensity column tells the points apart: False when every relative intensity
    `preprocess` makes of it reads 1, what a scan of x, y, z alone is fed: a constant column, all zeros,
    nothing positive (a mean <= 0 reads 1), nothing finite (non-finite intensities read 0). Judged over the
    whole column, not the sample whose mean `preprocess` divides by."""
    col = np.asarray(intensity)
    if col.size == 0:
        return False
    if not np.isfinite(col).all():  # rare: the values preprocess reads, non-finite as 0
        col = np.where(np.isfinite(col), col, 0.0)
    lo, hi = float(col.min()), float(col.max())
    return hi > lo and hi > 0


def count_nonfinite(points_xyz: np.ndarray) -> int:
    """Rows of (N, 3) `points_xyz` with a NaN or inf coordinate."""
    finite = np.isfinite(points_xyz[:, 0])
    finite &= np.isfinite(points_xyz[:, 1])
    finite &= np.isfinite(points_xyz[:, 2])
    return int(points_xyz.shape[0] - np.count_nonzero(finite))


def naive_fps(points_xyz: np.ndarray, n_samples: int, start_idx: int = 0) -> np.ndarray:
    """Reference farthest point sampling, O(N * n_samples). Returns (n_samples,) int64 indices."""
    n = points_xyz.shape[0]
    pts = points_xyz.astype(np.float64)
    idx = np.empty(n_samples, dtype=np.int64)
    dist = np.full(n, np.inf)
    cur = start_idx
    for i in range(n_samples):
        idx[i] = cur
        dist = np.minimum(dist, np.sum((pts - pts[cur]) ** 2, axis=1))
        cur = int(np.argmax(dist))
    return idx


DENSE_VOXEL_TABLE_MAX = 1 << 23  # voxels: a first-index table up to 32 MB (0.2 m over the default ROI: 2.2M)


def voxel_grid(
    voxel_m: float, roi_min_m: tuple[float, float, float], roi_max_m: tuple[float, float, float]
) -> tuple[np.ndarray, int]:
    """((3,) int64 voxels per axis, their product) of the grid `voxel_first` keys points on: one more than
    fit in the ROI along each axis (a point on the far edge has its own). ValueError when the keys would
    not fit in int32 (PreprocessSpec refuses such a voxel edge at once)."""
    lo, hi = np.asarray(roi_min_m, np.float32), np.asarray(roi_max_m, np.float32)
    span = np.ceil((hi - lo) / np.float32(voxel_m)).astype(np.int64) + 1
    n_voxels = int(np.prod(span))
    if n_voxels >= 2**31:
        raise ValueError(
            f"{voxel_m} m voxels over the ROI {list(roi_min_m)}..{list(roi_max_m)} m are {n_voxels:,} voxels, "
            f"more than the 2^31 - 1 that int32 keys hold: take a larger voxel_m or a smaller ROI"
        )
    return span, n_voxels


def voxel_first(
    points_xyz: np.ndarray, voxel_m: float, roi_min_m: tuple[float, float, float], roi_max_m: tuple[float, float, float]
) -> np.ndarray:
    """(M,) int64 indices, increasing: the first of the (N, 3) points in every occupied voxel of edge
    `voxel_m` on a grid anchored at the ROI's minimum corner. The points lie in the ROI (`crop_roi`);
    any outside are counted in the voxel nearest them.

    One int32 key per point (257 x 257 x 33 voxels for the default ROI at 0.2 m), built axis by axis
    (contiguous columns), then the first point of every key: by a table over the voxels where it is
    small enough (1.6 ms for a KITTI scan's 62k ROI points), else by a stable sort (4.4 ms)."""
    lo = np.asarray(roi_min_m, np.float32)
    span, n_voxels = voxel_grid(voxel_m, roi_min_m, roi_max_m)
    key = np.zeros(points_xyz.shape[0], dtype=np.int32)
    for axis in range(3):  # key = (i * span_y + j) * span_z + k
        cell = ((points_xyz[:, axis] - lo[axis]) / np.float32(voxel_m)).astype(np.int32)  # truncation = floor
        np.clip(cell, 0, int(span[axis]) - 1, out=cell)
        key *= np.int32(span[axis])
        key += cell
    if n_voxels <= DENSE_VOXEL_TABLE_MAX:
        return _first_of_each_key_by_table(key, n_voxels)
    return _first_of_each_key_by_sort(key)


def _first_of_each_key_by_table(key: np.ndarray, n_keys: int) -> np.ndarray:
    """(N,) int32 keys in [0, n_keys) -> increasing int64 indices of each key's first occurrence."""
    n = key.shape[0]
    first = np.empty(n_keys, dtype=np.int32)  # only the entries of occupied keys are written or read
    first[key] = n
    index = np.arange(n, dtype=np.int32)
    np.minimum.at(first, key, index)
    return np.flatnonzero(first[key] == index)


def _first_of_each_key_by_sort(key: np.ndarray) -> np.ndarray:
    """The same indices as `_first_of_each_key_by_table`, by one stable sort (any key range)."""
    order = np.argsort(key, kind="stable")  # equal keys keep scan order: the first comes first
    sorted_key = key[order]
    starts = np.empty(key.shape[0], dtype=bool)
    starts[:1] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=starts[1:])
    return np.sort(order[starts]).astype(np.int64)


def fps_indices(points_xyz: np.ndarray, n_samples: int, spec: PreprocessSpec) -> np.ndarray:
    """Indices of `n_samples` farthest-point samples of (N, 3) points, N >= n_samples, deterministic."""
    if spec.sampler == "naive_fps":
        return naive_fps(points_xyz, n_samples)
    import fpsample  # local import: keeps `terrain_spec.scan` importable without the C extension

    idx = fpsample.bucket_fps_kdline_sampling(
        np.ascontiguousarray(points_xyz, dtype=np.float32), n_samples, spec.bucket_height, start_idx=0
    )
    return np.asarray(idx, dtype=np.int64)


def preprocess(points: np.ndarray, spec: PreprocessSpec) -> Preprocessed:
    """Turn an (N, 3+) scan (x, y, z[, intensity, ...]) into the network's (spec.n_points, 3) float32 input
    (`points_xyz`; with `spec.intensity`, also the sampled points' relative intensities: `network_input`).

    Non-finite rows are dropped (and counted), the rest cropped to the ROI, thinned to one point per
    voxel when `spec.voxel_m` > 0 (unless that leaves fewer than `n_points`), and farthest-point
    sampled. With fewer than `n_points` but at least `min_points` points in the ROI, the sampled
    set is padded by repeating points (cyclically, deterministic), which leaves the point set
    unchanged. Raises PreprocessError when fewer than `min_points` points remain, and
    MissingIntensityError when the spec takes intensities, the rows hold x, y, z only and its
    `missing_intensity` is "refuse".
    """
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise PreprocessError(f"expected an (N, 3) or (N, 4) point array, got shape {arr.shape}")
    no_intensity = spec.intensity and arr.shape[1] < 4
    if no_intensity and spec.missing_intensity == "refuse":
        raise MissingIntensityError(
            f"this model needs each point's intensity (rows of x, y, z, intensity), got rows of {arr.shape[1]} values"
        )
    xyz = arr[:, :3] if arr.dtype == np.float32 else arr[:, :3].astype(np.float32)
    n_nonfinite = count_nonfinite(xyz)
    inside = roi_mask(xyz, spec)  # also drops the non-finite rows
    roi = np.ascontiguousarray(xyz[inside])
    n_roi = roi.shape[0]
    if n_roi < spec.min_points:
        raise PreprocessError(
            f"scan has {n_roi} finite points inside the region of interest "
            f"{list(spec.roi_min_m)}..{list(spec.roi_max_m)} m; the model needs at least {spec.min_points}"
        )
    if n_roi > spec.n_points:
        pool_idx = None
        if spec.voxel_m > 0:
            reduced = voxel_first(roi, spec.voxel_m, spec.roi_min_m, spec.roi_max_m)
            pool_idx = reduced if reduced.shape[0] >= spec.n_points else None  # too sparse to reduce: all points
        pool = roi if pool_idx is None else roi[pool_idx]
        picked = fps_indices(pool, spec.n_points, spec)
        idx = picked if pool_idx is None else pool_idx[picked]  # rows of `roi`
    else:
        idx = np.arange(spec.n_points) % n_roi
    sampled = roi[idx]
    intensity_rel = None
    if no_intensity:  # missing_intensity "ones": what the network saw for its dropped items
        intensity_rel = np.ones(spec.n_points, dtype=np.float32)
    elif spec.intensity:
        raw = np.asarray(arr[:, 3][inside][idx], dtype=np.float32)
        raw = np.where(np.isfinite(raw), raw, np.float32(0.0))
        mean = float(raw.mean())
        intensity_rel = (raw / np.float32(mean)).astype(np.float32) if mean > 1e-6 else np.ones_like(raw)
    return Preprocessed(
        points_xyz=np.ascontiguousarray(sampled), n_in_roi=n_roi, n_nonfinite=n_nonfinite, intensity_rel=intensity_rel
    )
