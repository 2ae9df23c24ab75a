import importlib
from pathlib import Path

import numpy as np
import pytest

from terrain_spec import PreprocessError, PreprocessSpec, preprocess
from terrain_spec.preprocess import crop_roi, fps_indices, intensity_informative, naive_fps

VOLUME_MIN, VOLUME_MAX = PreprocessSpec().roi_min_m, PreprocessSpec().roi_max_m

SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
REAL_SCAN = SHARED_DATA / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"


def _scan(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-10, 60, n), rng.uniform(-30, 30, n), rng.uniform(-3, 5, n)]).astype(np.float32)


def test_output_shape_inside_roi_and_deterministic():
    spec = PreprocessSpec(n_points=512, min_points=64)
    pts = _scan(20000)
    a, b = preprocess(pts, spec), preprocess(pts.copy(), spec)
    assert a.points_xyz.shape == (512, 3) and a.points_xyz.dtype == np.float32
    assert np.array_equal(a.points_xyz, b.points_xyz)
    assert len(crop_roi(a.points_xyz, spec)) == 512


def test_fast_fps_covers_like_reference():
    """Bucket FPS is approximate; its coverage radius must be close to the exact greedy FPS."""
    spec = PreprocessSpec(n_points=256, min_points=16)
    pts = crop_roi(_scan(5000, 1), spec)

    def coverage(idx: np.ndarray) -> float:
        d = np.linalg.norm(pts[:, None, :] - pts[idx][None, :, :], axis=2).min(axis=1)
        return float(d.max())

    fast, ref = coverage(fps_indices(pts, 256, spec)), coverage(naive_fps(pts, 256))
    assert fast <= 1.25 * ref, (fast, ref)


def test_nonfinite_rows_dropped_and_counted():
    spec = PreprocessSpec(n_points=128, min_points=16)
    pts = _scan(5000)
    pts[:10, 0] = np.nan
    pts[10:15, 2] = np.inf
    out = preprocess(pts, spec)
    assert out.n_nonfinite == 15 and np.isfinite(out.points_xyz).all()


def test_too_few_points_is_a_clear_error():
    spec = PreprocessSpec(n_points=128, min_points=100)
    with pytest.raises(PreprocessError, match="at least 100"):
        preprocess(_scan(50), spec)


def test_few_points_padded_by_repetition():
    spec = PreprocessSpec(n_points=128, min_points=10)
    pts = np.array([[5.0, 0.0, 0.0], [6.0, 1.0, 0.0], [7.0, -1.0, 0.5]] * 5, dtype=np.float32)
    out = preprocess(pts, spec)
    assert out.points_xyz.shape == (128, 3)
    assert {tuple(p) for p in out.points_xyz} == {tuple(p) for p in pts}


def test_spec_round_trips_through_dict():
    spec = PreprocessSpec(n_points=1024, roi_min_m=(1.0, -2.0, -3.0))
    assert PreprocessSpec.from_dict(spec.to_dict()) == spec


def test_count_nonfinite_looks_at_every_coordinate():
    from terrain_spec.preprocess import count_nonfinite

    rows = np.array([[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf], [1, 2, 3], [np.nan, np.nan, np.nan]], np.float32)
    assert count_nonfinite(rows) == 4
    assert count_nonfinite(rows[3:4]) == 0


def test_naive_fps_on_a_hand_worked_line():
    from terrain_spec.preprocess import naive_fps

    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [10, 0, 0], [6, 0, 0]], np.float32)
    # from 0: the farthest is 10; then 6 (4 m from 10); then 2 and 1 m are 2 m and 1 m from the chosen set
    assert naive_fps(line, 5).tolist() == [0, 3, 4, 2, 1]
    assert naive_fps(line, 3, start_idx=3).tolist() == [3, 0, 4]


def test_preprocess_refuses_arrays_without_three_coordinates():
    for bad in (np.zeros((10, 2), np.float32), np.zeros(30, np.float32)):
        with pytest.raises(PreprocessError, match=r"expected an \(N, 3\) or \(N, 4\) point array, got shape"):
            preprocess(bad, PreprocessSpec(n_points=8, min_points=1))


