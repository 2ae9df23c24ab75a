"""Bird's-eye view of a prediction, drawn like the paper's Figure 1: input blue, prediction green."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._models import Prediction

__all__ = ["plot_bev"]


def _require_matplotlib():  # type: ignore[no-untyped-def]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("plotting needs matplotlib: pip install 'terrain-client[plot]'") from exc
    return plt


def plot_bev(
    path: str | os.PathLike[str],
    scan_xyz: np.ndarray,  # (N, >=3) the measured input, sensor frame, metres
    prediction: Prediction,
    *,
    range_m: float = 60.0,
    title: str | None = None,
    max_input_points: int = 60_000,
) -> Path:
    """Write a PNG: x (forward) up, y (left) to the left, 1 m = 1 m on both axes.

    The input is thinned to `max_input_points` (random, fixed seed) so a 120k-point scan stays a
    readable picture and a small file; predicted points are all drawn, on top.
    """
    plt = _require_matplotlib()
    scan = np.asarray(scan_xyz)[:, :3]
    if scan.shape[0] > max_input_points:
        idx = np.random.default_rng(0).choice(scan.shape[0], max_input_points, replace=False)
        scan = scan[idx]
    pred = prediction.predicted_xyz
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    n_input = int(np.asarray(scan_xyz).shape[0])
    ax.scatter(-scan[:, 1], scan[:, 0], s=0.3, c="tab:blue", alpha=0.5, linewidths=0, label=f"input ({n_input})")
    ax.scatter(-pred[:, 1], pred[:, 0], s=2.0, c="tab:green", linewidths=0, label=f"predicted ({len(pred)})")
    ax.scatter([0], [0], marker="^", c="black", s=40, label="sensor")
    ax.set_xlim(-range_m, range_m)
    ax.set_ylim(-range_m / 3, range_m)
    ax.set_aspect("equal")
    ax.set_xlabel("-y (right) [m]")
    ax.set_ylabel("x (forward) [m]")
    ax.grid(True, lw=0.3, alpha=0.5)
    legend = ax.legend(loc="lower right", fontsize=8)
    for handle in legend.legend_handles:  # legend dots of one readable size, whatever the plot's sizes
        handle.set_sizes([20.0])  # type: ignore[union-attr]
        handle.set_alpha(1.0)
    ax.set_title(title or f"{prediction.model} v{prediction.version}: bird's-eye view")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out
