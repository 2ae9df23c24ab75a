"""Geometry-aware transformer blocks (PoinTr) in plain torch: encoder and decoder layers.

The encoder block runs self-attention and a kNN geometric branch side by side over the proxies and
merges them, so local geometry is not left to attention alone (PoinTr's first block). The decoder
block is self-attention over the queries, then cross-attention to the encoder output.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from terrain.model.ops import group_points, knn


class Attention(nn.Module):
    """Multi-head attention, queries (B, Q, C) over keys/values (B, K, C)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, mem: Tensor) -> Tensor:
        b, nq, c = x.shape
        nk = mem.shape[1]
        h = self.heads
        q = self.q(x).reshape(b, nq, h, c // h).transpose(1, 2)  # (B, h, Q, c/h)
        kv = self.kv(mem).reshape(b, nk, 2, h, c // h).permute(2, 0, 3, 1, 4)  # (2, B, h, K, c/h)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1])  # (B, h, Q, c/h)
        return self.proj(out.transpose(1, 2).reshape(b, nq, c))


class GeometricBranch(nn.Module):
    """max_j LeakyReLU(W [f_j - f_i, f_i]) over the k nearest proxies j of i in coordinate space."""

    def __init__(self, dim: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.nbr = nn.Linear(dim, dim)
        self.ctr = nn.Linear(dim, dim, bias=False)

    def forward(self, x: Tensor, xyz: Tensor) -> Tensor:
        _, idx = knn(xyz, xyz, self.k)  # (B, P, k)
        # LeakyReLU is monotonic: max over neighbours first, no (B, P, k, C) activation
        return F.leaky_relu(group_points(self.nbr(x), idx).max(dim=2)[0] + self.ctr(x), 0.2)


class Mlp(nn.Module):
    def __init__(self, dim: int, ratio: float) -> None:
        super().__init__()
        hidden = int(dim * ratio)
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, k_geo: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.geo = GeometricBranch(dim, k_geo)
        self.merge = nn.Linear(2 * dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, mlp_ratio)

    def forward(self, x: Tensor, pos: Tensor, xyz: Tensor) -> Tensor:
        # x (B, P, C) proxy features, pos (B, P, C) positional embedding, xyz (B, P, 3)
        h = self.norm1(x + pos)
        x = x + self.merge(torch.cat([self.attn(h, h), self.geo(h, xyz)], dim=-1))
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, heads)
        self.norm_q = nn.LayerNorm(dim)
        self.norm_m = nn.LayerNorm(dim)
        self.cross_attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, mlp_ratio)

    def forward(self, q: Tensor, q_pos: Tensor, mem: Tensor, mem_pos: Tensor) -> Tensor:
        # q (B, Q, C) queries, mem (B, P, C) encoder output; *_pos their positional embeddings
        h = self.norm1(q + q_pos)
        q = q + self.self_attn(h, h)
        q = q + self.cross_attn(self.norm_q(q + q_pos), self.norm_m(mem + mem_pos))
        return q + self.mlp(self.norm2(q))