def test_float64_scans_give_the_same_float32_input_as_float32_scans():
    rng = np.random.default_rng(3)
    scan = np.column_stack(
        [rng.uniform(1, 50, 500), rng.uniform(-25, 25, 500), rng.uniform(-1.9, 2, 500), rng.uniform(0, 1, 500)]
    )
    spec = PreprocessSpec(n_points=64, min_points=8)
    a, b = preprocess(scan.astype(np.float32), spec), preprocess(scan, spec)
    assert b.points_xyz.dtype == np.float32 and b.points_xyz.shape == (64, 3)
    np.testing.assert_array_equal(a.points_xyz, b.points_xyz)


def test_exactly_min_points_in_the_roi_is_enough():
    pts = np.column_stack([np.arange(1, 9, dtype=np.float32), np.zeros(8), np.full(8, -1.5)]).astype(np.float32)
    out = preprocess(pts, PreprocessSpec(n_points=16, min_points=8))
    assert out.n_in_roi == 8 and out.points_xyz.shape == (16, 3)
    with pytest.raises(PreprocessError, match="the model needs at least 9"):
        preprocess(pts, PreprocessSpec(n_points=16, min_points=9))


def test_spec_checks_name_what_is_wrong():
    with pytest.raises(ValueError, match=r"^sampler must be one of "):
        PreprocessSpec(sampler="random")
    with pytest.raises(ValueError, match=r"^need 1 <= min_points <= n_points, got 0, 8$"):
        PreprocessSpec(n_points=8, min_points=0)
    assert PreprocessSpec(n_points=8, min_points=1).min_points == 1  # one point is enough to pad from
    with pytest.raises(ValueError, match=r"^empty ROI: min "):
        PreprocessSpec(roi_min_m=(0.0, 0.0, 1.0), roi_max_m=(10.0, 10.0, 1.0))  # a zero-height box
    msg = (
        r"^roi_min_m and roi_max_m must each be 3 values \(x, y, z in metres\), "
        r"got \[0.0, -5.0\] and \[10.0, 5.0, 1.0\]$"
    )
    with pytest.raises(ValueError, match=msg):
        PreprocessSpec.from_dict({"roi_min_m": [0, -5], "roi_max_m": [10, 5, 1]})
    with pytest.raises(ValueError, match=r"got \[0.0, -5.0, -2.0\] and \[10.0, 5.0, 1.0, 9.0\]$"):
        PreprocessSpec(roi_min_m=(0.0, -5.0, -2.0), roi_max_m=(10.0, 5.0, 1.0, 9.0))


def test_spec_from_json_lists_gives_tuples_and_ignores_unknown_keys():
    spec = PreprocessSpec.from_dict(
        {"roi_min_m": [0, -5, -2], "roi_max_m": [10, 5, 1], "n_points": 4, "min_points": 1, "unknown_key": 1}
    )
    assert spec.roi_min_m == (0.0, -5.0, -2.0) and spec.roi_max_m == (10.0, 5.0, 1.0)  # tuples, not lists


def test_the_naive_sampler_setting_uses_the_reference_fps():
    pts = _scan(300, seed=4)
    spec = PreprocessSpec(n_points=16, min_points=1, sampler="naive_fps")
    np.testing.assert_array_equal(fps_indices(pts, 16, spec), naive_fps(pts, 16))
    fast = fps_indices(pts, 16, PreprocessSpec(n_points=16, min_points=1))
    assert fast.dtype == np.int64 and len(set(fast.tolist())) == 16


def test_the_fast_sampler_gives_the_recorded_sample_of_a_fixed_scan():
    """The sample is part of the contract: the caches the shipped model was trained on and the service's
    golden answers were made with it. A changed start index, bucket height or fpsample release that picks
    another (equally valid) sample shows here, not only in the wire golden. Recorded with fpsample 1.0.2."""
    pts = np.random.default_rng(7).uniform(0, 10, (200, 3)).astype(np.float32)
    idx = fps_indices(pts, 8, PreprocessSpec(n_points=8, min_points=1))
    assert idx.tolist() == [123, 115, 2, 141, 191, 185, 118, 121]


