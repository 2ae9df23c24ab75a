"""Small TerrainNet shapes shared by the model and training tests (a forward takes milliseconds)."""

from __future__ import annotations

from typing import Any

from terrain.model.config import V1_OVERRIDES, ModelConfig

_TINY_SIZES: dict[str, Any] = {
    "n_points": 256,
    "n_mid": 64,
    "n_proxies": 16,
    "k_group": 8,
    "group_dims": (16, 16, 32, 32),
    "dim": 32,
    "heads": 2,
    "k_geo": 4,
    "n_queries": 8,
    "global_dim": 32,
}


def tiny_v1(**overrides: Any) -> ModelConfig:
    """The v1 shape (free folding patches), shrunk."""
    return ModelConfig.from_dict({**V1_OVERRIDES, **_TINY_SIZES, **overrides})


def tiny_grid(**overrides: Any) -> ModelConfig:
    """The v2 shape (grid patches on a 16 x 16 anchor grid), shrunk."""
    grid = {
        "anchor_grid": 16,
        "patch_size": 4,
        "patch_layout": "grid",
        "patch_scale_m": 0.4,
        "refine_scale_m": 0.0,
        "bev_stride": 1,
        "anchor_k": 0,
        "dec_depth": 0,
    }
    return ModelConfig.from_dict({**tiny_v1().to_dict(), **grid, **overrides})
