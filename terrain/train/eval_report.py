"""Tables of `terrain-model eval`: per-cache results as JSON and Markdown.

`metrics.json` holds everything (means and every scene, undefined values as null and infinite ones
as "inf", since strict JSON has neither); `metrics.md` the means, the histogram, model-vs-baseline
verdicts and the issue's acceptance criteria; `per_scene.md` one table per cache and predictor.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from terrain.model.metrics import HIGHER_IS_BETTER, HIST_KEYS, aggregate


class Predictor(Protocol):
    name: str
    kind: str  # "model" or "baseline": the tables compare every model with every baseline
    description: str

    def predict(self, sample: Any) -> np.ndarray:
        """A `TargetSample` -> (K, 3) float predicted points, sensor frame, metres."""
        ...


@dataclass
class CacheResult:
    label: str
    path: str
    source: str
    scenes: list[str]
    per_scene: dict[str, list[dict[str, float]]]  # predictor name -> one metrics dict per scene

    def means(self) -> dict[str, dict[str, float]]:
        return {name: aggregate(rows) for name, rows in self.per_scene.items()}


def fmt(v: Any, digits: int) -> str:
    if v is None:
        return "–"
    v = float(v)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "inf"
    return f"{v:.{digits}f}"


def json_safe(v: Any) -> Any:
    """NaN -> null (undefined), +-inf -> "inf"/"-inf" (strict JSON has neither)."""
    if isinstance(v, float):
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    return v


def better(key: str, model: float, base: float) -> bool | None:
    """Whether the model's mean beats the baseline's on `key`; None when either is undefined."""
    if math.isnan(model) or math.isnan(base):
        return None
    return model > base if HIGHER_IS_BETTER[key] else model < base


MEAN_COLUMNS = (
    ("acc", "acc", 3),
    ("cd_pt_m", "cd_pt (m)", 3),
    ("within_0.4_pct", "Y < 0.4 m (%)", 1),
    ("within_1.2_pct", "Y < 1.2 m (%)", 1),
    ("cd_m", "CD P-Y (m)", 3),
)
# Shown (and judged) only for caches whose samples know their observed columns (real frames).
OBSERVED_COLUMNS = (("acc_obs", "acc obs", 3), ("cd_pt_obs_m", "cd_pt obs (m)", 3))


def columns(means: dict[str, dict[str, float]]) -> tuple[tuple[str, str, int], ...]:
    """The table columns of one cache: the seed's five, then the observed-cell ones where defined."""
    defined = any(not math.isnan(m.get("acc_obs", math.nan)) for m in means.values())
    return (*MEAN_COLUMNS, *OBSERVED_COLUMNS) if defined else MEAN_COLUMNS