def test_exactly_n_points_in_the_roi_are_passed_through_in_their_own_order():
    pts = _scan(4000, seed=5)
    roi = crop_roi(pts, PreprocessSpec())
    spec = PreprocessSpec(n_points=len(roi), min_points=1)  # nothing to sample away: the scan is kept as it is
    out = preprocess(pts, spec)
    assert out.n_in_roi == len(roi) and np.array_equal(out.points_xyz, roi)


def test_the_reference_fps_compares_distances_in_float64():
    # squared distances 17909824 and 17909825 m^2 (4.2 km out) are the same float32: in float32 the first
    # candidate would win the tie; the truly farthest point is the second
    pts = np.array([[0, 0, 0], [4232, 0, 0], [4231, 92, 0]], np.float32)
    assert naive_fps(pts, 2).tolist() == [0, 2]


def test_voxel_first_keeps_the_first_point_of_every_voxel_in_scan_order():
    from terrain_spec.preprocess import voxel_first

    pts = np.array(
        [[0.05, 0.0, 0.0], [0.5, 0.5, 0.5], [0.01, 0.09, 0.02], [0.5, 0.55, 0.5], [0.15, 0.0, 0.0]], np.float32
    )
    # voxels of 0.1 m from the origin: points 0 and 2 share one, 1 and 3 share one, 4 is alone
    roi = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    assert voxel_first(pts, 0.1, *roi).tolist() == [0, 1, 4]
    assert voxel_first(pts, 1.0, *roi).tolist() == [0]
    # the same set of keepers as a reference dedup of floor(p / v) in scan order, on a real-sized cloud
    rng = np.random.default_rng(0)
    cloud = rng.uniform([0, -25.6, -2], [51.2, 25.6, 4.4], size=(50_000, 3)).astype(np.float32)
    seen, expected = set(), []
    for i, key in enumerate(map(tuple, np.floor((cloud - np.float32([0, -25.6, -2])) / np.float32(0.5)).astype(int))):
        if key not in seen:
            seen.add(key)
            expected.append(i)
    assert voxel_first(cloud, 0.5, (0.0, -25.6, -2.0), (51.2, 25.6, 4.4)).tolist() == expected


@pytest.mark.parametrize("voxel_m", [0.1, 0.2, 0.5])
def test_voxel_first_by_table_and_by_sort_agree(voxel_m: float, monkeypatch: pytest.MonkeyPatch) -> None:
    # The first-index table serves small grids (0.2 m over the default ROI), the sort large ones (0.1 m);
    # both must keep the same points, on a real scan's ROI and with points outside the ROI (clipped).
    P = importlib.import_module("terrain_spec.preprocess")  # the module: the package exports the function

    scan = np.fromfile(REAL_SCAN, "<f4").reshape(-1, 4)[:, :3]
    spec = PreprocessSpec(n_points=4096, voxel_m=voxel_m)
    roi = np.ascontiguousarray(np.vstack([crop_roi(scan, spec), scan[:500] * np.float32(3.0)]))
    by_table = P.voxel_first(roi, voxel_m, spec.roi_min_m, spec.roi_max_m)
    monkeypatch.setattr(P, "DENSE_VOXEL_TABLE_MAX", 0)
    by_sort = P.voxel_first(roi, voxel_m, spec.roi_min_m, spec.roi_max_m)
    assert by_table.dtype == by_sort.dtype == np.int64
    np.testing.assert_array_equal(by_table, by_sort)
    assert P.voxel_first(roi[:0], voxel_m, spec.roi_min_m, spec.roi_max_m).shape == (0,)


def test_the_voxel_setting_samples_from_one_point_per_voxel_and_falls_back_when_too_sparse():
    from terrain_spec.preprocess import voxel_first

    rng = np.random.default_rng(3)
    dense = rng.uniform([0, -5, -1], [10, 5, 1], size=(20_000, 3)).astype(np.float32)
    spec = PreprocessSpec(n_points=256, voxel_m=0.5)
    out = preprocess(dense, spec)
    kept = dense[voxel_first(crop_roi(dense, spec), 0.5, spec.roi_min_m, spec.roi_max_m)]
    assert 256 <= kept.shape[0] < 20_000
    # every sampled point is a voxel's first point, and the ROI count is of the scan, not the voxels
    assert {tuple(p) for p in out.points_xyz.tolist()} <= {tuple(p) for p in kept.tolist()}
    assert out.n_in_roi == 20_000
    assert np.array_equal(out.points_xyz, preprocess(dense, spec).points_xyz)  # deterministic
    # 2 m voxels over 10 x 10 x 2 m leave 50 points: fewer than 256, so all points are sampled
    coarse = PreprocessSpec(n_points=256, voxel_m=2.0)
    assert np.array_equal(
        preprocess(dense, coarse).points_xyz, preprocess(dense, PreprocessSpec(n_points=256)).points_xyz
    )
    for bad in (-0.1, 0.001, 11.0):
        with pytest.raises(ValueError, match="voxel_m must be 0"):
            PreprocessSpec(voxel_m=bad)


