"""TerrainNet: a PoinTr-style terrain extension network sized for a 2-core CPU and TorchScript.

points_xyz (B, N, 3), sensor frame, metres
  -> fixed normalisation (inside the module, so the store's TorchScript file takes raw metres)
  -> DGCNN grouper: N -> n_mid -> n_proxies point proxies (centres + features)
  -> geometry-aware transformer encoder (self-attention + kNN geometric branch, positional embedding)
  -> query generator (queries.py): the n_queries best-scored bird's-eye-view anchor cells (default;
     scored by a BEV pillar CNN + attention to the proxies), or PoinTr's global-feature regression
     of coarse centres (query_mode="global", which collapses to the mean layout here)
  -> transformer decoder (queries attend to the proxies), which also moves each query centre
  -> folding head: every query folds a 2-D seed patch into patch_size points + a confidence logit
     (patch_layout="grid": the points sit on a fixed sub-grid of the anchor cell and only move a
     little in x/y, plus a height: a fine BEV road classification with regressed heights)
-> pred_xyz (B, M, 3) metres, confidence (B, M) in [0, 1], M = n_queries * patch_size
confidence = sigmoid(point logit + its anchor's score logit).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from terrain.model.config import ModelConfig
from terrain.model.dgcnn import DGCNNGrouper
from terrain.model.queries import AnchorQueries, BevEncoder, GlobalQueries, anchor_grid
from terrain.model.transformer import DecoderBlock, EncoderBlock
from terrain_spec.grid import BEV_EXTENT_M


def _seed_grid(n: int) -> Tensor:
    """(n, 2) folding seeds: a square grid in [-1, 1]^2 when n is a square, else a sunflower spiral."""
    side = int(round(math.sqrt(n)))
    if side * side == n:
        lin = torch.linspace(-1.0, 1.0, side)
        gx, gy = torch.meshgrid(lin, lin, indexing="ij")
        return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)
    i = torch.arange(n, dtype=torch.float32) + 0.5
    r = torch.sqrt(i / n)
    theta = i * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([r * torch.cos(theta), r * torch.sin(theta)], dim=-1)


class TerrainNet(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_points = cfg.n_points
        self.n_inputs = cfg.n_inputs
        self.n_queries = cfg.n_queries
        self.patch_size = cfg.patch_size
        self.patch_scale = cfg.patch_scale_m / cfg.norm_scale_m  # in normalised units
        self.norm_scale = cfg.norm_scale_m
        self.refine_scale = cfg.refine_scale_m / cfg.norm_scale_m
        self.register_buffer("norm_center", torch.tensor(cfg.norm_center_m, dtype=torch.float32), persistent=False)
        self.register_buffer("seeds", _seed_grid(cfg.patch_size), persistent=False)
        # pred = centre + seed_xyz + tanh(raw offset) * offset_scale, normalised (see patch_layout)
        seed_xyz = torch.zeros(cfg.patch_size, 3)
        offset_scale = torch.full((3,), self.patch_scale)
        if cfg.patch_layout == "grid":
            side = int(round(math.sqrt(cfg.patch_size)))
            cell_n = BEV_EXTENT_M / cfg.anchor_grid / cfg.norm_scale_m
            seed_xyz[:, :2] = self.seeds * (0.5 * cell_n * (side - 1) / side)  # the sub-cell centres
            offset_scale[2] = cfg.z_range_m / cfg.norm_scale_m
        self.register_buffer("seed_xyz", seed_xyz, persistent=False)
        self.register_buffer("offset_scale", offset_scale, persistent=False)
        d = cfg.dim

        self.grouper = DGCNNGrouper(cfg.n_mid, cfg.n_proxies, cfg.k_group, cfg.group_dims, cfg.downsample == "fps")
        self.pos_embed = nn.Sequential(nn.Linear(3, d), nn.GELU(), nn.Linear(d, d))
        self.input_proj = nn.Linear(cfg.group_dims[-1], d)
        self.encoder = nn.ModuleList(
            [EncoderBlock(d, cfg.heads, cfg.k_geo, cfg.mlp_ratio) for _ in range(cfg.enc_depth)]
        )
        self.enc_norm = nn.LayerNorm(d)

        self.use_anchors = cfg.query_mode == "anchors"
        self.queries = (
            AnchorQueries(
                d,
                cfg.heads,
                cfg.n_queries,
                anchor_grid(cfg.anchor_grid, cfg.anchor_z_m, cfg.norm_center_m, cfg.norm_scale_m),
                cfg.anchor_k,
                cfg.anchor_dim,
                BevEncoder(
                    cfg.anchor_grid,
                    cfg.bev_dim,
                    cfg.norm_center_m,
                    cfg.norm_scale_m,
                    cfg.bev_stride,
                    cfg.bev_dilations,
                    cfg.bev_unet_levels,
                    cfg.bev_free_space,
                    cfg.bev_ground_relative,
                    cfg.bev_intensity,
                ),
            )
            if self.use_anchors
            else GlobalQueries(d, cfg.global_dim, cfg.n_queries)
        )
        self.decoder = nn.ModuleList([DecoderBlock(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)])
        self.dec_norm = nn.LayerNorm(d)
        self.refine = nn.Linear(d, 3)  # the decoded query moves its coarse centre (it has seen the proxies)

        # folding head: (query feature, 2-D seed) -> 3-D offset + confidence logit
        hidden = d // 2
        self.fold_q = nn.Linear(d, hidden)
        self.fold_s = nn.Linear(2, hidden, bias=False)
        self.fold_1 = nn.Linear(hidden, hidden)
        self.fold_out = nn.Linear(hidden, 4)

    def forward(self, points_xyz: Tensor) -> tuple[Tensor, Tensor]:
        """points_xyz (B, n_points, 3) metres (bev_intensity: (B, n_points, 4), the 4th column the relative
        intensity) -> (pred_xyz (B, M, 3) metres, confidence (B, M) in [0, 1])."""
        pred, confidence, _ = self.forward_train(points_xyz)
        return pred, confidence

    def forward_train(self, points_xyz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """As forward, plus the anchor logits (B, A) the loss trains (empty (B, 0) for global queries)."""
        if points_xyz.dim() != 3 or points_xyz.shape[1] != self.n_points or points_xyz.shape[2] != self.n_inputs:
            raise ValueError(
                f"expected points_xyz of shape (B, {self.n_points}, {self.n_inputs}), got {list(points_xyz.shape)}"
            )
        b = points_xyz.shape[0]
        center = self.norm_center  # a registered buffer, (3,)
        xyz = (points_xyz[..., :3] - center) / self.norm_scale  # (B, N, 3), about [-1, 1]
        point_extra = points_xyz[..., 3:]  # (B, N, n_inputs - 3): the relative intensity, or nothing

        p_xyz, p_feat = self.grouper(xyz)  # (B, P, 3), (B, P, C)
        p_pos = self.pos_embed(p_xyz)
        x = self.input_proj(p_feat)
        for blk in self.encoder:
            x = blk(x, p_pos, p_xyz)
        x = self.enc_norm(x)  # (B, P, d)

        # (B, Q, 3), (B, Q, d), (B, Q), (B, A)
        coarse, q, q_logit, anchor_logits = self.queries(x, p_pos, p_xyz, xyz, point_extra)
        q_pos = self.pos_embed(coarse)
        for blk in self.decoder:
            q = blk(q, q_pos, x, p_pos)
        q = self.dec_norm(q)  # (B, Q, d)
        centre = coarse + torch.tanh(self.refine(q)) * self.refine_scale  # (B, Q, 3) normalised

        h = self.fold_q(q).unsqueeze(2) + self.fold_s(self.seeds).unsqueeze(0).unsqueeze(0)  # (B, Q, S, H)
        h = F.gelu(self.fold_1(F.gelu(h)))
        out = self.fold_out(h)  # (B, Q, S, 4)
        offset = self.seed_xyz + torch.tanh(out[..., :3]) * self.offset_scale  # (B, Q, S, 3)
        pred = (centre.unsqueeze(2) + offset).reshape(b, -1, 3)  # (B, M, 3) normalised
        confidence = torch.sigmoid(out[..., 3] + q_logit.unsqueeze(-1)).reshape(b, -1)  # (B, M)
        return pred * self.norm_scale + center, confidence, anchor_logits


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
