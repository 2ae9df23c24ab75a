"""Reliability soak: the service under stalled uploads, half-open connections, 3x overload and SIGTERM.

Against `python -m service` in a subprocess with the shipped default model, on a real 124k-point
SemanticKITTI scan. Attackers connect from 127.0.0.2, the good client from 127.0.0.1 (both are loopback).

1. `stalled`:  p99 of a good client alone, then with 200 uploads that send headers and 1 kB of an
   80 kB body and stall (reconnecting a second after they are cut off), for at least 15 s: past the
   server's cut-off, so the good client meets the wave of cut-offs and reconnections. Errors of the
   good client. The attackers run in a process of their own and wait on a selector: on one machine,
   an attacker polling in the good client's interpreter would slow the client, not the server.
2. `halfopen`: the same with 3,000 connections that send half a request line and stall.
3. `overload`: closed-loop capacity (`--capacity-clients`, default 8, back to back), then an open-loop
   load generator (the project's `terrain-loadtest open`, another process) at 3x that rate for
   `--overload-s` seconds. Both use `--loadgen-transport` (default http-raw: on 2 shared cores the
   generator's CPU is the server's loss).
   Goodput (answered with 200 per second) against capacity, accepted p99, errors by type
   (connections closed without an answer are `RemoteProtocolError` / `ReadError`), server RSS at rest
   and at peak, and how long after the end a lone request is back to its unloaded latency.
4. `robots`:   300 robots streaming over Zenoh for `--robots-s` seconds (each a 20k-point scan at 2 Hz:
   loopback and one publisher process cannot carry 300 x 10 Hz x 2 MB). Server RSS at rest and at
   peak, scans answered and dropped by reason, and whether latest-only held: every robot's answers
   come in increasing `seq` order and none is older than one the robot already got.
5. `sigterm`:  `--sigterm-runs` runs of SIGTERM during 4-client keep-alive load; requests the server
   received and never answered (the client saw the connection close without a response).

CPU-heavy: run it alone (the project serialises such jobs with `flock /tmp/work/cpu.lock ...`).
Writes `bench/results/soak.json`.

    .venv/bin/python bench/soak.py                  # ~4 minutes
    .venv/bin/python bench/soak.py --quick          # ~1.5 minutes: shorter phases, 5 SIGTERM runs
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import resource
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from terrain_client.loadtest import percentiles

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the one launcher of `python -m service`, shared with the tests
from service_proc import ServiceProcess  # noqa: E402

DEFAULT_SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"
SCANS_DIR = DEFAULT_SCAN.parent
PREDICT = "/v1/models/pointr-terrain/predict"
ATTACKER = "127.0.0.2"
HEADERS = {"Content-Type": "application/octet-stream"}
AIMS = {
    "stalled_p99_ratio": 2.0,
    "halfopen_p99_ratio": 2.0,
    "overload_goodput_share": 0.90,
    "overload_accepted_p99_ms": 1000.0,
    "overload_rss_ratio": 1.2,
    "recovery_s": 2.0,
}


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (/proc/PID/stat fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children_cpu_s() -> float:
    """CPU seconds of this process's waited-for children (the load generator subprocesses)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


class RssSampler:
    """Peak RSS of a process, sampled every 50 ms in a thread."""

    def __init__(self, pid: int) -> None:
        self.pid, self.peak_mb, self._stop = pid, 0.0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak_mb = max(self.peak_mb, rss_mb(self.pid))
            self._stop.wait(0.05)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def good_client(url: str, body: bytes, n: int, min_s: float = 0.0) -> dict[str, Any]:
    """At least `n` sequential predictions on one kept-alive connection, and for at least `min_s` seconds:
    latency percentiles and errors."""
    lat_ms, errors = [], 0
    end = time.monotonic() + min_s
    with httpx.Client(base_url=url, timeout=30) as c:
        while len(lat_ms) + errors < n or time.monotonic() < end:
            t0 = time.perf_counter()
            try:
                ok = c.post(PREDICT, content=body, headers=HEADERS).status_code == 200
            except httpx.HTTPError:
                ok = False
            if ok:
                lat_ms.append(1000 * (time.perf_counter() - t0))
            else:
                errors += 1
    return {"n": len(lat_ms) + errors, "errors": errors, **{k: percentiles(lat_ms)[k] for k in ("p50", "p99", "max")}}


