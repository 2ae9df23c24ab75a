"""pointr-terrain/13 is v12's recipe, fusion and veto with a network that also takes each sampled point's
relative intensity (scripts/train_v13.sh), its gap and threshold chosen by the same nested cross-validation,
judged against the full label-free baseline. A scan of x, y, z rows goes to v12 (tests/service)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, STORE, assert_fused_nested_choice, manifest  # noqa: E402

from terrain_spec import PreprocessSpec, preprocess  # noqa: E402
from terrain_spec.store import load_torchscript  # noqa: E402

SAME_EXCEPT = {"version", "description", "created_utc", "sha256", "confidence_threshold", "metrics", "fusion",
               "preprocess", "inputs", "model_config", "training"}


def test_v13_is_v12_but_for_the_intensity_input_and_its_threshold() -> None:
    v12, v13 = manifest(12), manifest(13)
    assert {k: v for k, v in v12.items() if k not in SAME_EXCEPT} == {k: v for k, v in v13.items()
                                                                        if k not in SAME_EXCEPT}
    p12, p13 = dict(v12["preprocess"]), dict(v13["preprocess"])
    # v12's manifest predates the intensity keys: their absence reads as off
    assert p13.pop("intensity") is True and p13.pop("missing_intensity") == "refuse"
    assert not p12.pop("intensity", False) and PreprocessSpec(**v12["preprocess"]).intensity is False
    p12.pop("missing_intensity", None)
    assert p12 == p13  # the same crop and sampler
    assert v13["inputs"][0]["shape"] == [-1, 4096, 4] and v12["inputs"][0]["shape"] == [-1, 4096, 3]
    c12, c13 = dict(v12["model_config"]), dict(v13["model_config"])
    assert c13.pop("bev_intensity") is True and not c12.pop("bev_intensity", False)
    c12.pop("n_parameters"), c13.pop("n_parameters")
    assert c12 == c13  # the same network but for the intensity's input column
    f12, f13 = dict(v12["fusion"]), dict(v13["fusion"])
    assert f12 == f13  # the same fusion (gap, baseline, veto)
    # the same training recipe: data, steps, schedule, seed, starting weights (v2); no intensity dropout
    t12, t13 = (dict(m["training"]["train_config"]) for m in (v12, v13))
    assert t13.pop("intensity_dropout") == 0.0 and t12.pop("out_dir") != t13.pop("out_dir")
    assert t12 == t13 and t13["init_from"] == "model_store/pointr-terrain/2"


def test_v13s_setting_is_the_nested_choice_and_its_estimate_beats_the_full_baseline_on_every_mean() -> None:
    assert_fused_nested_choice(13, "seen-nonroad")


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v13s_network_reads_the_intensities_of_a_real_scan() -> None:
    torch.set_num_threads(1)
    spec = PreprocessSpec(**manifest(13)["preprocess"])
    module = load_torchscript(STORE / "13" / "model.pt")
    scan = np.fromfile(MINI / "03" / "velodyne" / "000008.bin", "<f4").reshape(-1, 4)
    flat = scan.copy()
    flat[:, 3] = 0.3  # the same x, y, z; every relative intensity 1
    x, x_flat = (torch.from_numpy(preprocess(s, spec).network_input)[None] for s in (scan, flat))
    assert torch.equal(x[..., :3], x_flat[..., :3]) and torch.all(x_flat[..., 3] == 1)
    with torch.inference_mode():
        (_, conf), (_, conf_flat) = module(x), module(x_flat)
    assert float((conf - conf_flat).abs().max()) > 1e-3
