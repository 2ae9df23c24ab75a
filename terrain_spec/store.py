"""The model store on disk, read one way by the service, the export and the evaluation.

Layout: `<root>/<model name>/<version>/manifest.json` plus the TorchScript file the manifest names
(sha256 in the manifest). A version folder is named by ASCII digits only (`1`, `2`, ...; not `²`,
not `01a`), version 0 does not exist. torch is imported only by `load_torchscript`, so the rest
stays importable where torch is not installed.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from terrain_spec.manifest import ModelManifest
from terrain_spec.preprocess import PreprocessSpec

_VERSION_NAME = re.compile(r"[0-9]{1,9}")  # ASCII digits; 9 of them keep int() cheap and bounded


def version_numbers(model_dir: str | Path) -> list[int]:
    """Sorted version numbers (> 0) of the folders under `model_dir` named by ASCII digits."""
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        return []
    found = (int(p.name) for p in model_dir.iterdir() if p.is_dir() and _VERSION_NAME.fullmatch(p.name))
    return sorted(v for v in found if v > 0)


def next_version(model_dir: str | Path) -> int:
    """1 + the largest version under `model_dir` (1 when there is none)."""
    return max(version_numbers(model_dir), default=0) + 1


def latest_version(model_dir: str | Path) -> int:
    """The largest version under `model_dir`; FileNotFoundError naming the expected layout if none."""
    versions = version_numbers(model_dir)
    if not versions:
        raise FileNotFoundError(f"{model_dir}: no version folder (expected e.g. {Path(model_dir) / '1'}/manifest.json)")
    return versions[-1]


def open_version(version_dir: str | Path) -> tuple[ModelManifest, Path]:
    """Read a version's manifest and check its model file's sha256 -> (manifest, model file path).

    Raises ManifestError (missing or malformed manifest, name/version not the folder's, missing file,
    wrong sha256)."""
    from terrain_spec.manifest import ManifestError

    version_dir = Path(version_dir)
    manifest = ModelManifest.read(version_dir)
    if manifest.name != version_dir.parent.name or str(manifest.version) != version_dir.name:
        raise ManifestError(
            f"{version_dir}: manifest says {manifest.name!r} version {manifest.version}, "
            f"folder is {version_dir.parent.name!r}/{version_dir.name}"
        )
    return manifest, manifest.verify_file(version_dir)


def probe_batch(spec: PreprocessSpec, batch: int, seed: int = 0) -> np.ndarray:
    """A deterministic (batch, n_points, 3) float32 input spread over the spec's region of interest:
    what a version is tried on before it serves, and what the export compares TorchScript and eager on.
    With `spec.intensity`, (batch, n_points, 4): relative intensities in [0, 2) as the 4th column."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(spec.roi_min_m, np.float32), np.asarray(spec.roi_max_m, np.float32)
    xyz = (lo + rng.random((batch, spec.n_points, 3), dtype=np.float32) * (hi - lo)).astype(np.float32)
    if not spec.intensity:
        return xyz
    return np.concatenate([xyz, 2.0 * rng.random((batch, spec.n_points, 1), dtype=np.float32)], axis=-1)


@contextmanager
def torchscript_warnings_silenced() -> Iterator[None]:
    """torch >= 2.10 marks `torch.jit.script/load/save` deprecated (DeprecationWarning); the store's
    contract is TorchScript all the same, so the notice is noise here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`?torch\.jit\.\w+`? is deprecated", category=DeprecationWarning)
        yield


def load_torchscript(path: str | Path) -> Any:
    """`torch.jit.load` on CPU, in eval mode, without the deprecation notice."""
    import torch

    with torchscript_warnings_silenced():
        return torch.jit.load(str(path), map_location="cpu").eval()
