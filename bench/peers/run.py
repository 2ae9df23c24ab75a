"""Peer benchmark: this service beside TorchServe and LitServe, serving the same model file with the
same preprocessing, driven by the same client, in interleaved rounds (A B C A B C).

    bash bench/peers/setup.sh                                   # once: .venv-peers (pinned peers)
    flock /tmp/work/cpu.lock .venv/bin/python bench/peers/run.py    # ~6 min; --quick: ~2 min
    -> bench/results/peers.json, docs/figures/peers.png

Every system serves the same version folder: the store's newest version without a `fusion` in its manifest
(`--version` to choose; v9 today, v10's network): the peer handlers run the network alone, and a fused
version's baseline would be the same numpy work in any of them (docs/performance.md). The
service as `python -m service` with its shipped defaults; TorchServe 0.12 with the custom handler
`torchserve_handler.py` (2 workers x 1 torch thread, batchSize 8, maxBatchDelay 5 ms); LitServe with
`litserve_app.py` (2 workers x 1 thread, max_batch_size 8, batch_timeout 5 ms). The peers import only
`peer_model.py` and `terrain_spec`, and run in their own virtual environment.

Per round and system: a fresh server in its own process session; a check that its answer to each of
12 real SemanticKITTI scans equals the service's (same rows; the largest difference is reported);
one client sending sequentially (p50/p99); then 4 closed-loop clients for `--duration-s` (scans/s,
p50/p99, errors). The server's CPU time per answered scan is the user + system time of every process
in its session, read from /proc before and after the 4-client phase. The clients run in this process
(httpx, one connection each) and compete for the same two cores, equally for every system.
`--systems service,service-processes` (or `service-1worker`: the defaults before two inference workers) is
an A/B of the service's own settings in the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from statistics import median
from typing import Any

import httpx
import numpy as np
from terrain_client.loadtest import percentiles

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))  # the service launcher and free_port, shared with the tests
from service_proc import ServiceProcess, free_port  # noqa: E402

from terrain_spec.store import version_numbers  # noqa: E402


def newest_unfused(model_dir: Path) -> int:
    """The highest version whose manifest declares no fusion with the baseline (what the peers can serve)."""
    plain = [v for v in version_numbers(model_dir)
             if not json.loads((model_dir / str(v) / "manifest.json").read_text()).get("fusion")]
    if not plain:
        raise SystemExit(f"{model_dir}: every version is fused; the peer handlers serve the network alone")
    return max(plain)

PEERS = Path(__file__).resolve().parent
PEER_VENV = REPO / ".venv-peers"
DATA = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"
RESULT = REPO / "bench" / "results" / "peers.json"
FIGURE = REPO / "docs" / "figures" / "peers.png"
MODEL = "pointr-terrain"
N_SCANS = 12
CLIENTS = 4
_CLK_TCK = os.sysconf("SC_CLK_TCK")
# issue 12's bar, on this 2-core CPU with the served default model
AIMS = {
    "cpu_ms_per_scan_max": 25.0,
    "throughput_vs_torchserve_min": 2.0,
    "p50_vs_torchserve_max": 0.6,
    "p50_ms_max": 35.0,
    "p99_ms_max": 60.0,
    "scans_per_s_min": 50.0,
    "loaded_p99_ms_max": 150.0,
}


def session_cpu_s(sid: int) -> float:
    """User + system CPU seconds of every live process in session `sid` (a server and its workers)."""
    total = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended while we looked
            continue
        if int(fields[3]) == sid:  # field 6 of stat(5): the session id
            total += int(fields[11]) + int(fields[12])
    return total / _CLK_TCK


def peer_env(model_dir: Path) -> dict[str, str]:
    return {
        **os.environ,
        "TERRAIN_PEER_MODEL_DIR": str(model_dir),
        "PYTHONPATH": f"{REPO}{os.pathsep}{PEERS}",
        "PATH": f"{PEER_VENV / 'bin'}{os.pathsep}{os.environ['PATH']}",  # TorchServe starts `python` workers
        "OMP_NUM_THREADS": "1",
    }


def wait_for_answer(url: str, body: bytes, proc: subprocess.Popen[bytes], log: Path, timeout_s: float = 180.0) -> None:
    """Until `url` answers a real scan with 200; RuntimeError with the log's tail if the server exits or times out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{url}: the server exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            r = httpx.post(url, content=body, headers={"Content-Type": "application/octet-stream"}, timeout=30)
            if r.status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"{url}: no answer within {timeout_s:g} s:\n{log.read_text()[-3000:]}")


