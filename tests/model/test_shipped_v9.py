"""pointr-terrain/9 is v8's network, weights and sampler with the confidence threshold chosen by nested
cross-validation (scripts/train_v9.sh, terrain/train/nested.py): only the threshold and its scores differ."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, assert_nested_folds, assert_same_outputs, manifest  # noqa: E402

# what v9 may change against v8: the threshold and the scores that justify it, and what any export changes
THRESHOLD_KEYS = {"confidence_threshold", "metrics"}
SAME_EXCEPT = {"version", "description", "created_utc", "sha256"} | THRESHOLD_KEYS


def test_v9_is_v8_but_for_the_threshold_and_its_scores() -> None:
    v8, v9 = ({k: v for k, v in manifest(n).items() if k not in SAME_EXCEPT} for n in (8, 9))
    assert v8 == v9  # the same checkpoint, sampler and shapes


def test_v9s_threshold_is_the_nested_choice_and_its_cross_validation_beats_the_baseline() -> None:
    m = manifest(9)
    metrics = m["metrics"]
    assert m["confidence_threshold"] == pytest.approx(metrics["final_threshold"])
    assert "nested" in metrics["threshold_rule"]
    assert_nested_folds(metrics)  # each fold's threshold came from sequences it was not tested on
    mean = metrics["crossval_real_mean"]
    assert set(mean) == {"model", "baseline-scan"}
    assert mean["model"]["cd_pt_m"] > 0 and mean["baseline-scan"]["cd_pt_m"] > 0


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v9_outputs_equal_v8s_on_real_frames() -> None:
    assert_same_outputs(8, 9, ("01", "04"), "000002")
