"""The served model as the peer servers run it: one model-store version folder, its manifest's
preprocessing and confidence threshold, the same TorchScript file the service loads.

Imported by the TorchServe handler and the LitServe app (bench/peers/), which run in their own
virtual environment (bench/peers/setup.sh) with the repository root on PYTHONPATH: it needs
`terrain_spec` (numpy, fpsample) and torch, never the service. The answer is the service's
`output=predicted` body: float32 little-endian rows x, y, z, confidence of the predictions at or
above the threshold. `bench/peers/run.py` checks that each peer's answer equals the service's.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from terrain_spec import decode_scan, preprocess
from terrain_spec.store import load_torchscript, open_version

__all__ = ["MODEL_DIR_ENV", "PeerModel"]

MODEL_DIR_ENV = "TERRAIN_PEER_MODEL_DIR"  # the version folder, e.g. model_store/pointr-terrain/5


class PeerModel:
    """Decode, preprocess, forward a batch, format rows: what a peer server's handler calls."""

    def __init__(self, version_dir: str | Path | None = None, threads: int = 1) -> None:
        version_dir = Path(version_dir or os.environ[MODEL_DIR_ENV])
        manifest, model_file = open_version(version_dir)  # the sha256 check the service does too
        torch.set_num_threads(threads)
        self.name, self.version = manifest.name, manifest.version
        self.spec = manifest.preprocess
        self.threshold = float(manifest.confidence_threshold)
        self.module = load_torchscript(model_file)

    def prepare(self, body: bytes | bytearray | memoryview) -> np.ndarray:
        """A raw float32 x, y, z, intensity scan body -> the (n_points, 3) network input."""
        return preprocess(decode_scan(body, 4), self.spec).points_xyz

    def forward(self, inputs_bn3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, n_points, 3) -> (B, M, 3) predictions and (B, M) confidences."""
        with torch.inference_mode():
            pred, conf = self.module(torch.from_numpy(np.ascontiguousarray(inputs_bn3, dtype=np.float32)))
        return pred.numpy(), conf.numpy()

    def rows(self, pred_m3: np.ndarray, conf_m: np.ndarray) -> bytes:
        """One scan's answer body, as the service's output=predicted (pipeline.format_rows)."""
        keep = conf_m >= self.threshold
        return np.concatenate([pred_m3[keep], conf_m[keep, None]], axis=1).astype("<f4", copy=False).tobytes()