class System:
    """One server under test: start() in its own session, url, sid, stop() by its own PID."""

    name = ""

    def __init__(self, model_dir: Path, work: Path, body: bytes) -> None:
        self.model_dir, self.work, self.body = model_dir, work, body
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""

    @property
    def sid(self) -> int:
        assert self.proc is not None
        return self.proc.pid  # start_new_session: the server leads its own session

    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)  # the session this run started, and only it
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.proc = None


class Ours(System):
    name = "this service"
    extra_env: dict[str, str] = {}

    def start(self) -> None:
        log = self.work / "service.log"
        # only the version the peers serve (the store's latest may be a fused one)
        svc = ServiceProcess(self.model_dir.parent.parent, log, timeout_s=180.0, new_session=True,
                             TERRAIN_LOG_LEVEL="warning", TERRAIN_VERSION_POLICY="specific",
                             TERRAIN_VERSIONS=f"[{self.model_dir.name}]", **self.extra_env)
        self.proc = svc.proc
        self.url = f"{svc.url}/v1/models/{MODEL}/versions/{self.model_dir.name}/predict"
        wait_for_answer(self.url, self.body, self.proc, log)


class OursProcesses(Ours):
    """The service with its preprocessing in worker processes (off the GIL), for an A/B with the default."""

    name = "this service, preprocessing in processes"
    extra_env = {"TERRAIN_PREPROCESS_PROCESSES": "true"}


class OursOneWorker(Ours):
    """The service with one inference worker and batch 4 (its defaults before 2026-12-15 12:30 UTC), for an A/B."""

    name = "this service, 1 inference worker x batch 4"
    extra_env = {"TERRAIN_INFERENCE_WORKERS": "1", "TERRAIN_MAX_BATCH_SIZE": "4"}


