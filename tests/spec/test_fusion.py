"""Baseline agreement (terrain_spec/fusion.py): which baseline points a kept network point confirms,
the confidence they carry, and the manifest's `fusion` read back, defaulted and refused."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from terrain_spec import FusionSpec, ManifestError, ModelManifest, PreprocessSpec, TensorSpec, fuse
from terrain_spec.baseline import BaselineConfig


def _pts(*xy: tuple[float, float]) -> np.ndarray:
    return np.array([[x, y, -1.7] for x, y in xy], dtype=np.float32).reshape(-1, 3)


def test_a_baseline_point_is_kept_only_within_the_gap_of_a_kept_network_point() -> None:
    pred = _pts((10.0, 0.0), (20.0, 0.0))
    conf = np.array([0.9, 0.05], dtype=np.float32)  # the second is below the threshold: it confirms nothing
    base = _pts((10.0, 1.5), (10.0, 1.7), (20.0, 0.1), (11.0, 1.0))
    xyz, c = fuse(pred, conf, 0.1, base, gap_m=1.6)
    # kept first, then the confirmed baseline points in their order: 1.5 m and hypot(1, 1) = 1.41 m away;
    # 1.7 m is beyond the gap, and (20, 0.1) sits next to a rejected point only
    np.testing.assert_array_equal(xyz, _pts((10.0, 0.0), (10.0, 1.5), (11.0, 1.0)))
    np.testing.assert_array_equal(c, np.array([0.9, 0.9, 0.9], dtype=np.float32))


def test_a_confirmed_point_carries_its_nearest_kept_points_confidence() -> None:
    pred = _pts((10.0, 0.0), (12.0, 0.0))
    conf = np.array([0.3, 0.8], dtype=np.float32)
    xyz, c = fuse(pred, conf, 0.2, _pts((10.4, 0.0), (11.6, 0.0)), gap_m=1.0)
    assert xyz.shape == (4, 3) and c.tolist() == pytest.approx([0.3, 0.8, 0.3, 0.8])
    # a client raising the threshold to 0.5 on the answer drops the point with the one that confirmed it
    assert xyz[c >= 0.5].tolist() == _pts((12.0, 0.0), (11.6, 0.0)).tolist()


def test_the_distance_is_measured_in_the_birds_eye_view() -> None:
    pred, conf = _pts((10.0, 0.0)), np.array([0.9], dtype=np.float32)
    base = np.array([[10.0, 0.5, 3.0]], dtype=np.float32)  # 4.7 m above, 0.5 m beside
    assert fuse(pred, conf, 0.1, base, gap_m=1.0)[0].shape == (2, 3)


@pytest.mark.parametrize("kept", [False, True])
def test_nothing_kept_or_no_baseline_points_leaves_the_network_answer(kept: bool) -> None:
    pred = _pts((10.0, 0.0), (11.0, 0.0))
    conf = np.array([0.9 if kept else 0.01, 0.01], dtype=np.float32)
    base = _pts((10.0, 0.5)) if not kept else np.zeros((0, 3), np.float32)
    xyz, c = fuse(pred, conf, 0.1, base, gap_m=1.6)
    assert xyz.dtype == np.float32 and c.dtype == np.float32
    assert xyz.shape == ((1, 3) if kept else (0, 3)) and c.shape == (xyz.shape[0],)


def _manifest(fusion: FusionSpec | None) -> dict[str, Any]:
    return ModelManifest(
        name="pointr-terrain",
        version=10,
        model_file="model.pt",
        sha256="ab" * 32,
        inputs=[TensorSpec("points_xyz", "float32", (-1, 128, 3))],
        outputs=[TensorSpec("pred_xyz", "float32", (-1, 64, 3)), TensorSpec("confidence", "float32", (-1, 64))],
        preprocess=PreprocessSpec(n_points=128, min_points=16),
        confidence_threshold=0.15,
        fusion=fusion,
    ).to_dict()


def test_the_fusion_comes_back_from_the_manifest_and_its_absence_writes_no_key() -> None:
    spec = FusionSpec(gap_m=1.2, baseline=BaselineConfig(n_points=3072, sensor_height_m=(0.4, 2.5)))
    d = _manifest(spec)
    assert d["fusion"] == {"kind": "baseline-agreement", "gap_m": 1.2, "baseline": spec.baseline.to_dict()}
    m = ModelManifest.from_dict(copy.deepcopy(d))
    assert m.fusion == spec and m.to_dict() == d
    plain = _manifest(None)
    assert "fusion" not in plain and ModelManifest.from_dict(plain).fusion is None


def test_missing_baseline_settings_take_the_baselines_defaults() -> None:
    d = _manifest(None) | {"fusion": {"gap_m": 0.8}}
    assert ModelManifest.from_dict(d).fusion == FusionSpec(gap_m=0.8, baseline=BaselineConfig())


@pytest.mark.parametrize(
    "fusion, message",
    [
        ({"kind": "average"}, "fusion kind must be one of ('baseline-agreement',), got 'average'"),
        ({"gap_m": 0}, "fusion gap_m must be a distance in (0, 10] metres, got 0.0"),
        ({"gap_m": "far"}, "could not convert string to float: 'far'"),
        ({"baseline": {"n_point": 3072}}, "fusion.baseline has unknown settings ['n_point']"),
        ({"baseline": [1, 2]}, "fusion.baseline must be a JSON object, got list"),
        ({"baseline": {"n_points": 0}}, "fusion.baseline.n_points must be an integer in [1, 1048576], got 0"),
        ([1.6], "fusion must be a JSON object, got list"),
        (
            {"baseline": {"closing_radius_px": "15"}},
            "fusion.baseline.closing_radius_px must be an integer in [0, 64], got '15'",
        ),
        (
            {"baseline": {"closing_radius_px": 1000}},
            "fusion.baseline.closing_radius_px must be an integer in [0, 64], got 1000",
        ),
        (
            {"baseline": {"ransac_iters": True}},
            "fusion.baseline.ransac_iters must be an integer in [1, 10000], got True",
        ),
        ({"baseline": {"d_y_m": -1}}, "fusion.baseline.d_y_m must be a number in [0.0, 10.0], got -1"),
        (
            {"baseline": {"ground_band_m": None}},
            "fusion.baseline.ground_band_m must be a number in [0.01, 1.0], got None",
        ),
        ({"baseline": {"obstacle_min_m": 3.0}}, "obstacle_min_m (3.0) must be below obstacle_max_m (3.0)"),
        (
            {"baseline": {"directions": "up"}},
            "fusion.baseline.directions must be one of ('global', 'local', 'both', 'none')",
        ),
        (
            {"baseline": {"max_extension_m": 0}},
            "fusion.baseline.max_extension_m must be null or a distance in (0, 100] m",
        ),
        ({"baseline": {"sensor_height_m": [3.0, 0.5]}}, "fusion.baseline.sensor_height_m must be [low, high] metres"),
        ({"baseline": {"sensor_height_m": [1.0]}}, "fusion.baseline.sensor_height_m must be [low, high] metres"),
        ({"veto": "cars"}, "fusion veto must be one of ('none', 'seen-nonroad'), got 'cars'"),
        ({"veto": True}, "fusion veto must be one of ('none', 'seen-nonroad'), got True"),
        ({"gap": 1.2}, "fusion has unknown keys ['gap']; expected some of ['baseline', 'gap_m', 'kind', 'veto']"),
    ],
)
def test_a_bad_fusion_is_an_invalid_manifest_naming_what_is_wrong(fusion: Any, message: str) -> None:
    with pytest.raises(ManifestError, match="invalid manifest") as info:
        ModelManifest.from_dict(_manifest(None) | {"fusion": fusion})
    assert message in str(info.value)


def test_the_threshold_and_the_gap_are_inclusive() -> None:
    pred, conf = _pts((10.0, 0.0), (30.0, 0.0)), np.array([0.25, 0.2], dtype=np.float32)
    base = _pts((10.0, 1.0), (30.0, 0.5))  # exactly 1 m from the kept point; beside the rejected one
    xyz, c = fuse(pred, conf, 0.25, base, gap_m=1.0)
    np.testing.assert_array_equal(xyz, _pts((10.0, 0.0), (10.0, 1.0)))
    np.testing.assert_array_equal(c, np.array([0.25, 0.25], dtype=np.float32))


def test_float64_inputs_give_float32_answers() -> None:
    pred, conf = _pts((10.0, 0.0)).astype(np.float64), np.array([0.9])
    for base in (_pts((10.0, 0.5)).astype(np.float64), np.zeros((0, 3))):
        xyz, c = fuse(pred, conf, 0.1, base, gap_m=1.0)
        assert (xyz.dtype, c.dtype) == (np.float32, np.float32)


def test_baseline_points_are_the_geometric_baselines_answer() -> None:
    from terrain_spec import baseline_points
    from terrain_spec.baseline import GeometricBaseline

    # a flat road 1.73 m below the sensor, 20 m ahead and 7 m wide, and a wall on each side
    xs, ys = np.meshgrid(np.arange(0.05, 20.0, 0.1), np.arange(-3.5, 3.5, 0.1), indexing="ij")
    road = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, -1.73)])
    wx, wz = np.meshgrid(np.arange(0.05, 40.0, 0.2), np.arange(-1.7, 1.0, 0.2), indexing="ij")
    walls = [np.column_stack([wx.ravel(), np.full(wx.size, y), wz.ravel()]) for y in (-3.7, 3.7)]
    scan = np.concatenate([road, *walls]).astype(np.float32)
    spec = FusionSpec(baseline=BaselineConfig(n_points=500))
    got = baseline_points(scan, spec)
    assert 0 < got.shape[0] <= 500 and got.dtype == np.float32
    np.testing.assert_array_equal(got, GeometricBaseline(spec.baseline).predict(scan))


def test_the_manifest_reads_back_through_json_and_defaults_the_gap() -> None:
    import json

    spec = FusionSpec(gap_m=10.0, baseline=BaselineConfig(n_points=1, sensor_height_m=(0.4, 2.5)))
    d = json.loads(json.dumps(_manifest(spec)))  # as written to disk: tuples become lists
    assert ModelManifest.from_dict(d).fusion == spec
    assert ModelManifest.from_dict(_manifest(None) | {"fusion": {}}).fusion == FusionSpec()
    with pytest.raises(ManifestError, match=r"fusion gap_m must be a distance in \(0, 10\] metres, got 10.5"):
        ModelManifest.from_dict(_manifest(None) | {"fusion": {"gap_m": 10.5}})


def _street_with_a_parked_car() -> np.ndarray:
    """A flat road 1.73 m below the sensor (x 0-20 m, |y| < 3.5 m), a car's roof 1.43 m above it at
    x 10-14 m, y 1-3 m, a curb's top 0.2 m above it at x 5-6 m, y -3.4 m, and a tree's crown 4 m above the
    road at x 16-17 m, y 0 (over the road: it says nothing about the ground)."""
    xs, ys = np.meshgrid(np.arange(0.05, 20.0, 0.1), np.arange(-3.45, 3.5, 0.1), indexing="ij")
    road = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, -1.73)])
    road = road[~((road[:, 0] > 10) & (road[:, 0] < 14) & (road[:, 1] > 1) & (road[:, 1] < 3))]
    cx, cy = np.meshgrid(np.arange(10.05, 14.0, 0.1), np.arange(1.05, 3.0, 0.1), indexing="ij")
    roof = np.column_stack([cx.ravel(), cy.ravel(), np.full(cx.size, -0.3)])
    curb = np.column_stack([np.arange(5.05, 6.0, 0.1), np.full(10, -3.35), np.full(10, -1.53)])
    crown = np.column_stack([np.arange(16.05, 17.0, 0.1), np.full(10, 0.05), np.full(10, 2.27)])
    return np.concatenate([road, roof, curb, crown]).astype(np.float32)


def test_the_veto_pixels_are_where_the_scan_sees_something_raised_and_the_points_stay_the_baselines() -> None:
    from terrain_spec import baseline_evidence
    from terrain_spec.baseline import GeometricBaseline
    from terrain_spec.grid import rasterize

    scan = _street_with_a_parked_car()
    # no d_y buffer: the closed visible road itself, thinned to 60 points (the defaults would give none here)
    spec = FusionSpec(baseline=BaselineConfig(n_points=60, d_y_m=0.0), veto="seen-nonroad")
    points, veto_bev = baseline_evidence(scan, spec)
    np.testing.assert_array_equal(points, GeometricBaseline(spec.baseline).predict(scan))  # the same points
    assert points.shape == (60, 3)  # the spec's baseline settings, not the defaults
    assert veto_bev is not None and veto_bev.shape == (256, 256) and veto_bev.dtype == np.bool_
    raised = rasterize(scan[(scan[:, 2] > -1.6) & (scan[:, 2] < 1.0)])
    assert (veto_bev == raised).all()  # the car's and the curb's pixels; no road pixel, not the crown's
    assert veto_bev[50:70, 133:143].all() and veto_bev[25:30, 111].all() and not veto_bev[80:85, 128].any()
    # no veto asked for: the same points, no pixels
    plain_points, none = baseline_evidence(scan, FusionSpec(baseline=BaselineConfig(n_points=60, d_y_m=0.0)))
    assert none is None and np.array_equal(plain_points, points)


def test_a_vetoed_network_point_is_dropped_and_confirms_nothing() -> None:
    from terrain_spec.fusion import vetoed

    veto = np.zeros((256, 256), dtype=bool)
    veto[50:70, 133:143] = True  # x 10-14 m, y 1-3 m: the parked car's pixels
    pred = _pts((12.0, 2.0), (12.0, 0.5), (25.0, 0.0), (-1.0, 2.0))  # on the car, beside it, far, behind the grid
    assert vetoed(pred, veto).tolist() == [True, False, False, False]
    conf = np.full(4, 0.9, dtype=np.float32)
    # near the vetoed point only; near the one beside the car; on the car, beside a kept point
    base = _pts((12.5, 3.0), (12.0, -0.5), (12.0, 1.2))
    xyz, c = fuse(pred, conf, 0.1, base, gap_m=1.2, veto_bev=veto)
    np.testing.assert_array_equal(xyz, _pts((12.0, 0.5), (25.0, 0.0), (-1.0, 2.0), (12.0, -0.5)))
    assert c.tolist() == pytest.approx([0.9] * 4)
    # without the veto the point on the car stays and confirms the baseline points near it
    assert fuse(pred, conf, 0.1, base, gap_m=1.2)[0].shape == (7, 3)
    # a zero gap: the kept points alone, vetoed ones dropped (fusion_nested.py's "network alone" row), even
    # a baseline point right under a kept one
    under = np.concatenate([base, pred[1:2]])
    np.testing.assert_array_equal(fuse(pred, conf, 0.1, under, 0.0, veto)[0], pred[1:])
    # the threshold still applies beside the veto: a point below it stays out, vetoed or not
    low = conf.copy()
    low[2] = 0.05
    np.testing.assert_array_equal(fuse(pred, low, 0.1, base, 0.0, veto)[0], pred[[1, 3]])


def test_timed_baseline_is_the_evidence_and_its_run_time() -> None:
    from terrain_spec import baseline_evidence
    from terrain_spec.fusion import timed_baseline

    scan = _street_with_a_parked_car()
    spec = FusionSpec(baseline=BaselineConfig(n_points=60, d_y_m=0.0), veto="seen-nonroad")
    points, veto_bev, seconds = timed_baseline(scan, spec)
    want_points, want_veto = baseline_evidence(scan, spec)
    np.testing.assert_array_equal(points, want_points)
    assert veto_bev is not None and want_veto is not None and np.array_equal(veto_bev, want_veto)
    assert 0.0 < seconds < 10.0


def test_no_road_in_view_names_no_veto_pixel() -> None:
    """A cloud 1-3 m above the sensor: no ground plane at the sensor's height, so the baseline cannot tell
    road from anything, and the network's points stay."""
    from terrain_spec import baseline_evidence

    rng = np.random.default_rng(0)
    scan = np.column_stack([rng.uniform(1, 50, 5000), rng.uniform(-25, 25, 5000), rng.uniform(1, 3, 5000)])
    points, veto_bev = baseline_evidence(scan.astype(np.float32), FusionSpec(veto="seen-nonroad"))
    assert points.shape == (0, 3) and veto_bev is not None and not veto_bev.any()


def test_a_veto_comes_back_from_the_manifest_and_none_writes_no_key() -> None:
    import json

    spec = FusionSpec(gap_m=1.6, baseline=BaselineConfig(n_points=3072, directions="none"), veto="seen-nonroad")
    d = json.loads(json.dumps(_manifest(spec)))
    assert d["fusion"]["veto"] == "seen-nonroad" and ModelManifest.from_dict(d).fusion == spec
    assert "veto" not in _manifest(FusionSpec())["fusion"]  # v10's and v11's manifests, as they were written
    assert ModelManifest.from_dict(_manifest(None) | {"fusion": {"veto": "none"}}).fusion == FusionSpec()
