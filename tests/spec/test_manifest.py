"""The model manifest: every field read back from its JSON, the defaults of the optional ones (the
confidence threshold above all), and each validation rule at its boundary with its message."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from terrain_spec import ManifestError, ModelManifest, PreprocessSpec, TensorSpec


def _full() -> dict[str, Any]:
    return ModelManifest(
        name="pointr-terrain",
        version=4,
        model_file="model.pt",
        sha256="ab" * 32,
        inputs=[TensorSpec("points_xyz", "float32", (-1, 128, 3))],
        outputs=[TensorSpec("pred_xyz", "float32", (-1, 64, 3)), TensorSpec("confidence", "float32", (-1, 64))],
        preprocess=PreprocessSpec(n_points=128, min_points=16),
        confidence_threshold=0.65,
        torch_version="2.13.0",
        created_utc="2026-12-15T00:00:00Z",
        description="fixture",
        model_config={"dim": 96},
        training={"steps": 600},
        metrics={"cd": 0.4},
    ).to_dict()


def test_every_field_comes_back_from_the_dict() -> None:
    d = _full()
    m = ModelManifest.from_dict(copy.deepcopy(d))
    assert m.to_dict() == d
    assert (m.confidence_threshold, m.torch_version, m.created_utc, m.description) == (
        0.65,
        "2.13.0",
        "2026-12-15T00:00:00Z",
        "fixture",
    )
    assert (m.model_config, m.training, m.metrics) == ({"dim": 96}, {"steps": 600}, {"cd": 0.4})


def test_optional_fields_default_and_the_threshold_defaults_to_one_half() -> None:
    d = _full()
    for key in (
        "confidence_threshold",
        "torch_version",
        "created_utc",
        "description",
        "model_config",
        "training",
        "metrics",
        "format_version",
    ):
        del d[key]
    m = ModelManifest.from_dict(d)
    assert m.confidence_threshold == 0.5
    assert (m.torch_version, m.created_utc, m.description) == ("", "", "")
    assert (m.model_config, m.training, m.metrics, m.format_version) == ({}, {}, {}, 1)


@pytest.mark.parametrize("threshold", [0.0, 1.0])
def test_the_threshold_may_be_exactly_0_or_1(threshold: float) -> None:
    d = _full()
    d["confidence_threshold"] = threshold
    assert ModelManifest.from_dict(d).confidence_threshold == threshold


@pytest.mark.parametrize("threshold", [-0.01, 1.01, 2.0])
def test_a_threshold_outside_0_1_is_refused_naming_it(threshold: float) -> None:
    d = _full()
    d["confidence_threshold"] = threshold
    with pytest.raises(ManifestError, match=rf"^confidence_threshold must be in \[0, 1\], got {threshold}$"):
        ModelManifest.from_dict(d)


def test_a_missing_field_is_an_invalid_manifest_naming_the_error() -> None:
    d = _full()
    del d["sha256"]
    with pytest.raises(ManifestError, match=r"^invalid manifest: KeyError: 'sha256'$"):
        ModelManifest.from_dict(d)


def _with(**changes: Any) -> dict[str, Any]:
    d = _full()
    d.update(changes)
    return d


@pytest.mark.parametrize(
    ("d", "message"),
    [
        (
            _with(inputs=[{"name": "points_xyz", "dtype": "float32", "shape": [-1, 100, 3]}]),
            r"^inputs must be one tensor of shape \[-1, 128, 3\], got ",
        ),
        (_with(inputs=_full()["inputs"] * 2), r"^inputs must be one tensor of shape \[-1, 128, 3\], got "),
        (_with(outputs=_full()["outputs"][:1]), r"^outputs must be \(pred_xyz \[-1, M, 3\], confidence \[-1, M\]\)"),
        (
            _with(outputs=[{"name": "pred_xyz", "dtype": "float32", "shape": [-1, 64, 4]}, _full()["outputs"][1]]),
            r"^outputs must be \(pred_xyz",
        ),
        (
            _with(outputs=[{"name": "pred_xyz", "dtype": "float32", "shape": [-1, 64]}, _full()["outputs"][1]]),
            r"^outputs must be \(pred_xyz",
        ),
        (
            _with(outputs=[_full()["outputs"][0], {"name": "confidence", "dtype": "float32", "shape": [-1, 63]}]),
            r"^outputs must be \(pred_xyz",
        ),
    ],
    ids=["input-points", "two-inputs", "one-output", "pred-not-xyz", "pred-2d", "conf-length"],
)
def test_tensor_specs_that_do_not_fit_the_interface_are_refused(d: dict[str, Any], message: str) -> None:
    with pytest.raises(ManifestError, match=message):
        ModelManifest.from_dict(d)


def test_another_format_version_is_refused_naming_both() -> None:
    d = _full()
    d["format_version"] = 2
    with pytest.raises(ManifestError, match=r"^manifest format_version 2 is not supported \(expected 1\)$"):
        ModelManifest.from_dict(d)
