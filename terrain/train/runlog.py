"""A run's human-facing records: the CSV/JSON log and the loss-curve PNG (rewritten at checkpoints)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any


def thr_key(thr: float) -> str:
    """Log-column prefix of a confidence threshold: 0.5 -> 't0.5', 0.55 -> 't0.55'."""
    s = f"{thr:.2f}"
    return "t" + (s[:-1] if s.endswith("0") else s)


def plot_curves(history: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = [h for h in history if h["kind"] == "train"]
    va = [h for h in history if h["kind"] == "val"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for key in ("total", "cd_pt", "cd_tp", "rep"):
        axes[0].plot([h["step"] for h in tr], [h[key] for h in tr], label=f"train {key}")
    if va:
        axes[0].plot([h["step"] for h in va], [h["val_total"] for h in va], "k--o", label="val total")
        for key in ("within_0.4_pct", "within_1.2_pct"):
            thr = va[-1].get("best_threshold", 0.0)
            col = f"{thr_key(thr)}_{key}"
            if col in va[-1]:
                axes[1].plot([h["step"] for h in va], [h.get(col, math.nan) for h in va], "-o", label=f"val {key}")
        if "t0.0_acc" in va[-1]:
            axes[1].plot(
                [h["step"] for h in va], [100 * h.get("t0.0_acc", math.nan) for h in va], "-o", label="val acc x100"
            )
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("loss (m)")
    axes[0].set_yscale("log")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7)
    axes[1].set_xlabel("step")
    axes[1].set_ylabel("%")
    if axes[1].get_legend_handles_labels()[0]:
        axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_logs(out: Path, history: list[dict[str, Any]]) -> None:
    (out / "log.json").write_text(json.dumps(history, indent=1))
    keys: list[str] = []
    for h in history:
        keys += [k for k in h if k not in keys]
    with open(out / "log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(history)
