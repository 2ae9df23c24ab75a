"""Tiny hand-made target caches in the contract's format, for training/export tests (no real data)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from terrain.data.cache import TargetSample, save_sample


def fake_sample(rng: np.random.Generator, frame: int, with_targets: bool = True) -> TargetSample:
    """A straight road along x (|y| < 4 m): seen up to x = 15 m, hidden road Y beyond 20 m."""
    n_road, n_wall = 3000, 1500
    road = np.stack([rng.uniform(1, 15, n_road), rng.uniform(-4, 4, n_road), np.full(n_road, -1.7)], 1)
    wall = np.stack([rng.uniform(1, 40, n_wall), rng.choice([-7.0, 7.0], n_wall), rng.uniform(-1.7, 1.0, n_wall)], 1)
    scan = np.concatenate([road, wall]).astype(np.float32)
    scan_xyzi = np.concatenate([scan, rng.uniform(0, 1, (len(scan), 1)).astype(np.float32)], 1)
    labels = np.concatenate([np.full(n_road, 40), np.full(n_wall, 50)]).astype(np.uint16)
    gx, gy = np.meshgrid(np.arange(0.1, 40, 0.4), np.arange(-3.9, 4, 0.4), indexing="ij")
    g = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -1.7)], 1).astype(np.float32)
    y = g[g[:, 0] > 20] if with_targets else np.zeros((0, 3), np.float32)
    mask = np.zeros((256, 256), np.int32)
    g_bev = np.zeros((256, 256), bool)
    g_bev[0:200, 108:148] = True  # x < 40 m, |y| < 4 m
    if with_targets:
        mask[100:200, 108:148] = 1
    meta = {"sequence": "00", "frame": frame, "source": "synthetic", "n_y": int(len(y))}
    return TargetSample(scan_xyzi, labels, road.astype(np.float32), g, y, mask, g_bev, meta)


def write_fake_cache(root: Path, n_frames: int = 4, seed: int = 0, empty_every: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    entries = []
    for f in range(n_frames):
        s = fake_sample(rng, f, with_targets=not (empty_every and f % empty_every == empty_every - 1))
        rel = f"00/{f:06d}.npz"
        save_sample(root / rel, s)
        entries.append({"path": rel, "sequence": "00", "frame": f, "source": "synthetic"})
    manifest = {
        "kind": "terrain-target-cache",
        "format_version": 1,
        "complete": True,
        "params": {},
        "created_utc": "2026-01-01T00:00:00Z",
        "n_entries": len(entries),
        "entries": entries,
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root
