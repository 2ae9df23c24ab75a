"""The versioned model store: `<root>/<name>/<version>/{model.pt, manifest.json}`, like Triton's.

Loading a version = read the manifest, check the model file's sha256, `torch.jit.load`, and run a
forward on a synthetic batch whose output shapes must match the manifest. Anything wrong refuses
the version (log line + `terrain_model_versions_refused_total`) and whatever served before keeps
serving. A refused version is not retried until its files change (size or mtime), so a folder that
was still being copied is picked up once the copy is complete.

Swaps are atomic: the table of loaded versions is a dict that is replaced, never mutated, so a
request that already holds a `LoadedModel` finishes on it even if that version is unloaded meanwhile.
A loaded version is never touched again (copy a new version folder instead of editing one).

Version policy (Triton's): `latest` serves the highest version that loads; `all` every version that
loads; `specific` the listed versions. Requests that pin no version get the highest loaded one, except
that a scan of x, y, z rows goes to the highest loaded version that takes x, y, z (`takes_xyz`) when the
highest needs each point's intensity: so an intensity version can be the default without refusing
x, y, z clients. For that, `latest` also loads the highest version that takes x, y, z.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from service.errors import ServiceError
from service.metrics import UNKNOWN_MODEL_LABEL, Metrics
from terrain_spec import ManifestError, ModelManifest, baseline_evidence, fuse
from terrain_spec.store import load_torchscript, probe_batch, version_numbers

log = logging.getLogger("service.model_store")
MODEL_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
Fingerprint = tuple[tuple[str, int, int], ...]  # (file name, size, mtime_ns) of every file in a version folder


class VersionRefused(Exception):
    """A version folder cannot be served; `reason` is a metric label, the message says why."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, eq=False)
