"""The model store reader shared by the service, the export and the evaluation."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from terrain_spec import ManifestError, PreprocessSpec
from terrain_spec import store as S

SHIPPED = Path(__file__).resolve().parents[2] / "model_store" / "pointr-terrain"


def test_versions_are_ascii_digit_folders_above_zero(tmp_path: Path) -> None:
    for name in ("1", "2", "10", "0", "²", "01a", "007", "1" * 10):
        (tmp_path / name).mkdir()
    (tmp_path / "3").write_text("a file, not a version")
    assert S.version_numbers(tmp_path) == [1, 2, 7, 10]
    assert S.latest_version(tmp_path) == 10 and S.next_version(tmp_path) == 11
    assert S.version_numbers(tmp_path / "missing") == [] and S.next_version(tmp_path / "missing") == 1
    with pytest.raises(FileNotFoundError, match="no version folder"):
        S.latest_version(tmp_path / "missing")


def test_open_version_checks_name_version_and_hash(tmp_path: Path) -> None:
    v = S.latest_version(SHIPPED)
    model = tmp_path / "pointr-terrain"
    shutil.copytree(SHIPPED / str(v), model / str(v))
    manifest, path = S.open_version(model / str(v))
    assert manifest.version == v and path == model / str(v) / manifest.model_file
    shutil.copytree(model / str(v), model / "99")  # a copy under another number: its manifest disagrees
    with pytest.raises(ManifestError, match="folder is 'pointr-terrain'/99"):
        S.open_version(model / "99")
    m = json.loads((model / str(v) / "manifest.json").read_text())
    m["sha256"] = "0" * 64
    (model / str(v) / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ManifestError, match="sha256"):
        S.open_version(model / str(v))


def test_probe_batch_is_deterministic_and_inside_the_roi() -> None:
    spec = PreprocessSpec(n_points=500)
    a, b = S.probe_batch(spec, 3, seed=1), S.probe_batch(spec, 3, seed=1)
    assert a.shape == (3, 500, 3) and a.dtype == np.float32 and np.array_equal(a, b)
    assert (a >= np.asarray(spec.roi_min_m, np.float32)).all() and (a < np.asarray(spec.roi_max_m, np.float32)).all()
    assert not np.array_equal(a, S.probe_batch(spec, 3, seed=2))


def test_load_torchscript_gives_an_eval_module_on_the_cpu() -> None:
    manifest, path = S.open_version(SHIPPED / str(S.latest_version(SHIPPED)))
    module = S.load_torchscript(path)
    assert not module.training
    import torch

    with torch.inference_mode():
        pred, conf = module(torch.from_numpy(S.probe_batch(manifest.preprocess, 1)))
    assert pred.shape == (1, manifest.n_predicted, 3) and conf.shape == (1, manifest.n_predicted)
