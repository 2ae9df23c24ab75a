"""Road hidden on purpose: occluder shadows, range truncation, branch removal, real training pairs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from terrain.data import occlusion
from terrain.data.labels import CAR, ROAD
from terrain.data.occlusion import Box

# A car-sized box 8-12 m ahead, 2 m wide, 2 m tall, standing on z = -2 (the sensor is at the origin).
CAR_AHEAD = Box(cx_m=10.0, cy_m=0.0, z0_m=-2.0, length_m=4.0, width_m=2.0, height_m=2.0, yaw_rad=0.0, label=CAR)


def _scan(points_xyz: list[tuple[float, float, float]]) -> np.ndarray:
    xyz = np.asarray(points_xyz, dtype=np.float32)
    return np.concatenate([xyz, np.full((len(xyz), 1), 0.7, np.float32)], axis=1)


def test_a_point_behind_an_occluder_is_replaced_by_the_occluder_surface() -> None:
    scan = _scan(
        [
            (20.0, 0.0, -1.0),  # behind the box on its own ray: hidden
            (5.0, 0.0, -1.0),  # in front of it: kept
            (20.0, 5.0, -1.0),  # beside it (azimuth 14 deg, the box spans +-7 deg at 8 m): kept
            (20.0, 0.0, 3.0),  # same azimuth, ray passes above the box top (z = 0 at 8-12 m): kept
            (10.0, 0.0, -1.0),  # inside the box: the ray enters the front face first: hidden
        ]
    )
    labels = np.full(len(scan), ROAD, np.uint16)
    out, lab, hidden = occlusion.apply_occluders(scan, labels, [CAR_AHEAD])
    assert hidden.tolist() == [True, False, False, False, True]
    assert out.shape == scan.shape  # a blocked ray still returns, from the box
    # the ray to (20, 0, -1) enters the front face x = 8 at t = 0.4: (8, 0, -0.4)
    np.testing.assert_allclose(out[0, :3], [8.0, 0.0, -0.4], atol=1e-5)
    np.testing.assert_allclose(out[4, :3], [8.0, 0.0, -0.8], atol=1e-5)
    assert lab.tolist() == [CAR, ROAD, ROAD, ROAD, CAR]
    np.testing.assert_array_equal(out[[1, 2, 3]], scan[[1, 2, 3]])  # untouched rows are bit-identical


def test_a_yawed_box_shadows_along_its_own_axes() -> None:
    # a 10 m x 0.3 m wall rotated 90 deg: it runs along y at x = 10, hiding the whole strip |y| < 5 behind it
    wall = replace(CAR_AHEAD, length_m=10.0, width_m=0.3, height_m=3.0, yaw_rad=np.pi / 2)
    scan = _scan([(20.0, 8.0, -1.0), (20.0, -8.0, -1.0), (20.0, 12.0, -1.0), (9.0, 3.0, -1.0)])
    _, _, hidden = occlusion.apply_occluders(scan, np.zeros(4, np.uint16), [wall])
    assert hidden.tolist() == [True, True, False, False]


def test_the_nearest_of_two_occluders_wins() -> None:
    far = replace(CAR_AHEAD, cx_m=16.0, label=ROAD + 1)
    out, lab, _ = occlusion.apply_occluders(_scan([(30.0, 0.0, -1.5)]), np.zeros(1, np.uint16), [far, CAR_AHEAD])
    assert lab[0] == CAR and out[0, 0] == pytest.approx(8.0, abs=1e-5)


def test_range_truncation_keeps_what_the_sensor_still_reaches() -> None:
    scan = _scan([(10.0, 0.0, 0.0), (0.0, -19.9, 5.0), (14.2, 14.2, 0.0), (30.0, 0.0, -1.0)])
    assert occlusion.truncate_range(scan, 20.0).tolist() == [True, True, False, False]


def test_branch_removal_drops_a_sector_beyond_a_distance_only() -> None:
    # a side road to the left (azimuth +90 deg), hidden from 10 m on, +-10 deg wide
    scan = _scan([(0.0, 15.0, -1.0), (0.0, 5.0, -1.0), (15.0, 0.0, -1.0), (3.0, 15.0, 2.0), (-1.0, 30.0, 0.0)])
    keep = occlusion.remove_branch(scan, np.pi / 2, np.deg2rad(10.0), 10.0)
    # (3, 15) is at 78.7 deg: outside the +-10 deg sector; (-1, 30) at 91.9 deg: inside
    assert keep.tolist() == [False, True, True, True, False]
    # the sector wraps around +-180 deg
    back = _scan([(-20.0, 0.5, 0.0), (-20.0, -0.5, 0.0)])
    assert not occlusion.remove_branch(back, np.pi, np.deg2rad(5.0), 10.0).any()


def test_random_occluders_stand_on_the_road_at_the_asked_ranges() -> None:
    rng = np.random.default_rng(0)
    x, y = np.meshgrid(np.arange(0, 50, 0.5), np.arange(-4, 4, 0.5), indexing="ij")
    road = _scan(list(zip(x.ravel(), y.ravel(), np.full(x.size, -1.7), strict=True)))
    boxes = occlusion.random_occluders(rng, road, np.ones(len(road), bool), 40)
    assert len(boxes) >= 30
    for b in boxes:
        assert b.z0_m == pytest.approx(-1.75)
        assert 3.0 <= np.hypot(b.cx_m, b.cy_m) <= 45.0
        assert abs(np.sin(b.yaw_rad)) < 0.5  # aligned with the road along x


@pytest.fixture(scope="module")
def real_seq(real_root: Path):
    from terrain.data.kitti import SemanticKittiDataset

    return SemanticKittiDataset(real_root).sequence("03")


def test_real_pair_hidden_road_becomes_target(real_seq) -> None:
    from terrain.data.cache import make_sample
    from terrain.data.real_pairs import PairConfig, make_pair
    from terrain.data.targets import TargetConfig

    tc = TargetConfig(max_later_frames=None)
    seg, cache = tc.make_segmenter(), {}
    plain = make_sample(real_seq, 2, tc, seg, "real", cache)
    only_cars = PairConfig(max_yaw_deg=0.0, p_occluders=1.0, n_occluders=(3, 3), p_truncate=0.0, p_branch=0.0)
    pair = make_pair(real_seq, 2, 0, only_cars, tc, seg, cache)
    # no rotation and the same frames: the same complete road G
    np.testing.assert_array_equal(pair.g_xyz, plain.g_xyz)
    assert len(pair.meta["hidden"]["occluders"]) == 3
    # the occluders hid visible road, which is now target Y: more targets than the plain frame
    assert pair.meta["n_x"] < plain.meta["n_x"] and pair.meta["n_y"] > plain.meta["n_y"]
    hidden_road = plain.x_xyz[cKDTree(pair.x_xyz).query(plain.x_xyz)[0] > 1.5]
    assert len(hidden_road) > 50
    d_to_y, _ = cKDTree(pair.y_xyz).query(hidden_road)
    assert np.median(d_to_y) < 0.3  # the hidden road's voxels are targets
    # every target keeps the d_y buffer from what is still visible
    assert cKDTree(pair.x_xyz).query(pair.y_xyz)[0].min() >= tc.d_y_m
    assert pair.observed_bev is not None and pair.observed_bev.any()


def test_real_pairs_are_reproducible_and_vary_by_variant(real_seq) -> None:
    from terrain.data.real_pairs import PairConfig, make_pair
    from terrain.data.targets import TargetConfig

    tc = TargetConfig(max_later_frames=3)
    seg = tc.make_segmenter()
    a = make_pair(real_seq, 1, 4, PairConfig(), tc, seg)
    b = make_pair(real_seq, 1, 4, PairConfig(), tc, seg)
    c = make_pair(real_seq, 1, 5, PairConfig(), tc, seg)
    np.testing.assert_array_equal(a.scan_xyzi, b.scan_xyzi)
    np.testing.assert_array_equal(a.y_xyz, b.y_xyz)
    assert a.meta == b.meta and a.meta["yaw_rad"] != c.meta["yaw_rad"]
    assert a.scan_label.shape == (a.scan_xyzi.shape[0],)


def test_pairs_cache_is_a_target_cache_filtered_by_sequence(real_root: Path, tmp_path: Path) -> None:
    from terrain.data.cache import TargetCache
    from terrain.data.real_pairs import PairConfig, build_pairs_cache
    from terrain.data.targets import TargetConfig

    m = build_pairs_cache(
        real_root, tmp_path / "pairs", PairConfig(variants=2), TargetConfig(max_later_frames=2), ["05"], progress=False
    )
    assert m["complete"] and m["n_entries"] == 20 and m["source"] == "real-pairs"
    cache = TargetCache(tmp_path / "pairs")
    assert {e["sequence"] for e in cache.entries} == {"05"}
    assert cache.entries[1]["path"] == "05/000000_1.npz"
    s = cache.load(3)
    assert s.meta["frame"] == 1 and s.meta["variant"] == 1 and s.observed_bev is not None
    # resuming writes nothing new and gives the same manifest
    again = build_pairs_cache(
        real_root, tmp_path / "pairs", PairConfig(variants=2), TargetConfig(max_later_frames=2), ["05"], progress=False
    )
    assert again["entries"] == m["entries"]
