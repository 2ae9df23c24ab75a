"""Training loss: masked symmetric chamfer distance (seed Eq. 1-2) + spread terms + confidence.

All distances are Euclidean (L2 norm, not squared) in metres, as Eq. 1 writes ||p - g||.

    L = w_pt  * mean_p  Delta_p * min_y ||p - y||      (prediction -> target, Eq. 2 mask penalty)
      + w_tp  * mean_y  min_p ||y - p||                (target -> prediction: coverage)
      + w_dcd * DCD(P, Y)                              (density-aware CD, Wu et al. 2021; optional)
      + w_rep * mean_p mean_{k nearest p'} relu(h - ||p - p'||)   (repulsion: no tight clusters)
      + w_conf * BCE(confidence_p, [min_y ||p - y|| < conf_radius_m])
      + w_anchor * BCE(anchor score, [anchor cell holds a target])   (anchor query mode)

Delta_p = mask_delta when the predicted point p falls outside every target mask (BEV pixel with
cluster id 0, or outside the BEV grid), else 1 - the seed's matrix Delta of Eq. 2, applied per
predicted point to its chamfer term. Samples without any target (Y empty) only train confidence
towards 0 (and repulsion), so a scene with no hidden road learns to return few confident points.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from terrain.model.ops import index_points, knn, square_distance
from terrain_spec.grid import BEV_PIXEL_M, BEV_SHAPE, VOLUME_MIN_M

# BEV grid of the target cache (terrain_spec.grid): pixel (i, j) covers x in [x0 + 0.2 i, ...),
# y in [y0 + 0.2 j, ...); the formulas below are its torch form.
BEV_X0_M, BEV_Y0_M = VOLUME_MIN_M[0], VOLUME_MIN_M[1]
BEV_SIZE = BEV_SHAPE[0]


@dataclass
class LossConfig:
    w_pt: float = 1.0
    w_tp: float = 1.0
    mask_delta: float = 3.0  # Eq. 2 multiplier for predicted points outside the target masks
    w_dcd: float = 0.0
    dcd_alpha_per_m: float = 2.0
    w_rep: float = 0.0  # v1: 1 (grid patches cannot pile up, so v2 needs no repulsion)
    rep_h_m: float = 0.3  # repulsion radius: neighbours closer than this are pushed apart
    rep_k: int = 4
    rep_coarse_k: int = 3  # candidate neighbours come from a point's own and the 3 nearest patches
    w_anchor: float = 1.0  # BCE of the anchor scores (anchor cell holds hidden road), query_mode="anchors"
    w_conf: float = 1.0  # v1: 0.2
    conf_radius_m: float = 0.25  # a point within this distance of Y is a positive for the confidence (v1: 0.5)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LossConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown LossConfig keys {sorted(unknown)}; expected a subset of {sorted(known)}")
        return cls(**d)


def bev_mask_lookup(points_xyz: Tensor, mask_bev: Tensor) -> Tensor:
    """Whether each point of (B, M, 3) lies in a target mask of (B, 256, 256) cluster ids -> bool (B, M).

    Points outside the BEV grid are outside every mask.
    """
    i = torch.floor((points_xyz[..., 0] - BEV_X0_M) / BEV_PIXEL_M).long()
    j = torch.floor((points_xyz[..., 1] - BEV_Y0_M) / BEV_PIXEL_M).long()
    inside = (i >= 0) & (i < BEV_SIZE) & (j >= 0) & (j < BEV_SIZE)
    flat = i.clamp(0, BEV_SIZE - 1) * BEV_SIZE + j.clamp(0, BEV_SIZE - 1)  # (B, M)
    ids = torch.gather(mask_bev.reshape(mask_bev.shape[0], -1), 1, flat)
    return inside & (ids > 0)


def nearest(a_xyz: Tensor, b_xyz: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Nearest-neighbour distances both ways between (B, Na, 3) and (B, Nb, 3), Euclidean metres.

    Returns (dist_a (B, Na), idx_a (B, Na) into b, dist_b (B, Nb), idx_b (B, Nb) into a).
    The (B, Na, Nb) matrix is only searched, without autograd; the distances are then recomputed
    for the chosen pairs, so backward costs O(Na + Nb) instead of a dense (B, Na, Nb) gradient
    (same gradient as differentiating through min). Both sets are centred on b's mean for the
    search, which keeps |a|^2 + |b|^2 - 2ab precise for points ~50 m out.
    """
    with torch.no_grad():
        c = b_xyz.mean(dim=1, keepdim=True)
        a_c, b_c = a_xyz - c, b_xyz - c
        ia = square_distance(a_c, b_c).min(dim=2)[1]  # (B, Na); min along the last axis is the fast one
        ib = square_distance(b_c, a_c).min(dim=2)[1]  # (B, Nb)
    dist_a = torch.sqrt(((a_xyz - index_points(b_xyz, ia)) ** 2).sum(-1) + 1e-8)
    dist_b = torch.sqrt(((b_xyz - index_points(a_xyz, ib)) ** 2).sum(-1) + 1e-8)
    return dist_a, ia, dist_b, ib