def markdown_means(results: list[CacheResult], predictors: list[Predictor]) -> str:
    lines = ["# Evaluation: the seed's metrics, model beside the non-learned baseline", ""]
    lines.append(f"Written {_dt.datetime.now(_dt.UTC).strftime('%Y-%m-%d %H:%M UTC')} by `terrain-model eval`.")
    lines.append("Definitions: `docs/evaluation.md` / `terrain/model/metrics.py`. Means over scenes; n/a = undefined.")
    lines.append("")
    for p in predictors:
        lines.append(f"- **{p.name}** ({p.kind}): {p.description}")
    for r in results:
        means = r.means()
        cols = columns(means)
        lines += ["", f"## {r.label} ({r.source or 'unknown source'}, {len(r.scenes)} scenes, `{r.path}`)", ""]
        head = ["predictor", *[h for _, h, _ in cols], "points/scene", "empty scenes", "ms/scene"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for name, m in means.items():
            t_ms = np.mean([row["time_ms"] for row in r.per_scene[name]]) if r.per_scene[name] else math.nan
            cells = [fmt(m[k], d) for k, _, d in cols]
            extra = [fmt(m["n_pred"], 0), fmt(m["n_scenes_empty_pred"], 0), fmt(t_ms, 0)]
            lines.append("| " + " | ".join([name, *cells, *extra]) + " |")
        lines += ["", "Histogram of target Y -> nearest prediction distance (% of Y, bins [lo, hi) m):", ""]
        hist_head = ["predictor", "0-0.4", "0.4-0.8", "0.8-1.2", "1.2-1.6", "1.6-2.0", ">=2.0"]
        lines += ["| " + " | ".join(hist_head) + " |", "|" + "---|" * len(hist_head)]
        for name, m in means.items():
            lines.append("| " + " | ".join([name, *[fmt(m[k], 2) for k in HIST_KEYS]]) + " |")
        models = [p.name for p in predictors if p.kind == "model"]
        bases = [p.name for p in predictors if p.kind == "baseline"]
        for mname in models:
            for bname in bases:
                verdicts = []
                for k, h, _ in cols:
                    b = better(k, means[mname][k], means[bname][k])
                    verdicts.append(f"{h}: {'yes' if b else 'no' if b is False else 'n/a'}")
                n_yes = sum(v.endswith("yes") for v in verdicts)
                lines += ["", f"{mname} beats {bname} on {n_yes}/{len(cols)} metrics — " + "; ".join(verdicts)]
            checks = [
                f"{h} {op} {lim:g}: {'yes' if _meets(means[mname][k], op, lim) else 'no'}"
                for k, h, op, lim in ACCEPTANCE
            ]
            lines += ["", f"{mname} against the acceptance criteria (issue 3) — " + "; ".join(checks)]
    return "\n".join(lines) + "\n"


# The "must show" thresholds for held-out synthetic scenes (reported for every cache).
ACCEPTANCE = (
    ("acc", "acc", ">=", 0.90),
    ("cd_pt_m", "cd_pt", "<=", 0.20),
    ("within_0.4_pct", "Y < 0.4 m", ">=", 60.0),
    ("within_1.2_pct", "Y < 1.2 m", ">=", 95.0),
)


def _meets(v: float, op: str, lim: float) -> bool:
    if math.isnan(v):
        return False
    return v >= lim if op == ">=" else v <= lim


def markdown_per_scene(results: list[CacheResult]) -> str:
    lines = ["# Per-scene metrics", ""]
    cols: list[tuple[str, int]] = [("n_pred", 0), ("n_target", 0), ("acc", 3), ("cd_pt_m", 3)]
    cols += [("within_0.4_pct", 1), ("within_1.2_pct", 1), ("cd_m", 3)]
    for r in results:
        for name, rows in r.per_scene.items():
            lines += [f"## {r.label} — {name}", ""]
            lines += ["| scene | " + " | ".join(k for k, _ in cols) + " |", "|---|" + "---|" * len(cols)]
            for row in rows:
                lines.append(f"| {row['scene']} | " + " | ".join(fmt(row[k], d) for k, d in cols) + " |")
            lines.append("")
    return "\n".join(lines)


def _predictor_config(p: Predictor) -> dict[str, Any]:
    cfg = getattr(p, "config", None)
    if cfg is not None and hasattr(cfg, "to_dict"):
        return dict(cfg.to_dict())
    return {"threshold": getattr(p, "threshold", None)}


def write_outputs(out: Path, results: list[CacheResult], predictors: list[Predictor]) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "definitions": "terrain/model/metrics.py (docs/evaluation.md); NaN -> null = undefined, inf -> 'inf'",
        "predictors": {
            p.name: {"kind": p.kind, "description": p.description, "config": _predictor_config(p)} for p in predictors
        },
        "caches": {
            r.label: {
                "path": r.path,
                "source": r.source,
                "n_scenes": len(r.scenes),
                "mean": r.means(),
                "per_scene": r.per_scene,
            }
            for r in results
        },
    }
    paths = {"json": out / "metrics.json", "md": out / "metrics.md", "per_scene_md": out / "per_scene.md"}
    paths["json"].write_text(json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n")
    paths["md"].write_text(markdown_means(results, predictors))
    paths["per_scene_md"].write_text(markdown_per_scene(results))
    return paths
