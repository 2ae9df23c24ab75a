"""pointr-terrain/8 is v7 exported again with the block k-nearest-neighbour search (terrain/model/ops.py):
the same weights, sampler and threshold, so v7's scores hold for it only if its outputs are v7's."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from shipped_testlib import MINI, assert_same_outputs, manifest  # noqa: E402

SAME_EXCEPT = {"version", "description", "created_utc", "sha256"}  # what an export of the same model may change


def test_v8_manifest_is_v7s() -> None:
    v7, v8 = ({k: v for k, v in manifest(n).items() if k not in SAME_EXCEPT} for n in (7, 8))
    assert v7 == v8


@pytest.mark.skipif(not MINI.is_dir(), reason=f"no SemanticKITTI frames at {MINI}")
def test_v8_outputs_equal_v7s_on_real_frames() -> None:
    assert_same_outputs(7, 8, ("00", "03", "05", "07"), "000004")
