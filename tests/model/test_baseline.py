"""The geometric baseline continues visible roads and stays out of what it can see is not road."""

from __future__ import annotations

import numpy as np
import pytest

from terrain.model.metrics import compute_metrics
from terrain_spec import baseline as B

GROUND_Z_M = -1.73


def road_scan(length_m: float = 20.0, half_width_m: float = 3.5, wall_across_x_m: float | None = None) -> np.ndarray:
    """A straight road along +x seen to `length_m`, bounded by 1 m high kerb walls, as an (N, 4) scan."""
    xs, ys = np.meshgrid(
        np.arange(0.05, length_m, 0.1), np.arange(-half_width_m + 0.05, half_width_m, 0.1), indexing="ij"
    )
    road = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, GROUND_Z_M)])
    wx, wz = np.meshgrid(np.arange(0.0, length_m, 0.1), np.arange(-1.7, -0.7, 0.1), indexing="ij")
    parts = [road] + [
        np.column_stack([wx.ravel(), np.full(wx.size, s * (half_width_m + 0.2)), wz.ravel()]) for s in (-1, 1)
    ]
    if wall_across_x_m is not None:  # a building straight ahead, seen over the road's end
        wy, wz2 = np.meshgrid(np.arange(-6.0, 6.0, 0.1), np.arange(-1.0, 3.0, 0.2), indexing="ij")
        parts.append(np.column_stack([np.full(wy.size, wall_across_x_m), wy.ravel(), wz2.ravel()]))
    pts = np.vstack(parts)
    return np.column_stack([pts, np.full(len(pts), 0.3)]).astype(np.float32)


def visible_road(scan: np.ndarray) -> np.ndarray:
    return scan[np.abs(scan[:, 2] - GROUND_Z_M) < 1e-3, :3]


@pytest.mark.parametrize("variant", ["scan_only", "privileged"])
def test_straight_road_is_continued_ahead_at_its_width(variant: str) -> None:
    scan = road_scan()
    bl = B.GeometricBaseline()
    pred = bl.predict(scan) if variant == "scan_only" else bl.predict_from_road(scan, visible_road(scan))
    assert pred.dtype == np.float32 and pred.shape == (bl.config.n_points, 3)
    assert pred[:, 0].min() >= 20.0 + bl.config.d_y_m - 0.15  # nothing inside the d_y buffer of the visible road
    assert 20.0 + bl.config.max_extension_m - 1.0 < pred[:, 0].max() < 20.0 + bl.config.max_extension_m + 1.0
    assert np.abs(pred[:, 1]).max() < 3.5 + 0.2  # at the observed width
    assert np.abs(pred[:, 1]).max() > 3.0
    np.testing.assert_allclose(pred[:, 2], GROUND_Z_M, atol=0.02)  # on the ground plane


def test_straight_road_continuation_scores_well_on_the_paper_metrics() -> None:
    # Ground truth: the same road continuing to 51.2 m; Y = G beyond the 1 m buffer of the visible part.
    ii, jj = np.mgrid[0:256, 0:256]
    x, y = 0.2 * ii + 0.1, -25.6 + 0.2 * jj + 0.1
    g_bev = np.abs(y) < 3.6  # the pixels the visible road points fall in, continued
    g = np.column_stack([x[g_bev], y[g_bev], np.full(g_bev.sum(), GROUND_Z_M)])
    target = g[(g[:, 0] > 21.0) & (g[:, 0] < 35.0)]  # the baseline trusts 15 m of straight continuation
    m = compute_metrics(B.GeometricBaseline().predict(road_scan()), g, target, g_bev)
    assert m["acc"] == 1.0 and m["cd_pt_m"] < 0.05
    assert m["within_0.4_pct"] > 95.0 and m["within_1.2_pct"] == 100.0


def test_rays_stop_at_an_observed_wall_across_the_road() -> None:
    pred = B.GeometricBaseline().predict(road_scan(length_m=20.0, wall_across_x_m=30.0))
    assert len(pred) > 100
    assert pred[:, 0].max() < 30.0
    assert pred[:, 0].min() > 20.0


def test_scan_without_ground_predicts_nothing() -> None:
    rng = np.random.default_rng(0)
    sky = np.column_stack([rng.uniform(0, 50, (500, 2)) - [0, 25], rng.uniform(2.0, 4.0, 500), np.zeros(500)])
    pred = B.GeometricBaseline().predict(sky.astype(np.float32))
    assert pred.shape == (0, 3)  # the best plane is 2 m above the sensor: not ground under the vehicle
    assert B.GeometricBaseline().predict(np.empty((0, 4), dtype=np.float32)).shape == (0, 3)


