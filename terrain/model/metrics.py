"""Evaluation metrics of the seed paper (Sect. "Results and Discussion"), on numpy arrays only.

Both the trainer's periodic validation and the service-free evaluation command call these, so
they take plain numpy arrays (no torch). Every distance is the Euclidean (L2, not squared) norm
in 3-D, in metres, in the sensor frame.

Notation: P = predicted points, G = ground-truth traversable terrain (voxel centroids, `g_xyz`),
Y = the target, G minus the visible road X with buffer d_y (`y_xyz`).

- acc       share of P whose bird's-eye-view voxel column holds traversable terrain (`g_bev`):
            f(p) = g_bev[i, j] for p's pixel (i, j), and 0 outside the 256 x 256 grid. z is not used:
            the paper judges "located in the ground truth traversable terrain" on the voxel grid seen
            from above.
- cd_pt_m   mean over P of the distance to the nearest point of G (paper Eq. cd_pt).
- hist_*    histogram over Y of the distance to the nearest prediction (paper Eq. CD_hist and
            Table 2), in percent of |Y|, half-open bins [0, 0.4), [0.4, 0.8), [0.8, 1.2),
            [1.2, 1.6), [1.6, 2.0) and a closing bin [2.0, inf] so that a row sums to 100.
            The paper's Table 2 rows sum to ~100 over its five bins, so its bins are the same
            non-cumulative half-open ones (without the closing bin, which was empty there).
- within_*  cumulative share of Y closer than 0.4 m / 0.8 m / 1.2 m to a prediction (= sum of the bins
            below), in percent: what the project's acceptance criteria use.
- cd_m      symmetric chamfer distance between P and Y (paper Eq. 1, non-squared L2):
            mean_p min_y |p - y| + mean_y min_p |y - p|.
- acc_obs, cd_pt_obs_m  acc and cd_pt over the predictions on *observed* columns only
            (`observed_bev`: columns some frame's returns reached). Real G is partial (it comes from
            ~1 s of later frames), so a prediction where no frame looked cannot be judged; these
            skip it. NaN where the sample carries no `observed_bev` (synthetic G is complete) or no
            prediction lies on an observed column.

Empty sets (explicit, because a model may rightly predict nothing where nothing is hidden):
- P empty: acc and cd_pt_m are NaN (a precision over zero predictions is undefined; the means
  skip them and `aggregate` counts them in `n_scenes_empty_pred`); Y is then uncovered: every
  target falls in the closing bin, within_* = 0, cd_m = inf (if Y is non-empty).
- Y empty: hist_*, within_* and cd_m are NaN (nothing to cover; the scene is judged by acc and
  cd_pt_m only).
- G empty with P non-empty: acc = 0 and cd_pt_m = inf.
NaN means "undefined, skipped by the means"; inf is a real, infinitely bad value that the means
propagate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from terrain_spec import grid
from terrain_spec.grid import BEV_ORIGIN_XY_M, BEV_SHAPE  # noqa: F401 (the grid as metrics sees it, test_grid.py)

HIST_EDGES_M: tuple[float, ...] = (0.4, 0.8, 1.2, 1.6, 2.0)  # upper edges of the paper's bins
WITHIN_M: tuple[float, ...] = (0.4, 0.8, 1.2)  # cumulative shares used by the acceptance criteria


def _bin_names(edges_m: Sequence[float]) -> list[str]:
    lows = [0.0, *edges_m[:-1]]
    names = [f"hist_{lo:.1f}-{hi:.1f}_pct" for lo, hi in zip(lows, edges_m, strict=True)]
    return [*names, f"hist_ge{edges_m[-1]:.1f}_pct"]


HIST_KEYS: tuple[str, ...] = tuple(_bin_names(HIST_EDGES_M))
WITHIN_KEYS: tuple[str, ...] = tuple(f"within_{d:.1f}_pct" for d in WITHIN_M)
# The metric keys of `scene_metrics`, in table order, and whether larger is better.
METRIC_KEYS: tuple[str, ...] = ("acc", "cd_pt_m", *WITHIN_KEYS, "cd_m", *HIST_KEYS, "acc_obs", "cd_pt_obs_m")
HIGHER_IS_BETTER: dict[str, bool] = {
    "acc": True,
    "cd_pt_m": False,
    "cd_m": False,
    **dict.fromkeys(WITHIN_KEYS, True),
    "acc_obs": True,
    "cd_pt_obs_m": False,
}
COUNT_KEYS: tuple[str, ...] = ("n_pred", "n_target", "n_g", "n_pred_obs")


def _as_points(name: str, points: Any) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        return arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array of x, y, z in metres, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds {int((~np.isfinite(arr)).any(axis=1).sum())} rows with NaN or inf")
    return arr


def nn_distances(src_xyz: np.ndarray, dst_xyz: np.ndarray) -> np.ndarray:
    """(Ns,) float64: for each row of (Ns, 3) `src_xyz`, the L2 distance (m) to its nearest row of
    (Nd, 3) `dst_xyz`; +inf for every row when `dst_xyz` is empty. k-d tree, O(Ns log Nd)."""
    src = _as_points("src_xyz", src_xyz)
    dst = _as_points("dst_xyz", dst_xyz)
    if src.shape[0] == 0:
        return np.empty(0, dtype=np.float64)
    if dst.shape[0] == 0:
        return np.full(src.shape[0], np.inf)
    dist, _ = cKDTree(dst).query(src, k=1)
    return np.asarray(dist, dtype=np.float64)


def bev_pixels(points_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BEV pixel of each (N, 3) point: (i (N,) int64, j (N,) int64, inside (N,) bool).

    Pixel (i, j) covers x in [0.2 i, 0.2 i + 0.2), y in [-25.6 + 0.2 j, -25.6 + 0.2 j + 0.2)
    (docs/contracts.md); i, j are only meaningful where `inside`.
    """
    return grid.bev_pixels(_as_points("points_xyz", points_xyz))