class TorchServe(System):
    name = "TorchServe"

    def start(self) -> None:
        home = self.work / "torchserve"
        shutil.rmtree(home, ignore_errors=True)
        (home / "store").mkdir(parents=True)
        subprocess.run([str(PEER_VENV / "bin" / "torch-model-archiver"), "--model-name", MODEL,
                        "--version", self.model_dir.name, "--handler", str(PEERS / "torchserve_handler.py"),
                        "--extra-files", str(PEERS / "peer_model.py"), "--export-path", str(home / "store")],
                       check=True, cwd=home)
        port, mgmt, metrics = free_port(), free_port(), free_port()
        models = {MODEL: {self.model_dir.name: {
            "marName": f"{MODEL}.mar", "minWorkers": 2, "maxWorkers": 2, "batchSize": 8, "maxBatchDelay": 5,
            "responseTimeout": 60, "defaultVersion": True}}}
        (home / "config.properties").write_text("\n".join([
            f"inference_address=http://127.0.0.1:{port}", f"management_address=http://127.0.0.1:{mgmt}",
            f"metrics_address=http://127.0.0.1:{metrics}", "disable_token_authorization=true",
            "install_py_dep_per_model=false", "number_of_netty_threads=2", "job_queue_size=100",
            "vmargs=-Xmx512m", f"load_models={MODEL}.mar", f"models={json.dumps(models)}", ""]))
        log = home / "torchserve.log"
        with log.open("wb") as f:
            self.proc = subprocess.Popen(
                [str(PEER_VENV / "bin" / "torchserve"), "--start", "--foreground", "--ncs", "--model-store", "store",
                 "--ts-config", "config.properties", "--disable-token-auth"],
                cwd=home, env=peer_env(self.model_dir), stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        self.url = f"http://127.0.0.1:{port}/predictions/{MODEL}"
        wait_for_answer(self.url, self.body, self.proc, log)


class LitServe(System):
    name = "LitServe"

    def start(self) -> None:
        log = self.work / "litserve.log"
        port = free_port()
        with log.open("wb") as f:
            self.proc = subprocess.Popen(
                [str(PEER_VENV / "bin" / "python"), str(PEERS / "litserve_app.py"), "--port", str(port)],
                cwd=REPO, env=peer_env(self.model_dir), stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        self.url = f"http://127.0.0.1:{port}/predict"
        wait_for_answer(self.url, self.body, self.proc, log)


SYSTEMS: dict[str, type[System]] = {"service": Ours, "service-processes": OursProcesses,
                                    "service-1worker": OursOneWorker, "torchserve": TorchServe, "litserve": LitServe}


def post(client: httpx.Client, url: str, body: bytes) -> tuple[float, int, bytes]:
    t0 = time.perf_counter()
    r = client.post(url, content=body, headers={"Content-Type": "application/octet-stream"})
    return time.perf_counter() - t0, r.status_code, r.content


def answers(url: str, bodies: list[bytes]) -> list[bytes]:
    with httpx.Client(timeout=60) as c:
        out = []
        for b in bodies:
            _, status, content = post(c, url, b)
            if status != 200:
                raise RuntimeError(f"{url}: answered {status}: {content[:300]!r}")
            out.append(content)
        return out


def compare(reference: list[bytes], got: list[bytes]) -> dict[str, Any]:
    """Rows of each answer against the service's: identical bytes, same row count, largest difference."""
    identical = sum(a == b for a, b in zip(reference, got, strict=True))
    same_rows, max_diff = 0, 0.0
    for a, b in zip(reference, got, strict=True):
        ra, rb = np.frombuffer(a, "<f4").reshape(-1, 4), np.frombuffer(b, "<f4").reshape(-1, 4)
        if ra.shape == rb.shape:
            same_rows += 1
            max_diff = max(max_diff, float(np.abs(ra - rb).max()) if ra.size else 0.0)
    return {"scans": len(reference), "bytes_identical": identical, "same_row_count": same_rows,
            "max_abs_diff": max_diff, "equal": identical == len(reference)}


def one_client(url: str, bodies: list[bytes], n: int, warmup: int) -> dict[str, Any]:
    lat = []
    with httpx.Client(timeout=60) as c:
        for i in range(warmup + n):
            dt, status, content = post(c, url, bodies[i % len(bodies)])
            if status != 200:
                raise RuntimeError(f"{url}: answered {status}: {content[:300]!r}")
            if i >= warmup:
                lat.append(1000.0 * dt)
    p = percentiles(lat)
    return {"n": n, "p50_ms": p["p50"], "p99_ms": p["p99"], "mean_ms": p["mean"]}


def closed_loop(url: str, bodies: list[bytes], clients: int, duration_s: float, sid: int) -> dict[str, Any]:
    """`clients` threads sending back to back for `duration_s`; the server session's CPU over the phase."""
    lat: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    start = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def client(k: int) -> None:
        with httpx.Client(timeout=60) as c:
            post(c, url, bodies[k % len(bodies)])  # the connection is open before the clock starts
            start.wait()
            i = k
            while time.perf_counter() < stop_at[0]:
                try:
                    dt, status, _ = post(c, url, bodies[i % len(bodies)])
                except httpx.HTTPError:
                    errors[k] += 1
                    continue
                if status == 200:
                    lat[k].append(1000.0 * dt)
                else:
                    errors[k] += 1
                i += clients

    threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    cpu0 = session_cpu_s(sid)
    t0 = time.perf_counter()
    stop_at[0] = t0 + duration_s
    start.wait()
    for t in threads:
        t.join()
    wall_s = time.perf_counter() - t0
    cpu_s = session_cpu_s(sid) - cpu0
    all_lat = [x for per in lat for x in per]
    p = percentiles(all_lat)
    return {"clients": clients, "wall_s": round(wall_s, 2), "ok": len(all_lat), "errors": sum(errors),
            "scans_per_s": round(len(all_lat) / wall_s, 2), "p50_ms": p["p50"], "p99_ms": p["p99"],
            "server_cpu_s": round(cpu_s, 2),
            "server_cpu_ms_per_scan": round(1000.0 * cpu_s / max(1, len(all_lat)), 1),
            "server_cores": round(cpu_s / wall_s, 2)}


def idle_cpu(sid: int, seconds: float = 3.0) -> float:
    """Cores the server burns with nothing to do (a polling worker would show here)."""
    c0 = session_cpu_s(sid)
    time.sleep(seconds)
    return round((session_cpu_s(sid) - c0) / seconds, 3)


def figure(summary: dict[str, dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary)
    panels = [("one_client_p50_ms", "1 client p50 (ms)"), ("one_client_p99_ms", "1 client p99 (ms)"),
              (f"{CLIENTS}_clients_scans_per_s", f"{CLIENTS} clients (scans/s)"),
              ("server_cpu_ms_per_scan", "server CPU per scan (ms)")]
    fig, axes = plt.subplots(1, len(panels), figsize=(13, 3.2))
    for ax, (key, title) in zip(axes, panels, strict=True):
        vals = [summary[n][key] for n in names]
        colors = ["#2ecc40", "#888888", "#bbbbbb", "#555555"][: len(names)]
        ax.bar([n.replace(", ", ",\n") for n in names], vals, color=colors)
        ax.set_title(title, fontsize=10)
        for i, v in enumerate(vals):
            ax.text(i, v, f"{v:.1f}", ha="center", va="bottom", fontsize=8)
        ax.tick_params(axis="x", labelsize=8)
    fig.suptitle("same model file, preprocessing and client; medians of interleaved rounds (bench/peers/run.py)",
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds (A B C per round)")
    p.add_argument("--duration-s", type=float, default=20.0, help="the 4-client phase of each round")
    p.add_argument("--sequential", type=int, default=60, help="requests of the 1-client phase")
    p.add_argument("--quick", action="store_true", help="1 round, 8 s, 20 requests: a smoke run")
    p.add_argument("--systems", default="service,torchserve,litserve",
                   help=f"comma-separated, in round order, the service first: {', '.join(SYSTEMS)}")
    p.add_argument("--version", type=int, default=None,
                   help="the version folder served (default: the newest without a fusion, see above)")
    p.add_argument("--out", type=Path, default=RESULT)
    p.add_argument("--figure", type=Path, default=FIGURE)
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.duration_s, args.sequential = 1, 8.0, 20
    if not (PEER_VENV / "bin" / "torchserve").exists():
        raise SystemExit(f"{PEER_VENV} has no torchserve: run `bash bench/peers/setup.sh` first")
    store = REPO / "model_store"
    model_dir = store / MODEL / str(args.version if args.version is not None else newest_unfused(store / MODEL))
    if json.loads((model_dir / "manifest.json").read_text()).get("fusion"):
        raise SystemExit(f"{model_dir} is a fused version: the peer handlers serve the network alone")
    paths = sorted(DATA.glob("*/velodyne/*.bin"), key=lambda q: (q.stem, q.parent.parent.name))[:N_SCANS]
    bodies = [q.read_bytes() for q in paths]
    work = Path(tempfile.mkdtemp(prefix="peers-"))
    kinds: list[type[System]] = [SYSTEMS[k] for k in args.systems.split(",")]
    if kinds[0] is not Ours:
        raise SystemExit("--systems: the service (its answers are the reference) comes first")
    rounds: list[dict[str, Any]] = []
    reference: list[bytes] | None = None  # the service's answers to `bodies`
    try:
        for r in range(args.rounds):
            for kind in kinds:
                system = kind(model_dir, work, bodies[0])
                t0 = time.perf_counter()
                try:
                    system.start()
                except BaseException:
                    system.stop()  # a server that never answered is not left running
                    raise
                row: dict[str, Any] = {"round": r, "system": system.name, "start_s": round(time.perf_counter() - t0, 1)}
                try:
                    got = answers(system.url, bodies)
                    if kind is Ours:  # first in every round: the service's answers are the reference
                        reference = got
                    assert reference is not None
                    row["answers"] = compare(reference, got)
                    row["idle_cores"] = idle_cpu(system.sid)
                    row["one_client"] = one_client(system.url, bodies, args.sequential, warmup=5)
                    row["loaded"] = closed_loop(system.url, bodies, CLIENTS, args.duration_s, system.sid)
                finally:
                    system.stop()
                rounds.append(row)
                print(json.dumps(row), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    summary: dict[str, dict[str, float]] = {}
    for kind in kinds:
        rows = [x for x in rounds if x["system"] == kind.name]
        summary[kind.name] = {
            "one_client_p50_ms": median(x["one_client"]["p50_ms"] for x in rows),
            "one_client_p99_ms": median(x["one_client"]["p99_ms"] for x in rows),
            f"{CLIENTS}_clients_scans_per_s": median(x["loaded"]["scans_per_s"] for x in rows),
            f"{CLIENTS}_clients_p99_ms": median(x["loaded"]["p99_ms"] for x in rows),
            "server_cpu_ms_per_scan": median(x["loaded"]["server_cpu_ms_per_scan"] for x in rows),
            "errors": sum(x["loaded"]["errors"] for x in rows),
            "answers_equal_service": all(x["answers"]["equal"] for x in rows),
        }
    ours = summary[Ours.name]
    rate = f"{CLIENTS}_clients_scans_per_s"
    ratios = {}  # the service over each other system, in this run
    for other in [k for k in kinds if k is not Ours]:
        key = other.name.lower().replace(", ", "_").replace(" ", "_")
        ratios[f"throughput_vs_{key}"] = round(ours[rate] / summary[other.name][rate], 3)
        ratios[f"p50_vs_{key}"] = round(ours["one_client_p50_ms"] / summary[other.name]["one_client_p50_ms"], 3)
    met = {
        "cpu_ms_per_scan": ours["server_cpu_ms_per_scan"] <= AIMS["cpu_ms_per_scan_max"],
        "p50_ms": ours["one_client_p50_ms"] <= AIMS["p50_ms_max"],
        "p99_ms": ours["one_client_p99_ms"] <= AIMS["p99_ms_max"],
        "scans_per_s": ours[rate] >= AIMS["scans_per_s_min"],
        "loaded_p99_ms": ours[f"{CLIENTS}_clients_p99_ms"] <= AIMS["loaded_p99_ms_max"],
    }
    if "throughput_vs_torchserve" in ratios:
        met["throughput_vs_torchserve"] = ratios["throughput_vs_torchserve"] >= AIMS["throughput_vs_torchserve_min"]
        met["p50_vs_torchserve"] = ratios["p50_vs_torchserve"] <= AIMS["p50_vs_torchserve_max"]
    versions = subprocess.run([str(PEER_VENV / "bin" / "python"), "-c",
                               "import importlib.metadata as m; print({p: m.version(p) for p in "
                               "('torchserve', 'litserve', 'torch', 'fastapi', 'uvicorn')})"],
                              capture_output=True, text=True, check=True).stdout.strip()
    result = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "model": f"{MODEL}/{model_dir.name}",
        "settings": {"rounds": args.rounds, "duration_s": args.duration_s, "sequential": args.sequential,
                     "clients": CLIENTS, "scans": [str(q.relative_to(DATA)) for q in paths],
                     "peer_versions": versions,
                     "torchserve": "2 workers x 1 torch thread, batchSize 8, maxBatchDelay 5 ms",
                     "litserve": "2 workers x 1 torch thread, max_batch_size 8, batch_timeout 5 ms",
                     "service": "python -m service, shipped defaults",
                     "service-processes": "the same with TERRAIN_PREPROCESS_PROCESSES=true",
                     "service-1worker": "the same with TERRAIN_INFERENCE_WORKERS=1 TERRAIN_MAX_BATCH_SIZE=4"},
        "systems": [k.name for k in kinds], "rounds": rounds, "summary": summary, "ratios": ratios, "aims": AIMS,
        "met": met,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    figure(summary, args.figure)
    print(json.dumps({"summary": summary, "ratios": ratios, "met": met}, indent=1))
    print(f"wrote {args.out} and {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