def test_prediction_is_deterministic_and_respects_n_points() -> None:
    scan = road_scan()
    bl = B.GeometricBaseline(B.BaselineConfig(n_points=300))
    a, b = bl.predict(scan), bl.predict(scan)
    assert a.shape == (300, 3)
    np.testing.assert_array_equal(a, b)


def test_nonfinite_rows_are_ignored() -> None:
    scan = road_scan()
    dirty = np.vstack([scan, np.full((10, 4), np.nan, dtype=np.float32)])
    np.testing.assert_array_equal(B.GeometricBaseline().predict(dirty), B.GeometricBaseline().predict(scan))


def test_bad_scan_shape_is_refused() -> None:
    with pytest.raises(ValueError, match=r"expected an \(N, 3\) or \(N, 4\) scan, got shape \(5, 2\)"):
        B.GeometricBaseline().predict(np.zeros((5, 2)))


@pytest.mark.parametrize("angle_deg", [0.0, 17.0, 45.0, 90.0, 133.0])
def test_dominant_direction_of_a_rotated_strip(angle_deg: float) -> None:
    ii, jj = np.mgrid[0:256, 0:256].astype(np.float64)
    t = np.deg2rad(angle_deg)
    u = np.array([np.cos(t), np.sin(t)])
    rel_i, rel_j = ii - 128, jj - 128
    along, across = rel_i * u[0] + rel_j * u[1], -rel_i * u[1] + rel_j * u[0]
    road = (np.abs(across) < 15) & (np.abs(along) < 90)
    walls = (np.abs(across) >= 15) & (np.abs(across) < 18) & (np.abs(along) < 90)
    dirs = B.dominant_directions(road, walls, B.BaselineConfig())
    cos = np.abs(dirs[0] @ u)
    assert cos > np.cos(np.deg2rad(1.0)), f"dominant direction {dirs[0]} vs strip axis {u}"


def test_ground_plane_is_recovered_among_obstacles() -> None:
    rng = np.random.default_rng(1)
    xy = np.column_stack([rng.uniform(0, 50, 4000), rng.uniform(-25, 25, 4000)])
    ground = np.column_stack([xy, 0.02 * xy[:, 0] - 0.01 * xy[:, 1] - 1.7 + rng.normal(0, 0.02, len(xy))])
    boxes = np.column_stack([rng.uniform(0, 50, (3000, 2)) - [0, 25], rng.uniform(-1.0, 2.0, 3000)])
    plane = B.fit_ground_plane(np.vstack([ground, boxes]), B.BaselineConfig())
    assert (plane.a, plane.b, plane.c) == pytest.approx((0.02, -0.01, -1.7), abs=0.01)


def _scipy_disk(r2: int) -> np.ndarray:
    r = int(np.sqrt(r2))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return xx * xx + yy * yy <= r2


@pytest.mark.parametrize(("r", "density"), [(1, 0.3), (3, 0.1), (4, 0.05), (6, 0.02), (15, 0.01), (15, 0.1)])
def test_closing_matches_scipy_binary_closing_with_a_disk(r: int, density: float) -> None:
    from scipy import ndimage

    rng = np.random.default_rng(r + int(100 * density))
    mask = rng.random((64, 80)) < density
    padded = np.pad(mask, r + 1)
    want = ndimage.binary_closing(padded, structure=_scipy_disk(r * r))[r + 1 : -(r + 1), r + 1 : -(r + 1)] | mask
    np.testing.assert_array_equal(B._closing(mask, r), want)


@pytest.mark.parametrize("r2", [0, 1, 2, 5, 24, 25, 26, 224, 225])
def test_disk_dilation_matches_scipy_binary_dilation(r2: int) -> None:
    from scipy import ndimage

    rng = np.random.default_rng(r2)
    mask = rng.random((70, 90)) < 0.01
    mask[0, 0] = mask[-1, 45] = mask[33, -1] = True  # sources on the border: nothing wraps or falls off
    np.testing.assert_array_equal(B._disk_dilation(mask, r2), ndimage.binary_dilation(mask, structure=_scipy_disk(r2)))


@pytest.mark.parametrize("d_y_m", [0.0, 0.2, 0.3, 0.5, 0.9, 1.0, 1.3, 2.0])
def test_the_d_y_buffer_equals_the_distance_transform_rule(d_y_m: float) -> None:
    # The buffer was `distance_transform_edt(~road) * BEV_PIXEL_M >= d_y_m`; its dilation form must keep
    # the same pixels, boundary distances included (1.0 m is exactly 5 px).
    from scipy import ndimage

    rng = np.random.default_rng(int(10 * d_y_m))
    road = rng.random((64, 64)) < 0.02
    want = ndimage.distance_transform_edt(~road) * B.BEV_PIXEL_M >= d_y_m
    s = B._min_sq_distance_px(d_y_m)
    got = ~B._disk_dilation(road, s - 1) if s > 0 else np.ones_like(road)
    np.testing.assert_array_equal(got, want)


