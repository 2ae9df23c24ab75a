"""Test helpers for the service tests (importable as `svc_testlib` from tests/service/, e.g. by the Zenoh tests).

- `write_version(store, version, ...)` / `copy_version(...)`: a tiny TorchScript model with the store's
  interface (forward(points_xyz [B, N, 3]) -> (pred_xyz [B, M, 3], confidence [B, M])); its output depends on
  the input (a PointNet-like max pool), so batched and single calls can be compared meaningfully.
- `export_tiny_net(store, ...)`: a real (tiny) TerrainNet through the real export, for the versions that need
  one (intensity, mirroring); `offline_answer(version_dir, scan)`: what such a version's file answers offline
- `make_settings(store, **overrides)`: Settings for tests (Zenoh off, no polling, no warm-up, small delays)
- `serve(settings)`: context manager running the whole runtime (HTTP on 127.0.0.1:<free port>) in a thread
- `gate_inference(runtime)`: hold the inference thread inside its next batch until released
- `wait_for(predicate, what)`: poll a condition (the one way tests wait: never a bare sleep)
- `open_zenoh_client(endpoint, queryable_key=...)`: a peer session that knows the service's queryable
"""

from __future__ import annotations

import contextlib
import json
import shutil
import socket
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import uvicorn
from service_proc import free_port as free_port  # re-exported: the service tests' one free_port

from service.config import Settings
from service.runtime import ServiceRuntime
from terrain_spec import ModelManifest, PreprocessSpec, TensorSpec, sha256_file

FIXTURE_MODEL = "pointr-terrain"
N_POINTS = 256
N_PREDICTED = 64


