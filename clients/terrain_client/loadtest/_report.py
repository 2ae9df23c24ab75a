"""Writing a load test down: JSON, and PNGs of latency over time + histogram, and of a sweep."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._api import RunResult


def write_json(path: str | Path, obj: Any) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    return out


def _plt():  # type: ignore[no-untyped-def]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover
        raise ImportError("plots need matplotlib: pip install 'terrain-client[plot]'") from exc
    return plt


def _save(fig: Any, path: str | Path, title: str) -> Path:
    """Title, lay out, write and close a figure; returns the PNG's path."""
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    _plt().close(fig)
    return out


def plot_runs(path: str | Path, runs: Sequence[RunResult], *, title: str = "", slo_p99_ms: float | None = None) -> Path:
    """Left: latency (from intended send time) over the run, one colour per run, errors as red x.
    Right: the latency histogram (log x) with p50/p99 marked per run."""
    plt = _plt()
    fig, (ax_t, ax_h) = plt.subplots(1, 2, figsize=(13, 4.8), dpi=110, gridspec_kw={"width_ratios": [3, 2]})
    colors = plt.cm.viridis(np.linspace(0.05, 0.85, max(1, len(runs))))
    for run, color in zip(runs, colors, strict=False):
        label = _label(run)
        ok = [s for s in run.samples if s.ok]
        bad = [s for s in run.samples if not s.ok]
        if ok:
            ax_t.scatter([s.intended_s for s in ok], [s.latency_ms for s in ok], s=5, color=color, label=label)
        if bad:
            ax_t.scatter([s.intended_s for s in bad], [s.latency_ms for s in bad], s=14, marker="x", color="red")
        lat = np.array([s.latency_ms for s in ok])
        if lat.size:
            bins = np.logspace(np.log10(max(lat.min(), 0.1)), np.log10(lat.max() * 1.05 + 1e-9), 40)
            ax_h.hist(lat, bins=bins, histtype="step", color=color, lw=1.5, label=label)
            p50, p99 = run.summary["latency_ms"]["p50"], run.summary["latency_ms"]["p99"]
            ax_h.axvline(p50, color=color, ls=":", lw=1)
            ax_h.axvline(p99, color=color, ls="--", lw=1)
    if slo_p99_ms is not None:
        ax_t.axhline(slo_p99_ms, color="gray", ls="--", lw=1, label=f"SLO p99 {slo_p99_ms:g} ms")
    ax_t.set_xlabel("intended send time [s]")
    ax_t.set_ylabel("latency [ms] (from intended send)")
    ax_t.set_yscale("log")
    ax_t.grid(True, which="both", lw=0.3, alpha=0.5)
    ax_t.legend(fontsize=8, loc="upper left")
    ax_h.set_xscale("log")
    ax_h.set_xlabel("latency [ms]  (dotted p50, dashed p99)")
    ax_h.set_ylabel("requests")
    ax_h.grid(True, which="both", lw=0.3, alpha=0.5)
    return _save(fig, path, title or "terrain service load test")


def _label(run: RunResult) -> str:
    c = run.config
    if c.get("mode") == "closed":
        return f"closed x{c['concurrency']} ({run.summary['achieved_rps']:.1f} req/s)"
    return f"{c.get('rate_hz', 0):g} req/s offered"


def plot_sweep(path: str | Path, sweep: dict[str, Any], *, title: str = "") -> Path:
    """p50/p99 latency and achieved throughput against the offered rate, with the SLO line."""
    plt = _plt()
    steps = sorted(sweep["steps"], key=lambda s: s["rate_hz"])
    rates = [s["rate_hz"] for s in steps]
    fig, (ax_l, ax_r) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    for key, style in (("p50", "o-"), ("p99", "s-")):
        ax_l.plot(rates, [s["latency_ms"][key] or np.nan for s in steps], style, label=key)
    slo = sweep["config"]["slo_p99_ms"]
    ax_l.axhline(slo, color="red", ls="--", lw=1, label=f"SLO p99 {slo:g} ms")
    best = sweep.get("max_sustainable_rps")
    if best is not None:
        ax_l.axvline(best, color="green", ls=":", lw=1, label=f"max sustainable {best:g} req/s")
        ax_r.axvline(best, color="green", ls=":", lw=1)
    ax_l.set_yscale("log")
    ax_l.set_xlabel("offered rate [req/s]")
    ax_l.set_ylabel("latency [ms]")
    ax_l.grid(True, which="both", lw=0.3, alpha=0.5)
    ax_l.legend(fontsize=8)
    ax_r.plot(rates, [s["achieved_rps"] for s in steps], "o-", label="achieved")
    ax_r.plot(rates, rates, "k:", lw=1, label="offered")
    ax_r.set_xlabel("offered rate [req/s]")
    ax_r.set_ylabel("achieved [req/s]")
    ax_r.grid(True, lw=0.3, alpha=0.5)
    ax_r.legend(fontsize=8)
    return _save(fig, path, title or "terrain service rate sweep")
