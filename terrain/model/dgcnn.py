"""DGCNN grouper: scan points -> point proxies (centres + features), as PoinTr's first stage.

Edge convolutions over k nearest neighbours in coordinate space, with two downsampling stages
(n_points -> n_mid -> n_proxies). Written for CPU:
- The edge layer W [f_j - f_i, f_i, p_j - p_i] is split into a per-neighbour term A f_j + C p_j and
  a per-centre term (B - A) f_i - C p_i, each computed once per point, and the max over neighbours
  is taken before the (monotonic) activation, so no (B, Q, k, 2C + 3) edge tensor or per-edge
  matmul is ever formed (PoinTr's grouper also uses one layer per edge convolution).
- Downsampling takes a prefix of the input by default (the preprocessing emits farthest-point
  order, so a prefix is a farthest-point sample); `downsample="fps"` samples inside the network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from terrain.model.ops import farthest_point_sample, group_points, index_points, knn


class EdgeConv(nn.Module):
    """Edge convolution from a reference set to a query set: (B, Q, C_out) features at the queries.

    h_i = max_j LeakyReLU(A f_j + C p_j + (B - A) f_i - C p_i) over the k nearest references j of i,
    then a pointwise residual MLP. LeakyReLU is monotonic, so the max is taken before it: only a
    (B, Q, k, C) gather + max is formed, no per-edge matmul (what makes a training step cheap on CPU).
    """

    def __init__(self, c_in: int, c_out: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.nbr = nn.Linear(c_in + 3, c_out)  # A f_j + C p_j
        self.ctr = nn.Linear(c_in + 3, c_out, bias=False)  # (B - A) f_i - C p_i
        self.norm = nn.LayerNorm(c_out)
        self.mlp = nn.Sequential(nn.Linear(c_out, c_out), nn.LeakyReLU(0.2), nn.Linear(c_out, c_out))

    def forward(self, q_xyz: Tensor, q_feat: Tensor, r_xyz: Tensor, r_feat: Tensor) -> Tensor:
        # q_xyz (B, Q, 3), q_feat (B, Q, C), r_xyz (B, R, 3), r_feat (B, R, C)
        _, idx = knn(q_xyz, r_xyz, self.k)  # (B, Q, k)
        u = self.nbr(torch.cat([r_feat, r_xyz], dim=-1))  # (B, R, C_out)
        v = self.ctr(torch.cat([q_feat, q_xyz], dim=-1))  # (B, Q, C_out)
        h = self.norm(F.leaky_relu(group_points(u, idx).max(dim=2)[0] + v, 0.2))  # (B, Q, C_out)
        return h + self.mlp(h)


class DGCNNGrouper(nn.Module):
    """(B, N, 3) normalised points -> (proxy_xyz (B, P, 3), proxy_feat (B, P, C))."""

    def __init__(self, n_mid: int, n_proxies: int, k: int, dims: tuple[int, int, int, int], use_fps: bool) -> None:
        super().__init__()
        self.n_mid = n_mid
        self.n_proxies = n_proxies
        self.use_fps = use_fps
        self.embed = nn.Sequential(nn.Linear(3, dims[0]), nn.LeakyReLU(0.2), nn.Linear(dims[0], dims[0]))
        self.conv1 = EdgeConv(dims[0], dims[1], k)  # n_points -> n_mid
        self.conv2 = EdgeConv(dims[1], dims[2], k)  # n_mid -> n_mid
        self.conv3 = EdgeConv(dims[2], dims[3], k)  # n_mid -> n_proxies

    def _subsample(self, xyz: Tensor, feat: Tensor, n: int) -> tuple[Tensor, Tensor]:
        if self.use_fps:
            idx = farthest_point_sample(xyz, n)
            return index_points(xyz, idx), index_points(feat, idx)
        return xyz[:, :n], feat[:, :n]

    def forward(self, xyz: Tensor) -> tuple[Tensor, Tensor]:
        f0 = self.embed(xyz)  # (B, N, C0)
        m_xyz, m_f0 = self._subsample(xyz, f0, self.n_mid)
        f1 = self.conv1(m_xyz, m_f0, xyz, f0)  # (B, n_mid, C1)
        f2 = self.conv2(m_xyz, f1, m_xyz, f1)  # (B, n_mid, C2)
        p_xyz, p_f2 = self._subsample(m_xyz, f2, self.n_proxies)
        f3 = self.conv3(p_xyz, p_f2, m_xyz, f2)  # (B, n_proxies, C3)
        return p_xyz, f3
