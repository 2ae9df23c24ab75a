"""pointr-terrain/8 is v7 exported again with the block k-nearest-neighbour search (terrain/model/ops.py):
the same weights, sampler and threshold, so v7's scores hold for it only if its outputs are v7's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from terrain_spec import preprocess
from terrain_spec.preprocess import PreprocessSpec
from terrain_spec.store import load_torchscript

REPO = Path(__file__).resolve().parents[2]
STORE = REPO / "model_store" / "pointr-terrain"
MINI = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"
SAME_EXCEPT = {"version", "description", "created_utc", "sha256"}  # what an export of the same model may change


def _manifest(version: int) -> dict:
    return json.loads((STORE / str(version) / "manifest.json").read_text())


def test_v8_manifest_is_v7s() -> None:
    v7, v8 = ({k: v for k, v in _manifest(n).items() if k not in SAME_EXCEPT} for n in (7, 8))
    assert v7 == v8


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v8_outputs_equal_v7s_on_real_frames() -> None:
    torch.set_num_threads(1)
    spec = PreprocessSpec(**_manifest(7)["preprocess"])
    m7, m8 = (load_torchscript(STORE / v / "model.pt") for v in ("7", "8"))
    with torch.inference_mode():
        for seq in ("00", "03", "05", "07"):
            scan = np.fromfile(MINI / seq / "velodyne" / "000004.bin", "<f4").reshape(-1, 4)
            x = torch.from_numpy(np.ascontiguousarray(preprocess(scan, spec).points_xyz))[None]
            a, b = m7(x), m8(x)
            for u, v in zip(a, b, strict=True):
                assert torch.equal(u, v), f"sequence {seq}: v8 differs from v7 by {float((u - v).abs().max())}"
