import numpy as np
import pytest

from terrain_spec import PreprocessError, PreprocessSpec, preprocess
from terrain_spec.preprocess import crop_roi, fps_indices, naive_fps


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
