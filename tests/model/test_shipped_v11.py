"""pointr-terrain/11 is v10 with a cheaper baseline in its fusion (the ray extension off: the closed visible
road only), its gap and threshold chosen again by the same nested cross-validation (scripts/train_v11.sh),
and still judged against the full label-free baseline."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, assert_fused_nested_choice, assert_same_outputs, manifest  # noqa: E402

SAME_EXCEPT = {"version", "description", "created_utc", "sha256", "confidence_threshold", "metrics", "fusion"}


def test_v11_is_v10_but_for_the_fusions_baseline_its_setting_and_their_scores() -> None:
    v10, v11 = ({k: v for k, v in manifest(n).items() if k not in SAME_EXCEPT} for n in (10, 11))
    assert v10 == v11
    b10, b11 = (dict(manifest(n)["fusion"]["baseline"]) for n in (10, 11))
    assert b11.pop("directions") == "none" and b10.pop("directions") == "local"
    assert b10 == b11  # every other setting of the baseline as v10's


def test_v11s_setting_is_the_nested_choice_and_its_estimate_beats_the_full_baseline_on_every_mean() -> None:
    assert_fused_nested_choice(11, None)


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v11s_network_outputs_equal_v9s_on_real_frames() -> None:
    assert_same_outputs(9, 11, ("03", "07"), "000008")
