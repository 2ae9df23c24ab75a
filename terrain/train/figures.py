"""Bird's-eye-view figures like the seed paper's Figure 1: input blue, prediction green, ground truth teal.

One PNG per scene, one panel per predictor, in the sensor frame seen from above: x (forward) up,
y (left) to the left, so the picture looks the way the vehicle drives. Matplotlib's Agg backend only,
so figures render on a headless machine.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from terrain_spec.grid import VOLUME_MAX_M, VOLUME_MIN_M

INPUT_COLOR = "#1f4fd8"  # blue
PREDICTION_COLOR = "#2ecc40"  # green
TARGET_COLOR = "#008080"  # teal
VOLUME_X_M = (VOLUME_MIN_M[0], VOLUME_MAX_M[0])
VOLUME_Y_M = (VOLUME_MIN_M[1], VOLUME_MAX_M[1])


def _in_volume_xy(points_xyz: np.ndarray) -> np.ndarray:
    x, y = points_xyz[:, 0], points_xyz[:, 1]
    return (x >= VOLUME_X_M[0]) & (x < VOLUME_X_M[1]) & (y >= VOLUME_Y_M[0]) & (y < VOLUME_Y_M[1])


def bev_figure(
    path: str | Path,
    scan_xyz: np.ndarray,
    target_xyz: np.ndarray,
    predictions: Mapping[str, np.ndarray],
    title: str = "",
    subtitles: Mapping[str, str] | None = None,
    max_input_points: int = 20000,
    dpi: int = 80,
) -> Path:
    """Write a PNG of (N, 3+) `scan_xyz` (blue), (Ny, 3) targets Y (teal) and each predictor's (K, 3)
    points (green), one panel per entry of `predictions`; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scan = np.asarray(scan_xyz, dtype=np.float32)[:, :3]
    scan = scan[_in_volume_xy(scan)]
    if len(scan) > max_input_points:  # deterministic thinning keeps the PNG small
        scan = scan[np.linspace(0, len(scan) - 1, max_input_points).astype(np.int64)]
    target = np.asarray(target_xyz, dtype=np.float32).reshape(-1, 3)
    n = max(1, len(predictions))
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 5.4), squeeze=False)
    for ax, (name, pred) in zip(axes[0], predictions.items() or {"": np.empty((0, 3))}.items(), strict=False):
        pred = np.asarray(pred, dtype=np.float32).reshape(-1, 3)
        ax.scatter(scan[:, 1], scan[:, 0], s=0.15, c=INPUT_COLOR, linewidths=0, label="input scan")
        ax.scatter(target[:, 1], target[:, 0], s=1.5, c=TARGET_COLOR, linewidths=0, label="ground truth Y")
        ax.scatter(pred[:, 1], pred[:, 0], s=1.5, c=PREDICTION_COLOR, linewidths=0, label="prediction")
        ax.set_xlim(VOLUME_Y_M[1], VOLUME_Y_M[0])  # y to the left
        ax.set_ylim(*VOLUME_X_M)
        ax.set_aspect("equal")
        ax.set_xlabel("y (m, left)")
        ax.set_ylabel("x (m, forward)")
        sub = (subtitles or {}).get(name, "")
        ax.set_title(f"{name}\n{sub}" if sub else name, fontsize=9)
    axes[0][0].legend(loc="lower left", fontsize=7, markerscale=6, framealpha=0.8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