def on_bev_mask(points_xyz: np.ndarray, mask_bev: np.ndarray) -> np.ndarray:
    """(N,) bool: the point's BEV pixel is inside the grid and `mask_bev` (256, 256) is true there."""
    return grid.on_bev_mask(_as_points("points_xyz", points_xyz), mask_bev)


def accuracy(pred_xyz: np.ndarray, g_bev: np.ndarray) -> float:
    """acc: share of predictions on a traversable BEV column of G; NaN when there are none."""
    hit = on_bev_mask(pred_xyz, g_bev)
    return float(hit.mean()) if hit.size else math.nan


def cd_pt(pred_xyz: np.ndarray, g_xyz: np.ndarray) -> float:
    """cd_pt (m): mean distance prediction -> nearest G point; NaN without predictions, inf if G is empty."""
    d = nn_distances(pred_xyz, g_xyz)
    return float(d.mean()) if d.size else math.nan


def coverage_histogram(y_xyz: np.ndarray, pred_xyz: np.ndarray, edges_m: Sequence[float] = HIST_EDGES_M) -> np.ndarray:
    """Percent of targets Y per bin of the distance to the nearest prediction.

    Returns (len(edges_m) + 1,) float64: bins [0, e0), [e0, e1), ..., [e_last, inf] summing to 100;
    all NaN when Y is empty. With no predictions every target lands in the last bin.
    """
    edges = np.asarray(edges_m, dtype=np.float64)
    if edges.ndim != 1 or edges.size == 0 or np.any(np.diff(edges) <= 0) or edges[0] <= 0:
        raise ValueError(f"edges_m must be positive and strictly increasing, got {list(edges_m)}")
    return _histogram_pct(nn_distances(y_xyz, pred_xyz), edges)


def _histogram_pct(dist_m: np.ndarray, edges_m: np.ndarray) -> np.ndarray:
    if dist_m.size == 0:
        return np.full(edges_m.size + 1, math.nan)
    # searchsorted(side="right") puts d == edge into the next bin: half-open [lo, hi).
    counts = np.bincount(np.searchsorted(edges_m, dist_m, side="right"), minlength=edges_m.size + 1)
    return 100.0 * counts / dist_m.size


def chamfer(pred_xyz: np.ndarray, y_xyz: np.ndarray) -> float:
    """Symmetric chamfer distance (m, non-squared L2, paper Eq. 1) between P and Y.

    NaN when Y is empty (undefined), inf when only P is empty.
    """
    p = _as_points("pred_xyz", pred_xyz)
    y = _as_points("y_xyz", y_xyz)
    if y.shape[0] == 0:
        return math.nan
    if p.shape[0] == 0:
        return math.inf
    return float(nn_distances(p, y).mean() + nn_distances(y, p).mean())


