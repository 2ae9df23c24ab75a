"""Sim-versus-real statistics on hand-made samples with known answers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from terrain.data import stats
from terrain.data.cache import TargetSample, save_sample


def test_height_above_ground_is_relative_to_the_lowest_return_of_each_2m_column() -> None:
    xyz = np.array([[0.5, 0.5, -1.7], [1.5, 1.0, -0.7], [3.0, 0.5, 1.0], [3.5, 0.2, 0.0]])
    # columns: (0, 0) holds the first two (ground -1.7), (1, 0) the last two (ground 0.0)
    np.testing.assert_allclose(stats.height_above_ground(xyz), [0.0, 1.0, 1.0, 0.0])


def test_road_width_is_the_median_row_width_of_g() -> None:
    g = np.zeros((256, 256), bool)
    g[25:150, 100:130] = True  # 30 columns = 6 m wide through road at x 5-30 m
    g[60:70, 130:200] = True  # a side street on 10 rows does not move the median
    assert stats.road_width_m(g) == pytest.approx(6.0)
    assert np.isnan(stats.road_width_m(np.zeros((256, 256), bool)))


def test_cache_stats_and_figure(tmp_path: Path) -> None:
    xyz = np.array([[5.0, 0.0, -1.7], [5.1, 0.0, -1.7], [25.0, 3.0, -1.0], [45.0, 0.0, 0.3]], np.float32)
    scan = np.concatenate([xyz, np.zeros((4, 1), np.float32)], axis=1)
    labels = np.array([40, 40, 48, 70], np.uint16)
    g = np.zeros((256, 256), bool)
    g[25:150, 110:130] = True
    empty = np.zeros((0, 3), np.float32)
    s = TargetSample(scan, labels, xyz[:2], empty, empty, np.zeros((256, 256), np.int32), g, {"sequence": "00"})
    save_sample(tmp_path / "c" / "00" / "000000.npz", s)
    manifest = {"kind": "terrain-target-cache", "source": "real", "entries": [{"path": "00/000000.npz"}]}
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(manifest))
    doc = stats.write_stats([str(tmp_path / "c")], tmp_path / "fig.png")
    (c,) = doc["caches"]
    assert c["returns_per_scan"] == 4 and c["road_share"] == 0.5
    assert c["sidewalk_share"] == 0.25 and c["vegetation_terrain_share"] == 0.25
    assert c["road_width_m"] == pytest.approx(4.0)
    assert sum(c["range_hist"]) == pytest.approx(1.0) and c["range_hist"][2] == pytest.approx(0.5)  # 4-6 m bin
    assert (tmp_path / "fig.png").stat().st_size > 1000 and (tmp_path / "fig.json").is_file()
