"""The service's one source of configuration: environment variables prefixed `TERRAIN_`.

Every setting has a default that runs the service on a laptop with no configuration (HTTP on
127.0.0.1:8000, Zenoh peer on tcp/127.0.0.1:7447, the repository's shipped `model_store/`). The
validators refuse values that would make the service unsafe or unbounded (an unbounded queue,
a body limit of gigabytes, wildcards in a Zenoh prefix), with a message naming the bad value.

List settings (`TERRAIN_ZENOH_LISTEN`, ...) are JSON in the environment, e.g.
`TERRAIN_ZENOH_LISTEN='["tcp/0.0.0.0:7447"]'`.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.contract import OUTPUTS
from service.zenoh_security import check_security

# The repository's shipped store: <repo>/model_store, next to the `service` package.
DEFAULT_MODEL_STORE = Path(__file__).resolve().parent.parent / "model_store"
DEFAULT_MODEL = "pointr-terrain"
_ZENOH_KEY_FORBIDDEN = set("*$?#")
_ROS_NAME_CHUNK = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # one token of a ROS 2 name (design.ros2.org topic names)


class Settings(BaseSettings):
    """Service configuration; see docs/service.md for the table of environment variables."""

    model_config = SettingsConfigDict(env_prefix="TERRAIN_", extra="ignore", validate_default=True)

    # --- HTTP ---
    http_host: str = "127.0.0.1"  # the Dockerfile sets 0.0.0.0
    http_port: int = Field(default=8000, ge=0, le=65535)  # 0 = any free port (tests)
    api_key: str | None = None  # set => required (X-API-Key or Authorization: Bearer) except health/metrics
    graceful_timeout_s: float = Field(default=30.0, gt=0, le=600)  # SIGTERM: how long to finish accepted requests
    # SIGTERM: for this long the listener is closed but open connections are still served, each answer
    # with `Connection: close`, so a request already on its way over a kept-alive connection is answered
    drain_s: float = Field(default=1.0, ge=0, le=60)
    # a connection must complete its request headers this soon after it opens (or after its first byte
    # of a later request); else 408 and closed. uvicorn has no such timeout of its own (service/http/server.py)
    header_timeout_s: float = Field(default=10.0, gt=0, le=600)

    # --- model store ---
    model_store: Path = DEFAULT_MODEL_STORE
    version_policy: Literal["latest", "all", "specific"] = "latest"
    versions: list[int] = Field(default_factory=list)  # with version_policy=specific
    poll_interval_s: float = Field(default=5.0, ge=0, le=3600)  # 0 = no polling (reload via POST /v1/admin/reload)
    warmup: bool = True  # extra warm-up forwards at batch sizes 1 and max_batch_size before serving

    # --- batching / inference ---
    # 2 with two inference workers: two batches of 2 hold the activations one batch of 4 held. Under 3x
    # overload RSS stayed at 1.13-1.15x of rest (two workers with batch 4: 1.22-1.33x); on a CPU a bigger
    # batch buys ~4 % per scan at most (docs/service.md, limits)
    max_batch_size: int = Field(default=2, ge=1, le=256)
    max_queue_delay_ms: float = Field(default=1.0, ge=0, le=10_000)  # 0 = batch only what queued meanwhile
    max_queue: int = Field(default=64, ge=1, le=10_000)  # bounded: beyond this -> 503 queue_full
    # a request that would wait longer than this for the ones ahead of it is refused at admission (503
    # queue_full + Retry-After), before its scan is decoded; 0 = no wait budget (service/admission.py)
    max_queue_wait_ms: float = Field(default=500.0, ge=0, le=600_000)
    # One core is left to preprocessing (fpsample holds the GIL, so it uses one core at most); measured by
    # bench/bench_service.py (bench/results/service.json).
    torch_threads: int = Field(default_factory=lambda: max(1, (os.cpu_count() or 2) - 1), ge=1, le=256)
    # ... but a batch that runs while nothing else is in flight (one client, or a lull) has every core to
    # itself: it runs on this many threads (bench/results/service.json: 1-client latency). 0 = torch_threads
    torch_threads_idle: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=0, le=256)
    preprocess_workers: int = Field(default=2, ge=1, le=64)
    # Inference threads taking batches from the one queue (each sets its own torch thread count, by the
    # rule above). The second joins only when two full batches wait (service/batcher.py): level with one
    # worker at 4 clients, a quarter more answers under 3x overload at the same memory (docs/service.md)
    inference_workers: int = Field(default=2, ge=1, le=16)
    # Run those workers as processes (multiprocessing's fork server) instead of threads: fpsample
    # holds the GIL, so threads preprocess on one core at most. Costs a copy of each scan to the worker.
    preprocess_processes: bool = False
    default_deadline_ms: float | None = Field(default=None, gt=0, le=600_000)  # None = no deadline unless asked

    # --- input limits ---
    max_points: int = Field(default=400_000, ge=1, le=10_000_000)
    max_body_bytes: int = Field(default=16 * 1024 * 1024, ge=64, le=256 * 1024 * 1024)
    body_timeout_s: float = Field(default=30.0, gt=0, le=600)  # a body not received by then -> 408 (slow clients)
    # after a grace, a body must keep arriving at this average rate (else 408): a stalled upload is cut off
    # in seconds, not held for body_timeout_s. 100 kB/s: a 2 MB KITTI scan over a 1 Mbit/s link. 0 = off
    min_upload_rate_bps: float = Field(default=100_000.0, ge=0, le=1e10)
    upload_grace_s: float = Field(default=2.0, gt=0, le=600)
    # bodies being received at once (before admission, so they hold no inference place): in all, and per
    # client address, so one host's stalled uploads cannot lock out the others (503 too_many_uploads)
    max_uploads: int = Field(default=256, ge=1, le=100_000)
    max_uploads_per_client: int = Field(default=32, ge=1, le=100_000)

    # --- Zenoh (used by service/zenoh_transport.py) ---
    zenoh_enabled: bool = True
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    zenoh_listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_multicast_scouting: bool = False
    zenoh_prefix: str = "terrain"
    zenoh_stream_key: str = "robot/*/lidar/points"  # streams: subscribe here
    zenoh_stream_enabled: bool = True  # false on replicas behind a router, so each scan is answered once
    zenoh_stream_outputs: list[str] = Field(default_factory=lambda: list(OUTPUTS))
    zenoh_stream_model: str = DEFAULT_MODEL  # the model that answers stream scans
    # robot streams served at once (more are dropped, `too_many_streams`). Each holds at most one scan waiting
    # and one in flight, so this bounds the streams' memory: 64 x 2 x 2 MB KITTI scans = 256 MB
    zenoh_max_streams: int = Field(default=64, ge=1, le=10_000)

    # --- Zenoh security: Zenoh's own mechanisms (service/zenoh_security.py, docs/zenoh.md "Security") ---
    zenoh_user: str | None = None  # usrpwd: the service's own login, presented to the router / peers it connects to
    zenoh_password: SecretStr | None = None
    zenoh_dictionary_file: Path | None = None  # usrpwd: `user:password` lines; set => whoever connects must log in
    zenoh_tls_root_ca: Path | None = None  # PEM CA that verifies the other side (servers; with mTLS, robots too)
    zenoh_tls_cert: Path | None = None  # PEM certificate of the service, for tls/ and quic/ endpoints
    zenoh_tls_key: Path | None = None  # its private key
    zenoh_tls_mtls: bool = False  # mutual TLS: robots must present a certificate signed by zenoh_tls_root_ca
    zenoh_acl: str | None = None  # Zenoh access_control rules: inline JSON or the path of a JSON file
    zenoh_allow_anonymous: bool = False  # accept an API key for HTTP while Zenoh is open to the network

    # --- ROS 2 over Zenoh, rmw_zenoh compatible (service/ros2/, docs/ros2.md) ---
    # off by default: once on, the service joins the ROS graph of every robot on its Zenoh network as a node
    ros_enabled: bool = False
    ros_domain_id: int = Field(default=0, ge=0, le=232)  # the robots' ROS_DOMAIN_ID
    # absolute ROS topic names; one `*` chunk stands for the robot (the outputs name the same robot there)
    ros_input_topic: str = "/*/lidar/points"  # sensor_msgs/msg/PointCloud2 in
    ros_predicted_topic: str = "/*/terrain/predicted"  # PointCloud2 x, y, z, confidence out
    ros_extended_topic: str = "/*/terrain/extended"  # PointCloud2 x, y, z, predicted out (0 measured, 1 predicted)
    # the QoS the answers announce (sensor data); Zenoh carries them reliably either way (service/ros2/bridge.py)
    ros_reliability: Literal["best_effort", "reliable"] = "best_effort"
    ros_history_depth: int = Field(default=5, ge=1, le=1000)  # QoS keep-last depth (sensor data: 5)
    ros_node_name: str = "terrain_extension"  # the node the service shows as in `ros2 node list`
    ros_model: str = DEFAULT_MODEL  # the model that answers ROS scans

    log_level: Literal["debug", "info", "warning", "error"] = "info"

    @field_validator("http_host")
    @classmethod
    def _host_not_empty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("http_host must not be empty (use 127.0.0.1, or 0.0.0.0 in a container)")
        return v.strip()

    @field_validator("api_key")
    @classmethod
    def _api_key_strong(cls, v: str | None) -> str | None:
        if v is None or v == "":
            return None
        if len(v) < 16:
            raise ValueError(f"api_key must be at least 16 characters, got {len(v)}")
        return v

    @field_validator("versions")
    @classmethod
    def _versions_positive(cls, v: list[int]) -> list[int]:
        bad = [x for x in v if x < 1]
        if bad:
            raise ValueError(f"versions must be positive integers, got {bad}")
        return sorted(set(v))

    @field_validator("zenoh_listen", "zenoh_connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for ep in v:
            proto, sep, addr = ep.partition("/")
            if not sep or not proto or not addr:
                raise ValueError(f"Zenoh endpoints look like 'tcp/127.0.0.1:7447', got {ep!r}")
        return v

    @field_validator("zenoh_prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        if not v or v.startswith("/") or v.endswith("/") or "//" in v or _ZENOH_KEY_FORBIDDEN & set(v):
            raise ValueError(f"zenoh_prefix must be a plain key like 'terrain' or 'site/a' (no wildcards), got {v!r}")
        return v

    @field_validator("zenoh_stream_key")
    @classmethod
    def _stream_key(cls, v: str) -> str:
        if not v or v.startswith("/") or v.endswith("/"):
            raise ValueError(f"zenoh_stream_key must be a key expression like 'robot/*/lidar/points', got {v!r}")
        return v

    @field_validator("zenoh_stream_outputs")
    @classmethod
    def _stream_outputs(cls, v: list[str]) -> list[str]:
        bad = [x for x in v if x not in OUTPUTS]
        if bad or not v:
            raise ValueError(f"zenoh_stream_outputs must be a non-empty subset of {list(OUTPUTS)}, got {v}")
        return list(dict.fromkeys(v))

    @field_validator("ros_input_topic", "ros_predicted_topic", "ros_extended_topic")
    @classmethod
    def _ros_topic(cls, v: str) -> str:
        chunks = v.split("/")
        ok = v.startswith("/") and len(chunks) > 1 and chunks.count("*") <= 1
        if not ok or not all(c == "*" or _ROS_NAME_CHUNK.fullmatch(c) for c in chunks[1:]):
            raise ValueError(
                "ROS topics are absolute names of letters, digits and '_' with at most one '*' chunk for the robot, "
                f"like '/*/lidar/points'; got {v!r}"
            )
        return v

    @field_validator("ros_node_name")
    @classmethod
    def _ros_node_name(cls, v: str) -> str:
        if not _ROS_NAME_CHUNK.fullmatch(v):
            raise ValueError(f"ros_node_name must be letters, digits and '_', not starting with a digit; got {v!r}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Settings:
        if self.ros_enabled and not self.zenoh_enabled:
            raise ValueError("ros_enabled needs zenoh_enabled: ROS 2 topics travel on the service's Zenoh session")
        topics = (self.ros_input_topic, self.ros_predicted_topic, self.ros_extended_topic)
        if len(set(topics)) < 3 or len({t.split("/").count("*") for t in topics}) > 1:
            raise ValueError(
                "ros_input_topic, ros_predicted_topic and ros_extended_topic must differ and all have the robot's "
                f"'*' chunk or none of them; got {list(topics)}"
            )
        if self.version_policy == "specific" and not self.versions:
            raise ValueError("version_policy=specific needs TERRAIN_VERSIONS, a JSON list such as [1, 3]")
        if 0 < self.max_queue_wait_ms < self.max_queue_delay_ms:
            raise ValueError(
                f"max_queue_wait_ms ({self.max_queue_wait_ms:g}) must be 0 (no wait budget) or at least "
                f"max_queue_delay_ms ({self.max_queue_delay_ms:g}): a lone request waits that long for its batch"
            )
        if self.max_uploads_per_client > self.max_uploads:
            raise ValueError(
                f"max_uploads_per_client ({self.max_uploads_per_client}) must be <= max_uploads ({self.max_uploads})"
            )
        if self.max_queue < self.max_batch_size:
            raise ValueError(
                f"max_queue ({self.max_queue}) must be >= max_batch_size ({self.max_batch_size}) or no batch could fill"
            )
        check_security(self)
        return self

    @property
    def max_queue_wait_s(self) -> float | None:
        return self.max_queue_wait_ms / 1000.0 if self.max_queue_wait_ms > 0 else None

    @property
    def max_queue_delay_s(self) -> float:
        return self.max_queue_delay_ms / 1000.0
