"""`ModelConfig`: the one source of truth for a TerrainNet's shape.

Saved inside every checkpoint and every manifest, so a checkpoint rebuilds its own model
(`TerrainNet(ModelConfig.from_dict(ckpt["model_config"]))`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from terrain_spec.grid import BEV_SHAPE


@dataclass
class ModelConfig:
    """Defaults = the shipped v2 model (`model_store/pointr-terrain/2`). The v1 model (free folding
    patches on 1.6 m anchors) is `V1_OVERRIDES` applied to these defaults."""

    # input: the preprocessed scan, (n_points, 3) in the sensor frame (metres)
    n_points: int = 4096
    # fixed normalisation inside the module: xyz_n = (xyz - norm_center_m) / norm_scale_m.
    # The default centre/scale map the SemanticKITTI scene-completion ROI to about [-1, 1].
    norm_center_m: tuple[float, float, float] = (25.6, 0.0, 0.0)
    norm_scale_m: float = 25.6
    # DGCNN grouper: n_points -> n_mid -> n_proxies, edge convolutions over k nearest neighbours.
    # "prefix" takes the first n points of the input as the downsampled set: the preprocessing emits
    # points in farthest-point order, so a prefix is itself a farthest-point sample (and costs
    # nothing); "fps" runs the torch farthest point sampler inside the network.
    downsample: str = "prefix"
    n_mid: int = 512
    n_proxies: int = 128
    k_group: int = 16
    group_dims: tuple[int, int, int, int] = (32, 64, 64, 128)
    # geometry-aware transformer encoder over the proxies
    dim: int = 128
    heads: int = 4
    enc_depth: int = 2
    k_geo: int = 8  # neighbours of the kNN geometric branch
    mlp_ratio: float = 2.0
    # query generator + transformer decoder + folding head
    query_mode: str = "anchors"  # "anchors" (BEV anchor cells, scored and top-k selected) or "global" (PoinTr)
    anchor_grid: int = 64  # anchors per side: 64 x 64 cells of 0.8 m over the 51.2 m ROI
    anchor_z_m: float = -1.7  # anchor height (sensor frame: the ground ~1.73 m below a KITTI lidar)
    anchor_k: int = 0  # nearest proxies (in BEV) pooled into an anchor's feature (0: none)
    anchor_dim: int = 64
    bev_dim: int = 32  # channels of the BEV pillar CNN that scores the anchors
    bev_stride: int = 1  # BEV pillars on a grid bev_stride x finer than the anchors (1 or 2)
    bev_dilations: tuple[int, ...] = (1, 2, 4, 8, 16)  # one residual 3x3 conv block per dilation (receptive field)
    bev_unet_levels: int = 0  # > 0: a U-Net with this many stride-2 levels after the dilated blocks
    # one more BEV input channel: how many of the scan's rays pass over each cell (ray-traced free
    # space), which tells "seen and empty" from "never seen" (queries.py, FreeSpace)
    bev_free_space: bool = False
    # one more BEV point input: its height above the lowest return within one cell around it, in
    # metres, so that a road means the same on a slope as on the flat (queries.py, height_above_ground)
    bev_ground_relative: bool = False
    # one more BEV point input: its intensity relative to the mean of the input points' (a 4th input
    # column, PreprocessSpec.intensity), so that asphalt, concrete and grass, which reflect differently,
    # can be told apart where their heights cannot
    bev_intensity: bool = False
    n_queries: int = 768
    dec_depth: int = 0  # transformer decoder blocks over the queries (v1: 1)
    patch_size: int = 4  # points out of every query: M = n_queries * patch_size
    # "fold" (PoinTr): a patch's points are free offsets from the query centre, each bounded by
    # patch_scale_m. "grid": they sit on a fixed sqrt(S) x sqrt(S) sub-grid of the query's anchor
    # cell, each moved by at most patch_scale_m in x and y and given a height within z_range_m of
    # the centre: every point owns one sub-cell, so points cannot pile up and the per-point
    # confidence becomes a fine bird's-eye-view road classification.
    patch_layout: str = "grid"
    patch_scale_m: float = 0.2  # bound on a patch point's offset from its query centre (tanh-scaled)
    z_range_m: float = 2.0  # "grid" layout: bound on a point's height offset from the anchor height
    refine_scale_m: float = 0.0  # bound on the decoder's move of a coarse centre (0 = no refinement)
    global_dim: int = 256

    def __post_init__(self) -> None:
        self.norm_center_m = tuple(float(v) for v in self.norm_center_m)  # type: ignore[assignment]
        self.group_dims = tuple(int(v) for v in self.group_dims)  # type: ignore[assignment]
        self.bev_dilations = tuple(int(v) for v in self.bev_dilations)
        if self.downsample not in ("prefix", "fps"):
            raise ValueError(f"downsample must be 'prefix' or 'fps', got {self.downsample!r}")
        if not self.n_points >= self.n_mid >= self.n_proxies >= self.k_group:
            raise ValueError(
                f"need n_points >= n_mid >= n_proxies >= k_group, got "
                f"{self.n_points}, {self.n_mid}, {self.n_proxies}, {self.k_group}"
            )
        if self.dim % self.heads:
            raise ValueError(f"dim ({self.dim}) must be divisible by heads ({self.heads})")
        if len(self.group_dims) != 4 or self.group_dims[-1] != self.dim:
            raise ValueError(f"group_dims must be 4 widths ending in dim={self.dim}, got {self.group_dims}")
        if self.query_mode not in ("anchors", "global"):
            raise ValueError(f"query_mode must be 'anchors' or 'global', got {self.query_mode!r}")
        if self.query_mode == "anchors" and (BEV_SHAPE[0] % self.anchor_grid or self.n_queries > self.anchor_grid**2):
            raise ValueError(
                f"anchor_grid must divide 256 and hold >= n_queries anchors, got {self.anchor_grid}, {self.n_queries}"
            )
        if self.bev_stride not in (1, 2):
            raise ValueError(f"bev_stride must be 1 or 2, got {self.bev_stride}")
        if self.bev_unet_levels < 0 or self.anchor_grid % 2**self.bev_unet_levels:
            raise ValueError(
                f"bev_unet_levels ({self.bev_unet_levels}) must be >= 0 and the anchor grid ({self.anchor_grid}) "
                f"divisible by 2^bev_unet_levels"
            )
        if self.patch_layout not in ("fold", "grid"):
            raise ValueError(f"patch_layout must be 'fold' or 'grid', got {self.patch_layout!r}")
        if self.patch_layout == "grid" and (
            self.query_mode != "anchors" or round(self.patch_size**0.5) ** 2 != self.patch_size
        ):
            raise ValueError(
                f"patch_layout='grid' needs query_mode='anchors' and a square patch_size, got "
                f"{self.query_mode!r}, {self.patch_size}"
            )
        if self.k_geo > self.n_proxies:
            raise ValueError(f"k_geo ({self.k_geo}) must be <= n_proxies ({self.n_proxies})")

    @property
    def n_inputs(self) -> int:
        """Columns of a point of the input: x, y, z and, with bev_intensity, its relative intensity."""
        return 4 if self.bev_intensity else 3

    @property
    def n_predicted(self) -> int:
        """M, the number of points predicted per scan."""
        return self.n_queries * self.patch_size

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["norm_center_m"] = list(self.norm_center_m)
        d["group_dims"] = list(self.group_dims)
        d["bev_dilations"] = list(self.bev_dilations)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """A saved config (`to_dict`, checkpoints, manifests) -> ModelConfig. For overrides of the
        defaults use `ModelConfig(**overrides)`: a dict lacking a key added with v2 is read as v1."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown ModelConfig keys {sorted(unknown)}; expected a subset of {sorted(known)}")
        # a dict without the keys added with v2 was written by v1 code, which built them this way
        return cls(**{**PRE_V2_VALUES, **d})


