"""Loss terms on hand-made cases and against a naive chamfer."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from terrain.data.bev import in_mask
from terrain.model.loss import (
    LossConfig,
    bev_mask_lookup,
    density_aware_cd,
    nearest,
    nearest_on_grid,
    repulsion,
    terrain_loss,
)


def naive_nn(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """For each row of (Na, 3) a, the Euclidean distance to its nearest row of (Nb, 3) b (loops)."""
    return torch.tensor([min(float(torch.linalg.norm(p.double() - q.double())) for q in b) for p in a])


@pytest.mark.parametrize(("na", "nb"), [(1, 1), (9, 23), (40, 17)])
def test_nearest_matches_naive_chamfer(na: int, nb: int) -> None:
    g = torch.Generator().manual_seed(na)
    a = torch.randn(2, na, 3, generator=g) * 5 + torch.tensor([30.0, -10.0, 0.0])  # far from the origin
    b = torch.randn(2, nb, 3, generator=g) * 5 + torch.tensor([30.0, -10.0, 0.0])
    da, ia, db, ib = nearest(a, b)
    for k in range(2):
        assert np.allclose(da[k].numpy(), naive_nn(a[k], b[k]).numpy(), atol=1e-4)
        assert np.allclose(db[k].numpy(), naive_nn(b[k], a[k]).numpy(), atol=1e-4)
        assert np.allclose(da[k].numpy(), torch.linalg.norm(a[k] - b[k][ia[k]], dim=-1).numpy(), atol=1e-5)
        assert np.allclose(db[k].numpy(), torch.linalg.norm(b[k] - a[k][ib[k]], dim=-1).numpy(), atol=1e-5)


def test_nearest_gradient_moves_points_towards_targets() -> None:
    a = torch.tensor([[[1.0, 0.0, 0.0]]], requires_grad=True)
    b = torch.tensor([[[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]])
    da, _, _, _ = nearest(a, b)
    da.sum().backward()
    assert torch.allclose(a.grad, torch.tensor([[[1.0, 0.0, 0.0]]]), atol=1e-3)  # d|p - 0|/dp = unit vector


def test_bev_mask_lookup_agrees_with_data_bev() -> None:
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(-2, 54, 4000), rng.uniform(-28, 28, 4000), rng.uniform(-2, 2, 4000)], 1)
    mask = (rng.random((256, 256)) < 0.3).astype(np.int32) * 7
    ours = bev_mask_lookup(torch.from_numpy(pts).float()[None], torch.from_numpy(mask)[None])[0].numpy()
    assert (ours == in_mask(pts.astype(np.float32), mask)).all()
    assert not ours[(pts[:, 0] < 0) | (pts[:, 0] >= 51.2)].any()  # outside the grid = outside every mask


def _one_target_case(delta: float):
    """Two predictions, both 1 m from the single target; only the second is outside the mask."""
    pred = torch.tensor([[[10.0, 1.0, 0.0], [10.0, -1.0, 0.0]]])
    y = torch.tensor([[[10.0, 0.0, 0.0]]])
    mask = torch.zeros(1, 256, 256, dtype=torch.int32)
    mask[0, 50, 128:134] = 3  # x in [10, 10.2), y in [0, 1.2): holds prediction 0 only
    cfg = LossConfig(mask_delta=delta, w_rep=0.0, w_conf=0.0, w_dcd=0.0)
    conf = torch.full((1, 2), 0.5)
    return terrain_loss(pred, conf, y, torch.tensor([True]), mask, 1, cfg)


def test_mask_penalty_multiplies_exactly_the_points_outside_the_masks() -> None:
    base = _one_target_case(1.0)
    pen = _one_target_case(5.0)
    assert float(base["cd_pt"]) == pytest.approx(1.0, abs=1e-4)  # mean(1, 1)
    assert float(pen["cd_pt"]) == pytest.approx((1.0 + 5.0) / 2, abs=1e-4)  # only point 1 is outside
    assert float(pen["cd_tp"]) == pytest.approx(1.0, abs=1e-4)  # the target -> prediction term is unpenalised
    assert float(pen["in_mask_frac"]) == pytest.approx(0.5)
    assert float(pen["total"]) == pytest.approx(3.0 + 1.0, abs=1e-4)


def test_weights_scale_their_terms() -> None:
    pred = torch.randn(2, 32, 3) * 3 + 20
    y = torch.randn(2, 50, 3) * 3 + 20
    args = (
        pred,
        torch.full((2, 32), 0.5),
        y,
        torch.tensor([True, True]),
        torch.ones(2, 256, 256, dtype=torch.int32),
        2,
    )
    t1 = terrain_loss(*args, LossConfig(w_pt=1, w_tp=1, w_rep=0, w_conf=0))
    t2 = terrain_loss(*args, LossConfig(w_pt=2, w_tp=0.5, w_rep=0, w_conf=0))
    assert float(t2["total"]) == pytest.approx(2 * float(t1["cd_pt"]) + 0.5 * float(t1["cd_tp"]), rel=1e-5)


def test_empty_targets_train_confidence_towards_zero_only() -> None:
    pred = torch.randn(1, 16, 3, requires_grad=True)
    conf = torch.full((1, 16), 0.9, requires_grad=True)
    t = terrain_loss(
        pred, conf, torch.zeros(1, 8, 3), torch.tensor([False]), torch.zeros(1, 256, 256), 1, LossConfig(w_rep=0.0)
    )
    assert float(t["cd_pt"].detach()) == 0.0 and float(t["cd_tp"].detach()) == 0.0
    t["total"].backward()
    assert (conf.grad > 0).all()  # lowering the confidence lowers the loss


def test_confidence_target_is_distance_to_y() -> None:
    y = torch.tensor([[[0.0, 0.0, 0.0]]])
    pred = torch.tensor([[[0.1, 0.0, 0.0], [3.0, 0.0, 0.0]]])
    good = terrain_loss(
        pred,
        torch.tensor([[0.99, 0.01]]),
        y,
        torch.tensor([True]),
        torch.ones(1, 256, 256),
        1,
        LossConfig(conf_radius_m=0.5),
    )
    bad = terrain_loss(
        pred,
        torch.tensor([[0.01, 0.99]]),
        y,
        torch.tensor([True]),
        torch.ones(1, 256, 256),
        1,
        LossConfig(conf_radius_m=0.5),
    )
    assert float(good["conf"]) < 0.02 < 4.0 < float(bad["conf"])


def test_repulsion_is_zero_for_spread_points_and_h_for_coincident_ones() -> None:
    gx, gy = torch.meshgrid(torch.arange(8.0), torch.arange(8.0), indexing="ij")
    spread = torch.stack([gx.reshape(-1), gy.reshape(-1), torch.zeros(64)], -1)[None]  # 1 m grid, 4 patches of 16
    assert float(repulsion(spread, 4, h_m=0.4, k=4, coarse_k=3)[0]) == 0.0
    collapsed = torch.zeros(1, 64, 3)
    assert float(repulsion(collapsed, 4, h_m=0.4, k=4, coarse_k=3)[0]) == pytest.approx(0.4, abs=1e-3)


def test_density_aware_cd_prefers_one_to_one_matches() -> None:
    y = torch.tensor([[[0.0, 0, 0], [10.0, 0, 0]]])
    one_to_one = torch.tensor([[[0.0, 0, 0], [10.0, 0, 0]]])
    piled = torch.tensor([[[0.0, 0, 0], [0.0, 0, 0]]])
    d1 = density_aware_cd(*nearest(one_to_one, y), alpha=1.0)
    d2 = density_aware_cd(*nearest(piled, y), alpha=1.0)
    assert float(d1[0]) == pytest.approx(0.0, abs=1e-3)
    assert float(d2[0]) > 0.5


def test_loss_config_roundtrip_rejects_unknown_keys() -> None:
    cfg = LossConfig(w_rep=0.3)
    assert LossConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown LossConfig keys"):
        LossConfig.from_dict({"w_nope": 1})


def test_grid_lookup_matches_exact_search_to_the_pixel() -> None:
    from terrain.train.dataset import nearest_target_table

    rng = np.random.default_rng(3)
    # targets on voxel centres of a road patch (one voxel per column), predictions scattered around it
    cols = np.unique(np.stack([rng.integers(60, 120, 500), rng.integers(100, 160, 500)], 1), axis=0)
    y = np.stack([(cols[:, 0] + 0.5) * 0.2, -25.6 + (cols[:, 1] + 0.5) * 0.2, np.full(len(cols), -1.7)], 1)
    y = y.astype(np.float32)
    pred = np.stack([rng.uniform(5, 30, 300), rng.uniform(-8, 8, 300), rng.uniform(-2, -1, 300)], 1).astype(np.float32)
    table = torch.from_numpy(nearest_target_table(y))[None]
    grid_d, _ = nearest_on_grid(torch.from_numpy(pred)[None], table)
    exact = naive_nn(torch.from_numpy(pred), torch.from_numpy(y))
    assert float((grid_d[0] - exact).abs().max()) < 0.2 * 2**0.5  # within one pixel diagonal


def test_training_path_equals_exact_path_when_targets_are_column_centres() -> None:
    from terrain.train.dataset import nearest_target_table

    gx, gy = np.meshgrid(np.arange(100, 140), np.arange(120, 136), indexing="ij")
    y = np.stack([(gx.ravel() + 0.5) * 0.2, -25.6 + (gy.ravel() + 0.5) * 0.2, np.full(gx.size, -1.7)], 1)
    y_t = torch.from_numpy(y.astype(np.float32))[None]
    pred = y_t[:, ::5] + torch.tensor([0.0, 0.0, 0.3])  # 0.3 m above a target column each
    args = (pred, torch.full(pred.shape[:2], 0.5), y_t, torch.tensor([True]), torch.ones(1, 256, 256), 1)
    cfg = LossConfig(w_rep=0.0)
    exact = terrain_loss(*args, cfg)
    grid = terrain_loss(*args, cfg, torch.from_numpy(nearest_target_table(y.astype(np.float32)))[None])
    assert float(grid["cd_pt"]) == pytest.approx(float(exact["cd_pt"]), abs=1e-4) == pytest.approx(0.3, abs=1e-4)
    assert float(grid["cd_tp"]) == pytest.approx(float(exact["cd_tp"]), abs=1e-4)