def _attack(addr: tuple[str, int], n: int, prefix: bytes, reconnect_s: float, stop: Any, counts: Any) -> None:
    """The attackers' process: `n` connections that send `prefix` and stall, watched with one selector (idle
    sockets cost nothing); one the server cuts off (408) or refuses (503) is reopened `reconnect_s` later."""
    sel = selectors.DefaultSelector()
    reopen_at: list[float] = []
    cut_off = refused = 0

    def open_one() -> None:
        try:
            s = socket.create_connection(addr, timeout=30, source_address=(ATTACKER, 0))
            s.sendall(prefix)
        except OSError:
            reopen_at.append(time.monotonic() + reconnect_s)
            return
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)

    for _ in range(n):
        open_one()
    while not stop.is_set():
        for key, _ in sel.select(timeout=0.05):
            sock = key.fileobj
            assert isinstance(sock, socket.socket)
            try:
                data = sock.recv(4096)
            except OSError:
                data = b""
            cut_off += 1
            refused += b" 503 " in data[:16]
            sel.unregister(sock)
            sock.close()
            reopen_at.append(time.monotonic() + reconnect_s)
        now = time.monotonic()
        due = [t for t in reopen_at if t <= now]
        reopen_at[:] = [t for t in reopen_at if t > now]
        for _ in due:
            open_one()
    for key in list(sel.get_map().values()):
        key.fileobj.close()  # type: ignore[union-attr]
    counts.put((cut_off, refused))


class Attackers:
    """`n` stalling connections from ATTACKER in a process of their own (`_attack`): an attacker is another
    machine, so it must not share the good client's interpreter (its GIL) or poll in a busy loop."""

    def __init__(self, url: str, n: int, prefix: bytes, reconnect_s: float = 1.0) -> None:
        host, port = url.removeprefix("http://").split(":")
        ctx = multiprocessing.get_context("spawn")
        self._stop, self._counts = ctx.Event(), ctx.Queue()
        self._proc = ctx.Process(target=_attack, args=((host, int(port)), n, prefix, reconnect_s, self._stop,
                                                       self._counts), daemon=True)
        self.cut_off = self.refused = 0

    def __enter__(self) -> Attackers:
        self._proc.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.cut_off, self.refused = self._counts.get(timeout=60)
        self._proc.join(timeout=30)


def stall_phase(url: str, body: bytes, n_requests: int, n_attackers: int, prefix: bytes, settle_s: float,
                span_s: float) -> dict:
    """The good client alone, then beside the attackers for at least `span_s`: longer than the server's cut-off
    (header or upload timeout) plus a reconnect, so its requests meet the wave of cut-offs and reconnections.
    Alone it runs as long, so that both p99s come from samples of about the same size."""
    alone = good_client(url, body, n_requests, min_s=span_s)
    with Attackers(url, n_attackers, prefix) as att:
        time.sleep(settle_s)  # let every attacker connect: the load is what this phase measures
        loaded = good_client(url, body, n_requests, min_s=span_s)
    return {"attackers": n_attackers, "alone": alone, "attacked": loaded,
            "p99_ratio": round(loaded["p99"] / alone["p99"], 3) if alone["p99"] and loaded["p99"] else None,
            "attacker_connections_cut_off": att.cut_off, "attacker_refused_503": att.refused}


def loadtest(args: list[str], out: Path, server_pid: int) -> dict[str, Any]:
    """One `terrain-loadtest` run in another process; its report gains the CPU seconds the server and
    the load generator used during it and the wall time (on 2 cores, the generator's CPU is the server's
    loss: goodput per server CPU second tells shedding cost from a starved server)."""
    t0, server0, gen0 = time.monotonic(), cpu_s(server_pid), children_cpu_s()
    cmd = [sys.executable, "-m", "terrain_client.loadtest.cli", *args, "--scans", str(SCANS_DIR), "--limit", "4",
           "--json", str(out), "--no-progress"]
    subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    report = json.loads(out.read_text())
    run = report["runs"][0] if "runs" in report else report
    wall = time.monotonic() - t0
    server, gen = cpu_s(server_pid) - server0, children_cpu_s() - gen0
    run["cpu"] = {
        "wall_s": round(wall, 2), "server_cpu_s": round(server, 2), "loadgen_cpu_s": round(gen, 2),
        "server_cores": round(server / wall, 3), "loadgen_cores": round(gen / wall, 3),
        "server_cpu_ms_per_ok": round(1000 * server / max(int(run["ok"]), 1), 1),
    }
    return run


