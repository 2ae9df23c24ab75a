"""pointr-terrain/16 and /17 are v12's and v13's networks, bit for bit, with the veto widened: gap, threshold and
widening (0-3 pixels of 0.2 m) chosen together by the precision rule over the same nested cross-validation
(scripts/train_v16.sh, scripts/train_v17.sh). v17 is the default; a scan of x, y, z rows goes to v16."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, STORE, assert_fused_nested_choice, assert_same_outputs, manifest  # noqa: E402

from terrain.train.nested import PRECISION_FLOOR, margins  # noqa: E402
from terrain_spec import ModelManifest  # noqa: E402

# (the network's first version, its precision-rule version with the veto as seen, with the veto widened)
TRIPLES = ((12, 14, 16), (13, 15, 17))
OPERATING_POINT = {"version", "description", "created_utc", "sha256", "confidence_threshold", "metrics", "fusion"}


@pytest.mark.parametrize(("first", "seen", "widened"), TRIPLES)
def test_the_widened_versions_are_the_seen_veto_versions_but_for_the_operating_point(
    first: int, seen: int, widened: int
) -> None:
    a, b = manifest(seen), manifest(widened)
    assert {k: v for k, v in a.items() if k not in OPERATING_POINT} == {
        k: v for k, v in b.items() if k not in OPERATING_POINT
    }  # the same network (network_from v12 / v13 and its sha256), sampler and training record
    assert b["training"]["network_from"] == f"pointr-terrain/{first}"
    fa, fb = dict(a["fusion"]), dict(b["fusion"])
    assert "veto_dilation_px" not in fa and 1 <= fb.pop("veto_dilation_px") <= 3
    fa.pop("gap_m"), fb.pop("gap_m")
    assert fa == fb  # the same baseline and veto kind
    fusion = ModelManifest.read(STORE / str(widened)).fusion  # the service reads the widening back
    assert fusion is not None and fusion.veto_dilation_px == b["fusion"]["veto_dilation_px"]


@pytest.mark.parametrize(("first", "seen", "widened"), TRIPLES)
def test_the_precision_rule_chose_the_widening_with_the_gap_and_threshold(first: int, seen: int, widened: int) -> None:
    metrics = assert_fused_nested_choice(widened, "seen-nonroad")
    assert metrics["selection_rule"] == {"rule": "precision", "margin_floor": PRECISION_FLOOR}
    assert metrics["final_veto_dilation_px"] == manifest(widened)["fusion"]["veto_dilation_px"]
    folds = metrics["crossval_real_folds"]
    assert all(f["veto_dilation_px"] in (0, 1, 2, 3) for f in folds.values())
    mean, before = metrics["crossval_real_mean"], manifest(seen)["metrics"]["crossval_real_mean"]
    assert mean["baseline-scan"] == before["baseline-scan"]  # the same folds, the same baseline
    assert min(margins(mean["model"], mean["baseline-scan"]).values()) > 0.03  # held out, every mean
    # the widening buys observed precision over the seen veto at the same rule
    assert mean["model"]["acc_obs"] > before["model"]["acc_obs"]
    assert mean["model"]["cd_pt_obs_m"] < before["model"]["cd_pt_obs_m"]


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
@pytest.mark.parametrize(("first", "seen", "widened"), TRIPLES)
def test_the_widened_versions_networks_give_their_networks_outputs_bit_for_bit(first: int, seen: int,
                                                                              widened: int) -> None:
    assert_same_outputs(first, widened, ("03", "07"), "000008")
