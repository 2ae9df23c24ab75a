"""How much the synthetic worlds look like the real frames: a few statistics of target caches.

Per cache (means over its frames, histograms pooled over all returns):
- returns per scan, and the share that is road (traversable labels), sidewalk (48) and
  vegetation/terrain (70, 71, 72);
- range histogram (horizontal distance to the sensor, 2 m bins to 80 m);
- height above local ground: z minus the lowest return of its 2 m x 2 m column, 0.1 m bins to 4 m
  (flat synthetic ground puts everything in walls or at 0; real curbs, slopes and cars fill the middle);
- road width: the median over 0.2 m rows (x in 5-30 m) of the road columns of G per row, in metres
  (side streets make single rows wide; the median is the through road), and the width across the road
  whatever its direction (`road_width_ridge_m`: curves and crossings are cut obliquely by rows); histograms;
- the height bands of all returns (< 0.1, 0.1-0.3, 0.3-1, > 1 m above local ground) and of the ground
  classes road, sidewalk and terrain alone (roughness, curbs and verges show up in their 0.1-0.3 m band);
- class shares (road, sidewalk, vegetation, trunk, terrain, building, car), the share within 20 m;
- remission histogram (0.02 bins) and the mean remission of road within 15 m and beyond 30 m;
- beam elevation histogram (0.1 deg bins, returns beyond 3.5 m: the sensor's beam table).
`terrain-data stats --cache A --cache B --out docs/figures/sim_vs_real.png` writes a JSON beside the figure.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from terrain.data import labels as L
from terrain.data.labels import DEFAULT_TRAVERSABLE, SIDEWALK, TERRAIN, TRUNK, VEGETATION, is_traversable

RANGE_EDGES_M = np.arange(0.0, 82.0, 2.0)
HEIGHT_EDGES_M = np.arange(0.0, 4.05, 0.1)
HEIGHT_BANDS_M = (0.0, 0.1, 0.3, 1.0, np.inf)
INTENSITY_EDGES = np.linspace(0.0, 1.0, 51)
ELEVATION_EDGES_DEG = np.arange(-26.0, 4.05, 0.1)
WIDTH_EDGES_M = np.arange(0.0, 30.5, 1.0)
COLUMN_M = 2.0
CLASS_SHARES = {
    "road": L.ROAD,
    "sidewalk": L.SIDEWALK,
    "vegetation": L.VEGETATION,
    "trunk": L.TRUNK,
    "terrain": L.TERRAIN,
    "building": L.BUILDING,
    "car": L.CAR,
}
BAND_CLASSES = {"road": (L.ROAD, L.PARKING, L.LANE_MARKING), "sidewalk": (L.SIDEWALK,), "terrain": (L.TERRAIN,)}


def height_above_ground(xyz: np.ndarray) -> np.ndarray:
    """(N,) z minus the lowest z of the point's 2 m BEV column (a label-free local ground)."""
    ij = np.floor(xyz[:, :2] / COLUMN_M).astype(np.int64)
    _, cell = np.unique(ij, axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    low = np.full(cell.max() + 1, np.inf)
    np.minimum.at(low, cell, xyz[:, 2])
    return xyz[:, 2] - low[cell]


def road_width_m(g_bev: np.ndarray) -> float:
    """Median road width (m) of the BEV rows at x in 5-30 m that hold road G; NaN without road there."""
    rows = np.asarray(g_bev, dtype=bool)[25:150].sum(axis=1)  # BEV rows are 0.2 m of x
    rows = rows[rows > 0]
    return float(np.median(rows) * 0.2) if rows.size else float("nan")


def _bands(h: np.ndarray) -> list[float]:
    """Shares of heights in HEIGHT_BANDS_M (< 0.1, 0.1-0.3, 0.3-1, > 1 m)."""
    counts = np.histogram(h, HEIGHT_BANDS_M)[0]
    return (counts / max(counts.sum(), 1)).tolist()


def road_width_ridge_m(g_bev: np.ndarray) -> float:
    """Median road width (m) measured across the road whatever its direction: twice the distance to the nearest
    non-road pixel on the ridge (local maxima) of the distance map, at x in 5-30 m. Rows cut a curve or a
    crossing road obliquely, so `road_width_m` overstates those; this one does not. G is closed first (two 3x3
    steps) so that the gaps of a real G aggregated from sparse returns do not shorten the distances."""
    from scipy import ndimage

    g = ndimage.binary_closing(np.asarray(g_bev, dtype=bool), structure=np.ones((3, 3), bool), iterations=2)
    d = ndimage.distance_transform_edt(g)
    ridge = g & (d >= ndimage.maximum_filter(d, size=3)) & (d >= 2.0)
    ridge[:25] = False
    ridge[150:] = False
    return float(np.median(2.0 * d[ridge] - 1.0) * 0.2) if ridge.any() else float("nan")


def cache_stats(cache_root: str | Path, limit: int | None = None, name: str | None = None) -> dict[str, Any]:
    from terrain.data.cache import TargetCache

    cache = TargetCache(cache_root)
    every = limit is None or limit >= len(cache)  # never count a frame twice
    idx = range(len(cache)) if every else np.unique(np.linspace(0, len(cache) - 1, limit).round().astype(int))
    rng_hist = np.zeros(len(RANGE_EDGES_M) - 1)
    h_hist = np.zeros(len(HEIGHT_EDGES_M) - 1)
    i_hist = np.zeros(len(INTENSITY_EDGES) - 1)
    e_hist = np.zeros(len(ELEVATION_EDGES_DEG) - 1)
    n, road, side, veg, width, width_ridge, near = [], [], [], [], [], [], []
    shares: dict[str, list[float]] = {k: [] for k in CLASS_SHARES}
    heights: list[np.ndarray] = []
    heights_by: dict[str, list[np.ndarray]] = {k: [] for k in BAND_CLASSES}
    road_rem_near, road_rem_far = [], []
    for i in idx:
        s = cache.load(int(i))
        xyz = np.asarray(s.scan_xyzi[:, :3], dtype=np.float64)
        rem = np.asarray(s.scan_xyzi[:, 3], dtype=np.float64)
        lab = np.asarray(s.scan_label)
        n.append(len(xyz))
        road.append(float(is_traversable(lab, DEFAULT_TRAVERSABLE).mean()))
        side.append(float((lab == SIDEWALK).mean()))
        veg.append(float(np.isin(lab, (VEGETATION, TRUNK, TERRAIN)).mean()))
        for k, c in CLASS_SHARES.items():
            shares[k].append(float((lab == c).mean()))
        r_xy = np.hypot(xyz[:, 0], xyz[:, 1])
        near.append(float((r_xy < 20.0).mean()))
        rng_hist += np.histogram(r_xy, RANGE_EDGES_M)[0]
        h = height_above_ground(xyz)
        h_hist += np.histogram(h, HEIGHT_EDGES_M)[0]
        heights.append(h)
        for k, cs in BAND_CLASSES.items():
            heights_by[k].append(h[np.isin(lab, cs)])
        i_hist += np.histogram(np.clip(rem, 0.0, 1.0), INTENSITY_EDGES)[0]
        r3 = np.linalg.norm(xyz, axis=1)
        far = r3 > 3.5
        e_hist += np.histogram(np.degrees(np.arcsin(xyz[far, 2] / r3[far])), ELEVATION_EDGES_DEG)[0]
        on_road = lab == L.ROAD
        road_rem_near.append(rem[on_road & (r_xy < 15.0)])
        road_rem_far.append(rem[on_road & (r_xy > 30.0)])
        width.append(road_width_m(s.g_bev))
        width_ridge.append(road_width_ridge_m(s.g_bev))
    w, wr = np.asarray(width), np.asarray(width_ridge)
    rem_near, rem_far = np.concatenate(road_rem_near), np.concatenate(road_rem_far)
    return {
        "cache": str(cache_root),
        "name": name or Path(cache_root).name,
        "source": cache.manifest.get("source"),
        "n_frames": len(n),
        "returns_per_scan": float(np.mean(n)),
        "road_share": float(np.mean(road)),
        "sidewalk_share": float(np.mean(side)),
        "vegetation_terrain_share": float(np.mean(veg)),
        "class_shares": {k: float(np.mean(v)) for k, v in shares.items()},
        "within_20m_share": float(np.mean(near)),
        "road_width_m": float(np.nanmedian(w)) if np.isfinite(w).any() else None,
        "road_width_ridge_m": float(np.nanmedian(wr)) if np.isfinite(wr).any() else None,
        "road_width_hist": np.histogram(w[np.isfinite(w)], WIDTH_EDGES_M)[0].tolist(),
        "road_width_ridge_hist": np.histogram(wr[np.isfinite(wr)], WIDTH_EDGES_M)[0].tolist(),
        "height_bands": _bands(np.concatenate(heights)),
        "height_bands_by_class": {k: _bands(np.concatenate(v)) for k, v in heights_by.items()},
        "road_remission_near": float(rem_near.mean()) if rem_near.size else None,
        "road_remission_far": float(rem_far.mean()) if rem_far.size else None,
        "range_hist": (rng_hist / max(rng_hist.sum(), 1)).tolist(),
        "height_hist": (h_hist / max(h_hist.sum(), 1)).tolist(),
        "intensity_hist": (i_hist / max(i_hist.sum(), 1)).tolist(),
        "elevation_hist": (e_hist / max(e_hist.sum(), 1)).tolist(),
        "range_edges_m": RANGE_EDGES_M.tolist(),
        "height_edges_m": HEIGHT_EDGES_M.tolist(),
        "height_bands_m": [0.0, 0.1, 0.3, 1.0, None],
        "intensity_edges": INTENSITY_EDGES.tolist(),
        "elevation_edges_deg": ELEVATION_EDGES_DEG.tolist(),
        "road_width_edges_m": WIDTH_EDGES_M.tolist(),
    }


def plot_stats(stats: list[dict[str, Any]], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(16, 8))
    (a, b, c), (d, e, f) = axes
    names = [f"{s.get('name') or Path(s['cache']).name} ({s['source']})" for s in stats]
    for s, label in zip(stats, names, strict=True):
        a.step(s["range_edges_m"][:-1], s["range_hist"], where="post", label=label)
        b.step(s["height_edges_m"][:-1], s["height_hist"], where="post", label=label)
        c.step(s["intensity_edges"][:-1], s["intensity_hist"], where="post", label=label)
        d.plot(s["elevation_edges_deg"][1:], np.cumsum(s["elevation_hist"]), label=label)  # real beams are smeared
        hist = np.asarray(s["road_width_ridge_hist"], dtype=float)
        e.step(s["road_width_edges_m"][:-1], hist / max(hist.sum(), 1), where="post", label=label)
    a.set(xlabel="horizontal range (m)", ylabel="share of returns", title="range")
    b.set(xlabel="height above the lowest return of its 2 m column (m)", title="height above local ground")
    b.set_yscale("log")
    c.set(xlabel="remission", title="intensity")
    d.set(xlabel="elevation (deg), returns beyond 3.5 m", ylabel="cumulative share", title="beam elevations")
    e.set(xlabel="road width (m) across the road (ridge of G's distance map, x 5-30 m)", ylabel="share of frames")
    e.set_title("road width")
    keys = list(stats[0]["class_shares"]) + ["road 0.1-0.3 m", "sidewalk 0.1-0.3 m", "terrain 0.1-0.3 m"]
    x = np.arange(len(keys))
    width = 0.8 / max(len(stats), 1)
    for k, (s, label) in enumerate(zip(stats, names, strict=True)):
        vals = list(s["class_shares"].values()) + [s["height_bands_by_class"][c][1] for c in BAND_CLASSES]
        f.bar(x + (k - (len(stats) - 1) / 2) * width, vals, width, label=label)
    f.set_xticks(x, keys, rotation=40, ha="right")
    f.set(ylabel="share", title="class shares; ground classes' share 0.1-0.3 m up")
    a.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_stats(
    caches: list[str], out_png: str | Path, limit: int | None = None, names: list[str] | None = None
) -> dict[str, Any]:
    if names is not None and len(names) != len(caches):
        raise ValueError(f"got {len(names)} names for {len(caches)} caches: give one --name per --cache, or none")
    stats = [cache_stats(c, limit, names[k] if names else None) for k, c in enumerate(caches)]
    png = plot_stats(stats, out_png)
    doc = {"figure": str(png), "caches": stats}
    Path(png).with_suffix(".json").write_text(json.dumps(doc, indent=1))
    return doc
