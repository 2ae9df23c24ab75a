"""The loss terms on hand-made cases where the two chamfer directions, and inside/outside the masks,
give different numbers; and their gradients against finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from terrain.model.loss import LossConfig, terrain_loss
from terrain.train.dataset import nearest_target_table

Z = -1.7
CFG = LossConfig(w_rep=0, w_dcd=0, w_conf=0, w_anchor=0, mask_delta=3.0)


def _loss(pred: list, targets: list, mask: np.ndarray | None = None, grid: bool = False, requires_grad: bool = False):
    p = torch.tensor([pred], dtype=torch.float64, requires_grad=requires_grad)
    y = torch.tensor([targets], dtype=torch.float64)
    m = torch.ones(1, 256, 256, dtype=torch.long) if mask is None else torch.from_numpy(mask)[None].long()
    table = torch.from_numpy(nearest_target_table(np.asarray(targets, np.float32)))[None].double() if grid else None
    conf = torch.full(p.shape[:2], 0.5, dtype=torch.float64)
    return p, terrain_loss(p, conf, y, torch.tensor([True]), m, 1, CFG, y_near_bev=table)


@pytest.mark.parametrize("grid", [False, True], ids=["exact", "bev_table"])
def test_target_to_prediction_term_covers_every_target(grid: bool) -> None:
    # one prediction, two targets: p -> Y is 0.5 m, Y -> p is (0.5 + 3.5) / 2 = 2.0 m. Swapping the
    # direction of cd_tp (p -> Y again) would give 0.5 and lose the coverage term.
    _, t = _loss([[10.1, 0.1, Z]], [[10.1, 0.6, Z], [10.1, 3.6, Z]], grid=grid)
    assert float(t["cd_tp"]) == pytest.approx(2.0, abs=1e-3)
    assert float(t["cd_pt"]) == pytest.approx(0.5, abs=0.15 if grid else 1e-3)  # the table is exact to a pixel


def test_mask_penalty_applies_outside_the_masks_only() -> None:
    mask = np.zeros((256, 256), np.int64)
    mask[50, 128] = 1  # x in [10, 10.2), y in [0, 0.2): the first prediction's pixel
    # the penalised (outside) point is at another distance (2.0 m) than the unpenalised one (1.0 m)
    _, t = _loss([[10.1, 0.1, Z], [20.1, 0.1, Z]], [[11.1, 0.1, Z], [22.1, 0.1, Z]], mask)
    assert float(t["cd_pt"]) == pytest.approx((1.0 * 1.0 + 3.0 * 2.0) / 2, abs=1e-3)  # inside-penalty: 2.5
    assert float(t["in_mask_frac"]) == 0.5


def _finite_difference(pred: list, targets: list, mask: np.ndarray, term: str, eps: float = 1e-4) -> np.ndarray:
    base = np.asarray(pred, np.float64)
    grad = np.zeros_like(base)
    for i in np.ndindex(base.shape):
        hi, lo = base.copy(), base.copy()
        hi[i] += eps
        lo[i] -= eps
        grad[i] = (
            float(_loss(hi.tolist(), targets, mask)[1][term]) - float(_loss(lo.tolist(), targets, mask)[1][term])
        ) / (2 * eps)
    return grad


@pytest.mark.parametrize("term", ["cd_pt", "cd_tp", "total"])
def test_gradients_match_finite_differences_and_pull_toward_the_targets(term: str) -> None:
    mask = np.zeros((256, 256), np.int64)
    mask[50, 128] = 1
    pred = [[10.1, 0.1, Z], [20.1, 0.1, Z + 0.3]]  # inside the mask, and outside it
    targets = [[11.1, 0.1, Z], [22.1, 0.5, Z]]
    p, t = _loss(pred, targets, mask, requires_grad=True)
    t[term].backward()
    grad = p.grad[0].numpy()
    np.testing.assert_allclose(grad, _finite_difference(pred, targets, mask, term), atol=1e-5)
    assert np.abs(grad).sum() > 0.1, f"{term} has no gradient"
    # a gradient step moves each prediction toward its nearest target
    step = np.asarray(pred) - 0.1 * grad
    before = [min(np.linalg.norm(np.subtract(q, y)) for y in targets) for q in pred]
    after = [min(np.linalg.norm(q - np.asarray(y)) for y in targets) for q in step]
    assert all(a < b for a, b in zip(after, before, strict=True)), (before, after)
    if term == "cd_pt":  # the outside point's pull is delta = 3 times its unit direction, over M = 2
        d = np.subtract(pred[1], targets[1])
        np.testing.assert_allclose(grad[1], 3.0 * d / np.linalg.norm(d) / 2, atol=1e-6)
