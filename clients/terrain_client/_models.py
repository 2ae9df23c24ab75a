"""Result types: what a prediction, a model listing and a health check come back as."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Health", "ModelInfo", "Prediction", "ServerTiming"]


@dataclass(frozen=True)
class ServerTiming:
    """The server's own breakdown of one request, in milliseconds (None where the server sent none).

    Parsed from the HTTP `Server-Timing` header or the Zenoh attachment's `timing_ms`; phases other than
    those of the contract land in `other`. `baseline_ms` is a fused version's baseline (None otherwise),
    which runs beside the other phases: the phases do not add up to the total.
    """

    queue_ms: float | None = None
    preprocess_ms: float | None = None
    inference_ms: float | None = None
    total_ms: float | None = None
    other: Mapping[str, float] = field(default_factory=dict)
    baseline_ms: float | None = None

    def as_dict(self) -> dict[str, float]:
        """All phases that were reported, as {name: ms}."""
        out = {
            k: v
            for k, v in (
                ("queue", self.queue_ms),
                ("preprocess", self.preprocess_ms),
                ("inference", self.inference_ms),
                ("baseline", self.baseline_ms),
                ("total", self.total_ms),
            )
            if v is not None
        }
        out.update(self.other)
        return out


@dataclass(frozen=True)
class Prediction:
    """One answer of the service.

    `predicted_xyz` (K, 3) float32 are the predicted terrain points (sensor frame, metres).
    `confidence` (K,) float32 in [0, 1] comes with `output="predicted"`; the extended wire format
    carries flags instead of confidences, so it is None for `output="extended"`.
    `extended_xyz` (N + K, 3) and `is_predicted` (N + K,) bool (False = measured input row, True =
    predicted row) are set only for `output="extended"`.
    `latency_ms` is the client-side round trip of the successful attempt (encoding excluded).
    """

    predicted_xyz: np.ndarray  # (K, 3) float32
    confidence: np.ndarray | None  # (K,) float32, None for output="extended"
    model: str
    version: int
    timing: ServerTiming
    extended_xyz: np.ndarray | None = None  # (N + K, 3) float32
    is_predicted: np.ndarray | None = None  # (N + K,) bool
    dropped_nonfinite: int = 0
    latency_ms: float = 0.0
    transport: str = "http"
    attempts: int = 1
    threshold: float | None = None  # the confidence threshold the server cut at (None: not reported)

    @property
    def n_predicted(self) -> int:
        """K, the number of predicted points."""
        return int(self.predicted_xyz.shape[0])


@dataclass(frozen=True)
class ModelInfo:
    """One entry of `GET /v1/models` (plus `metrics`/`description` from `GET /v1/models/{name}`)."""

    name: str
    versions: tuple[int, ...]
    latest: int
    n_points: int
    n_predicted: int  # M, the network's points per scan
    confidence_threshold: float
    metrics: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    max_points: int = 0  # the most points one answer holds: M, plus a fused version's baseline points
    fusion: Mapping[str, Any] | None = None  # {"kind", "gap_m", "veto"} of a fused version (v10 on), else None
    # the version that answers scans of x, y, z rows (fields="xyz") with no version pinned: `latest` unless
    # that version needs intensities; None when no loaded version takes x, y, z
    latest_xyz: int | None = None

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> ModelInfo:
        """Build from the service's JSON object; raises KeyError/TypeError/ValueError if it is malformed."""
        return cls(
            name=str(obj["name"]),
            versions=tuple(int(v) for v in obj["versions"]),
            latest=int(obj["latest"]),
            n_points=int(obj["n_points"]),
            n_predicted=int(obj["n_predicted"]),
            confidence_threshold=float(obj["confidence_threshold"]),
            metrics=dict(obj.get("metrics") or {}),
            description=str(obj.get("description") or ""),
            # a server from before fusion sends neither: its answers hold at most M points
            max_points=int(obj.get("max_points", obj["n_predicted"])),
            fusion=dict(obj["fusion"]) if obj.get("fusion") else None,
            # a server from before the routing sends none: every version it serves takes x, y, z
            latest_xyz=int(obj["latest_xyz"]) if obj.get("latest_xyz") is not None
            else None if "latest_xyz" in obj else int(obj["latest"]),
        )


@dataclass(frozen=True)
class Health:
    """Liveness (the process answers) and readiness (a model is loaded and the queue accepts work)."""

    live: bool
    ready: bool