class TinyTerrainNet(torch.nn.Module):
    def __init__(self, n_predicted: int, hidden: int = 32, emit: int | None = None) -> None:
        super().__init__()
        self.m = n_predicted
        self.emit = emit if emit is not None else n_predicted  # != m: a model with the wrong output shape
        self.point = torch.nn.Linear(3, hidden)
        self.head = torch.nn.Linear(hidden, self.emit * 4)

    def forward(self, points_xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = torch.relu(self.point(points_xyz))  # (B, N, H)
        g = f.max(dim=1).values  # (B, H)
        out = self.head(g).view(-1, self.emit, 4)  # (B, M, 4)
        center = points_xyz.mean(dim=1, keepdim=True)  # (B, 1, 3)
        pred = center + 5.0 * out[:, :, :3]
        conf = torch.sigmoid(4.0 * out[:, :, 3])
        return pred, conf


def write_version(
    store: Path,
    version: int,
    *,
    name: str = FIXTURE_MODEL,
    seed: int = 0,
    emit: int | None = None,
    threshold: float = 0.5,
    n_points: int = N_POINTS,
    min_points: int = 32,
) -> Path:
    """Write `store/name/version/{model.pt, manifest.json}` and return the version folder."""
    torch.manual_seed(seed)
    net = TinyTerrainNet(N_PREDICTED, emit=emit).eval()
    vdir = Path(store) / name / str(version)
    vdir.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # TorchScript is the store's contract, deprecated or not
        warnings.filterwarnings("ignore", message=r".*torch\.jit\..* is deprecated", category=DeprecationWarning)
        scripted = torch.jit.script(net)
        scripted.save(str(vdir / "model.pt"))
    spec = PreprocessSpec(n_points=n_points, min_points=min_points)
    ModelManifest(
        name=name,
        version=version,
        model_file="model.pt",
        sha256=sha256_file(vdir / "model.pt"),
        inputs=[TensorSpec("points_xyz", "float32", (-1, n_points, 3))],
        outputs=[
            TensorSpec("pred_xyz", "float32", (-1, N_PREDICTED, 3)),
            TensorSpec("confidence", "float32", (-1, N_PREDICTED)),
        ],
        preprocess=spec,
        confidence_threshold=threshold,
        torch_version=torch.__version__,
        description=f"test fixture seed {seed}",
        metrics={"fixture": True},
    ).write(vdir)
    return vdir


def copy_version(store: Path, src_version: int, dst_version: int, name: str = FIXTURE_MODEL) -> Path:
    """Copy a version folder to a new number (rewriting the manifest's version), like a deploy would."""
    src = Path(store) / name / str(src_version)
    tmp = Path(store) / name / f".tmp-{dst_version}"
    shutil.copytree(src, tmp)
    m = ModelManifest.read(tmp)
    m.version = dst_version
    m.write(tmp)
    dst = Path(store) / name / str(dst_version)
    tmp.rename(dst)  # atomic appearance: the poller never sees half a folder
    return dst


def export_tiny_net(
    store: Path,
    version: int | None = None,
    *,
    net: torch.nn.Module | None = None,
    seed: int = 0,
    intensity: bool = False,
    missing_intensity: str = "refuse",
    mirror_support_px: int = 0,
) -> Path:
    """Export a tiny TerrainNet (`tests/tiny_configs.tiny_grid`, seeded; or `net`, one of those) as `version`
    of FIXTURE_MODEL in `store`, by the real export: preprocessing of its n_points with min_points 32 (and the
    intensity column when `intensity`), threshold 0.3. Returns the version folder."""
    from tiny_configs import tiny_grid

    from terrain.model.network import TerrainNet
    from terrain.train.export import export_model

    if net is None:
        torch.manual_seed(seed)
        net = TerrainNet(tiny_grid(bev_intensity=intensity)).eval()
    extra = {"missing_intensity": missing_intensity} if intensity else {}
    spec = PreprocessSpec(n_points=net.n_points, min_points=32, intensity=intensity, **extra)
    return export_model(net, Path(store), FIXTURE_MODEL, preprocess=spec, confidence_threshold=0.3, version=version,
                        mirror_support_px=mirror_support_px)


def offline_answer(version_dir: Path, scan: Any) -> Any:
    """The (K, 4) float32 rows a non-fused version's TorchScript file answers for `scan` offline: its manifest's
    preprocessing, a batch-1 forward, the points at or above its threshold with their confidences (what the
    service must send back)."""
    import numpy as np

    from terrain_spec import preprocess
    from terrain_spec.store import load_torchscript

    manifest = ModelManifest.read(version_dir)
    module = load_torchscript(version_dir / manifest.model_file)
    with torch.inference_mode():
        pred, conf = module(torch.from_numpy(preprocess(scan, manifest.preprocess).network_input)[None])
    keep = conf[0] >= manifest.confidence_threshold
    return np.concatenate([pred[0][keep].numpy(), conf[0][keep, None].numpy()], axis=1)


def make_settings(store: Path, **overrides: Any) -> Settings:
    base: dict[str, Any] = dict(
        model_store=store,
        zenoh_enabled=False,
        poll_interval_s=0,
        warmup=False,
        http_port=0,
        torch_threads=1,
        inference_workers=1,  # one inference thread: tests that hold it (gate_inference) know what queues
        preprocess_workers=2,
        max_queue_delay_ms=2,
    )
    base.update(overrides)
    return Settings(**base)


@dataclass
class Server:
    url: str
    runtime: ServiceRuntime
    server: uvicorn.Server


@contextlib.contextmanager
def serve(settings: Settings) -> Iterator[Server]:
    """Run the whole runtime (HTTP on a free loopback port, Zenoh if enabled) in a thread; stop it on exit."""
    runtime = ServiceRuntime(settings.model_copy(update={"log_level": "warning", "graceful_timeout_s": 10}))
    server = runtime.http
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    thread = threading.Thread(target=runtime.run, args=([sock],), daemon=True)
    thread.start()
    while not server.started:
        if not thread.is_alive():
            raise RuntimeError("the test server failed to start")
        time.sleep(0.01)
    try:
        yield Server(f"http://127.0.0.1:{port}", runtime, server)
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()


@dataclass
class Gate:
    """Holds the inference thread inside its next batch until `release` is set (no timing in tests)."""

    entered: threading.Event
    release: threading.Event
    batch_sizes: list[int]


def gate_inference(runtime: ServiceRuntime) -> Gate:
    gate = Gate(threading.Event(), threading.Event(), [])
    batcher = runtime.pipeline.batcher
    inner = batcher.run_batch

    def gated(batch: list[Any]) -> Any:
        gate.batch_sizes.append(len(batch))
        gate.entered.set()
        gate.release.wait(60)
        return inner(batch)

    batcher.run_batch = gated
    return gate


def wait_for(predicate: Any, what: str, timeout_s: float = 60.0) -> None:
    """Poll until `predicate()` holds (a generous timeout only guards against hanging forever)."""
    t_end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def open_zenoh_client(
    endpoint: str, *, queryable_key: str, stream_key: str | None = None, timeout_s: float = 10.0
) -> Any:
    """A Zenoh peer session connected to the service at `endpoint` (scouting off), like a robot.

    Returned once the service's queryable for `queryable_key` (and, given `stream_key`, its stream
    subscriber for that key) has been declared to this session: a get or put sent then reaches it.
    """
    import zenoh  # a native library: imported only by the tests that use Zenoh

    conf = {
        "mode": "peer",
        "connect": {"endpoints": [endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    probes = [session.declare_querier(queryable_key)]
    if stream_key is not None:
        probes.append(session.declare_publisher(stream_key))
    try:
        for probe in probes:
            wait_for(
                lambda p=probe: p.matching_status.matching,
                f"the service at {endpoint} to declare a match for {probe.key_expr}",
                timeout_s,
            )
    except BaseException:
        session.close()
        raise
    finally:
        for probe in probes:
            if not session.is_closed():
                probe.undeclare()
    return session
