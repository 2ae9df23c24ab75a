"""Prometheus metrics of one service runtime, in their own registry (tests run several runtimes).

Names (all prefixed `terrain_`), for dashboards and for the transports:

| attribute | metric | labels |
|---|---|---|
| request_duration | terrain_request_duration_seconds (histogram) | transport, model, version, outcome |
| queue_wait | terrain_queue_wait_seconds (histogram) | model, version |
| preprocess | terrain_preprocess_seconds (histogram) | model, version |
| baseline | terrain_baseline_seconds (histogram; fused versions) | model, version |
| inference | terrain_inference_seconds (histogram, per batch) | model, version |
| batch_size | terrain_batch_size (histogram) | model, version |
| queue_depth | terrain_queue_depth (gauge) | |
| inflight | terrain_requests_in_flight (gauge) | |
| rejections | terrain_rejections_total (counter) | transport, reason |
| stream_frames_dropped | terrain_stream_frames_dropped_total (counter) | reason |
| ros_messages_dropped | terrain_ros_messages_dropped_total (counter) | reason |
| versions_refused | terrain_model_versions_refused_total (counter) | model, reason |
| versions_loaded | terrain_model_versions_loaded_total (counter) | model |
| model_serving_version | terrain_model_serving_version (gauge) | model |

`outcome` is "ok" or the error code (e.g. "queue_full"); `reason` of a rejection is the error code.
Each transport records every request once, where it answers: `observe_result(...)` or
`observe_error(...)` (labels from `ModelStore.metric_labels`); the pipeline records only its stages.
The Zenoh stream transport counts dropped frames with `stream_frame_dropped(reason)` (e.g. "stale"); the ROS 2
bridge counts its unanswered PointCloud2 messages with `ros_message_dropped(reason)`: bad messages
(`bad_cdr`, `missing_field`, `bad_layout`, `too_large`), `stale` and the other scheduler drops, error codes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

from service.errors import ServiceError

if TYPE_CHECKING:
    from service.contract import PredictResult

# Latency buckets in seconds: 1 ms .. 10 s, dense around the 10-200 ms we aim for.
_LATENCY_BUCKETS_S = (
    0.001, 0.0025, 0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.5, 5.0, 10.0,
)
UNKNOWN_MODEL_LABEL = "_unknown"  # keeps label cardinality bounded when clients send junk model names
CONTENT_TYPE = CONTENT_TYPE_LATEST


class Metrics:
    """All metrics of one runtime; `render()` is the `/metrics` body."""

    def __init__(self, max_batch_size: int = 8) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.request_duration = Histogram(
            "terrain_request_duration_seconds", "Request latency, receipt to answer.",
            ["transport", "model", "version", "outcome"], buckets=_LATENCY_BUCKETS_S, registry=r,
        )
        self.queue_wait = Histogram(
            "terrain_queue_wait_seconds", "Time a preprocessed request waited in the batcher.",
            ["model", "version"], buckets=_LATENCY_BUCKETS_S, registry=r,
        )
        self.preprocess = Histogram(
            "terrain_preprocess_seconds", "Crop + farthest point sampling of one request.",
            ["model", "version"], buckets=_LATENCY_BUCKETS_S, registry=r,
        )
        self.baseline = Histogram(
            "terrain_baseline_seconds", "A fused version's geometric baseline for one request (beside preprocessing).",
            ["model", "version"], buckets=_LATENCY_BUCKETS_S, registry=r,
        )
        self.inference = Histogram(
            "terrain_inference_seconds", "TorchScript forward of one batch.",
            ["model", "version"], buckets=_LATENCY_BUCKETS_S, registry=r,
        )
        batch_buckets = sorted({1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 64, 128, 256, max_batch_size})
        self.batch_size = Histogram(
            "terrain_batch_size", "Requests per TorchScript forward.",
            ["model", "version"], buckets=[b for b in batch_buckets if b <= max(max_batch_size, 1)], registry=r,
        )
        self.queue_depth = Gauge("terrain_queue_depth", "Requests waiting in the batcher.", registry=r)
        self.inflight = Gauge(
            "terrain_requests_in_flight", "Admitted requests: body read, preprocessing, queued or running.", registry=r
        )
        self.rejections = Counter(
            "terrain_rejections", "Requests answered with an error, by reason (error code).",
            ["transport", "reason"], registry=r,
        )
        self.stream_frames_dropped = Counter(
            "terrain_stream_frames_dropped", "Stream scans not answered (stale: a newer scan arrived), by reason.",
            ["reason"], registry=r,
        )
        self.ros_messages_dropped = Counter(
            "terrain_ros_messages_dropped", "ROS 2 PointCloud2 messages not answered (bad_cdr, stale, ...), by reason.",
            ["reason"], registry=r,
        )
        self.versions_refused = Counter(
            "terrain_model_versions_refused", "Model versions refused (bad hash, unloadable, wrong shapes).",
            ["model", "reason"], registry=r,
        )
        self.versions_loaded = Counter(
            "terrain_model_versions_loaded", "Model versions loaded and swapped in.", ["model"], registry=r,
        )
        self.model_serving_version = Gauge(
            "terrain_model_serving_version", "Version answering requests that pin none.", ["model"], registry=r,
        )

    # --- helpers for transports and the pipeline ---
    def observe_request(self, transport: str, model: str, version: int | str, outcome: str, seconds: float) -> None:
        self.request_duration.labels(transport, model, str(version), outcome).observe(seconds)

    def observe_result(self, transport: str, result: PredictResult) -> None:
        """Record a request answered with `result` (its total counts from receipt)."""
        self.observe_request(transport, result.model, result.version, "ok", result.timing_ms["total"] / 1000.0)

    def observe_error(
        self, transport: str, err: ServiceError, seconds: float, model: str = UNKNOWN_MODEL_LABEL, version: str = ""
    ) -> None:
        """Record a request that failed with `err` (latency by outcome, and the rejection counter)."""
        self.rejections.labels(transport, err.code).inc()
        self.observe_request(transport, model, version, err.code, seconds)

    def stream_frame_dropped(self, reason: str, n: int = 1) -> None:
        self.stream_frames_dropped.labels(reason).inc(n)

    def ros_message_dropped(self, reason: str) -> None:
        self.ros_messages_dropped.labels(reason).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
