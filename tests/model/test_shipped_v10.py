"""pointr-terrain/10 is v9's network, weights and sampler, its answer fused with the geometric baseline's
points that it confirms (terrain_spec/fusion.py), the gap and threshold chosen together by nested
cross-validation (scripts/fusion_nested.py): the first version whose estimate for unseen streets beats
the label-free baseline on all eight means."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, assert_nested_folds, assert_same_outputs, manifest  # noqa: E402

from terrain.train.eval_report import better  # noqa: E402
from terrain.train.nested import JUDGED  # noqa: E402

# what v10 may change against v9: the fusion, the threshold chosen with it and their scores, and what any export changes
SAME_EXCEPT = {"version", "description", "created_utc", "sha256", "confidence_threshold", "metrics", "fusion"}


def test_v10_is_v9_but_for_the_fusion_its_threshold_and_their_scores() -> None:
    v9, v10 = ({k: v for k, v in manifest(n).items() if k not in SAME_EXCEPT} for n in (9, 10))
    assert v9 == v10
    assert "fusion" not in manifest(9)


def test_v10s_setting_is_the_nested_choice_and_its_estimate_beats_the_baseline_on_every_mean() -> None:
    m = manifest(10)
    metrics = m["metrics"]
    assert m["confidence_threshold"] == pytest.approx(metrics["final_threshold"])
    assert m["fusion"]["gap_m"] == pytest.approx(metrics["final_gap_m"])
    assert m["fusion"]["kind"] == "baseline-agreement" and m["fusion"]["baseline"]["n_points"] == 3072
    assert_nested_folds(metrics)  # each fold's setting came from sequences it was not tested on
    mean = metrics["crossval_real_mean"]
    assert [k for k in JUDGED if not better(k, mean["model"][k], mean["baseline-scan"][k])] == []


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v10s_network_outputs_equal_v9s_on_real_frames() -> None:
    assert_same_outputs(9, 10, ("02", "06"), "000004")
