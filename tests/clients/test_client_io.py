"""Reading scans: real KITTI .bin, .npy and .pcd round trips, and clear refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from terrain_client import InvalidInput, load_points, save_points

KITTI = Path("/work/shared/data/semantic-kitti-mini/sequences/00/velodyne/000000.bin")


@pytest.mark.skipif(not KITTI.is_file(), reason="shared SemanticKITTI frames not present")
def test_real_kitti_bin_loads_as_n_by_4_float32():
    pts = load_points(KITTI)
    assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 4
    assert pts.shape[0] * 16 == KITTI.stat().st_size
    assert 100_000 < pts.shape[0] < 140_000
    assert np.abs(pts[:, :3]).max() < 200.0  # metres, not garbage from a wrong dtype


@pytest.mark.parametrize("suffix", [".bin", ".npy", ".pcd"])
@pytest.mark.parametrize("n_fields", [3, 4])
def test_save_then_load_round_trips(tmp_path, suffix, n_fields):
    pts = np.random.default_rng(1).normal(size=(50, n_fields)).astype(np.float32)
    path = save_points(tmp_path / f"scan{suffix}", pts)
    if suffix == ".bin" and n_fields == 3:
        # a .bin is read as KITTI x,y,z,i rows; 50 x 3 floats (600 bytes) is not a whole number of those
        with pytest.raises(InvalidInput, match="600 bytes"):
            load_points(path)
        return
    np.testing.assert_array_equal(load_points(path), pts)


def test_arrays_are_converted_to_contiguous_float32():
    pts = load_points(np.arange(24, dtype=np.float64).reshape(4, 6)[:, :4])
    assert pts.dtype == np.float32 and pts.flags.c_contiguous and pts.shape == (4, 4)


def test_refusals_name_the_problem(tmp_path):
    with pytest.raises(InvalidInput, match="not found"):
        load_points(tmp_path / "missing.bin")
    (tmp_path / "odd.bin").write_bytes(b"\0" * 20)
    with pytest.raises(InvalidInput, match="20 bytes is not a whole number of KITTI rows"):
        load_points(tmp_path / "odd.bin")
    (tmp_path / "scan.txt").write_text("1 2 3")
    with pytest.raises(InvalidInput, match="unknown scan format '.txt'"):
        load_points(tmp_path / "scan.txt")
    np.save(tmp_path / "flat.npy", np.zeros(9))
    with pytest.raises(InvalidInput, match=r"got shape \(9,\)"):
        load_points(tmp_path / "flat.npy")
