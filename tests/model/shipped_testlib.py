"""Helpers of the shipped-version tests (test_shipped_v*.py): the store's manifests, and whether two
versions give the same outputs on real frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from terrain_spec import preprocess
from terrain_spec.preprocess import PreprocessSpec
from terrain_spec.store import load_torchscript

REPO = Path(__file__).resolve().parents[2]
STORE = REPO / "model_store" / "pointr-terrain"
MINI = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"


def manifest(version: int) -> dict:
    return json.loads((STORE / str(version) / "manifest.json").read_text())


def assert_nested_folds(metrics: dict) -> None:
    """A nested cross-validation's manifest metrics: four outer folds, each one's setting chosen on the six
    sequences it was not tested on."""
    folds = metrics["crossval_real_folds"]
    assert sorted(folds) == ["fold0", "fold1", "fold2", "fold3"]
    for fold in folds.values():
        assert not set(fold["inner_sequences"]) & set(fold["test"]) and len(fold["inner_sequences"]) == 6


def assert_fused_nested_choice(version: int, veto: str | None) -> dict:
    """A fused version's gap and threshold are its nested cross-validation's final choice (v11's cheaper
    baseline, `veto` as its manifest names it), and that estimate beats the full label-free baseline (v10's
    reference, the same for every fused version) on all eight judged means. Returns the manifest's metrics."""
    import pytest

    from terrain.train.eval_report import better
    from terrain.train.nested import JUDGED

    m = manifest(version)
    metrics = m["metrics"]
    assert m["confidence_threshold"] == pytest.approx(metrics["final_threshold"])
    assert m["fusion"]["gap_m"] == pytest.approx(metrics["final_gap_m"])
    assert metrics["fusion_baseline"] == {"directions": "none"} and metrics.get("fusion_veto") == veto
    assert_nested_folds(metrics)
    mean = metrics["crossval_real_mean"]
    assert [k for k in JUDGED if not better(k, mean["model"][k], mean["baseline-scan"][k])] == []
    assert mean["baseline-scan"] == manifest(10)["metrics"]["crossval_real_mean"]["baseline-scan"]
    return metrics


def assert_same_outputs(old: int, new: int, sequences: tuple[str, ...], frame: str) -> None:
    """Versions `old` and `new` give bit-identical outputs on `frame` of each sequence, fed with `new`'s sampler."""
    torch.set_num_threads(1)
    spec = PreprocessSpec(**manifest(new)["preprocess"])
    m_old, m_new = (load_torchscript(STORE / str(v) / "model.pt") for v in (old, new))
    with torch.inference_mode():
        for seq in sequences:
            scan = np.fromfile(MINI / seq / "velodyne" / f"{frame}.bin", "<f4").reshape(-1, 4)
            x = torch.from_numpy(preprocess(scan, spec).network_input)[None]
            for u, v in zip(m_old(x), m_new(x), strict=True):
                assert torch.equal(u, v), f"sequence {seq}: v{new} differs from v{old} by {float((u - v).abs().max())}"