def nearest_one_way(a_xyz: Tensor, b_xyz: Tensor) -> tuple[Tensor, Tensor]:
    """For each point of (B, Na, 3) a: Euclidean distance (B, Na) to its nearest point of (B, Nb, 3) b
    and that point's index (B, Na) (search without autograd, distance recomputed as in `nearest`)."""
    with torch.no_grad():
        c = b_xyz.mean(dim=1, keepdim=True)
        ia = square_distance(a_xyz - c, b_xyz - c).min(dim=2)[1]
    return torch.sqrt(((a_xyz - index_points(b_xyz, ia)) ** 2).sum(-1) + 1e-8), ia


def bev_pixel_ids(points_xyz: Tensor) -> Tensor:
    """(B, M) flat BEV pixel id i * 256 + j of each point, clamped onto the grid."""
    i = torch.floor((points_xyz[..., 0] - BEV_X0_M) / BEV_PIXEL_M).long().clamp(0, BEV_SIZE - 1)
    j = torch.floor((points_xyz[..., 1] - BEV_Y0_M) / BEV_PIXEL_M).long().clamp(0, BEV_SIZE - 1)
    return i * BEV_SIZE + j


def nearest_on_grid(pred_xyz: Tensor, y_near_bev: Tensor) -> tuple[Tensor, Tensor]:
    """Prediction -> target distances through a per-pixel nearest-target table, O(M) instead of O(M Ny).

    y_near_bev (B, 256, 256, 3): for every BEV pixel, the (x, y, z) of the nearest target column
    (pixel centre, mean z of its Y voxels), built once per frame by a distance transform
    (`terrain.train.dataset.nearest_target_table`). Exact up to the 0.2 m pixel; a point outside the
    grid uses the border pixel it clamps to. Returns (dist (B, M) metres, target pixel id (B, M)).
    """
    b = pred_xyz.shape[0]
    with torch.no_grad():
        pix = bev_pixel_ids(pred_xyz)
    table = y_near_bev.reshape(b, BEV_SIZE * BEV_SIZE, 3)
    target = index_points(table, pix)  # (B, M, 3)
    with torch.no_grad():
        tgt_pix = bev_pixel_ids(target)
    return torch.sqrt(((pred_xyz - target) ** 2).sum(-1) + 1e-8), tgt_pix


def density_aware_cd(
    dist_p: Tensor, idx_p: Tensor, dist_y: Tensor, idx_y: Tensor, alpha: float, n_target_ids: int = -1
) -> Tensor:
    """Density-aware chamfer distance (Wu et al. 2021) per sample (B,), from `nearest()` outputs.

    A target chosen as nearest by n predictions weighs each of them 1/n, so piling many predictions
    onto few targets earns nothing: the term rewards an even, one-to-one spread. idx_p indexes
    targets in [0, n_target_ids) (default: the Ny rows of dist_y; BEV pixel ids on the grid path).
    """
    n_ids = dist_y.shape[1] if n_target_ids < 0 else n_target_ids
    n_y = dist_p.new_zeros(dist_p.shape[0], n_ids).scatter_add_(1, idx_p, torch.ones_like(dist_p))  # hits per target
    n_p = torch.zeros_like(dist_p).scatter_add_(1, idx_y, torch.ones_like(dist_y))  # (B, M) hits per prediction
    t_p = 1.0 - torch.exp(-alpha * dist_p) / torch.gather(n_y, 1, idx_p).clamp_min(1.0)
    t_y = 1.0 - torch.exp(-alpha * dist_y) / torch.gather(n_p, 1, idx_y).clamp_min(1.0)
    return 0.5 * (t_p.mean(dim=1) + t_y.mean(dim=1))