# What an export adds to a manifest's model_config beside the network's own keys: its parameter count, and
# the test-time mirroring it was compiled with (terrain/model/mirror.py; absent: none).
EXPORT_KEYS = ("n_parameters", "mirror_support_px")


def manifest_model_config(model_config: dict[str, Any]) -> ModelConfig:
    """A store manifest's `model_config` -> the network's ModelConfig (the export's own keys left out)."""
    return ModelConfig.from_dict({k: v for k, v in model_config.items() if k not in EXPORT_KEYS})


# Keys added with v2 and the value v1 code had for them: a saved config that lacks them (the v1
# checkpoints and manifests) keeps meaning the model it was written for.
PRE_V2_VALUES: dict[str, Any] = {"bev_stride": 2, "bev_dilations": [1, 2, 4, 8], "patch_layout": "fold"}

# The shipped v1 model's shape (`model_store/pointr-terrain/1`) as overrides of today's defaults.
V1_OVERRIDES: dict[str, Any] = {
    "n_points": 2048,
    "anchor_grid": 32,
    "anchor_k": 4,
    "bev_stride": 2,
    "bev_dilations": [1, 2, 4, 8],
    "n_queries": 160,
    "dec_depth": 1,
    "patch_size": 16,
    "patch_layout": "fold",
    "patch_scale_m": 1.2,
    "refine_scale_m": 1.6,
}