def _lowest_by_sorting(points_xyz: np.ndarray) -> np.ndarray:
    cell = np.floor(points_xyz[:, :2]).astype(np.int64)
    key = (cell[:, 0] << 20) + cell[:, 1]
    order = np.lexsort((points_xyz[:, 2], key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return points_xyz[order[first]]


@pytest.mark.parametrize("spread_m", [30.0, 1e5])  # 1e5: too sparse for a dense column table, sorted
def test_lowest_point_per_column_is_the_sorts_answer_ties_included(spread_m: float) -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform(-spread_m, spread_m, (3000, 2))
    z = np.round(rng.normal(-1.7, 0.3, 3000), 1)  # many equal heights in one column: the first one wins
    pts = np.column_stack([xy, z])
    pts = np.vstack([pts, pts[:50] + [0.01, 0.0, 0.0]])  # same column, same height, later in the scan
    np.testing.assert_array_equal(B._lowest_per_column(pts), _lowest_by_sorting(pts))


def test_a_visible_side_road_stub_is_continued_sideways() -> None:
    # Main road along +x (|y| < 3.5, seen to 20 m) and a side road to the left between x = 10 and 17 m,
    # seen to y = 8 m; kerb walls along both roads' sides.
    def grid(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
        xs, ys = np.meshgrid(np.arange(x0 + 0.05, x1, 0.1), np.arange(y0 + 0.05, y1, 0.1), indexing="ij")
        return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, GROUND_Z_M)])

    def wall(p0: tuple[float, float], p1: tuple[float, float]) -> np.ndarray:
        t, z = np.meshgrid(
            np.linspace(0, 1, int(np.hypot(p1[0] - p0[0], p1[1] - p0[1]) / 0.1)), np.arange(-1.7, -0.7, 0.1)
        )
        return np.column_stack([p0[0] + t.ravel() * (p1[0] - p0[0]), p0[1] + t.ravel() * (p1[1] - p0[1]), z.ravel()])

    road = np.vstack([grid(0, 20, -3.5, 3.5), grid(10, 17, 3.5, 8.0)])
    walls = [wall((0, -3.7), (20, -3.7)), wall((0, 3.7), (9.8, 3.7)), wall((17.2, 3.7), (20, 3.7))]
    walls += [wall((9.8, 3.7), (9.8, 8.0)), wall((17.2, 3.7), (17.2, 8.0))]
    pts = np.vstack([road, *walls])
    scan = np.column_stack([pts, np.zeros(len(pts))]).astype(np.float32)
    pred = B.GeometricBaseline().predict_from_road(scan, road)
    side = pred[pred[:, 1] > 9.0]
    assert len(side) > 200, "the side road is not continued"
    assert side[:, 0].min() > 9.5 and side[:, 0].max() < 17.5  # at the stub's width
    assert side[:, 1].max() > 8.0 + 12.0  # ~15 m further


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 100.0])
def test_local_direction_follows_a_rotated_strip(angle_deg: float) -> None:
    ii, jj = np.mgrid[0:256, 0:256].astype(np.float64)
    t = np.deg2rad(angle_deg)
    u = np.array([np.cos(t), np.sin(t)])
    along, across = (ii - 128) * u[0] + (jj - 128) * u[1], -(ii - 128) * u[1] + (jj - 128) * u[0]
    road = (np.abs(across) < 15) & (np.abs(along) < 90)
    walls = (np.abs(across) >= 15) & (np.abs(across) < 18) & (np.abs(along) < 90)
    unknown = ~road & ~walls
    local, coherent = B.local_directions(road, walls, unknown, B.BaselineConfig())
    assert coherent[128, 128]
    assert abs(local[128, 128] @ u) > np.cos(np.deg2rad(2.0))


@pytest.mark.parametrize("n_cells", [65, 100, 127, 128, 600])
def test_more_cells_than_n_points_are_subsampled_even_when_they_are_few(n_cells: int) -> None:
    # fpsample's bucket sampler needs 2^h <= its points: with a small n_points, 65-127 cells used to raise
    cells = np.zeros((256, 256), dtype=bool)
    cells.ravel()[np.random.default_rng(n_cells).choice(256 * 256, n_cells, replace=False)] = True
    pts = B._cells_to_points(cells, B.Plane(0.0, 0.0, -1.73), n_points=64)
    assert pts.shape == (64, 3) and pts.dtype == np.float32
    assert len({tuple(p) for p in pts.tolist()}) == 64  # distinct cell centres, on the plane
    np.testing.assert_allclose(pts[:, 2], -1.73, rtol=1e-6)
