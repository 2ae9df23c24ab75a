"""pointr-terrain/14 and /15 are v12's and v13's networks, bit for bit, at the gap and threshold that the
precision rule chooses by the same nested cross-validation (scripts/train_v14.sh, scripts/train_v15.sh):
among the settings that beat the full label-free baseline by >= 5 % on every judged mean of the inner folds,
the one with the highest observed acc. v15 is the default; a scan of x, y, z rows goes to v14 (tests/service)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, assert_fused_nested_choice, assert_same_outputs, manifest  # noqa: E402

from terrain.train.nested import PRECISION_FLOOR, margins  # noqa: E402
from terrain_spec import ModelManifest  # noqa: E402

PAIRS = ((12, 14), (13, 15))  # (the network's first version, its precision-rule version)
# what a new operating point may change in the manifest; `training` gains only where the network came from
SAME_EXCEPT = {"version", "description", "created_utc", "sha256", "confidence_threshold", "metrics", "fusion",
               "training", "preprocess", "model_config"}


@pytest.mark.parametrize(("old", "new"), PAIRS)
def test_the_precision_versions_are_their_networks_versions_but_for_the_operating_point(old: int, new: int) -> None:
    a, b = manifest(old), manifest(new)
    assert {k: v for k, v in a.items() if k not in SAME_EXCEPT} == {k: v for k, v in b.items() if k not in SAME_EXCEPT}
    # the same sampler, network config and input columns (v12's manifest predates the intensity keys' defaults)
    assert ModelManifest.from_dict(a).preprocess == ModelManifest.from_dict(b).preprocess
    ca, cb = dict(a["model_config"]), dict(b["model_config"])
    assert {k: v for k, v in cb.items() if k not in ca} in ({}, {"bev_intensity": False})
    assert {k: v for k, v in cb.items() if k in ca} == ca
    # the same fusion but for its gap
    fa, fb = dict(a["fusion"]), dict(b["fusion"])
    assert fa.pop("gap_m") != fb.pop("gap_m") and fa == fb
    ta, tb = dict(a["training"]), dict(b["training"])
    assert tb.pop("network_from") == f"pointr-terrain/{old}" and tb.pop("network_sha256") == a["sha256"]
    assert ta == tb


@pytest.mark.parametrize(("old", "new"), PAIRS)
def test_the_precision_rule_chose_each_setting_and_buys_precision_over_maximin(old: int, new: int) -> None:
    metrics = assert_fused_nested_choice(new, "seen-nonroad")
    assert metrics["selection_rule"] == {"rule": "precision", "margin_floor": PRECISION_FLOOR}
    # each outer fold's setting kept the floor on its inner folds' curves, or, where no setting could, is
    # maximin's (the network's first version's): fold 2, whose inner curves beat the baseline by < 5 % everywhere
    fell_back = []
    for name, fold in metrics["crossval_real_folds"].items():
        if fold["inner_worst_margin"] < PRECISION_FLOOR:
            first = manifest(old)["metrics"]["crossval_real_folds"][name]
            assert (fold["gap_m"], fold["threshold"]) == (first["gap_m"], first["threshold"])
            fell_back.append(name)
    assert fell_back == ["fold2"]
    mean, before = metrics["crossval_real_mean"], manifest(old)["metrics"]["crossval_real_mean"]
    assert mean["baseline-scan"] == before["baseline-scan"]  # the same folds, the same baseline
    assert min(margins(mean["model"], mean["baseline-scan"]).values()) > 0.05  # held-out, not only inner
    assert mean["model"]["acc_obs"] > before["model"]["acc_obs"] + 0.04
    assert mean["model"]["cd_pt_obs_m"] < before["model"]["cd_pt_obs_m"] - 0.04
    assert mean["model"]["within_0.8_pct"] >= 70.0  # issue 9's coverage aim


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
@pytest.mark.parametrize(("old", "new"), PAIRS)
def test_the_precision_versions_networks_give_their_networks_outputs_bit_for_bit(old: int, new: int) -> None:
    assert_same_outputs(old, new, ("03", "07"), "000008")