def repulsion(pred_xyz: Tensor, n_queries: int, h_m: float, k: int, coarse_k: int) -> Tensor:
    """Mean hinge relu(h - d) over every predicted point's k nearest other predictions -> (B,).

    pred_xyz (B, Q * S, 3) in patch order (query-major, as TerrainNet emits). An exact kNN over
    all M points costs a (B, M, M) top-k; instead the candidates of a point are its own patch and the
    `coarse_k` patches whose centroids are nearest (patches are local, so this finds the true
    neighbours in practice at 1/30 of the cost).
    """
    b, m, _ = pred_xyz.shape
    s = m // n_queries
    patches = pred_xyz.reshape(b, n_queries, s, 3)
    centres = patches.mean(dim=2).detach()  # (B, Q, 3)
    kc = min(coarse_k + 1, n_queries)
    _, cidx = knn(centres, centres, kc)  # (B, Q, kc), usually self first
    cand = torch.gather(
        patches.reshape(b, n_queries, s * 3), 1, cidx.reshape(b, n_queries * kc, 1).expand(-1, -1, s * 3)
    ).reshape(b, n_queries, kc * s, 3)  # (B, Q, kc*S, 3)
    d2 = ((patches.unsqueeze(3) - cand.unsqueeze(2)) ** 2).sum(-1)  # (B, Q, S, kc*S)
    q_ids = torch.arange(n_queries, device=pred_xyz.device).view(1, n_queries, 1)
    own = (cidx == q_ids).unsqueeze(2).unsqueeze(-1)  # (B, Q, 1, kc, 1)
    same_seed = torch.eye(s, dtype=torch.bool, device=pred_xyz.device).view(1, 1, s, 1, s)
    is_self = (own & same_seed).reshape(1 if b == 0 else b, n_queries, s, kc * s)
    d2 = d2.masked_fill(is_self, 1e6)
    kk = min(k, kc * s - 1)
    d2k, _ = torch.topk(d2, kk, dim=-1, largest=False)
    d = torch.sqrt(d2k + 1e-8)
    return F.relu(h_m - d).mean(dim=(1, 2, 3))


def terrain_loss(
    pred_xyz: Tensor,
    confidence: Tensor,
    y_xyz: Tensor,
    y_valid: Tensor,
    mask_bev: Tensor,
    n_queries: int,
    cfg: LossConfig,
    y_near_bev: Tensor | None = None,
    anchor_logits: Tensor | None = None,
    anchor_target: Tensor | None = None,
) -> dict[str, Tensor]:
    """Loss terms, each a scalar averaged over the batch; "total" is the weighted sum.

    pred_xyz (B, M, 3) and confidence (B, M) from TerrainNet; y_xyz (B, Ny, 3) targets resampled to a
    fixed Ny (rows of a sample with y_valid False are ignored); y_valid (B,) bool; mask_bev (B, 256,
    256) target-mask cluster ids. With y_near_bev (B, 256, 256, 3) the prediction -> target term uses
    all of Y through the per-pixel table (`nearest_on_grid`, what training uses); without it, the
    exact search against the y_xyz sample. anchor_logits (B, A) and anchor_target (B, A) bool (the
    anchor cell holds a target) add the anchor-score BCE.
    """
    n_ids = -1
    if y_near_bev is None:
        dist_p, idx_p, dist_y, idx_y = nearest(pred_xyz, y_xyz)
    else:
        dist_p, idx_p = nearest_on_grid(pred_xyz, y_near_bev)
        dist_y, idx_y = nearest_one_way(y_xyz, pred_xyz)
        n_ids = BEV_SIZE * BEV_SIZE
    in_mask = bev_mask_lookup(pred_xyz.detach(), mask_bev)
    delta = torch.where(in_mask, torch.ones_like(dist_p), torch.full_like(dist_p, cfg.mask_delta))
    valid = y_valid.to(pred_xyz.dtype)  # (B,)
    n_valid = valid.sum().clamp_min(1.0)

    def over_valid(per_sample: Tensor) -> Tensor:
        return (per_sample * valid).sum() / n_valid

    terms: dict[str, Tensor] = {
        "cd_pt": over_valid((delta * dist_p).mean(dim=1)),
        "cd_tp": over_valid(dist_y.mean(dim=1)),
    }
    if cfg.w_dcd > 0:
        terms["dcd"] = over_valid(density_aware_cd(dist_p, idx_p, dist_y, idx_y, cfg.dcd_alpha_per_m, n_ids))
    else:
        terms["dcd"] = torch.zeros((), dtype=pred_xyz.dtype)
    if cfg.w_rep > 0:
        terms["rep"] = repulsion(pred_xyz, n_queries, cfg.rep_h_m, cfg.rep_k, cfg.rep_coarse_k).mean()
    else:
        terms["rep"] = torch.zeros((), dtype=pred_xyz.dtype)
    conf_target = ((dist_p.detach() < cfg.conf_radius_m) & y_valid.unsqueeze(1)).to(pred_xyz.dtype)
    terms["conf"] = F.binary_cross_entropy(confidence.clamp(1e-6, 1 - 1e-6), conf_target)
    if anchor_logits is not None and anchor_target is not None and anchor_logits.shape[1] > 0:
        terms["anchor"] = F.binary_cross_entropy_with_logits(anchor_logits, anchor_target.to(anchor_logits.dtype))
    else:
        terms["anchor"] = torch.zeros((), dtype=pred_xyz.dtype)
    terms["total"] = (
        cfg.w_pt * terms["cd_pt"]
        + cfg.w_tp * terms["cd_tp"]
        + cfg.w_dcd * terms["dcd"]
        + cfg.w_rep * terms["rep"]
        + cfg.w_conf * terms["conf"]
        + cfg.w_anchor * terms["anchor"]
    )
    terms["in_mask_frac"] = in_mask.to(pred_xyz.dtype).mean().detach()
    return terms
