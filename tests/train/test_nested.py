"""The nested-cross-validation threshold rule (terrain/train/nested.py) on hand-made operating curves."""

from __future__ import annotations

import math

import pytest

from terrain.model.metrics import HIGHER_IS_BETTER
from terrain.train.nested import JUDGED, margins, maximin, maximin_threshold, precision_first

BASE = {
    "acc_obs": 0.5,
    "cd_pt_obs_m": 1.4,
    "acc": 0.12,
    "cd_pt_m": 2.0,
    "within_0.4_pct": 60.0,
    "within_0.8_pct": 70.0,
    "within_1.2_pct": 75.0,
    "cd_m": 6.0,
}


def row(**changes: float) -> dict[str, float]:
    """BASE with some metrics changed; w04, w08, w12 stand for within_0.4/0.8/1.2_pct."""
    names = {"w04": "within_0.4_pct", "w08": "within_0.8_pct", "w12": "within_1.2_pct"}
    return {**BASE, **{names.get(k, k): v for k, v in changes.items()}}


def better_by(e: float) -> dict[str, float]:
    """BASE with every judged metric better by the relative margin `e`."""
    return {k: v * (1 + e) if HIGHER_IS_BETTER[k] else v * (1 - e) for k, v in BASE.items()}


def test_margins_are_relative_and_signed_by_the_metric_direction() -> None:
    m = margins(row(acc_obs=0.6, cd_pt_m=1.5, w04=54.0), BASE)
    assert m["acc_obs"] == pytest.approx(0.2)  # higher is better: +20 %
    assert m["cd_pt_m"] == pytest.approx(0.25)  # lower is better: 0.5 m less of 2.0 is +25 %
    assert m["within_0.4_pct"] == pytest.approx(-0.1)  # coverage lost: -10 %
    assert set(m) == set(JUDGED)


def test_an_undefined_metric_is_the_worst_margin() -> None:
    m = margins(row(acc_obs=math.nan), BASE)
    assert m["acc_obs"] == -math.inf


def test_the_threshold_that_beats_the_baseline_everywhere_wins_over_one_that_wins_big_on_some() -> None:
    curve = {
        # low threshold: much more coverage, but the strict cd_pt loses
        "0.1": row(w04=70.0, w08=80.0, w12=85.0, cd_pt_m=2.1, acc_obs=0.6, cd_pt_obs_m=1.2, acc=0.14, cd_m=5.0),
        # middle: a little better on every metric
        "0.12": row(w04=63.0, w08=74.0, w12=79.0, cd_pt_m=1.9, acc_obs=0.62, cd_pt_obs_m=1.15, acc=0.15, cd_m=5.2),
        # high: precise, but coverage falls under the baseline's
        "0.3": row(w04=45.0, w08=55.0, w12=60.0, cd_pt_m=1.6, acc_obs=0.8, cd_pt_obs_m=0.6, acc=0.16, cd_m=7.0),
    }
    t, m = maximin_threshold(curve, BASE)
    assert t == pytest.approx(0.12)
    assert min(m.values()) > 0


def test_ties_go_to_the_lower_threshold_and_an_empty_curve_is_refused() -> None:
    same = row(acc_obs=0.55)
    assert maximin_threshold({"0.2": same, "0.15": same}, BASE)[0] == pytest.approx(0.15)
    with pytest.raises(ValueError, match="at least one threshold"):
        maximin_threshold({}, BASE)


def test_precision_first_takes_the_most_precise_setting_that_keeps_the_floor_on_every_margin() -> None:
    curve = {
        # maximin's choice: the widest worst margin (+10 % coverage), the least precise
        "1.6@0.1": row(w04=66.0, w08=77.0, w12=82.5, acc_obs=0.6, cd_pt_obs_m=1.2, acc=0.14, cd_pt_m=1.8, cd_m=5.0),
        # more precise, every margin still >= +5 % (coverage +5 %)
        "0.8@0.2": row(w04=63.0, w08=73.5, w12=78.75, acc_obs=0.7, cd_pt_obs_m=1.0, acc=0.15, cd_pt_m=1.7, cd_m=5.2),
        # the most precise, but coverage only +2 %: under the floor
        "0.4@0.3": row(w04=61.2, w08=71.4, w12=76.5, acc_obs=0.8, cd_pt_obs_m=0.6, acc=0.16, cd_pt_m=1.6, cd_m=5.5),
    }
    assert maximin(curve, BASE, lambda k: ())[0] == "1.6@0.1"
    best, m = precision_first(curve, BASE, lambda k: (), floor=0.05)
    assert best == "0.8@0.2" and min(m.values()) == pytest.approx(0.05)
    assert precision_first(curve, BASE, lambda k: (), floor=0.02)[0] == "0.4@0.3"


def test_precision_first_is_maximin_where_no_setting_keeps_the_floor() -> None:
    curve = {"0.1": {**better_by(0.01), "acc_obs": 0.9}, "0.2": better_by(0.03)}  # worst margins +1 % / +3 %
    assert precision_first(curve, BASE, lambda k: (), floor=0.05) == maximin(curve, BASE, lambda k: ())
    assert precision_first(curve, BASE, lambda k: (), floor=0.05)[0] == "0.2"


def test_precision_first_ties_go_to_the_tiebreak_and_bad_input_is_refused() -> None:
    same = row(w04=66.0, w08=77.0, w12=82.5, acc_obs=0.6, cd_pt_obs_m=1.2, acc=0.14, cd_pt_m=1.8, cd_m=5.0)
    lower_first = lambda k: (-float(k),)  # noqa: E731
    assert precision_first({"0.2": same, "0.15": same}, BASE, lower_first)[0] == "0.15"
    with pytest.raises(ValueError, match="at least one setting"):
        precision_first({}, BASE, lower_first)
    with pytest.raises(ValueError, match="finite fraction"):
        precision_first({"0.2": same}, BASE, lower_first, floor=math.nan)
