"""The paper's metrics against slow, obviously correct references and hand-made scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrain.model import metrics as M

# ---------------------------------------------------------------- slow references (loops, no trees)


def ref_nn(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    out = np.empty(len(src))
    for a, p in enumerate(src):
        out[a] = min((math.dist(p, q) for q in dst), default=math.inf)
    return out


def ref_pixel(p: np.ndarray) -> tuple[int, int] | None:
    # Straight from the contract: pixel (i, j) covers x in [0.2 i, 0.2 i + 0.2), y in [-25.6 + 0.2 j, ...).
    for i in range(256):
        if 0.2 * i <= p[0] < 0.2 * i + 0.2:
            for j in range(256):
                if -25.6 + 0.2 * j <= p[1] < -25.6 + 0.2 * j + 0.2:
                    return i, j
    return None


def ref_metrics(pred: np.ndarray, g: np.ndarray, y: np.ndarray, g_bev: np.ndarray) -> dict[str, float]:
    out: dict[str, float] = {}
    if len(pred):
        hits = []
        for p in pred:
            pix = ref_pixel(p)
            hits.append(1.0 if pix is not None and g_bev[pix] else 0.0)
        out["acc"] = sum(hits) / len(hits)
        out["cd_pt_m"] = float(np.mean(ref_nn(pred, g)))
    else:
        out["acc"] = out["cd_pt_m"] = math.nan
    if len(y):
        d = ref_nn(y, pred)
        lows, highs = [0.0, 0.4, 0.8, 1.2, 1.6, 2.0], [0.4, 0.8, 1.2, 1.6, 2.0, math.inf]
        for key, lo, hi in zip(M.HIST_KEYS, lows, highs, strict=True):
            out[key] = 100.0 * sum(1 for v in d if lo <= v < hi or (hi == math.inf and v == math.inf)) / len(d)
        out["within_0.4_pct"] = 100.0 * sum(1 for v in d if v < 0.4) / len(d)
        out["within_1.2_pct"] = 100.0 * sum(1 for v in d if v < 1.2) / len(d)
        out["cd_m"] = float(np.mean(ref_nn(pred, y)) + np.mean(d)) if len(pred) else math.inf
    else:
        for key in (*M.HIST_KEYS, "within_0.4_pct", "within_1.2_pct", "cd_m"):
            out[key] = math.nan
    return out


def assert_metrics_close(got: dict[str, float], want: dict[str, float], tol: float = 1e-9) -> None:
    worst = []
    for key, w in want.items():
        g = got[key]
        if math.isnan(w) or math.isinf(w):
            same = (math.isnan(g) and math.isnan(w)) or g == w
            worst.append((0.0 if same else math.inf, key, g, w))
        else:
            worst.append((abs(g - w), key, g, w))
    diff, key, g, w = max(worst)
    assert diff <= tol, f"largest difference {diff} at {key}: got {g}, reference {w}"


def random_scene(rng: np.random.Generator, n_pred: int, n_g: int, n_y: int):
    # Points spread over and beyond the BEV volume (x in [-2, 54), y in [-28, 28)) so outside-grid cases occur.
    def pts(n: int) -> np.ndarray:
        return np.column_stack([rng.uniform(-2, 54, n), rng.uniform(-28, 28, n), rng.uniform(-2, 1, n)])

    g_bev = rng.random((256, 256)) < 0.3
    return pts(n_pred), pts(n_g), pts(n_y), g_bev


# ---------------------------------------------------------------- fast == reference


@pytest.mark.parametrize(("n_pred", "n_g", "n_y"), [(1, 1, 1), (7, 30, 12), (60, 200, 90), (150, 40, 300)])
def test_scene_metrics_match_brute_force_reference(n_pred: int, n_g: int, n_y: int) -> None:
    rng = np.random.default_rng(n_pred * 1000 + n_y)
    pred, g, y, g_bev = random_scene(rng, n_pred, n_g, n_y)
    got = M.compute_metrics(pred, g, y, g_bev)
    assert_metrics_close(got, ref_metrics(pred, g, y, g_bev))
    assert (got["n_pred"], got["n_g"], got["n_target"]) == (n_pred, n_g, n_y)


@pytest.mark.parametrize(("n_src", "n_dst"), [(1, 1), (5, 1), (1, 50), (300, 80)])
def test_nn_distances_match_brute_force(n_src: int, n_dst: int) -> None:
    rng = np.random.default_rng(n_src + 7 * n_dst)
    src, dst = rng.normal(size=(n_src, 3)) * 5, rng.normal(size=(n_dst, 3)) * 5
    np.testing.assert_allclose(M.nn_distances(src, dst), ref_nn(src, dst), rtol=0, atol=1e-12)


def test_chamfer_matches_reference_and_is_symmetric() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(40, 3)), rng.normal(size=(70, 3)) + 1.0
    want = float(np.mean(ref_nn(a, b)) + np.mean(ref_nn(b, a)))
    assert M.chamfer(a, b) == pytest.approx(want, abs=1e-12)
    assert M.chamfer(b, a) == pytest.approx(want, abs=1e-12)


def test_bev_pixels_match_the_contract_on_random_points() -> None:
    rng = np.random.default_rng(11)
    pts = np.column_stack([rng.uniform(-1, 52.5, 300), rng.uniform(-26.5, 26.5, 300), np.zeros(300)])
    i, j, inside = M.bev_pixels(pts)
    for k, p in enumerate(pts):
        pix = ref_pixel(p)
        assert inside[k] == (pix is not None), p
        if pix is not None:
            assert (i[k], j[k]) == pix, p


# ---------------------------------------------------------------- hand-made cases


def test_hand_made_scene_gives_known_values() -> None:
    g_bev = np.zeros((256, 256), dtype=bool)
    g_bev[10, 128] = True  # x in [2.0, 2.2), y in [0.0, 0.2)
    g = np.array([[2.1, 0.1, 0.0]])
    pred = np.array(
        [
            [2.1, 0.1, 0.0],  # on G, distance 0
            [2.15, 0.05, 3.0],  # on G's column (BEV ignores z), distance 3.0017 to G
            [2.1, 1.1, 0.0],  # off G, distance 1.0
            [-0.1, 0.1, 0.0],  # behind the sensor: outside the grid, off G, distance 2.2
        ]
    )
    y = np.array([[2.1, 0.1, 0.0], [2.1, 0.6, 0.0], [2.1, 2.2, 0.0], [2.1, 5.0, 0.0]])
    m = M.compute_metrics(pred, g, y, g_bev)
    assert m["acc"] == pytest.approx(0.5)
    d_pg = [0.0, math.hypot(0.05, 0.05, 3.0), 1.0, 2.2]
    assert m["cd_pt_m"] == pytest.approx(np.mean(d_pg))
    # Y -> P distances: 0, 0.5 (to [2.1,1.1]), 1.1 (to [2.1,1.1]), 3.9 -> bins 0-0.4, 0.4-0.8, 0.8-1.2, >=2.0.
    assert [m[k] for k in M.HIST_KEYS] == pytest.approx([25.0, 25.0, 25.0, 0.0, 0.0, 25.0])
    assert m["within_0.4_pct"] == pytest.approx(25.0)
    assert m["within_1.2_pct"] == pytest.approx(75.0)


def test_histogram_bins_are_half_open_and_rows_sum_to_100() -> None:
    pred = np.zeros((1, 3))
    # Distances exactly on the bin edges go to the bin above: [0, 0.4), [0.4, 0.8), ...
    y = np.array([[d, 0.0, 0.0] for d in (0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 0.39, 7.0)])
    hist = M.coverage_histogram(y, pred)
    assert hist == pytest.approx(100.0 * np.array([2, 1, 1, 1, 1, 2]) / 8)
    assert hist.sum() == pytest.approx(100.0)


def test_perfect_prediction_scores_perfectly() -> None:
    rng = np.random.default_rng(5)
    g_bev = np.zeros((256, 256), dtype=bool)
    g_bev[100:140, 100:160] = True
    ii, jj = np.nonzero(g_bev)
    g = np.column_stack([0.2 * ii + 0.1, -25.6 + 0.2 * jj + 0.1, np.full(ii.size, -1.7)])
    y = g[rng.random(len(g)) < 0.5]
    m = M.compute_metrics(y, g, y, g_bev)
    assert (m["acc"], m["cd_pt_m"], m["cd_m"]) == (1.0, 0.0, 0.0)
    assert (m["within_0.4_pct"], m["within_1.2_pct"], m["hist_0.0-0.4_pct"]) == (100.0, 100.0, 100.0)


# ---------------------------------------------------------------- empty sets


def test_empty_prediction_is_undefined_precision_and_zero_coverage() -> None:
    g = np.array([[1.0, 0.0, 0.0]])
    y = np.array([[5.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    m = M.compute_metrics(np.empty((0, 3)), g, y, np.ones((256, 256), dtype=bool))
    assert math.isnan(m["acc"]) and math.isnan(m["cd_pt_m"])
    assert m["cd_m"] == math.inf
    assert (m["within_0.4_pct"], m["within_1.2_pct"], m["hist_ge2.0_pct"]) == (0.0, 0.0, 100.0)


def test_empty_target_makes_coverage_undefined_but_keeps_precision() -> None:
    g_bev = np.zeros((256, 256), dtype=bool)
    g_bev[0, 128] = True
    g = np.array([[0.1, 0.1, 0.0]])
    pred = np.array([[0.1, 0.1, 0.0], [30.0, 0.0, 0.0]])
    m = M.compute_metrics(pred, g, np.empty((0, 3)), g_bev)
    assert m["acc"] == 0.5
    assert math.isfinite(m["cd_pt_m"])
    assert all(math.isnan(m[k]) for k in (*M.HIST_KEYS, *M.WITHIN_KEYS, "cd_m"))


def test_empty_ground_truth_makes_cd_pt_infinite() -> None:
    m = M.compute_metrics(np.ones((3, 3)), np.empty((0, 3)), np.empty((0, 3)), np.zeros((256, 256), dtype=bool))
    assert m["acc"] == 0.0 and m["cd_pt_m"] == math.inf


def test_aggregate_means_skip_undefined_and_count_empty_scenes() -> None:
    g = np.array([[2.1, 0.1, 0.0]])
    g_bev = np.zeros((256, 256), dtype=bool)
    g_bev[10, 128] = True
    a = M.compute_metrics(g, g, g, g_bev)  # perfect
    b = M.compute_metrics(np.empty((0, 3)), g, g, g_bev)  # empty prediction
    c = M.compute_metrics(np.array([[2.1, 1.1, 0.0]]), g, g, g_bev)  # 1 m off, off G
    agg = M.aggregate([a, b, c])
    assert agg["n_scenes"] == 3 and agg["n_scenes_empty_pred"] == 1 and agg["n_scenes_empty_target"] == 0
    assert agg["acc"] == pytest.approx(0.5)  # (1 + 0) / 2, the empty scene skipped
    assert agg["cd_pt_m"] == pytest.approx(0.5)
    assert agg["within_0.4_pct"] == pytest.approx(100.0 / 3)  # the empty scene counts as uncovered
    assert agg["cd_m"] == math.inf  # infinitely bad stays visible in the mean
    assert math.isnan(M.aggregate([])["acc"])


def test_scene_metrics_accepts_mappings_and_objects() -> None:
    class Sample:
        g_xyz = np.array([[2.1, 0.1, 0.0]])
        y_xyz = np.array([[2.1, 0.1, 0.0]])
        g_bev = np.zeros((256, 256), dtype=bool)

    pred = np.array([[2.1, 0.1, 0.0]], dtype=np.float32)
    as_dict = {"g_xyz": Sample.g_xyz, "y_xyz": Sample.y_xyz, "g_bev": Sample.g_bev}
    assert M.scene_metrics(pred, Sample()) == M.scene_metrics(pred, as_dict)


@pytest.mark.parametrize(
    ("pred", "match"),
    [(np.zeros((4, 2)), r"pred_xyz must be an \(N, 3\)"), (np.array([[0.0, np.nan, 0.0]]), "NaN or inf")],
)
def test_bad_inputs_raise_clear_errors(pred: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        M.compute_metrics(pred, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((256, 256), dtype=bool))


def test_wrong_bev_shape_is_refused() -> None:
    with pytest.raises(ValueError, match=r"mask_bev must have shape \(256, 256\), got \(128, 128\)"):
        M.accuracy(np.zeros((1, 3)), np.zeros((128, 128), dtype=bool))


def test_bev_pixels_agree_with_the_data_side() -> None:
    from terrain.data.bev import bev_pixels as data_bev_pixels

    rng = np.random.default_rng(12)
    pts = np.column_stack([rng.uniform(-3, 54, 2000), rng.uniform(-28, 28, 2000), np.zeros(2000)])
    i, j, inside = M.bev_pixels(pts)
    di, dj, dinside = data_bev_pixels(pts)
    np.testing.assert_array_equal(inside, dinside)
    np.testing.assert_array_equal(i[inside], di[inside])
    np.testing.assert_array_equal(j[inside], dj[inside])


# ---------------------------------------------------------------- observed-cell metrics (real G is partial)


def test_observed_cell_metrics_judge_only_columns_some_frame_saw() -> None:
    g_bev = np.zeros((256, 256), bool)
    g_bev[10:20, 120:130] = True  # road: x in [2, 4), y in [-1.6, 0.4)
    observed = np.zeros((256, 256), bool)
    observed[0:50, 100:150] = True  # what the frames' returns reached: x < 10 m, |y| < 4.4 m
    g = np.array([[3.0, -0.5, -1.7]])
    pred = np.array(
        [
            [3.1, -0.5, -1.7],  # on road, observed: right, 0.1 m from G
            [5.1, -0.5, -1.7],  # off road, observed: wrong, 2.1 m from G
            [30.1, -0.5, -1.7],  # off road, never observed: cannot be judged (strict acc counts it wrong)
            [3.1, 20.1, -1.7],  # ditto, to the side
        ]
    )
    m = M.compute_metrics(pred, g, np.zeros((0, 3)), g_bev, observed)
    assert m["acc"] == pytest.approx(1 / 4)
    assert m["acc_obs"] == pytest.approx(1 / 2)
    assert m["cd_pt_obs_m"] == pytest.approx((0.1 + 2.1) / 2)
    assert m["cd_pt_m"] == pytest.approx(np.mean(ref_nn(pred, g)))
    assert m["n_pred_obs"] == 2
    # without observed columns (synthetic G is complete) the observed metrics are undefined, not guessed
    plain = M.compute_metrics(pred, g, np.zeros((0, 3)), g_bev)
    assert math.isnan(plain["acc_obs"]) and math.isnan(plain["cd_pt_obs_m"])
    # no prediction on an observed column: undefined too, and skipped by the means
    far = M.compute_metrics(pred[2:], g, np.zeros((0, 3)), g_bev, observed)
    assert math.isnan(far["acc_obs"])
    agg = M.aggregate([m, far])
    assert agg["acc_obs"] == pytest.approx(0.5)


def test_scene_metrics_reads_observed_columns_from_a_sample() -> None:
    from terrain.data.cache import TargetSample

    g_bev = np.zeros((256, 256), bool)
    g_bev[10:20, 120:130] = True
    observed = np.zeros((256, 256), bool)
    observed[0:16, :] = True
    s = TargetSample(
        np.zeros((1, 4), np.float32), np.zeros(1, np.uint16), np.zeros((0, 3), np.float32),
        np.array([[3.0, -0.5, -1.7]], np.float32), np.zeros((0, 3), np.float32), np.zeros((256, 256), np.int32),
        g_bev, {}, observed,
    )  # fmt: skip
    m = M.scene_metrics(np.array([[3.1, -0.5, -1.7], [3.5, -0.5, -1.7]]), s)
    # (3.5, -0.5) is pixel row 17: road but not observed (rows 0-15), so only the first one is judged
    assert m["acc_obs"] == 1.0 and m["n_pred_obs"] == 1


def test_the_pooled_observed_figures_weigh_each_judged_point_once_and_count_unjudged_scenes() -> None:
    from terrain.model.metrics import aggregate, pooled_observed

    scenes = [
        {"acc_obs": 1.0, "cd_pt_obs_m": 0.1, "n_pred_obs": 300.0},  # a first frame: many judged points, right
        {"acc_obs": 0.0, "cd_pt_obs_m": 3.0, "n_pred_obs": 3.0},  # a last frame: a few, wrong
        {"acc_obs": math.nan, "cd_pt_obs_m": math.nan, "n_pred_obs": 0.0},  # observed cells, no judged point
        {"acc_obs": math.nan, "cd_pt_obs_m": math.nan, "n_pred_obs": math.nan},  # a synthetic scene: none observed
    ]
    out = pooled_observed(scenes)
    assert out["acc_obs_pooled"] == pytest.approx(300 / 303)
    assert out["cd_pt_obs_pooled_m"] == pytest.approx((300 * 0.1 + 3 * 3.0) / 303)
    assert out["n_scenes_unjudged"] == 1.0
    agg = aggregate(scenes)
    assert agg["acc_obs"] == pytest.approx(0.5)  # the scene mean: the three wrong points weigh as much as 300
    assert {k: agg[k] for k in out} == out
    # removing the wrong scene's last judged points raises the scene mean to 1, the pooled figure barely
    emptied = [scenes[0], {"acc_obs": math.nan, "cd_pt_obs_m": math.nan, "n_pred_obs": 0.0}, *scenes[2:]]
    assert aggregate(emptied)["acc_obs"] == 1.0 and pooled_observed(emptied)["acc_obs_pooled"] == 1.0
    assert pooled_observed(emptied)["n_scenes_unjudged"] == 2.0  # what gives it away
    nothing = pooled_observed(scenes[3:])
    assert math.isnan(nothing["acc_obs_pooled"]) and math.isnan(nothing["n_scenes_unjudged"])
