"""Query generators: where the decoder's queries (and so the predicted patches) start.

- `GlobalQueries` (PoinTr): a global feature regresses n_queries coarse centres. Measured here: on
  scenes of varied layout it regresses to the *mean* layout (every scene gets the same cluster of
  points near the average road) - the seed paper's collapse.
- `AnchorQueries` (after AdaPoinTr's adaptive query selection): a fixed bird's-eye-view grid of
  anchor cells over the ROI; every anchor gathers scene evidence (a BEV pillar CNN over the input
  points, cross-attention to the proxies, its nearest proxies in BEV, the global feature) and is
  scored "holds hidden road"; the top n_queries
  anchors become the queries. Positions are tied to the grid, so predictions cannot collapse, and the
  score doubles as a per-query confidence.

Both return (centres (B, Q, 3) normalised, features (B, Q, d), query logit (B, Q), anchor logits (B, A)).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from terrain.model.ops import group_points, index_points, knn
from terrain_spec.grid import BEV_EXTENT_M, VOLUME_MIN_M


class GlobalQueries(nn.Module):
    def __init__(self, dim: int, global_dim: int, n_queries: int) -> None:
        super().__init__()
        self.n_queries = n_queries
        self.global_proj = nn.Sequential(nn.Linear(dim, global_dim), nn.GELU(), nn.Linear(global_dim, global_dim))
        self.coarse = nn.Sequential(nn.Linear(global_dim, global_dim), nn.GELU(), nn.Linear(global_dim, 3 * n_queries))
        self.query_feat = nn.Sequential(nn.Linear(global_dim + 3, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(
        self, x: Tensor, x_pos: Tensor, p_xyz: Tensor, xyz: Tensor, point_extra: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        b = x.shape[0]
        g = self.global_proj(x).max(dim=1)[0]  # (B, G)
        coarse = self.coarse(g).reshape(b, self.n_queries, 3)  # (B, Q, 3)
        q = self.query_feat(torch.cat([g.unsqueeze(1).expand(-1, self.n_queries, -1), coarse], dim=-1))
        return coarse, q, torch.zeros(b, self.n_queries, device=x.device), torch.zeros(b, 0, device=x.device)


def anchor_grid(grid: int, z_m: float, center_m: tuple[float, float, float], scale_m: float) -> Tensor:
    """(grid * grid, 3) anchor centres, normalised: cell (a, c) covers x in [x0 + 51.2 a / grid, ...),
    y in [y0 + 51.2 c / grid, ...) (the BEV grid of terrain_spec.grid, coarsened), index a * grid + c."""
    cell = BEV_EXTENT_M / grid
    a, c = torch.meshgrid(
        torch.arange(grid, dtype=torch.float32), torch.arange(grid, dtype=torch.float32), indexing="ij"
    )
    x0, y0 = VOLUME_MIN_M[0], VOLUME_MIN_M[1]
    xyz = torch.stack([x0 + (a + 0.5) * cell, y0 + (c + 0.5) * cell, torch.full_like(a, z_m)], dim=-1).reshape(-1, 3)
    return (xyz - torch.tensor(center_m)) / scale_m


class ResBlock2d(nn.Module):
    """h + conv3x3(gelu(groupnorm(h))): the residual block of the BEV CNNs."""

    def __init__(self, c: int, dilation: int = 1) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(4, c)
        self.conv = nn.Conv2d(c, c, 3, padding=dilation, dilation=dilation)

    def forward(self, h: Tensor) -> Tensor:
        return h + self.conv(F.gelu(self.norm(h)))


class BevUNet(nn.Module):
    """A small U-Net over the anchor grid: `levels` stride-2 stages (channels c, 2c, 4c, 4c, ...) and
    back up with additive skips. The coarsest level (grid / 2^levels cells; 8 x 8 cells of 6.4 m for
    the 64 grid) sees the whole ROI, so a cell can learn that the road it lies on continues where
    the scan shows nothing, at about the cost of the flat dilated stack at full resolution."""

    def __init__(self, c: int, levels: int = 3) -> None:
        super().__init__()
        widths = [c * min(2**i, 4) for i in range(levels + 1)]
        self.enc0 = ResBlock2d(c)
        self.downs = nn.ModuleList([nn.Conv2d(widths[i], widths[i + 1], 3, stride=2, padding=1) for i in range(levels)])
        self.encs = nn.ModuleList([ResBlock2d(widths[i + 1]) for i in range(levels)])
        # coarse-to-fine order, so forward can zip them (TorchScript cannot index a ModuleList in reverse)
        self.ups = nn.ModuleList([nn.Conv2d(widths[i + 1], widths[i], 1) for i in reversed(range(levels))])
        self.decs = nn.ModuleList([ResBlock2d(widths[i]) for i in reversed(range(levels))])

    def forward(self, h: Tensor) -> Tensor:
        h = self.enc0(h)
        skips: list[Tensor] = []
        for down, enc in zip(self.downs, self.encs):  # noqa: B905 (TorchScript has no strict=)
            skips.append(h)
            h = enc(down(h))
        for up, dec in zip(self.ups, self.decs):  # noqa: B905
            h = dec(skips.pop() + up(F.interpolate(h, scale_factor=2.0, mode="nearest")))
        return h


class FreeSpace(nn.Module):
    """Ray-traced free space on the BEV grid: for every cell, log(1 + the number of input rays that
    pass over it), i.e. returns in the cell's azimuth bin that lie farther from the sensor than the
    cell. A cell with rays over it was seen (and is empty up to the height the rays pass at); a cell
    with none was never seen: behind a car, around a corner, beyond the last return. Max-pooled point
    features cannot tell these apart (both cells are empty), and the CNN would need a receptive field
    along every ray to infer it. Polar bins: `n_az` over the forward half-plane (the ROI has x >= 0),
    range bins of one BEV cell. The sensor is the frame's origin. -> (B, 1, fine, fine)."""

    def __init__(
        self, fine: int, cell_n: float, x0_n: float, y0_n: float, origin_n: tuple[float, float], n_az: int = 256
    ) -> None:
        super().__init__()
        self.fine = fine
        self.n_az = n_az
        self.cell_n = cell_n
        self.ox, self.oy = origin_n
        far = math.hypot(x0_n + fine * cell_n - self.ox, max(abs(y0_n - self.oy), abs(y0_n + fine * cell_n - self.oy)))
        self.n_r = int(math.ceil(far / cell_n)) + 2
        c = (torch.arange(fine, dtype=torch.float32) + 0.5) * cell_n
        cu, cv = torch.meshgrid(x0_n + c, y0_n + c, indexing="ij")  # (fine, fine) cell centres, x-major
        az, rb = self._bins(cu.reshape(-1), cv.reshape(-1))
        self.register_buffer("cell_bin", az * self.n_r + rb, persistent=False)  # (fine * fine,) polar bin of a cell

    def _bins(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Polar (azimuth, range) bin indices of normalised points (any shape)."""
        dx, dy = x - self.ox, y - self.oy
        az = torch.floor((torch.atan2(dy, dx) / math.pi + 0.5) * self.n_az).long().clamp(0, self.n_az - 1)
        rb = torch.floor(torch.sqrt(dx * dx + dy * dy) / self.cell_n).long().clamp(0, self.n_r - 1)
        return az, rb

    def forward(self, xyz: Tensor) -> Tensor:
        b = xyz.shape[0]
        az, rb = self._bins(xyz[..., 0], xyz[..., 1])  # (B, N)
        hist = torch.zeros(b, self.n_az * self.n_r, dtype=xyz.dtype, device=xyz.device)
        hist = hist.scatter_add(1, az * self.n_r + rb, torch.ones_like(xyz[..., 0])).reshape(b, self.n_az, self.n_r)
        # rays ending strictly farther than range bin r: the suffix sum from r + 1
        beyond = torch.flip(torch.cumsum(torch.flip(hist, [2]), 2), [2]) - hist
        passing = beyond.reshape(b, -1).index_select(1, self.cell_bin)  # (B, fine * fine)
        return torch.log1p(passing).reshape(b, 1, self.fine, self.fine)


class BevEncoder(nn.Module):
    """Pillar features of the input points on a bird's-eye-view grid, then a small 2-D CNN (residual
    dilated blocks, then optionally a U-Net: `unet_levels`).

    Where the hidden road is, is a spatial question ("the road surface ends here, continues there"),
    which convolutions over the BEV answer with a 50 m receptive field at little cost. Points are
    embedded, max-pooled per fine cell (2 x the anchor resolution) with a log-count channel, then
    convolved down to the anchor grid. -> (B, grid * grid, c) in anchor order (x-major).
    """

    def __init__(
        self,
        grid: int,
        c: int,
        norm_center_m: tuple[float, float, float],
        norm_scale_m: float,
        stride: int = 2,
        dilations: tuple[int, ...] = (1, 2, 4, 8),
        unet_levels: int = 0,
        free_space: bool = False,
        ground_relative: bool = False,
        intensity: bool = False,
    ) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"BEV stride must be 1 or 2, got {stride}")
        self.fine = stride * grid
        self.with_offset = stride == 1
        self.channels = c
        self.cell_n = BEV_EXTENT_M / self.fine / norm_scale_m  # fine cell size in normalised units
        self.x0_n = (VOLUME_MIN_M[0] - norm_center_m[0]) / norm_scale_m
        self.y0_n = (VOLUME_MIN_M[1] - norm_center_m[1]) / norm_scale_m
        # stride 2: pool on a grid twice as fine, then a strided conv; stride 1 (cheaper for fine
        # anchor grids): pool on the anchor grid itself, each point also given its offset in the cell
        # ground_relative: one more point input, its height above the lowest return nearby (metres)
        self.with_ground = ground_relative
        self.scale_m = norm_scale_m
        # intensity: one more point input, the relative intensity (the forward's point_extra), last
        n_in = (5 if self.with_offset else 3) + (1 if ground_relative else 0) + (1 if intensity else 0)
        self.point = nn.Sequential(nn.Linear(n_in, c), nn.GELU(), nn.Linear(c, c))
        self.with_free_space = free_space
        origin_n = (-norm_center_m[0] / norm_scale_m, -norm_center_m[1] / norm_scale_m)
        # nn.Identity when off, so v2-v4 files keep their module tree (and their state dict keys)
        self.free_space = (
            FreeSpace(self.fine, self.cell_n, self.x0_n, self.y0_n, origin_n) if free_space else nn.Identity()
        )
        self.stem = nn.Sequential(
            nn.Conv2d(c + (2 if free_space else 1), c, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(c, c, 3, stride=stride, padding=1),
        )
        self.blocks = nn.ModuleList([nn.Conv2d(c, c, 3, padding=dil, dilation=dil) for dil in dilations])
        self.norms = nn.ModuleList([nn.GroupNorm(4, c) for _ in dilations])
        self.unet = BevUNet(c, unet_levels) if unet_levels > 0 else nn.Identity()

    def height_above_ground(self, z_n: Tensor, cell: Tensor) -> Tensor:
        """(B, N, 1) metres of every point above the lowest point in its 3 x 3 cells (2.4 m square on the
        64 grid): a height that means the same on a slope, a crest or a raised sensor, where raw z does not.
        z_n (B, N) normalised heights, cell (B, N) fine-cell indices."""
        b, f = z_n.shape[0], self.fine
        lowest = torch.full((b, f * f), 1.0e4, dtype=z_n.dtype, device=z_n.device)
        lowest = lowest.scatter_reduce(1, cell, z_n, reduce="amin", include_self=True)  # empty cells: 1e4
        ground = -F.max_pool2d(-lowest.reshape(b, 1, f, f), 3, stride=1, padding=1)  # min over 3 x 3 cells
        return ((z_n - ground.reshape(b, f * f).gather(1, cell)) * self.scale_m).unsqueeze(-1)

    def forward(self, xyz: Tensor, point_extra: Tensor) -> Tensor:
        """xyz (B, N, 3) normalised, point_extra (B, N, E): more per-point inputs (E = 0, or 1: the relative
        intensity) -> (B, grid * grid, c)."""
        b, n, _ = xyz.shape
        f = self.fine
        u = (xyz[..., 0] - self.x0_n) / self.cell_n  # (B, N) position in fine cells
        v = (xyz[..., 1] - self.y0_n) / self.cell_n
        i = torch.floor(u).long().clamp(0, f - 1)
        j = torch.floor(v).long().clamp(0, f - 1)
        cell = (i * f + j).unsqueeze(-1)  # (B, N, 1)
        inputs = [xyz]
        if self.with_offset:
            inputs += [(u - i).unsqueeze(-1) - 0.5, (v - j).unsqueeze(-1) - 0.5]
        if self.with_ground:
            inputs.append(self.height_above_ground(xyz[..., 2], cell.squeeze(-1)))
        inputs.append(point_extra)
        feat = self.point(torch.cat(inputs, dim=-1))  # (B, N, c)
        c = feat.shape[-1]
        pooled = torch.zeros(b, f * f, c, dtype=xyz.dtype, device=xyz.device)
        pooled = pooled.scatter_reduce(1, cell.expand(-1, -1, c), feat, reduce="amax", include_self=False)
        count = torch.zeros(b, f * f, 1, dtype=xyz.dtype, device=xyz.device)
        count = count.scatter_add(1, cell, torch.ones(b, n, 1, dtype=xyz.dtype, device=xyz.device))
        img = torch.cat([pooled, torch.log1p(count)], dim=-1).transpose(1, 2).reshape(b, c + 1, f, f)
        if self.with_free_space:
            img = torch.cat([img, self.free_space(xyz)], dim=1)  # (B, c + 2, f, f)
        h = self.stem(img)  # (B, c, grid, grid)
        for conv, norm in zip(self.blocks, self.norms):  # noqa: B905 (TorchScript has no strict=)
            h = h + conv(F.gelu(norm(h)))
        h = self.unet(h)
        return h.flatten(2).transpose(1, 2)  # (B, grid * grid, c)


class AnchorQueries(nn.Module):
    def __init__(
        self,
        dim: int,
        heads: int,
        n_queries: int,
        anchors: Tensor,
        k: int,
        anchor_dim: int,
        bev: BevEncoder,
    ) -> None:
        super().__init__()
        if n_queries > anchors.shape[0]:
            raise ValueError(f"n_queries ({n_queries}) must be <= the number of anchors ({anchors.shape[0]})")
        self.n_queries = n_queries
        self.k = k
        self.heads = heads
        self.register_buffer("anchors", anchors, persistent=False)  # (A, 3) normalised
        da = anchor_dim
        self.pos = nn.Sequential(nn.Linear(3, da), nn.GELU(), nn.Linear(da, da))
        self.q = nn.Linear(da, da)
        self.norm_m = nn.LayerNorm(dim)
        self.kv = nn.Linear(dim, 2 * da)
        # k = 0: no per-anchor proxy pooling, and no parameter for it (DistributedDataParallel refuses
        # parameters that get no gradient)
        self.local = nn.Linear(dim, da) if k > 0 else nn.Identity()
        self.glob = nn.Linear(dim, da)
        self.norm = nn.LayerNorm(da)
        self.score = nn.Sequential(nn.Linear(da, da), nn.GELU(), nn.Linear(da, 1))
        self.up = nn.Sequential(nn.Linear(da, dim), nn.GELU(), nn.Linear(dim, dim))
        self.bev = bev
        self.bev_proj = nn.Linear(bev.channels, da)

    def forward(
        self, x: Tensor, x_pos: Tensor, p_xyz: Tensor, xyz: Tensor, point_extra: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        # x (B, P, d) encoder output, x_pos (B, P, d), p_xyz (B, P, 3) normalised proxy centres,
        # xyz (B, N, 3) the normalised input points and point_extra (B, N, E) their other inputs (BEV encoder)
        b, p, _ = x.shape
        anchors_n = self.anchors  # a registered buffer, (A, 3)
        n_a, da = anchors_n.shape[0], self.q.out_features
        h = self.heads
        emb = self.pos(anchors_n)  # (A, da): the same for every scan, computed once
        q = self.q(emb).reshape(1, n_a, h, da // h).transpose(1, 2).expand(b, -1, -1, -1)  # (B, h, A, da/h)
        kv = self.kv(self.norm_m(x + x_pos)).reshape(b, p, 2, h, da // h).permute(2, 0, 3, 1, 4)
        att = F.scaled_dot_product_attention(q, kv[0], kv[1]).transpose(1, 2).reshape(b, n_a, da)
        anchors = anchors_n.unsqueeze(0).expand(b, -1, -1)  # (B, A, 3)
        glob = self.glob(x.max(dim=1)[0]).unsqueeze(1)  # (B, 1, da)
        bev = self.bev_proj(self.bev(xyz, point_extra))  # (B, A, da)
        f = emb.unsqueeze(0) + att + glob + bev
        if self.k > 0:  # the anchor's nearest proxies in BEV (k = 0: the BEV CNN alone is the local view)
            _, idx = knn(anchors[..., :2].contiguous(), p_xyz[..., :2].contiguous(), self.k)
            f = f + group_points(self.local(x), idx).max(dim=2)[0]  # (B, A, da)
        f = self.norm(f)  # (B, A, da)
        logits = self.score(f).squeeze(-1)  # (B, A)
        top = torch.topk(logits.detach(), self.n_queries, dim=1)[1]  # (B, Q)
        centres = index_points(anchors, top)
        feats = self.up(index_points(f, top))  # (B, Q, d)
        return centres, feats, torch.gather(logits, 1, top), logits