@pytest.mark.parametrize("voxel_m", [0.0, 0.5])
def test_intensity_rides_with_its_own_point_relative_to_the_sampled_mean(voxel_m: float) -> None:
    """Every sampled point keeps its own intensity (here a function of x), divided by the mean of the
    sampled points'; the x, y, z are those of the spec without intensity."""
    xyz = _scan(20000, seed=3)
    scan = np.column_stack([xyz, 0.1 + 0.01 * np.abs(xyz[:, 0])]).astype(np.float32)
    spec = PreprocessSpec(n_points=512, min_points=64, voxel_m=voxel_m, intensity=True)
    pre = preprocess(scan, spec)
    x = pre.network_input
    assert x.shape == (512, 4) and x.dtype == np.float32
    plain = preprocess(scan, PreprocessSpec(n_points=512, min_points=64, voxel_m=voxel_m))
    assert np.array_equal(x[:, :3], plain.points_xyz)
    raw = 0.1 + 0.01 * np.abs(x[:, 0])
    np.testing.assert_allclose(x[:, 3], raw / raw.mean(), rtol=1e-4)
    assert preprocess(scan, PreprocessSpec(n_points=512, min_points=64)).network_input.shape == (512, 3)


def test_intensity_without_information_reads_one_and_a_scan_without_it_is_refused() -> None:
    xyz = _scan(5000, seed=4)
    spec = PreprocessSpec(n_points=256, min_points=16, intensity=True)
    zeros = np.column_stack([xyz, np.zeros(len(xyz))]).astype(np.float32)
    assert np.array_equal(preprocess(zeros, spec).intensity_rel, np.ones(256, np.float32))
    nan = zeros.copy()
    nan[::2, 3] = np.nan  # a non-finite intensity counts as 0, the rest keep their scale
    nan[1::2, 3] = 0.5
    rel = preprocess(nan, spec).intensity_rel
    assert rel is not None and np.isfinite(rel).all() and rel.min() == 0.0
    assert np.allclose(rel[rel > 0], rel[rel > 0][0]) and abs(float(rel.mean()) - 1.0) < 1e-5
    with pytest.raises(PreprocessError, match=r"needs each point's intensity .* got rows of 3 values"):
        preprocess(xyz, spec)


@pytest.mark.parametrize(
    ("column", "informative"),
    [
        ([0.0, 0.0, 0.0], False),  # a driver that sends zeros
        ([0.3, 0.3, 0.3], False),  # one value: every relative intensity reads 1
        ([np.nan, np.inf, -np.inf], False),  # nothing finite: every value reads 0
        ([np.inf, 0.0, 0.0], False),  # inf reads 0 like the rest
        ([], False),
        ([0.3, 0.3, 0.31], True),
        ([np.nan, 1.0, 1.0], True),  # NaN reads 0 against the 1s
        ([-1.0, 0.0], False),  # a mean <= 0 reads 1 everywhere
        ([-1.0, 2.0], True),
    ],
)
def test_intensity_informative_is_whether_the_relative_intensities_differ(
    column: list[float], informative: bool
) -> None:
    col = np.asarray(column, dtype=np.float32)
    assert intensity_informative(col) is informative
    if len(col):  # the same answer as the relative intensities preprocess makes of it
        xyz = _scan(len(col) * 100, seed=6)
        scan = np.column_stack([xyz, np.resize(col, len(xyz))]).astype(np.float32)
        spec = PreprocessSpec(n_points=len(xyz), min_points=1, intensity=True, roi_min_m=(-1e3,) * 3,
                              roi_max_m=(1e3,) * 3)
        rel = preprocess(scan, spec).intensity_rel
        assert rel is not None and (not np.allclose(rel, 1.0, atol=1e-5)) is informative


