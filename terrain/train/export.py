"""Export a TerrainNet to the model store: `<store>/<name>/<version>/{model.pt, manifest.json}`.

The model is compiled with `torch.jit.script` (not traced: scripting keeps the shape checks and
works for every batch size), checked against the eager model on a probe input, and described by a
`terrain_spec.ModelManifest` that the service reads. Versions are numeric folders; a new export gets
the next number, and a loaded version is never modified unless `version=` and `overwrite=True` ask
for it explicitly (how the shipped default replaces its untrained placeholder).
"""

from __future__ import annotations

import datetime as _dt
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch

from terrain.model.config import ModelConfig
from terrain.model.mirror import MirrorAgreement
from terrain.model.network import TerrainNet, count_parameters
from terrain_spec.fusion import FusionSpec
from terrain_spec.manifest import ModelManifest, TensorSpec, sha256_file
from terrain_spec.preprocess import PreprocessSpec
from terrain_spec.store import load_torchscript, next_version, probe_batch, torchscript_warnings_silenced

__all__ = ["ExportError", "export_model", "load_torchscript", "network_from_store", "probe_input", "script_model"]
__all__ += ["torchscript_warnings_silenced"]  # the store's, re-exported for the model tests

MODEL_FILENAME = "model.pt"


class ExportError(RuntimeError):
    """The model could not be exported (scripting failed, or TorchScript and eager outputs differ)."""


def probe_input(n_points: int, batch: int = 2, seed: int = 0, intensity: bool = False) -> torch.Tensor:
    """A deterministic (batch, n_points, 3) input spread over the default ROI, for equality checks
    ((batch, n_points, 4) with relative intensities for a bev_intensity network)."""
    return torch.from_numpy(probe_batch(PreprocessSpec(n_points=n_points, intensity=intensity), batch, seed))


def script_model(model: TerrainNet | MirrorAgreement, atol: float = 1e-4) -> torch.jit.ScriptModule:
    """TorchScript-compile `model` (eval mode) and check its outputs equal the eager model's."""
    model = model.eval()
    try:
        with torchscript_warnings_silenced():
            scripted = torch.jit.script(model)
    except Exception as exc:  # torch raises several unrelated types from the compiler
        raise ExportError(f"torch.jit.script failed on {type(model).__name__}: {exc}") from exc
    x = probe_input(model.n_points, intensity=model.n_inputs == 4)
    with torch.no_grad():
        eager = model(x)
        ts = scripted(x)
    for name, a, b in zip(("pred_xyz", "confidence"), eager, ts, strict=True):
        diff = float((a - b).abs().max())
        if diff > atol:
            raise ExportError(f"TorchScript {name} differs from eager by {diff:.3g} (> {atol})")
    return scripted


def export_model(
    model: TerrainNet,
    store_root: Path,
    name: str = "pointr-terrain",
    preprocess: PreprocessSpec | None = None,
    confidence_threshold: float = 0.5,
    training: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
    description: str = "",
    version: int | None = None,
    overwrite: bool = False,
    fusion: FusionSpec | None = None,
    mirror_support_px: int = 0,
) -> Path:
    """Write `store_root/name/<version>/` and return that folder.

    `mirror_support_px` > 0 compiles the model with test-time mirroring (`MirrorAgreement`): the file
    answers 2 M points per scan, and the manifest's model_config records the setting.

    `version=None` takes the next free number. An existing version is replaced only with
    `overwrite=True`; the new files are written to a temporary folder first and moved into place,
    so a reader never sees a half-written version.
    """
    cfg: ModelConfig = model.cfg
    spec = preprocess or PreprocessSpec(n_points=cfg.n_points)
    if spec.n_points != cfg.n_points:
        raise ExportError(f"preprocess n_points={spec.n_points} but the model expects n_points={cfg.n_points}")
    if spec.intensity != cfg.bev_intensity:
        raise ExportError(
            f"preprocess intensity={spec.intensity} but the model's bev_intensity={cfg.bev_intensity}: "
            "the two must agree (the network takes x, y, z, relative intensity rows exactly when both are on)"
        )
    model_dir = Path(store_root) / name
    model_dir.mkdir(parents=True, exist_ok=True)
    ver = next_version(model_dir) if version is None else int(version)
    final = model_dir / str(ver)
    if final.exists() and not overwrite:
        raise ExportError(f"{final} already exists; pass overwrite=True (or no version) to write it")

    if mirror_support_px < 0:
        raise ExportError(f"mirror_support_px must be >= 0 BEV pixels, got {mirror_support_px}")
    served = MirrorAgreement(model, mirror_support_px).eval() if mirror_support_px else model
    scripted = script_model(served)
    tmp = Path(tempfile.mkdtemp(prefix=f".{ver}-", dir=model_dir))
    try:
        model_path = tmp / MODEL_FILENAME
        with torchscript_warnings_silenced():
            scripted.save(str(model_path))
        m = cfg.n_predicted * (2 if mirror_support_px else 1)  # a mirrored file answers both views
        model_config = {**cfg.to_dict(), "n_parameters": count_parameters(model)}
        if mirror_support_px:
            model_config["mirror_support_px"] = int(mirror_support_px)
        manifest = ModelManifest(
            name=name,
            version=ver,
            model_file=MODEL_FILENAME,
            sha256=sha256_file(model_path),
            inputs=[TensorSpec("points_xyz", "float32", (-1, cfg.n_points, cfg.n_inputs))],
            outputs=[TensorSpec("pred_xyz", "float32", (-1, m, 3)), TensorSpec("confidence", "float32", (-1, m))],
            preprocess=spec,
            confidence_threshold=float(confidence_threshold),
            fusion=fusion,
            torch_version=torch.__version__,
            created_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            description=description,
            model_config=model_config,
            training=dict(training or {}),
            metrics=dict(metrics or {}),
        )
        manifest.validate()
        manifest.write(tmp)
        if final.exists():
            shutil.rmtree(final)
        tmp.chmod(0o755)  # mkdtemp makes it 0700; the service may run as another user
        tmp.rename(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def network_from_store(version_dir: Path) -> tuple[TerrainNet, ModelManifest]:
    """The eager TerrainNet inside a store version (its manifest's config, the TorchScript file's weights,
    sha256-checked; a mirrored file's inner network) and that version's manifest: to export a shipped
    network again with other serving settings, bit for bit the same weights."""
    from terrain.train.train import initial_weights
    from terrain_spec.store import open_version

    manifest, _ = open_version(Path(version_dir))
    cfg, weights = initial_weights(version_dir)
    model = TerrainNet(cfg)
    model.load_state_dict(weights)
    return model.eval(), manifest
