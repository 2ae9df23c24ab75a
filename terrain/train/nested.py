"""The confidence threshold chosen by nested cross-validation: the threshold at which a model's held-out
operating curve beats the label-free baseline by the widest margin on its worst metric.

A fold model scored on the sequences it trained on is overconfident there (docs/model.md, v6: it beats
the baseline at every threshold from 0.05 to 0.2 on them), so a threshold chosen there is too low for
sequences it never saw. Nested cross-validation chooses instead on held-out curves: outer fold i's
threshold comes from models trained on part of fold i's training sequences and scored on the rest
(its inner folds); the final model's from the outer folds' own held-out curves.

The rule is maximin: for each threshold, the relative margin over the baseline on each of the eight
judged metrics (positive: the model is better), and the threshold whose smallest margin is largest.
It asks for a model that beats the baseline on every metric at once, as robustly as the curve allows,
and trades no metric against another by a weight.

`precision_first` (v14, v15) keeps maximin's demand as a floor and spends the slack above it on precision:
among the settings whose smallest margin is at least `floor` (5 %: over twice what two training seeds move
the binding metric, docs/model.md), the one with the highest observed acc; maximin's choice where none
clears the floor. Maximin pushes the threshold down until coverage, the metric it binds on, stops
gaining, so it pays for margins nobody asked for with precision, which issue 9's aims ask for.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

from terrain.model.metrics import HIGHER_IS_BETTER
from terrain.train.crossval import TABLE

# the metrics a threshold must beat the baseline on: the cross-validation table's columns
JUDGED = tuple(key for key, _, _ in TABLE)
PRECISION = "acc_obs"  # what precision_first maximises: the observed-cell acc
PRECISION_FLOOR = 0.05  # its default floor on the smallest relative margin


def margins(model: Mapping[str, float], baseline: Mapping[str, float]) -> dict[str, float]:
    """Relative margin of the model over the baseline per judged metric: (model - base) / |base| where
    higher is better, (base - model) / |base| where lower is; -inf where either is undefined or base is 0."""
    out: dict[str, float] = {}
    for key in JUDGED:
        m, b = float(model[key]), float(baseline[key])
        if not (math.isfinite(m) and math.isfinite(b)) or b == 0:
            out[key] = -math.inf
            continue
        out[key] = (m - b) / abs(b) if HIGHER_IS_BETTER[key] else (b - m) / abs(b)
    return out


def judged_mean(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """The mean of each judged metric over `rows` (folds, or the inner folds of one outer fold)."""
    return {k: sum(float(r[k]) for r in rows) / len(rows) for k in JUDGED}


def maximin(
    curve: Mapping[str, Mapping[str, float]], baseline: Mapping[str, float],
    tiebreak: Callable[[str], tuple[float, ...]],
) -> tuple[str, dict[str, float]]:
    """The key of `curve` whose worst relative margin over `baseline` is the largest, and its margins;
    among equal worst margins, the largest `tiebreak(key)`."""
    if not curve:
        raise ValueError("an operating curve needs at least one setting")
    best = max(curve, key=lambda k: (min(margins(curve[k], baseline).values()), *tiebreak(k)))
    return best, margins(curve[best], baseline)


def precision_first(
    curve: Mapping[str, Mapping[str, float]], baseline: Mapping[str, float],
    tiebreak: Callable[[str], tuple[float, ...]], floor: float = PRECISION_FLOOR,
) -> tuple[str, dict[str, float]]:
    """The key of `curve` with the highest observed acc among those whose worst relative margin over
    `baseline` is at least `floor`, and its margins (ties: the largest `tiebreak(key)`); the maximin key
    when no key clears the floor."""
    if not curve:
        raise ValueError("an operating curve needs at least one setting")
    if not math.isfinite(floor):
        raise ValueError(f"the margin floor must be a finite fraction (0.05 = 5 %), got {floor}")
    cleared = [k for k in curve if min(margins(curve[k], baseline).values()) >= floor]
    if not cleared:
        return maximin(curve, baseline, tiebreak)
    best = max(cleared, key=lambda k: (float(curve[k][PRECISION]), *tiebreak(k)))
    return best, margins(curve[best], baseline)


def maximin_threshold(
    curve: Mapping[str, Mapping[str, float]], baseline: Mapping[str, float]
) -> tuple[float, dict[str, float]]:
    """The threshold (a key of `curve`, e.g. "0.12") whose worst relative margin over `baseline` is the
    largest, and its margins. Ties go to the lower threshold (more coverage)."""
    if not curve:
        raise ValueError("an operating curve needs at least one threshold")
    best, m = maximin(curve, baseline, lambda t: (-float(t),))
    return float(best), m
