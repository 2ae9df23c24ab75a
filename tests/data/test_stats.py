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


def test_ridge_road_width_is_measured_across_the_road_whatever_its_direction() -> None:
    ii, jj = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    straight = (jj >= 100) & (jj < 130)  # 30 columns = 6 m along x
    assert stats.road_width_ridge_m(straight) == pytest.approx(6.0, abs=0.2)
    diagonal = np.abs((ii - jj) / np.sqrt(2.0)) < 15  # 6 m wide at 45 deg: rows cut it 8.5 m wide
    assert stats.road_width_m(diagonal) == pytest.approx(8.5, abs=0.3)
    assert stats.road_width_ridge_m(diagonal) == pytest.approx(6.0, abs=0.3)
    holey = straight.copy()
    holey[::4, 104:126:5] = False  # the sparse gaps of a real G
    assert stats.road_width_ridge_m(holey) == pytest.approx(6.0, abs=0.2)
    assert np.isnan(stats.road_width_ridge_m(np.zeros((256, 256), bool)))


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


def _one_sample_cache(root: Path, scan: np.ndarray, labels: np.ndarray, g: np.ndarray) -> Path:
    empty = np.zeros((0, 3), np.float32)
    s = TargetSample(scan, labels, empty, empty, empty, np.zeros((256, 256), np.int32), g, {"sequence": "00"})
    save_sample(root / "00" / "000000.npz", s)
    manifest = {"kind": "terrain-target-cache", "source": "synthetic", "entries": [{"path": "00/000000.npz"}]}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def test_height_bands_class_shares_remission_and_elevations(tmp_path: Path) -> None:
    # one 2 m column at x 4-6 m: road at -1.7 m, a sidewalk one 0.12 m curb up, terrain 0.5 m up, a car 1.5 m up;
    # a road return beyond 30 m; remission chosen per return
    xyz = np.array(
        [[4.5, 0.5, -1.7], [4.6, 0.6, -1.58], [5.0, 0.5, -1.2], [5.5, 0.5, -0.2], [31.0, 0.0, -1.7]], np.float32
    )
    rem = np.array([0.3, 0.25, 0.4, 0.0, 0.05], np.float32)
    labels = np.array([40, 48, 72, 10, 40], np.uint16)
    g = np.zeros((256, 256), bool)
    g[25:150, 110:140] = True
    root = _one_sample_cache(tmp_path / "c", np.concatenate([xyz, rem[:, None]], axis=1), labels, g)
    doc = stats.write_stats([str(root)], tmp_path / "fig.png", names=["hand-made"])
    (c,) = doc["caches"]
    assert c["name"] == "hand-made"
    np.testing.assert_allclose(c["height_bands"], [0.4, 0.2, 0.2, 0.2])  # 0, 0.12, 0.5, 1.5 and 0 (alone)
    assert c["height_bands_by_class"]["sidewalk"] == [0.0, 1.0, 0.0, 0.0]
    assert c["height_bands_by_class"]["road"] == [1.0, 0.0, 0.0, 0.0]
    assert c["height_bands_by_class"]["terrain"] == [0.0, 0.0, 1.0, 0.0]
    assert c["class_shares"]["car"] == pytest.approx(0.2) and c["class_shares"]["terrain"] == pytest.approx(0.2)
    assert c["within_20m_share"] == pytest.approx(0.8)
    assert c["road_remission_near"] == pytest.approx(0.3) and c["road_remission_far"] == pytest.approx(0.05)
    assert c["road_width_hist"][6] == 1 and sum(c["road_width_hist"]) == 1  # one frame, 6 m wide
    assert c["road_width_ridge_m"] == pytest.approx(6.0, abs=0.2) and sum(c["road_width_ridge_hist"]) == 1
    assert stats.cache_stats(root, limit=10)["n_frames"] == 1  # a frame is never counted twice
    assert sum(c["intensity_hist"]) == pytest.approx(1.0) and c["intensity_hist"][0] == pytest.approx(0.2)
    el = np.asarray(c["elevation_edges_deg"])
    k = int(np.searchsorted(el, np.degrees(np.arcsin(-1.7 / np.linalg.norm(xyz[4])))) - 1)
    assert c["elevation_hist"][k] == pytest.approx(0.2)  # the far road return's beam
    with pytest.raises(ValueError, match="one --name per --cache"):
        stats.write_stats([str(root)], tmp_path / "fig.png", names=["a", "b"])
