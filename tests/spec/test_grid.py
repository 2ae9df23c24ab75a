"""The one scene-completion grid: hand-written boundary cases, and every module reading the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from terrain_spec import grid


def test_bev_pixels_at_the_volume_edges() -> None:
    pts = np.array(
        [
            [0.0, -25.6, 0.0],  # the first pixel's corner: inside, (0, 0)
            [51.19, 25.59, 0.0],  # just inside the far corner: (255, 255)
            [51.2, 0.0, 0.0],  # x = 51.2 is outside (half-open)
            [10.0, 25.6, 0.0],  # y = +25.6 is outside
            [-0.01, 0.0, 0.0],  # behind the sensor
            [0.2, -25.4, 0.0],  # exactly on pixel edges: (1, 1)
        ]
    )
    i, j, inside = grid.bev_pixels(pts)
    assert inside.tolist() == [True, True, False, False, False, True]
    assert (i[0], j[0]) == (0, 0) and (i[1], j[1]) == (255, 255) and (i[5], j[5]) == (1, 1)
    assert ((i >= 0) & (i < 256) & (j >= 0) & (j < 256)).all()  # clipped: safe to index an image
    img = grid.rasterize(pts)
    assert img.sum() == 3 and img[0, 0] and img[255, 255] and img[1, 1]


def test_inside_volume_is_half_open_in_z_too() -> None:
    pts = np.array([[1.0, 0.0, -2.0], [1.0, 0.0, 4.39], [1.0, 0.0, 4.4], [1.0, 0.0, -2.01]], np.float32)
    assert grid.inside_volume(pts).tolist() == [True, True, False, False]


def test_every_module_reads_the_one_grid() -> None:
    from terrain.data import bev, voxels
    from terrain.model import loss, metrics
    from terrain.train import dataset
    from terrain_spec import PreprocessSpec

    assert voxels.GRID_SHAPE == grid.GRID_SHAPE and voxels.VOXEL_SIZE_M == grid.VOXEL_M
    assert voxels.GRID_MIN_M == grid.VOLUME_MIN_M and voxels.GRID_MAX_M == grid.VOLUME_MAX_M
    assert PreprocessSpec().roi_min_m == grid.VOLUME_MIN_M and PreprocessSpec().roi_max_m == grid.VOLUME_MAX_M
    assert bev.bev_pixels is grid.bev_pixels and bev.rasterize is grid.rasterize
    assert metrics.BEV_SHAPE == loss.BEV_SHAPE == (dataset.BEV, dataset.BEV) == grid.BEV_SHAPE
    assert grid.describe() == {
        "shape": [256, 256, 32],
        "voxel_m": 0.2,
        "min_m": [0.0, -25.6, -2.0],
        "max_m": [51.2, 25.6, 4.4],
    }


def test_preprocess_keeps_exactly_the_points_inside_the_hand_written_roi() -> None:
    from terrain_spec import PreprocessSpec, preprocess

    rng = np.random.default_rng(0)
    inner = np.column_stack([rng.uniform(1, 50, 400), rng.uniform(-25, 25, 400), rng.uniform(-1.9, 4.3, 400)])
    edges = np.array(
        [
            [51.19, 0.0, 0.0],  # in
            [51.2, 0.0, 0.0],  # out: x is half-open at 51.2 m
            [10.0, -25.6, 0.0],  # in: y's lower bound is closed
            [10.0, 25.6, 0.0],  # out
            [10.0, 0.0, -2.0],  # in
            [10.0, 0.0, 4.39],  # in
            [10.0, 0.0, 4.4],  # out: the top of the volume is 4.4 m, not more
            [10.0, 0.0, 6.0],  # out (a crop to 6.4 m would keep it)
            [-0.01, 0.0, 0.0],  # out: behind the sensor
        ]
    )
    scan = np.concatenate([inner, edges]).astype(np.float32)
    out = preprocess(scan, PreprocessSpec(n_points=256))
    assert out.n_in_roi == 400 + 4


def test_bev_pixels_refuses_points_without_x_and_y_and_takes_xy_or_xyz() -> None:
    for bad in (np.zeros((4, 1)), np.zeros(6)):
        with pytest.raises(ValueError, match=r"expected \(N, 2\) or \(N, 3\) points, got shape"):
            grid.bev_pixels(bad)
    xy = np.array([[0.3, -25.5], [51.1, 25.5]])
    i, j, inside = grid.bev_pixels(xy)  # (N, 2) is enough: z plays no part in the BEV grid
    assert i.tolist() == [1, 255] and j.tolist() == [0, 255] and inside.all()


def test_bev_pixels_bins_a_float32_point_by_its_value_like_its_float64_copy() -> None:
    # float32(1.4) is 1.39999998 (pixel 6, [1.2, 1.4)); float32 arithmetic would round its quotient up to 7
    pts = np.array([[1.4, -24.6], [3.6, 0.0], [20.0, 10.0]], np.float32)
    i32, j32, _ = grid.bev_pixels(pts)
    i64, j64, _ = grid.bev_pixels(pts.astype(np.float64))
    assert i32.tolist() == i64.tolist() == [6, 17, 100]
    assert j32.tolist() == j64.tolist() == [4, 128, 178]


def test_bev_pixels_clip_points_off_the_grid_to_its_border_pixels() -> None:
    i, j, inside = grid.bev_pixels(np.array([[-3.0, -30.0], [60.0, 30.0]]))
    assert i.tolist() == [0, 255] and j.tolist() == [0, 255] and not inside.any()


def test_rasterize_is_a_boolean_image() -> None:
    img = grid.rasterize(np.array([[0.1, -25.5, 0.0], [0.15, -25.45, 0.0]]))
    assert img.dtype == np.bool_ and img.shape == (256, 256) and img.sum() == 1 and img[0, 0]


def test_inside_volume_takes_scan_rows_and_agrees_with_the_float32_roi_crop() -> None:
    from terrain_spec import PreprocessSpec
    from terrain_spec.preprocess import crop_roi

    # (N, 4) scan rows (x, y, z, remission): only x, y, z decide. float32(-25.6) lies 4e-7 below -25.6 but
    # is the lower edge as written; the crop compares in float32 and keeps it, and so must inside_volume.
    rows = np.array(
        [[10.0, -25.6, 0.0, 0.9], [0.0, 0.0, -2.0, 0.1], [51.2, 0.0, 0.0, 0.5], [1.0, 25.6, 0.0, 0.2]], np.float32
    )
    assert grid.inside_volume(rows).tolist() == [True, True, False, False]
    kept = crop_roi(rows[:, :3], PreprocessSpec())
    np.testing.assert_array_equal(kept, rows[grid.inside_volume(rows), :3])
