"""The metrics' input handling: errors that name the argument, empty sets, the histogram's edges and bin
names, and the scene counts of `aggregate` (the numbers themselves are checked in test_metrics.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrain.model import metrics

BAD = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]])
PTS = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: metrics.nn_distances(BAD, PTS), "src_xyz"),
        (lambda: metrics.nn_distances(PTS, BAD), "dst_xyz"),
        (lambda: metrics.chamfer(BAD, PTS), "pred_xyz"),
        (lambda: metrics.chamfer(PTS, BAD), "y_xyz"),
        (lambda: metrics.compute_metrics(PTS, BAD, PTS, np.zeros((256, 256), bool)), "g_xyz"),
        (lambda: metrics.compute_metrics(PTS, PTS, BAD, np.zeros((256, 256), bool)), "y_xyz"),
        (lambda: metrics.bev_pixels(BAD), "points_xyz"),
    ],
)
def test_non_finite_rows_are_refused_naming_the_argument_and_the_count(call, name: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=rf"^{name} holds 2 rows with NaN or inf$"):
        call()


def test_shapes_other_than_n_by_3_are_refused_and_an_empty_list_is_no_points() -> None:
    with pytest.raises(
        ValueError, match=r"^src_xyz must be an \(N, 3\) array of x, y, z in metres, got shape \(2, 4\)$"
    ):
        metrics.nn_distances(np.zeros((2, 4)), PTS)
    with pytest.raises(ValueError, match=r"got shape \(3,\)$"):
        metrics.nn_distances(np.zeros(3), PTS)
    d = metrics.nn_distances([], PTS)
    assert d.shape == (0,) and d.dtype == np.float64
    assert metrics.nn_distances(PTS, []).tolist() == [math.inf, math.inf]
    assert metrics.nn_distances(PTS, PTS[:1]).dtype == np.float64


def test_chamfer_is_nan_without_targets_and_inf_without_predictions() -> None:
    assert math.isnan(metrics.chamfer(PTS, np.empty((0, 3))))
    assert metrics.chamfer(np.empty((0, 3)), PTS) == math.inf
    assert metrics.chamfer(PTS[:1], PTS) == pytest.approx(0.0 + 0.5)  # p->y 0 m, y->p (0 + 1) / 2 m


@pytest.mark.parametrize("edges", [[], [0.5, 0.5], [1.0, 0.5], [0.0, 1.0], [-0.1, 1.0], [[0.5, 1.0]]])
def test_histogram_edges_must_be_positive_and_strictly_increasing(edges: list) -> None:
    with pytest.raises(ValueError, match=r"^edges_m must be positive and strictly increasing, got "):
        metrics.coverage_histogram(PTS, PTS, edges)


def test_histogram_with_one_edge_and_bin_names() -> None:
    np.testing.assert_array_equal(metrics.coverage_histogram(PTS, PTS[:1], [0.5]), [50.0, 50.0])
    assert metrics._bin_names([0.2, 0.5, 1.0]) == [
        "hist_0.0-0.2_pct",
        "hist_0.2-0.5_pct",
        "hist_0.5-1.0_pct",
        "hist_ge1.0_pct",
    ]
    assert metrics.HIST_KEYS == tuple(metrics._bin_names(metrics.HIST_EDGES_M))


def test_within_shares_are_strictly_closer_than_the_radius() -> None:
    r = metrics.WITHIN_M[0]  # 0.4 m; the points lie on the x axis so that the distances are exact
    y = np.array([[0.0, 0.0, 0.0], [r, 0.0, 0.0], [3.0, 0.0, 0.0]])
    out = metrics.compute_metrics(y[:1], y, y, np.zeros((256, 256), bool))
    assert out[metrics.WITHIN_KEYS[0]] == pytest.approx(100 / 3)  # 0 m is within; exactly r and 3 m are not


def test_aggregate_counts_the_scenes_without_predictions_or_targets() -> None:
    scenes = [{"n_pred": 0.0, "n_target": 5.0}, {"n_pred": 3.0, "n_target": 0.0}, {"n_pred": 0.0}, {}]
    out = metrics.aggregate(scenes)
    assert (out["n_scenes"], out["n_scenes_empty_pred"], out["n_scenes_empty_target"]) == (4.0, 2.0, 1.0)
    assert out["n_pred"] == 1.0 and out["n_target"] == 2.5


def test_scene_metrics_use_the_observed_mask_of_a_mapping_sample() -> None:
    g_bev = np.zeros((256, 256), bool)
    g_bev[50, 128] = True  # the prediction's pixel, observed too
    sample = {"g_xyz": PTS, "y_xyz": PTS, "g_bev": g_bev, "observed_bev": g_bev.copy()}
    pred = np.array([[10.1, 0.1, -1.7]])
    with_obs = metrics.scene_metrics(pred, sample)
    assert (with_obs["acc_obs"], with_obs["n_pred_obs"]) == (1.0, 1.0)
    del sample["observed_bev"]
    assert math.isnan(metrics.scene_metrics(pred, sample)["acc_obs"])


def test_an_empty_list_is_an_empty_point_set_for_the_bev_lookups() -> None:
    i, j, inside = metrics.bev_pixels([])
    assert i.shape == j.shape == inside.shape == (0,)
    assert metrics.on_bev_mask([], np.zeros((256, 256), bool)).shape == (0,)