def test_missing_intensity_ones_feeds_an_xyz_scan_relative_intensity_one() -> None:
    xyz = _scan(5000, seed=5)
    spec = PreprocessSpec(n_points=256, min_points=16, intensity=True, missing_intensity="ones")
    pre = preprocess(xyz, spec)
    assert np.array_equal(pre.network_input[:, 3], np.ones(256, np.float32))
    assert np.array_equal(pre.points_xyz, preprocess(xyz, PreprocessSpec(n_points=256, min_points=16)).points_xyz)
    assert PreprocessSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match=r"missing_intensity must be one of \('refuse', 'ones'\), got 'zeros'"):
        PreprocessSpec(missing_intensity="zeros")


def test_voxel_edges_of_exactly_1_cm_and_10_m_are_allowed() -> None:
    small = {"roi_min_m": (0.0, 0.0, 0.0), "roi_max_m": (1.0, 1.0, 1.0)}
    assert PreprocessSpec(voxel_m=0.01, **small).voxel_m == 0.01 and PreprocessSpec(voxel_m=10.0).voxel_m == 10.0
    for bad in (0.009, 10.01, -0.2):
        with pytest.raises(ValueError, match="voxel_m must be 0"):
            PreprocessSpec(voxel_m=bad)


def test_a_voxel_grid_too_fine_for_int32_keys_is_refused_by_the_spec_not_on_every_scan() -> None:
    """1 cm over the default ROI is 1.7e10 voxels: the spec (and so a manifest holding it) is refused with
    the count, where before every scan's preprocessing failed."""
    from terrain_spec.preprocess import voxel_first, voxel_grid

    too_many = r"0.01 m voxels over the ROI .* are 16,809,994,881 voxels, more than the 2\^31 - 1"
    with pytest.raises(ValueError, match=too_many):
        PreprocessSpec(voxel_m=0.01)
    assert voxel_grid(0.02, VOLUME_MIN, VOLUME_MAX)[1] < 2**31  # the finest 1 cm step the default ROI takes
    # between 2^31 and 2^32 voxels: 1001 x 1001 x 3001 of 1 m
    roi = ((0.0, 0.0, 0.0), (1000.0, 1000.0, 3000.0))
    with pytest.raises(ValueError, match=r"1.0 m voxels over the ROI \[0.0, 0.0, 0.0\]..\[1000.0, 1000.0, 3000.0\] m"):
        voxel_first(np.zeros((4, 3), np.float32), 1.0, *roi)


def test_points_beyond_the_grid_count_in_the_nearest_voxel() -> None:
    """voxel_first clips each axis to the grid: a point below the ROI's corner shares voxel 0 with one just
    inside it, and the last voxel along an axis (the far edge's own) stays apart from the one before it."""
    from terrain_spec.preprocess import voxel_first

    roi = ((0.0, 0.0, 0.0), (4.0, 4.0, 4.0))  # 1 m voxels: 5 per axis, index 4 for the far edge
    pts = np.array([[0.5, 0.5, 0.5], [-3.0, 0.5, 0.5], [3.5, 0.5, 0.5], [4.0, 0.5, 0.5]], np.float32)
    assert voxel_first(pts, 1.0, *roi).tolist() == [0, 2, 3]


def test_thinning_that_leaves_exactly_n_points_samples_those_points() -> None:
    """64 occupied 1 m voxels, two points in each (the first of each listed first): the thinned pool holds
    exactly n_points = 64, so the sample is those 64 first points, not a sample of all 128."""
    gx, gy = np.meshgrid(np.arange(8) + 1.3, np.arange(8) - 3.3, indexing="ij")  # 0.3 m into their voxels
    first = np.column_stack([gx.ravel(), gy.ravel(), np.full(64, 0.5)]).astype(np.float32)
    second = first + np.float32(0.4)  # the same 1 m voxel (the grid is anchored at the ROI's corner)
    scan = np.concatenate([first, second])
    spec = PreprocessSpec(n_points=64, min_points=16, voxel_m=1.0, bucket_height=5)
    got = preprocess(scan, spec).points_xyz
    assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, first.tolist()))
