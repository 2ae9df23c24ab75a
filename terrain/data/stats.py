"""How much the synthetic worlds look like the real frames: a few statistics of target caches.

Per cache (means over its frames, histograms pooled over all returns):
- returns per scan, and the share that is road (traversable labels), sidewalk (48) and
  vegetation/terrain (70, 71, 72);
- range histogram (horizontal distance to the sensor, 2 m bins to 80 m);
- height above local ground: z minus the lowest return of its 2 m x 2 m column, 0.1 m bins to 4 m
  (flat synthetic ground puts everything in walls or at 0; real curbs, slopes and cars fill the middle);
- road width: the median over 0.2 m rows (x in 5-30 m) of the road columns of G per row, in metres
  (side streets make single rows wide; the median is the through road).
`terrain-data stats --cache A --cache B --out docs/figures/sim_vs_real.png` writes a JSON beside the figure.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from terrain.data.labels import DEFAULT_TRAVERSABLE, SIDEWALK, TERRAIN, TRUNK, VEGETATION, is_traversable

RANGE_EDGES_M = np.arange(0.0, 82.0, 2.0)
HEIGHT_EDGES_M = np.arange(0.0, 4.05, 0.1)
COLUMN_M = 2.0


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


def cache_stats(cache_root: str | Path, limit: int | None = None) -> dict[str, Any]:
    from terrain.data.cache import TargetCache

    cache = TargetCache(cache_root)
    idx = range(len(cache)) if limit is None else np.linspace(0, len(cache) - 1, limit).round().astype(int)
    rng_hist = np.zeros(len(RANGE_EDGES_M) - 1)
    h_hist = np.zeros(len(HEIGHT_EDGES_M) - 1)
    n, road, side, veg, width = [], [], [], [], []
    for i in idx:
        s = cache.load(int(i))
        xyz = np.asarray(s.scan_xyzi[:, :3], dtype=np.float64)
        lab = np.asarray(s.scan_label)
        n.append(len(xyz))
        road.append(float(is_traversable(lab, DEFAULT_TRAVERSABLE).mean()))
        side.append(float((lab == SIDEWALK).mean()))
        veg.append(float(np.isin(lab, (VEGETATION, TRUNK, TERRAIN)).mean()))
        rng_hist += np.histogram(np.hypot(xyz[:, 0], xyz[:, 1]), RANGE_EDGES_M)[0]
        h_hist += np.histogram(height_above_ground(xyz), HEIGHT_EDGES_M)[0]
        width.append(road_width_m(s.g_bev))
    w = np.asarray(width)
    return {
        "cache": str(cache_root),
        "source": cache.manifest.get("source"),
        "n_frames": len(n),
        "returns_per_scan": float(np.mean(n)),
        "road_share": float(np.mean(road)),
        "sidewalk_share": float(np.mean(side)),
        "vegetation_terrain_share": float(np.mean(veg)),
        "road_width_m": float(np.nanmedian(w)) if np.isfinite(w).any() else None,
        "range_hist": (rng_hist / max(rng_hist.sum(), 1)).tolist(),
        "height_hist": (h_hist / max(h_hist.sum(), 1)).tolist(),
        "range_edges_m": RANGE_EDGES_M.tolist(),
        "height_edges_m": HEIGHT_EDGES_M.tolist(),
    }


def plot_stats(stats: list[dict[str, Any]], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4))
    for s in stats:
        label = f"{Path(s['cache']).name} ({s['source']})"
        a.step(s["range_edges_m"][:-1], s["range_hist"], where="post", label=label)
        b.step(s["height_edges_m"][:-1], s["height_hist"], where="post", label=label)
    a.set(xlabel="horizontal range (m)", ylabel="share of returns", title="range")
    b.set(xlabel="height above the lowest return of its 2 m column (m)", title="height above local ground")
    b.set_yscale("log")
    a.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_stats(caches: list[str], out_png: str | Path, limit: int | None = None) -> dict[str, Any]:
    stats = [cache_stats(c, limit) for c in caches]
    png = plot_stats(stats, out_png)
    doc = {"figure": str(png), "caches": stats}
    Path(png).with_suffix(".json").write_text(json.dumps(doc, indent=1))
    return doc