def overload_phase(svc: ServiceProcess, body: bytes, capacity_s: float, overload_s: float, tmp: Path,
                   transport: str = "http-raw", capacity_clients: int = 8) -> dict:
    via = ["--transport", transport, "--url", svc.url]
    closed = loadtest(["closed", *via, "--concurrency", str(capacity_clients), "--duration", str(capacity_s)],
                      tmp / "closed.json", svc.proc.pid)
    capacity = float(closed["achieved_rps"])
    alone = good_client(svc.url, body, 20)
    rest_mb = rss_mb(svc.proc.pid)
    rate = round(3 * capacity, 1)
    with RssSampler(svc.proc.pid) as rss:
        opened = loadtest(["open", *via, "--rate", str(rate), "--duration", str(overload_s),
                           "--max-inflight", "512", "--timeout", "30"], tmp / "open.json", svc.proc.pid)
    t_end = time.monotonic()
    recovery_s = None
    with httpx.Client(base_url=svc.url, timeout=30) as c:
        while time.monotonic() - t_end < 10:
            t0 = time.perf_counter()
            r = c.post(PREDICT, content=body, headers=HEADERS)
            if r.status_code == 200 and 1000 * (time.perf_counter() - t0) <= 1.5 * float(alone["p99"]):
                recovery_s = round(time.monotonic() - t_end, 3)
                break
    return {
        "loadgen_transport": transport, "capacity_clients": capacity_clients,
        "capacity_scans_per_s": capacity, "closed_loop": {k: closed[k] for k in ("ok", "latency_ms", "errors")},
        "offered_rate": rate, "goodput_scans_per_s": opened["achieved_rps"],
        "goodput_share": round(float(opened["achieved_rps"]) / capacity, 3),
        "accepted_latency_ms": opened["latency_ms"], "accepted_server_ms": opened.get("server_timing_ms"),
        "requests": opened["requests"], "ok": opened["ok"], "errors": opened["errors"],
        "error_statuses": opened["error_statuses"], "error_examples": opened.get("error_examples", {}),
        "rss_rest_mb": round(rest_mb, 1), "rss_peak_mb": round(rss.peak_mb, 1),
        "rss_ratio": round(rss.peak_mb / rest_mb, 3), "recovery_s": recovery_s,
        "cpu_closed_loop": closed["cpu"], "cpu_overload": opened["cpu"],
        # answers per second of server CPU under overload against at capacity: < 1 is what shedding costs
        "goodput_per_server_cpu_ratio": round(
            closed["cpu"]["server_cpu_ms_per_ok"] / max(opened["cpu"]["server_cpu_ms_per_ok"], 1e-9), 3
        ),
    }


UNANSWERED = (httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)