class LoadedModel:
    """One loaded, verified, warmed-up version. Immutable: it is shared by all requests using it."""

    name: str
    version: int
    manifest: ModelManifest
    module: torch.jit.ScriptModule
    path: Path  # the version folder
    fingerprint: Fingerprint
    loaded_at: float = field(default_factory=time.time)

    def forward(self, points_bn3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run the TorchScript module on a (B, n_points, 3 | 4) float32 batch -> (B, M, 3) xyz, (B, M) confidence."""
        with torch.inference_mode():
            out = self.module(torch.from_numpy(np.ascontiguousarray(points_bn3, dtype=np.float32)))
        pred, conf = out
        return pred.detach().cpu().numpy(), conf.detach().cpu().numpy()


@dataclass
class ScanReport:
    loaded: list[tuple[str, int]] = field(default_factory=list)
    unloaded: list[tuple[str, int]] = field(default_factory=list)
    refused: list[tuple[str, int, str]] = field(default_factory=list)  # name, version, message

    def to_dict(self) -> dict[str, list[dict[str, object]]]:
        return {
            "loaded": [{"name": n, "version": v} for n, v in self.loaded],
            "unloaded": [{"name": n, "version": v} for n, v in self.unloaded],
            "refused": [{"name": n, "version": v, "detail": m} for n, v, m in self.refused],
        }


def takes_xyz(manifest: ModelManifest) -> bool:
    """Whether a version answers a scan of x, y, z rows (no intensities) as it was trained to."""
    spec = manifest.preprocess
    return not spec.intensity or spec.missing_intensity != "refuse"


def fingerprint(version_dir: Path) -> Fingerprint:
    items = []
    for p in sorted(version_dir.iterdir()):
        if p.is_file():
            st = p.stat()
            items.append((p.name, st.st_size, st.st_mtime_ns))
    return tuple(items)


def synthetic_batch(manifest: ModelManifest, batch: int, seed: int = 0) -> np.ndarray:
    """(batch, n_points, 3 | 4) float32 points spread over the model's region of interest (`probe_batch`)."""
    return probe_batch(manifest.preprocess, batch, seed)


def check_outputs(out: object, batch: int, manifest: ModelManifest) -> None:
    """Raise VersionRefused unless `out` is (pred [batch, M, 3], confidence [batch, M]) float32, finite."""
    m = manifest.n_predicted
    if not isinstance(out, (tuple, list)) or len(out) != 2 or not all(isinstance(t, torch.Tensor) for t in out):
        raise VersionRefused("wrong_outputs", f"forward must return (pred_xyz, confidence) tensors, got {type(out)}")
    pred, conf = out
    if tuple(pred.shape) != (batch, m, 3) or tuple(conf.shape) != (batch, m):
        cols = manifest.preprocess.n_inputs
        raise VersionRefused(
            "wrong_shapes",
            f"forward on a [{batch}, {manifest.n_points}, {cols}] batch returned pred {list(pred.shape)} and "
            f"confidence {list(conf.shape)}; the manifest says [{batch}, {m}, 3] and [{batch}, {m}]",
        )
    if pred.dtype != torch.float32 or conf.dtype != torch.float32:
        raise VersionRefused("wrong_dtype", f"outputs must be float32, got {pred.dtype} and {conf.dtype}")
    if not (torch.isfinite(pred).all() and torch.isfinite(conf).all()):
        raise VersionRefused("nonfinite_outputs", "forward returned NaN or inf on a synthetic batch")


def load_version(name: str, version_dir: Path, warmup_batch_sizes: tuple[int, ...] = ()) -> LoadedModel:
    """Verify and load one version folder; raises VersionRefused naming what is wrong."""
    fp = fingerprint(version_dir)
    version = int(version_dir.name)
    try:
        manifest = ModelManifest.read(version_dir)
    except ManifestError as exc:
        raise VersionRefused("bad_manifest", str(exc)) from exc
    if manifest.name != name or manifest.version != version:
        raise VersionRefused(
            "bad_manifest",
            f"{version_dir}: manifest says {manifest.name!r} version {manifest.version}, folder is {name!r}/{version}",
        )
    try:
        model_path = manifest.verify_file(version_dir)
    except ManifestError as exc:
        reason = "bad_hash" if "sha256" in str(exc) else "missing_file"
        raise VersionRefused(reason, str(exc)) from exc
    try:
        module = load_torchscript(model_path)
    except Exception as exc:  # torch raises RuntimeError, ValueError, zipfile errors, ...
        raise VersionRefused("unloadable", f"{model_path}: torch.jit.load failed: {type(exc).__name__}: {exc}") from exc
    for batch in (2, *warmup_batch_sizes):
        try:
            with torch.inference_mode():
                out = module(torch.from_numpy(synthetic_batch(manifest, batch)))
        except Exception as exc:
            raise VersionRefused(
                "forward_failed", f"{model_path}: forward on a [{batch}, {manifest.n_points}, 3] batch failed: {exc}"
            ) from exc
        check_outputs(out, batch, manifest)
    if manifest.fusion is not None:
        # the baseline too, once: a broken fusion is refused here, and its first answer does not pay for
        # loading scipy (~0.4 s)
        try:
            scan = synthetic_batch(manifest, 1)[0]
            pred, conf = (t[0].numpy() for t in out)
            base_xyz, veto_bev = baseline_evidence(scan, manifest.fusion)
            fuse(pred, conf, manifest.confidence_threshold, base_xyz, manifest.fusion.gap_m, veto_bev)
        except Exception as exc:
            raise VersionRefused("fusion_failed", f"{version_dir}: the fusion with the baseline failed: {exc}") from exc
    return LoadedModel(name=name, version=version, manifest=manifest, module=module, path=version_dir, fingerprint=fp)


def _xyz_version(table: dict[int, LoadedModel]) -> int | None:
    """The highest version of `table` that takes scans of x, y, z rows, or None."""
    return max((v for v, lm in table.items() if takes_xyz(lm.manifest)), default=None)


def _manifest_takes_xyz(version_dir: Path) -> bool:
    """`takes_xyz` of a version folder not loaded yet; True when its manifest cannot be read (loading it
    then refuses it with the reason)."""
    try:
        return takes_xyz(ModelManifest.read(version_dir))
    except (ManifestError, OSError):
        return True


def _default_version(table: dict[int, LoadedModel], xyz_only: bool) -> int:
    if xyz_only:
        v = _xyz_version(table)
        if v is not None:
            return v
    return max(table)


class ModelStore:
    """Loaded versions of every model under `root`, kept in sync with the folder by `scan()`."""

    def __init__(
        self,
        root: Path,
        *,
        policy: str = "latest",
        versions: tuple[int, ...] | list[int] = (),
        metrics: Metrics | None = None,
        warmup_batch_sizes: tuple[int, ...] = (),
    ) -> None:
        if policy not in ("latest", "all", "specific"):
            raise ValueError(f"version policy must be latest, all or specific, got {policy!r}")
        self.root = Path(root)
        self.policy = policy
        self.specific_versions = frozenset(int(v) for v in versions)
        self.metrics = metrics or Metrics()
        self.warmup_batch_sizes = tuple(warmup_batch_sizes)
        self._models: dict[str, dict[int, LoadedModel]] = {}  # replaced as a whole, never mutated
        self._refused: dict[tuple[str, int], Fingerprint] = {}
        self._scan_lock = threading.Lock()
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None

    # --- reading (any thread, lock-free) ---
    @property
    def ready(self) -> bool:
        return any(self._models.values())

    def names(self) -> list[str]:
        return sorted(n for n, vs in self._models.items() if vs)

    def versions(self, name: str) -> list[int]:
        return sorted(self._models.get(name, {}))

    def get(self, name: str, version: int | None = None, *, xyz_only: bool = False) -> LoadedModel:
        """The loaded version; ServiceError 404 when there is none. With `version` None: the highest, or for
        a scan of x, y, z rows (`xyz_only`) the highest that takes them (the highest when none does: its
        preprocessing then refuses the scan with 422 needs_intensity)."""
        table = self._models.get(name)
        if not table:
            raise ServiceError(404, "unknown_model", f"unknown model {name!r}; loaded models: {self.names()}")
        if version is None:
            return table[_default_version(table, xyz_only)]
        lm = table.get(version)
        if lm is None:
            raise ServiceError(
                404, "unknown_version", f"model {name!r} has no loaded version {version}; loaded: {sorted(table)}"
            )
        return lm

    def metric_labels(self, name: object, version: int | None = None, *, xyz_only: bool = False) -> tuple[str, str]:
        """(model, version) labels of a request: what answers it, else the model if loaded, else `_unknown`
        with no version, so that clients sending junk cannot grow the label set."""
        if not isinstance(name, str) or name not in self._models:
            return UNKNOWN_MODEL_LABEL, ""
        try:
            return name, str(self.get(name, version, xyz_only=xyz_only).version)
        except ServiceError:
            return name, ""

    def describe_all(self) -> list[dict[str, object]]:
        """`GET /v1/models`: `describe` of every loaded model."""
        out = []
        for name in self.names():
            try:
                out.append(self.describe(name))
            except ServiceError:  # unloaded between names() and describe(): skip it
                continue
        return out

    def describe(self, name: str) -> dict[str, object]:
        """The `GET /v1/models` entry of a model (contracts.md)."""
        lm = self.get(name)
        m = lm.manifest
        return {
            "name": name,
            "versions": self.versions(name),
            "latest": lm.version,
            # the version that answers scans of x, y, z rows with no version pinned (`latest` unless that
            # version needs intensities; null when no loaded version takes x, y, z)
            "latest_xyz": _xyz_version(self._models.get(name, {})),
            "n_points": m.n_points,
            "n_predicted": m.n_predicted,
            "max_points": m.max_points,
            "confidence_threshold": m.confidence_threshold,
            "fusion": None
            if m.fusion is None
            else {"kind": m.fusion.kind, "gap_m": m.fusion.gap_m, "veto": m.fusion.veto},
        }

    # --- syncing with the folder ---
    def _candidates(self, model_dir: Path) -> list[Path]:
        versions = sorted(version_numbers(model_dir), reverse=True)  # ASCII-digit folders only (not "²")
        if self.policy == "specific":
            versions = [v for v in versions if v in self.specific_versions]
        return [model_dir / str(v) for v in versions]

    def _try(self, name: str, vdir: Path, current: dict[int, LoadedModel], report: ScanReport) -> LoadedModel | None:
        version = int(vdir.name)
        if version in current:
            return current[version]  # never touch a loaded version
        try:
            fp = fingerprint(vdir)
        except OSError:
            return None
        if self._refused.get((name, version)) == fp:
            return None  # refused before and unchanged since: stay quiet
        try:
            lm = load_version(name, vdir, self.warmup_batch_sizes)
        except VersionRefused as exc:
            self._refused[(name, version)] = fp
            self.metrics.versions_refused.labels(name, exc.reason).inc()
            report.refused.append((name, version, str(exc)))
            log.error("refusing model %s version %d (%s): %s", name, version, exc.reason, exc)
            return None
        self._refused.pop((name, version), None)
        report.loaded.append((name, version))
        self.metrics.versions_loaded.labels(name).inc()
        log.info("loaded model %s version %d from %s", name, version, vdir)
        return lm

    def scan(self) -> ScanReport:
        """Load new versions, unload removed ones, per the policy; atomic swap at the end."""
        with self._scan_lock:
            report = ScanReport()
            new: dict[str, dict[int, LoadedModel]] = {}
            model_dirs = sorted(p for p in self.root.iterdir() if p.is_dir()) if self.root.is_dir() else []
            if not self.root.is_dir():
                log.error("model store %s does not exist or is not a folder", self.root)
            for mdir in model_dirs:
                name = mdir.name
                if not MODEL_NAME_RE.match(name):
                    continue
                current = self._models.get(name, {})
                table: dict[int, LoadedModel] = {}
                for vdir in self._candidates(mdir):
                    # latest: the highest, and below it the highest that takes x, y, z if the highest does not
                    if self.policy == "latest" and table and not _manifest_takes_xyz(vdir):
                        continue
                    lm = self._try(name, vdir, current, report)
                    if lm is not None:
                        table[lm.version] = lm
                        if self.policy == "latest" and _xyz_version(table) is not None:
                            break
                if table:
                    new[name] = table
            for name, table in self._models.items():
                for v in table:
                    if v not in new.get(name, {}):
                        report.unloaded.append((name, v))
                        log.info("unloaded model %s version %d", name, v)
            self._models = new  # the atomic swap
            for name, table in new.items():
                self.metrics.model_serving_version.labels(name).set(max(table))
            return report

    def start_polling(self, interval_s: float) -> None:
        if interval_s <= 0 or self._poller is not None:
            return
        self._stop.clear()
        self._poller = threading.Thread(target=self._poll, args=(interval_s,), name="model-store-poll", daemon=True)
        self._poller.start()

    def _poll(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            try:
                self.scan()
            except Exception:  # a poll must never kill the thread; the next one retries
                log.exception("model store scan failed")

    def stop_polling(self) -> None:
        self._stop.set()
        if self._poller is not None:
            self._poller.join(timeout=30)
            self._poller = None
