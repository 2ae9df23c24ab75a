"""Test-time mirroring: a TerrainNet run on the scan and on its mirror image (y -> -y), each view's
points scored by how much the other view agrees with them.

The training mirrors scans y -> -y half the time (the ROI and the BEV grid are symmetric in y), so the
network should answer a mirrored scan with the mirrored road; where it does not, the answer is
unstable. `MirrorAgreement` runs both views as one batch, mirrors the second view's points back and
gives every point of either view the confidence (own + support) / 2, where `support` is the highest
confidence of the other view's points within `support_px` BEV pixels (0.2 m) of the point's pixel
(0 where none). A point both views predict keeps about its confidence; one that only one view
predicts drops to half its own. The answer is both views' points: 2 M slots.

It wraps a model; it is not a model of its own (no weights, nothing to train), and it is compiled
with it into the store's TorchScript file (`terrain-model export --mirror-support-px`), so the
service runs it without knowing about it. Measured on the real folds and not shipped: a trade of coverage
for observed precision at twice the forward (docs/model.md, "After v12", test-time mirroring).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from terrain_spec.grid import BEV_PIXEL_M, BEV_SHAPE, VOLUME_MIN_M

__all__ = ["MirrorAgreement", "mirror_support"]

# the BEV grid as TorchScript-compatible numbers (a scripted function reads no Python globals)
GRID = (float(VOLUME_MIN_M[0]), float(VOLUME_MIN_M[1]), float(BEV_PIXEL_M), int(BEV_SHAPE[0]), int(BEV_SHAPE[1]))


def mirror_support(
    points_xyz: Tensor, other_xyz: Tensor, other_conf: Tensor, support_px: int,
    grid: tuple[float, float, float, int, int] = GRID,
) -> Tensor:
    """(B, M) support of `points_xyz` (B, M, 3) by the other view's (B, K, 3) points and (B, K)
    confidences: the highest confidence of the other view on the (2 support_px + 1)^2 BEV pixels around
    each point's pixel; 0 for a point off the 256 x 256 grid or with no other-view point near it. `grid`:
    (x0_m, y0_m, pixel_m, rows, columns) of the BEV grid (terrain_spec.grid)."""
    b = points_xyz.shape[0]
    h, w = grid[3], grid[4]
    i_o, j_o, in_o = _pixels(other_xyz, grid)
    flat = (i_o * w + j_o).clamp(0, h * w - 1)
    conf_o = torch.where(in_o, other_conf, torch.zeros_like(other_conf))
    image = torch.zeros(b, h * w, dtype=other_conf.dtype, device=other_conf.device)
    image = image.scatter_reduce(1, flat, conf_o, reduce="amax", include_self=True)
    k = 2 * support_px + 1
    image = F.max_pool2d(image.view(b, 1, h, w), kernel_size=k, stride=1, padding=support_px).view(b, h * w)
    i_p, j_p, in_p = _pixels(points_xyz, grid)
    picked = image.gather(1, (i_p * w + j_p).clamp(0, h * w - 1))
    return torch.where(in_p, picked, torch.zeros_like(picked))


def _pixels(points_xyz: Tensor, grid: tuple[float, float, float, int, int]) -> tuple[Tensor, Tensor, Tensor]:
    """(B, M, 3) metres -> BEV pixel rows i, columns j (int64, (B, M)) and whether each lies on the grid."""
    i = torch.floor((points_xyz[..., 0] - grid[0]) / grid[2]).long()
    j = torch.floor((points_xyz[..., 1] - grid[1]) / grid[2]).long()
    inside = (i >= 0) & (i < grid[3]) & (j >= 0) & (j < grid[4])
    return i, j, inside


class MirrorAgreement(nn.Module):
    """`net` ((B, N, C) -> ((B, M, 3), (B, M))) run on the input and its y-mirror as one (2B, N, C) batch;
    -> ((B, 2M, 3) points: the input view's M, then the mirror view's mirrored back; (B, 2M) confidences
    (own + support) / 2, `mirror_support`)."""

    def __init__(self, net: nn.Module, support_px: int = 2) -> None:
        super().__init__()
        if support_px < 0:
            raise ValueError(f"support_px must be >= 0 BEV pixels, got {support_px}")
        self.net = net
        self.support_px = int(support_px)
        # the attributes the export and the scoring read off a TerrainNet
        self.cfg = getattr(net, "cfg", None)
        self.n_points = int(net.n_points)
        self.n_inputs = int(net.n_inputs)

    def forward(self, points_xyz: Tensor) -> tuple[Tensor, Tensor]:
        b = points_xyz.shape[0]
        flip = torch.ones(points_xyz.shape[2], dtype=points_xyz.dtype, device=points_xyz.device)
        flip[1] = -1.0  # y only: x, z and an intensity column stay
        pred, conf = self.net(torch.cat([points_xyz, points_xyz * flip], 0))
        own_xyz, own_conf = pred[:b], conf[:b]
        back = torch.ones(3, dtype=pred.dtype, device=pred.device)
        back[1] = -1.0
        mir_xyz, mir_conf = pred[b:] * back, conf[b:]
        own = 0.5 * (own_conf + mirror_support(own_xyz, mir_xyz, mir_conf, self.support_px))
        mir = 0.5 * (mir_conf + mirror_support(mir_xyz, own_xyz, own_conf, self.support_px))
        return torch.cat([own_xyz, mir_xyz], 1), torch.cat([own, mir], 1)
