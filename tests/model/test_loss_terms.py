"""Every loss term against a slow, obviously correct reference, and `terrain_loss` wiring them together:
each term is its own function's value averaged over the valid samples, off terms are exactly zero, and
the total is the weighted sum (weights chosen distinct so that a swapped or dropped weight shows)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from terrain.model.loss import LossConfig, density_aware_cd, nearest, repulsion, terrain_loss

ALPHA = 2.0


def _naive_dcd(pred: np.ndarray, y: np.ndarray, alpha: float) -> float:
    """Density-aware CD of one sample by loops: each prediction weighs 1 / (how many predictions chose
    its nearest target), and the other way round."""
    d = np.linalg.norm(pred[:, None] - y[None], axis=-1)
    ip, iy = d.argmin(1), d.argmin(0)
    hits_y, hits_p = np.bincount(ip, minlength=len(y)), np.bincount(iy, minlength=len(pred))
    t_p = np.mean([1 - np.exp(-alpha * d[i, ip[i]]) / max(hits_y[ip[i]], 1) for i in range(len(pred))])
    t_y = np.mean([1 - np.exp(-alpha * d[iy[j], j]) / max(hits_p[iy[j]], 1) for j in range(len(y))])
    return 0.5 * (t_p + t_y)


def _naive_repulsion(pred: np.ndarray, h_m: float, k: int) -> float:
    """Mean relu(h - d) over each point's k nearest other points, by brute force over the whole set."""
    d = np.linalg.norm(pred[:, None] - pred[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.maximum(h_m - np.sort(d, axis=1)[:, :k], 0).mean())


def _piled_up(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Predictions crowding some targets and missing others: the density weights differ from 1."""
    rng = np.random.default_rng(seed)
    y = np.column_stack([rng.uniform(5, 15, 7), rng.uniform(-3, 3, 7), np.full(7, -1.7)])
    pred = np.concatenate([y[:2].repeat(4, 0), y[2:4]]) + rng.normal(0, 0.2, (10, 3))
    return pred, y


def test_density_aware_cd_matches_a_naive_reference() -> None:
    pairs = [_piled_up(seed) for seed in range(3)]
    pred = torch.tensor(np.stack([p for p, _ in pairs]))
    y = torch.tensor(np.stack([t for _, t in pairs]))
    dist_p, idx_p, dist_y, idx_y = nearest(pred, y)
    got = density_aware_cd(dist_p, idx_p, dist_y, idx_y, ALPHA)
    want = [_naive_dcd(p, t, ALPHA) for p, t in pairs]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6)
    # the same with target ids given explicitly (the BEV-table path passes 65536 pixel ids)
    np.testing.assert_allclose(density_aware_cd(dist_p, idx_p, dist_y, idx_y, ALPHA, 7).numpy(), want, rtol=1e-6)
    np.testing.assert_allclose(density_aware_cd(dist_p, idx_p, dist_y, idx_y, ALPHA, 50).numpy(), want, rtol=1e-6)


def _patches(n_queries: int, s: int, seed: int) -> np.ndarray:
    """Q patches of S points along a road, query-major like TerrainNet's output; 0.5 m apart so that
    a point's 4 nearest others span its own and both neighbouring patches."""
    rng = np.random.default_rng(seed)
    centres = np.column_stack([10 + 0.5 * np.arange(n_queries), np.zeros(n_queries), np.full(n_queries, -1.7)])
    return (centres[:, None] + rng.normal(0, 0.08, (n_queries, s, 3))).reshape(-1, 3)


@pytest.mark.parametrize(("n_queries", "s", "k", "coarse_k"), [(8, 2, 4, 3), (6, 4, 5, 2), (5, 3, 3, 2)])
def test_repulsion_matches_brute_force_knn_when_patches_are_local(
    n_queries: int, s: int, k: int, coarse_k: int
) -> None:
    pts = np.stack([_patches(n_queries, s, seed) for seed in range(2)])
    got = repulsion(torch.tensor(pts), n_queries, 1.0, k, coarse_k)
    np.testing.assert_allclose(got.numpy(), [_naive_repulsion(p, 1.0, k) for p in pts], rtol=1e-6, atol=1e-9)


def _batch() -> dict:
    """Three samples, the middle one invalid (its terms must not count); 8 queries x 2 points each."""
    preds, ys = [], []
    for seed in range(3):
        pred, y = _piled_up(seed)
        preds.append(np.concatenate([pred, pred[:6] + 0.05]))  # 16 = 8 queries x 2
        ys.append(y)
    rng = np.random.default_rng(9)
    mask = np.zeros((3, 256, 256), np.int64)
    mask[:, 25:60, 100:156] = 1  # x in [5, 12), y in [-5.6, 5.6): some predictions inside, some not
    return dict(
        pred=torch.tensor(np.stack(preds)),
        conf=torch.tensor(rng.uniform(0.05, 0.95, (3, 16))),
        y=torch.tensor(np.stack(ys)),
        valid=torch.tensor([True, False, True]),
        mask=torch.from_numpy(mask),
        anchor_logits=torch.tensor(rng.normal(0, 1, (3, 5))),
        anchor_target=torch.tensor(rng.uniform(0, 1, (3, 5)) > 0.5),
    )


CFG = LossConfig(
    w_pt=1.3,
    w_tp=0.7,
    mask_delta=3.0,
    w_dcd=0.4,
    dcd_alpha_per_m=ALPHA,
    w_rep=0.6,
    rep_h_m=1.0,
    rep_k=4,
    rep_coarse_k=3,
    w_anchor=0.35,
    w_conf=0.9,
    conf_radius_m=0.25,
)


def test_every_term_is_its_reference_over_the_valid_samples_and_the_total_their_weighted_sum() -> None:
    b = _batch()
    t = terrain_loss(
        b["pred"],
        b["conf"],
        b["y"],
        b["valid"],
        b["mask"],
        8,
        CFG,
        anchor_logits=b["anchor_logits"],
        anchor_target=b["anchor_target"],
    )
    pred, y, ok = b["pred"].numpy(), b["y"].numpy(), [0, 2]
    d = [np.linalg.norm(pred[i][:, None] - y[i][None], axis=-1) for i in range(3)]
    inside = (pred[..., 0] >= 5) & (pred[..., 0] < 12) & (pred[..., 1] >= -5.6) & (pred[..., 1] < 5.6)
    delta = np.where(inside, 1.0, 3.0)
    assert 0 < inside[ok].mean() < 1, "the case needs points inside and outside the masks"
    want = {
        "cd_pt": np.mean([(delta[i] * d[i].min(1)).mean() for i in ok]),
        "cd_tp": np.mean([d[i].min(0).mean() for i in ok]),
        "dcd": np.mean([_naive_dcd(pred[i], y[i], ALPHA) for i in ok]),
        # these predictions are not local patches, so the reference is the function tested above; it needs
        # no target, so every sample counts
        "rep": float(repulsion(b["pred"], 8, 1.0, 4, 3).mean()),
    }
    conf_target = np.stack([d[i].min(1) < 0.25 for i in range(3)]) & b["valid"].numpy()[:, None]
    assert 0 < conf_target.mean() < 1
    want["conf"] = float(F.binary_cross_entropy(b["conf"], torch.tensor(conf_target, dtype=torch.float64)))
    want["anchor"] = float(F.binary_cross_entropy_with_logits(b["anchor_logits"], b["anchor_target"].double()))
    for name, value in want.items():
        assert float(t[name]) == pytest.approx(value, rel=1e-6), name
    total = sum(
        w * want[n]
        for n, w in [("cd_pt", 1.3), ("cd_tp", 0.7), ("dcd", 0.4), ("rep", 0.6), ("conf", 0.9), ("anchor", 0.35)]
    )
    assert float(t["total"]) == pytest.approx(total, rel=1e-6)
    assert float(t["in_mask_frac"]) == pytest.approx(inside.mean())


def test_terms_that_are_switched_off_are_exactly_zero() -> None:
    b = _batch()
    off = LossConfig(w_dcd=0.0, w_rep=0.0)
    t = terrain_loss(b["pred"], b["conf"], b["y"], b["valid"], b["mask"], 8, off)  # and no anchors given
    assert float(t["dcd"]) == float(t["rep"]) == float(t["anchor"]) == 0.0
    assert t["dcd"].dtype == t["rep"].dtype == t["anchor"].dtype == b["pred"].dtype
    empty = torch.zeros(3, 0, dtype=torch.float64)  # a model without anchors emits (B, 0) scores
    t0 = terrain_loss(
        b["pred"], b["conf"], b["y"], b["valid"], b["mask"], 8, off, anchor_logits=empty, anchor_target=empty.bool()
    )
    assert float(t0["anchor"]) == 0.0
    on = terrain_loss(b["pred"], b["conf"], b["y"], b["valid"], b["mask"], 8, CFG)
    assert float(on["dcd"]) > 0 and float(on["rep"]) > 0
    assert float(t["total"]) == pytest.approx(float(t["cd_pt"] + t["cd_tp"] + t["conf"]), rel=1e-9)


def test_bev_pixel_ids_clamp_points_off_the_grid_onto_its_border() -> None:
    from terrain.model.loss import bev_pixel_ids

    pts = torch.tensor([[[-1.0, -30.0, 0.0], [60.0, 30.0, 0.0], [0.1, 25.5, 0.0], [51.1, -25.5, 0.0]]])
    assert bev_pixel_ids(pts).tolist() == [[0, 255 * 256 + 255, 255, 255 * 256]]


def test_the_bev_table_path_gives_finite_terms_for_every_sample_and_zero_for_exact_hits() -> None:
    from terrain.model.loss import nearest_on_grid, nearest_one_way
    from terrain.train.dataset import nearest_target_table

    b = _batch()
    tables = torch.stack([torch.from_numpy(nearest_target_table(y.astype(np.float32))) for y in b["y"].numpy()])
    t = terrain_loss(b["pred"], b["conf"], b["y"], b["valid"], b["mask"], 8, CFG, y_near_bev=tables.double())
    assert all(torch.isfinite(v).all() for v in t.values()) and float(t["dcd"]) > 0
    # a prediction exactly on its pixel's table entry, and a target exactly on a prediction: distance 0, not NaN
    hit = tables[0, 60, 128].double().reshape(1, 1, 3)
    d, _ = nearest_on_grid(hit, tables[:1].double())
    assert float(d) == pytest.approx(0.0, abs=1e-3)
    d1, idx = nearest_one_way(b["y"], b["y"].flip(1))  # three samples: the centring keeps its batch axis
    assert torch.isfinite(d1).all() and float(d1.max()) == pytest.approx(0.0, abs=1e-3)
    assert idx[0].tolist() == list(range(6, -1, -1))


def test_confidences_of_exactly_0_and_1_are_clamped_and_a_single_anchor_counts() -> None:
    b = _batch()
    conf = b["conf"].clone()
    conf[0, 0], conf[0, 1] = 0.0, 1.0
    t = terrain_loss(
        b["pred"],
        conf,
        b["y"],
        b["valid"],
        b["mask"],
        8,
        CFG,
        anchor_logits=b["anchor_logits"][:, :1],
        anchor_target=b["anchor_target"][:, :1],
    )
    clamped = conf.clamp(1e-6, 1 - 1e-6)
    d = torch.cdist(b["pred"], b["y"]).min(dim=2).values
    target = ((d < 0.25) & b["valid"][:, None]).double()
    assert float(t["conf"]) == pytest.approx(float(F.binary_cross_entropy(clamped, target)), rel=1e-9)
    want = F.binary_cross_entropy_with_logits(b["anchor_logits"][:, :1], b["anchor_target"][:, :1].double())
    assert float(t["anchor"]) == pytest.approx(float(want), rel=1e-9) and float(t["anchor"]) > 0


def _candidate_repulsion(pred: np.ndarray, n_queries: int, h_m: float, k: int, coarse_k: int) -> float:
    """`repulsion`'s approximation by loops: a point's candidates are the other points of the coarse_k + 1
    patches whose centroids are nearest its own patch's centroid (its own patch first); it takes its k
    nearest candidates, or all of them when there are fewer."""
    s = len(pred) // n_queries
    patches = pred.reshape(n_queries, s, 3)
    centres = patches.mean(axis=1)
    kc = min(coarse_k + 1, n_queries)
    hinges = []
    for q in range(n_queries):
        near = np.argsort(np.linalg.norm(centres - centres[q], axis=1))[:kc]
        cand = patches[near].reshape(-1, 3)
        for i in range(s):
            d = np.delete(np.linalg.norm(cand - patches[q, i], axis=1), int(np.flatnonzero(near == q)[0]) * s + i)
            hinges.extend(np.maximum(h_m - np.sort(d)[:k], 0))
    return float(np.mean(hinges))


def _overlapping_patches(seed: int) -> np.ndarray:
    """6 patches of 3 points whose spread (1.5 m) is larger than their spacing (1 m): a point's true nearest
    neighbours often lie in patches whose centroids are not among the nearest."""
    rng = np.random.default_rng(seed)
    centres = np.column_stack([10 + np.arange(6.0), np.zeros(6), np.full(6, -1.7)])
    return (centres[:, None] + rng.normal(0, 1.5, (6, 3, 3))).reshape(-1, 3)


@pytest.mark.parametrize(("k", "coarse_k"), [(3, 1), (2, 2), (10, 1)])  # k = 10: more than the 5 candidates
def test_repulsion_searches_only_the_candidate_patches_of_the_nearest_centroids(k: int, coarse_k: int) -> None:
    pts = np.stack([_overlapping_patches(seed) for seed in range(3)])
    want = [_candidate_repulsion(p, 6, 2.0, k, coarse_k) for p in pts]
    assert want != pytest.approx([_naive_repulsion(p, 2.0, k) for p in pts]), "the case must tell the two apart"
    got = repulsion(torch.tensor(pts), 6, 2.0, k, coarse_k)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6, atol=1e-9)


def test_repulsion_builds_its_index_tensors_on_the_predictions_device() -> None:
    # the meta device stands in for a GPU: a helper tensor made on the CPU cannot meet a meta tensor
    pred = torch.empty(2, 8 * 2, 3, device="meta")
    out = repulsion(pred, 8, 1.0, 4, 3)
    assert out.device.type == "meta" and tuple(out.shape) == (2,)


def test_a_prediction_exactly_at_the_confidence_radius_is_a_negative_strictly_closer_a_positive() -> None:
    pred = torch.tensor([[[10.0, 0.0, -1.7], [10.3, 0.0, -1.7]]])  # on the target, and ~0.3 m from it
    y, valid, mask = torch.tensor([[[10.0, 0.0, -1.7]]]), torch.tensor([True]), torch.zeros(1, 256, 256)
    conf = torch.tensor([[0.7, 0.6]])
    radius_m = float(nearest(pred, y)[0][0, 1])  # the distance the loss measures for the second point

    def conf_term(r: float) -> float:
        return float(terrain_loss(pred, conf, y, valid, mask, 1, LossConfig(conf_radius_m=r))["conf"])

    assert conf_term(radius_m) == pytest.approx(-(np.log(0.7) + np.log(1 - 0.6)) / 2, rel=1e-5)  # targets 1, 0
    inside_m = float(np.nextafter(np.float32(radius_m), np.float32(1)))
    assert conf_term(inside_m) == pytest.approx(-(np.log(0.7) + np.log(0.6)) / 2, rel=1e-5)  # targets 1, 1
