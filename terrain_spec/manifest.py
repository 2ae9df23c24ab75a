"""Schema of `model_store/<name>/<version>/manifest.json`, the model store's only contract.

Written by the export command, read by the service. A manifest names the TorchScript file and its
sha256, the input/output tensors, the preprocessing, the confidence threshold that filters the
predicted points, an optional fusion with the geometric baseline (terrain_spec/fusion.py), and (for
people) the training data, config and validation metrics.

TorchScript interface of every model in the store:
    forward(points_xyz: Tensor[B, n_points, 3] float32) -> (pred_xyz: Tensor[B, M, 3], confidence: Tensor[B, M])
coordinates in the sensor frame in metres, confidence in [0, 1].
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from terrain_spec.fusion import FusionSpec
from terrain_spec.preprocess import PreprocessSpec

MANIFEST_FORMAT_VERSION = 1
MANIFEST_FILENAME = "manifest.json"


class ManifestError(ValueError):
    """A manifest is missing, unreadable or inconsistent with its model file."""


@dataclass(frozen=True)
class TensorSpec:
    name: str
    dtype: str  # numpy-style name, e.g. "float32"
    shape: tuple[int, ...]  # -1 = variable (the batch axis)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TensorSpec:
        return cls(name=str(d["name"]), dtype=str(d["dtype"]), shape=tuple(int(s) for s in d["shape"]))


@dataclass
class ModelManifest:
    name: str
    version: int
    model_file: str  # relative to the version folder
    sha256: str  # of model_file
    inputs: list[TensorSpec]
    outputs: list[TensorSpec]
    preprocess: PreprocessSpec
    confidence_threshold: float = 0.5
    # None: the answer is the network's points above the threshold; else they are fused with the
    # baseline's points they confirm (v10 on; older manifests have no such key)
    fusion: FusionSpec | None = None
    torch_version: str = ""
    created_utc: str = ""
    description: str = ""
    model_config: dict[str, Any] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    format_version: int = MANIFEST_FORMAT_VERSION

    @property
    def n_points(self) -> int:
        return self.preprocess.n_points

    @property
    def n_predicted(self) -> int:
        """M, the number of points the network predicts per scan (before the confidence filter)."""
        return int(self.outputs[0].shape[1])

    @property
    def max_points(self) -> int:
        """The most points one answer may hold: M, and a fused version's baseline points on top."""
        return self.n_predicted + (0 if self.fusion is None else self.fusion.baseline.n_points)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["preprocess"] = self.preprocess.to_dict()
        if self.fusion is None:
            del d["fusion"]  # a version without fusion writes the manifest it always did
        else:
            d["fusion"] = self.fusion.to_dict()
        return d

    def write(self, version_dir: Path) -> Path:
        path = Path(version_dir) / MANIFEST_FILENAME
        path.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelManifest:
        try:
            fmt = int(d.get("format_version", MANIFEST_FORMAT_VERSION))
            if fmt != MANIFEST_FORMAT_VERSION:
                raise ManifestError(
                    f"manifest format_version {fmt} is not supported (expected {MANIFEST_FORMAT_VERSION})"
                )
            m = cls(
                name=str(d["name"]),
                version=int(d["version"]),
                model_file=str(d["model_file"]),
                sha256=str(d["sha256"]),
                inputs=[TensorSpec.from_dict(t) for t in d["inputs"]],
                outputs=[TensorSpec.from_dict(t) for t in d["outputs"]],
                preprocess=PreprocessSpec.from_dict(d["preprocess"]),
                confidence_threshold=float(d.get("confidence_threshold", 0.5)),
                fusion=None if d.get("fusion") is None else FusionSpec.from_dict(d["fusion"]),
                torch_version=str(d.get("torch_version", "")),
                created_utc=str(d.get("created_utc", "")),
                description=str(d.get("description", "")),
                model_config=dict(d.get("model_config", {})),
                training=dict(d.get("training", {})),
                metrics=dict(d.get("metrics", {})),
                format_version=fmt,
            )
        except ManifestError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise ManifestError(f"invalid manifest: {type(exc).__name__}: {exc}") from exc
        m.validate()
        return m

    @classmethod
    def read(cls, version_dir: Path) -> ModelManifest:
        path = Path(version_dir) / MANIFEST_FILENAME
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise ManifestError(f"{path}: no manifest.json in the version folder") from exc
        except (OSError, json.JSONDecodeError) as exc:
            raise ManifestError(f"{path}: unreadable manifest: {exc}") from exc
        if not isinstance(d, dict):
            raise ManifestError(f"{path}: manifest must be a JSON object")
        return cls.from_dict(d)

    def validate(self) -> None:
        """Check the tensor specs agree with the TorchScript interface and the preprocessing."""
        cols = self.preprocess.n_inputs  # x, y, z[, relative intensity]
        if len(self.inputs) != 1 or tuple(self.inputs[0].shape[1:]) != (self.preprocess.n_points, cols):
            raise ManifestError(
                f"inputs must be one tensor of shape [-1, {self.preprocess.n_points}, {cols}], got {self.inputs} "
                f"(x, y, z{', relative intensity' if self.preprocess.intensity else ''} per point)"
            )
        if len(self.outputs) != 2:
            raise ManifestError(f"outputs must be (pred_xyz [-1, M, 3], confidence [-1, M]), got {self.outputs}")
        pred, conf = self.outputs
        if len(pred.shape) != 3 or pred.shape[2] != 3 or tuple(conf.shape[1:]) != (pred.shape[1],):
            raise ManifestError(f"outputs must be (pred_xyz [-1, M, 3], confidence [-1, M]), got {self.outputs}")
        if not 0.0 <= self.confidence_threshold <= 1.0:
            raise ManifestError(f"confidence_threshold must be in [0, 1], got {self.confidence_threshold}")

    def verify_file(self, version_dir: Path) -> Path:
        """Return the model file's path after checking it lies inside `version_dir`, exists and matches
        the manifest's sha256. A manifest cannot point at another version's file (`../1/model.pt`) or
        anywhere else on the disk (`/etc/hostname`), symlinks included."""
        root = Path(version_dir).resolve()
        path = Path(version_dir) / self.model_file
        if not path.resolve().is_relative_to(root) or path.resolve() == root:
            raise ManifestError(
                f"{version_dir}: model_file {self.model_file!r} is outside the version folder; "
                "expected a file name inside it such as 'model.pt'"
            )
        if not path.is_file():
            raise ManifestError(f"{path}: model file named in the manifest does not exist")
        digest = sha256_file(path)
        if digest != self.sha256:
            raise ManifestError(f"{path}: sha256 {digest} does not match the manifest's {self.sha256}")
        return path


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
