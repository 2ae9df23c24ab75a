"""pointr-terrain/12 is v11 with a veto in its fusion (no answer point where the scan itself sees something
that is not road), its gap and threshold chosen again by the same nested cross-validation
(scripts/train_v12.sh), still judged against the full label-free baseline."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, assert_fused_nested_choice, assert_same_outputs, manifest  # noqa: E402

SAME_EXCEPT = {"version", "description", "created_utc", "sha256", "confidence_threshold", "metrics", "fusion"}


def test_v12_is_v11_but_for_the_veto_its_setting_and_their_scores() -> None:
    v11, v12 = ({k: v for k, v in manifest(n).items() if k not in SAME_EXCEPT} for n in (11, 12))
    assert v11 == v12
    f11, f12 = (dict(manifest(n)["fusion"]) for n in (11, 12))
    assert f12.pop("veto") == "seen-nonroad" and "veto" not in f11
    assert f12["baseline"] == f11["baseline"] and f12["kind"] == f11["kind"]


def test_v12s_setting_is_the_nested_choice_and_its_estimate_beats_the_full_baseline_on_every_mean() -> None:
    metrics = assert_fused_nested_choice(12, "seen-nonroad")
    mean = metrics["crossval_real_mean"]
    # the veto buys observed precision: v12's nested estimate over v11's
    v11 = manifest(11)["metrics"]["crossval_real_mean"]["model"]
    assert mean["model"]["acc_obs"] > v11["acc_obs"] and mean["model"]["cd_pt_obs_m"] < v11["cd_pt_obs_m"]


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v12s_network_outputs_equal_v9s_on_real_frames() -> None:
    assert_same_outputs(9, 12, ("03", "07"), "000008")