def compute_metrics(
    pred_xyz: np.ndarray,
    g_xyz: np.ndarray,
    y_xyz: np.ndarray,
    g_bev: np.ndarray,
    observed_bev: np.ndarray | None = None,
) -> dict[str, float]:
    """All metrics of one scene (keys `METRIC_KEYS` + `COUNT_KEYS`), see the module docstring."""
    pred = _as_points("pred_xyz", pred_xyz)
    g = _as_points("g_xyz", g_xyz)
    y = _as_points("y_xyz", y_xyz)
    out: dict[str, float] = {"acc": accuracy(pred, g_bev), "cd_pt_m": cd_pt(pred, g)}
    if observed_bev is None:
        out["acc_obs"] = out["cd_pt_obs_m"] = math.nan
    else:
        seen = pred[on_bev_mask(pred, observed_bev)]
        out["acc_obs"], out["cd_pt_obs_m"] = accuracy(seen, g_bev), cd_pt(seen, g)
    # One tree query serves the histogram, the within-shares and the Y -> P half of the chamfer.
    d_y_to_p = nn_distances(y, pred)
    hist = _histogram_pct(d_y_to_p, np.asarray(HIST_EDGES_M))
    if d_y_to_p.size == 0:
        within = [math.nan] * len(WITHIN_M)
        out["cd_m"] = math.nan
    else:
        within = [100.0 * float(np.mean(d_y_to_p < r)) for r in WITHIN_M]
        out["cd_m"] = math.inf if pred.shape[0] == 0 else float(nn_distances(pred, y).mean() + d_y_to_p.mean())
    out.update({k: float(v) for k, v in zip(WITHIN_KEYS, within, strict=True)})
    out.update({k: float(v) for k, v in zip(HIST_KEYS, hist, strict=True)})
    out.update({"n_pred": float(pred.shape[0]), "n_target": float(y.shape[0]), "n_g": float(g.shape[0])})
    out["n_pred_obs"] = float(len(seen)) if observed_bev is not None else math.nan
    return out


def _field(sample: Any, name: str) -> Any:
    if isinstance(sample, Mapping):
        return sample[name]
    return getattr(sample, name)


def scene_metrics(pred_xyz: np.ndarray, sample: Any) -> dict[str, float]:
    """Metrics of (K, 3) predictions on one cache sample.

    `sample` is a `terrain.data.cache.TargetSample` or any object / mapping (e.g. an opened npz)
    with `g_xyz` (Ng, 3), `y_xyz` (Ny, 3) and `g_bev` (256, 256) bool, and optionally `observed_bev`.
    """
    if isinstance(sample, Mapping):
        observed = sample["observed_bev"] if "observed_bev" in sample else None
    else:
        observed = getattr(sample, "observed_bev", None)
    return compute_metrics(
        pred_xyz, _field(sample, "g_xyz"), _field(sample, "y_xyz"), _field(sample, "g_bev"), observed
    )


def aggregate(per_scene: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Means over scenes of every metric (NaN = undefined entries skipped, inf propagated).

    Also returns `n_scenes`, `n_scenes_empty_pred` (scenes whose acc/cd_pt were undefined),
    `n_scenes_empty_target` (scenes whose coverage/cd were undefined), the mean counts and the pooled
    observed-cell figures of `pooled_observed`.
    A metric undefined on every scene is NaN.
    """
    out: dict[str, float] = {"n_scenes": float(len(per_scene))}
    for key in (*METRIC_KEYS, *COUNT_KEYS):
        vals = np.array([float(m[key]) for m in per_scene if key in m], dtype=np.float64)
        vals = vals[~np.isnan(vals)]
        out[key] = float(vals.mean()) if vals.size else math.nan
    out["n_scenes_empty_pred"] = float(sum(1 for m in per_scene if float(m.get("n_pred", 1)) == 0))
    out["n_scenes_empty_target"] = float(sum(1 for m in per_scene if float(m.get("n_target", 1)) == 0))
    out.update(pooled_observed(per_scene))
    return out


def pooled_observed(per_scene: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """acc_obs and cd_pt_obs pooled over every judged prediction instead of averaged over scenes (each scene
    weighted by its `n_pred_obs`), and `n_scenes_unjudged`, the scenes with observed cells but no prediction on
    one. The scene mean skips such a scene, so removing a hard scene's last judged points raises it without any
    precision gained; the pooled figures do not move that way (docs/evaluation.md). NaN without observed cells."""
    judged = [m for m in per_scene if math.isfinite(float(m.get("n_pred_obs", math.nan)))]
    weights = np.array([float(m["n_pred_obs"]) for m in judged], dtype=np.float64)
    out = {"acc_obs_pooled": math.nan, "cd_pt_obs_pooled_m": math.nan,
           "n_scenes_unjudged": float((weights == 0).sum()) if judged else math.nan}
    if weights.sum() > 0:
        w = weights > 0
        for key, pooled in (("acc_obs", "acc_obs_pooled"), ("cd_pt_obs_m", "cd_pt_obs_pooled_m")):
            vals = np.array([float(m[key]) for m in judged], dtype=np.float64)[w]
            out[pooled] = float((vals * weights[w]).sum() / weights[w].sum())
    return out
