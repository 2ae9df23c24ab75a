"""Point cloud ops in pure torch: k nearest neighbours, gathers, farthest point sampling.

No CUDA/C++ extensions (PoinTr's pointnet2 ops do not script and need CUDA): every function here
is TorchScript-compatible and runs on CPU. Each has a slow, obviously correct reference in
`tests/model/test_ops.py`.

Conventions: points are channels-last, (B, N, 3); features (B, N, C); indices int64 and index the
second axis of the reference set.
"""

from __future__ import annotations

import torch
from torch import Tensor


def square_distance(query_xyz: Tensor, ref_xyz: Tensor) -> Tensor:
    """Squared Euclidean distances (B, Q, R) between (B, Q, D) and (B, R, D), clamped at 0.

    One matmul of augmented rows, [q, 1, |q|^2] . [-2r, |r|^2, 1] = |q - r|^2, which is ~10x faster
    on CPU than broadcasting |q|^2 + |r|^2 - 2 q.r (no (B, Q, R) temporaries). It loses precision for
    points far from the origin compared with their spacing, so callers centre or normalise first.
    """
    q_aug = torch.cat(
        [query_xyz, torch.ones_like(query_xyz[..., :1]), (query_xyz * query_xyz).sum(-1, keepdim=True)], dim=-1
    )
    r_aug = torch.cat(
        [-2.0 * ref_xyz, (ref_xyz * ref_xyz).sum(-1, keepdim=True), torch.ones_like(ref_xyz[..., :1])], dim=-1
    )
    return torch.bmm(q_aug, r_aug.transpose(1, 2)).clamp_min_(0.0)


KNN_BLOCK = 64  # reference points per block of `_knn_in_blocks` (64 was fastest of 16-128 at 512 x 4096, k = 8)


def knn(query_xyz: Tensor, ref_xyz: Tensor, k: int, block: int = KNN_BLOCK) -> tuple[Tensor, Tensor]:
    """The k nearest reference points of every query point.

    query_xyz (B, Q, D), ref_xyz (B, R, D), 1 <= k <= R.
    Returns (sq_dist (B, Q, k) float, idx (B, Q, k) int64), nearest first. A query point that is
    also in the reference set finds itself first (distance 0).
    """
    if k < 1 or k > ref_xyz.shape[1]:
        raise ValueError(f"k must be in [1, {ref_xyz.shape[1]}] (the reference set size), got {k}")
    d = square_distance(query_xyz, ref_xyz)
    r = d.shape[-1]
    if r % block == 0 and r // block >= 4 * k:  # long rows: exact, about half the time (_knn_in_blocks)
        return _knn_in_blocks(d, k, block)
    sq_dist, idx = torch.topk(d, k, dim=-1, largest=False, sorted=True)
    return sq_dist, idx


def _knn_in_blocks(d: Tensor, k: int, block: int) -> tuple[Tensor, Tensor]:
    """`knn`'s top-k of (B, Q, R) squared distances, exact, for long rows (R a multiple of `block`).

    The k nearest always lie in the k blocks with the smallest minima: those k minima are k distances at
    most the k-th smallest block minimum t, so the k-th nearest is <= t, and a block holding a distance
    below t has a minimum below t, so it is one of the k. One top-k over the block minima and one over
    the k x block distances of those blocks then replace a top-k over all R: half the time at
    512 x 4096 (topk costs per element; docs/performance.md). Equal distances at the k-th place may pick
    another of the tied points than a full top-k would, as a full top-k itself may.
    """
    b, q, r = d.shape
    blocks = d.view(b, q, r // block, block)
    _, block_idx = torch.topk(blocks.amin(dim=-1), k, dim=-1, largest=False, sorted=False)  # (B, Q, k)
    cand = torch.gather(blocks, 2, block_idx.unsqueeze(-1).expand(b, q, k, block)).reshape(b, q, k * block)
    sq_dist, j = torch.topk(cand, k, dim=-1, largest=False, sorted=True)  # j indexes cand
    idx = torch.gather(block_idx, 2, torch.div(j, block, rounding_mode="floor")) * block + j % block
    return sq_dist, idx


def index_points(x: Tensor, idx: Tensor) -> Tensor:
    """Gather rows of x (B, N, C) at idx (B, Q) -> (B, Q, C)."""
    b, q = idx.shape
    c = x.shape[-1]
    return torch.gather(x, 1, idx.unsqueeze(-1).expand(b, q, c))


def group_points(x: Tensor, idx: Tensor) -> Tensor:
    """Gather neighbourhoods of x (B, N, C) at idx (B, Q, K) -> (B, Q, K, C)."""
    b, q, k = idx.shape
    flat = index_points(x, idx.reshape(b, q * k))
    return flat.reshape(b, q, k, x.shape[-1])


def farthest_point_sample(points_xyz: Tensor, n_samples: int) -> Tensor:
    """Greedy farthest point sampling of (B, N, D) points, starting at index 0 -> (B, n_samples) int64.

    O(N * n_samples): one pass over the points per sample. The network normally avoids it (the
    preprocessing already emits points in farthest-point order, see ModelConfig.downsample); it is
    here for inputs that are not.
    """
    b, n, _ = points_xyz.shape
    if n_samples < 1 or n_samples > n:
        raise ValueError(f"n_samples must be in [1, {n}] (the number of points), got {n_samples}")
    idx = torch.zeros(b, n_samples, dtype=torch.long, device=points_xyz.device)
    dist = torch.full((b, n), float("inf"), dtype=points_xyz.dtype, device=points_xyz.device)
    cur = torch.zeros(b, dtype=torch.long, device=points_xyz.device)
    batch = torch.arange(b, device=points_xyz.device)
    for i in range(n_samples):
        idx[:, i] = cur
        centre = points_xyz[batch, cur].unsqueeze(1)  # (B, 1, D)
        dist = torch.minimum(dist, ((points_xyz - centre) ** 2).sum(-1))
        cur = torch.argmax(dist, dim=1)
    return idx