def robots_phase(svc: ServiceProcess, scan: np.ndarray, n_robots: int, hz: float, duration_s: float) -> dict:
    import zenoh

    small = np.ascontiguousarray(scan[:: max(1, scan.shape[0] // 20_000)][:20_000]).tobytes()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([svc.zenoh_endpoint]))
    got: dict[str, list[int]] = {}
    lock = threading.Lock()

    def on_answer(sample: zenoh.Sample) -> None:
        robot = str(sample.key_expr).split("/")[1]
        att = json.loads(sample.attachment.to_bytes()) if sample.attachment is not None else {}
        with lock:
            got.setdefault(robot, []).append(int(att.get("seq", -1)))

    rest_mb = rss_mb(svc.proc.pid)
    session = zenoh.open(conf)
    try:
        sub = session.declare_subscriber("robot/*/terrain/predicted", on_answer)
        pubs = [session.declare_publisher(f"robot/r{i:03d}/lidar/points") for i in range(n_robots)]
        t0 = time.monotonic()
        seq = 0
        with RssSampler(svc.proc.pid) as rss:
            while time.monotonic() - t0 < duration_s:
                tick = time.monotonic()
                for pub in pubs:
                    pub.put(small, attachment=json.dumps({"seq": seq, "fields": "xyzi"}).encode())
                seq += 1
                time.sleep(max(0.0, 1.0 / hz - (time.monotonic() - tick)))
            time.sleep(3.0)  # the last answers in flight
        sub.undeclare()
    finally:
        session.close()
    in_order = all(all(a < b for a, b in zip(seqs, seqs[1:], strict=False)) for seqs in got.values())
    drops = {}
    for line in httpx.get(svc.url + "/metrics", timeout=10).text.splitlines():
        if line.startswith("terrain_stream_frames_dropped_total{"):
            reason = line.split('reason="')[1].split('"')[0]
            drops[reason] = float(line.rsplit(" ", 1)[1])
    return {"robots": n_robots, "hz": hz, "duration_s": duration_s, "scan_points": 20_000,
            "scans_sent": seq * n_robots, "answers": sum(len(v) for v in got.values()),
            "robots_answered": len(got), "dropped": drops, "latest_only_in_order": in_order,
            "rss_rest_mb": round(rest_mb, 1), "rss_peak_mb": round(rss.peak_mb, 1)}


def sigterm_run(store: Path, log: Path, body: bytes, env: dict[str, str]) -> dict[str, int]:
    svc = ServiceProcess(store, log, timeout_s=180, **env)
    counts = {"ok": 0, "unanswered": 0, "refused": 0, "other": 0}
    lock, started = threading.Lock(), threading.Event()

    def client() -> None:
        with httpx.Client(base_url=svc.url, timeout=60) as c:
            while True:
                try:
                    key = "ok" if c.post(PREDICT, content=body, headers=HEADERS).status_code == 200 else "other"
                except httpx.ConnectError:
                    key = "refused"
                except UNANSWERED:
                    key = "unanswered"
                with lock:
                    counts[key] += 1
                    if counts["ok"] >= 8:
                        started.set()
                if key in ("refused", "unanswered"):
                    return

    threads = [threading.Thread(target=client) for _ in range(4)]
    try:
        for t in threads:
            t.start()
        started.wait(120)
        svc.proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(120)
    finally:
        svc.stop()
    return counts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", default=str(REPO / "model_store"))
    p.add_argument("--scan", default=str(DEFAULT_SCAN))
    p.add_argument("--quick", action="store_true")
    p.add_argument("--phases", default="stalled,halfopen,overload,robots,sigterm")
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "soak.json"))
    p.add_argument("--service-env", action="append", default=[], metavar="KEY=VALUE",
                   help="more environment for the service (an A/B of a setting); recorded in the JSON")
    p.add_argument("--capacity-clients", type=int, default=8,
                   help="closed-loop clients that measure the capacity the overload is 3x of (8: enough to keep "
                        "both inference workers busy; 4 leaves the second one mostly idle)")
    p.add_argument("--loadgen-transport", choices=("http-raw", "http"), default="http-raw",
                   help="the overload phase's generator: http-raw (plain asyncio HTTP/1.1, a fifth of the CPU per "
                        "request, so it takes less from the server it shares the cores with) or http (httpx)")
    args = p.parse_args()
    quick = args.quick
    n_good = 40 if quick else 100
    span_s = 15.0  # > TERRAIN_HEADER_TIMEOUT_S (10 s) + the attackers' 1 s reconnect
    overload_s = 20.0 if quick else 60.0
    sigterm_runs = 5 if quick else 20
    robots_s = 15.0 if quick else 60.0
    body = np.fromfile(args.scan, dtype="<f4").tobytes()
    phases = args.phases.split(",")
    extra_env = dict(kv.split("=", 1) for kv in args.service_env)
    env = {"TERRAIN_ZENOH_ENABLED": "false", **extra_env}
    results: dict[str, Any] = {
        "service_env": extra_env,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "scan": str(Path(args.scan).relative_to(REPO.parent)) if REPO.parent in Path(args.scan).parents else args.scan,
        "quick": quick, "aims": AIMS, "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if {"stalled", "halfopen", "overload", "robots"} & set(phases):
            svc = ServiceProcess(Path(args.store), tmp / "service.log", timeout_s=180,
                                 **({**env, "TERRAIN_ZENOH_ENABLED": "true"} if "robots" in phases else env))
            try:
                good_client(svc.url, body, 10)  # warm
                if "stalled" in phases:
                    head = (f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                            "Content-Length: 80000\r\n\r\n").encode() + b"\0" * 1000
                    results["stalled"] = stall_phase(svc.url, body, n_good, 200, head, settle_s=2.0, span_s=span_s)
                    print("stalled:", json.dumps(results["stalled"]), flush=True)
                if "halfopen" in phases:
                    results["halfopen"] = stall_phase(svc.url, body, n_good, 3000, b"POST /v1/mod", settle_s=4.0,
                                                      span_s=span_s)
                    print("halfopen:", json.dumps(results["halfopen"]), flush=True)
                if "overload" in phases:
                    results["overload"] = overload_phase(svc, body, 10.0 if quick else 20.0, overload_s, tmp,
                                                         args.loadgen_transport, args.capacity_clients)
                    print("overload:", json.dumps(results["overload"]), flush=True)
                if "robots" in phases:
                    scan = np.fromfile(args.scan, dtype="<f4").reshape(-1, 4)
                    results["robots"] = robots_phase(svc, scan, 300, 2.0, robots_s)
                    print("robots:", json.dumps(results["robots"]), flush=True)
            finally:
                svc.stop()
        if "sigterm" in phases:
            runs = [sigterm_run(Path(args.store), tmp / f"sigterm{i}.log", body, env) for i in range(sigterm_runs)]
            results["sigterm"] = {"runs": len(runs), "unanswered": sum(r["unanswered"] for r in runs),
                                  "answered": sum(r["ok"] for r in runs), "other": sum(r["other"] for r in runs)}
            print("sigterm:", json.dumps(results["sigterm"]), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    previous = json.loads(out.read_text()) if out.is_file() else {}
    out.write_text(json.dumps({**previous, **results}, indent=1) + "\n")  # a --phases run keeps the others
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
