"""Operator page benchmark: does an open /ui page slow the inference path?

`python -m service` (the repository's model store, an API key set) serves two robots that publish
real SemanticKITTI scans at 10 Hz over Zenoh. The service's own per-scan inference time comes back
with every prediction (the stream attachment's `timing_ms`, the same split as HTTP's Server-Timing).
Rounds alternate: no page, then the /ui page open in headless Chromium (the system's package, driven
by Playwright), and so on, so drift of a shared machine falls on both sides alike. Per round: the
p50 of inference (and total) over the scans answered in it, and the answers per second; with the
page, the frames per second each robot's card received. The verdict compares the medians over rounds:
inference p50 with the page open must be within 10 % of without it.

A third kind of round reads the page's event stream (`/ui/events`) from a plain HTTP client instead
of a browser: what the service itself pays for an open page. In deployment the browser runs on the
operator's machine; here Chromium renders on the service's two cores, and the page rounds charge
its CPU to the service too.

A last phase checks that the page keeps up with four robots at 10 Hz: a second service with the tests'
tiny TorchScript model (it answers every scan, so 40 results a second reach the hub), the page open,
its frames per second per robot against the answers per second; then the same event stream read
without a browser (what the service delivers).
A screenshot of the page with the two robots goes to docs/figures/operator_view.png.

    .venv/bin/python bench/bench_ui.py              # ~4 minutes
    .venv/bin/python bench/bench_ui.py --quick      # ~1 minute
Run it under `flock /tmp/work/cpu.lock` on a shared machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the service launcher and the robots/browser helpers the tests use
from operator_ui import RobotFleet, launch_chromium, load_scans, open_operator_page, robot_cards  # noqa: E402
from service_proc import ServiceProcess  # noqa: E402

sys.path.insert(0, str(REPO / "tests" / "service"))
from svc_testlib import write_version  # noqa: E402  (the tests' tiny model)

KEY = "bench-ui-operator-key"
AIM_RATIO = 1.10  # inference p50 with the page open / without


class Answers:
    """Every prediction the robots get back: (arrival time, robot, timing_ms)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: list[tuple[float, str, dict[str, float]]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        att = json.loads(sample.attachment.to_bytes()) if sample.attachment is not None else {}
        robot = str(sample.key_expr).split("/")[1]
        with self.lock:
            self.rows.append((time.monotonic(), robot, att.get("timing_ms", {})))

    def between(self, t0: float, t1: float) -> list[tuple[float, str, dict[str, float]]]:
        with self.lock:
            return [r for r in self.rows if t0 <= r[0] < t1]


def session_for(svc: ServiceProcess) -> zenoh.Session:
    conf = {
        "mode": "peer",
        "connect": {"endpoints": [svc.zenoh_endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def round_stats(rows: list[tuple[float, str, dict[str, float]]], duration_s: float) -> dict[str, Any]:
    inf = [t["inference"] for _, _, t in rows if "inference" in t]
    tot = [t["total"] for _, _, t in rows if "total" in t]
    robots = sorted({r for _, r, _ in rows})
    return {
        "answers": len(rows),
        "inference_p50_ms": float(np.percentile(inf, 50)) if inf else float("nan"),
        "total_p50_ms": float(np.percentile(tot, 50)) if tot else float("nan"),
        "answers_per_s_per_robot": {r: sum(1 for _, x, _ in rows if x == r) / duration_s for r in robots},
    }


class EventsReader:
    """The page's event stream read by a plain HTTP client in a thread: frames counted, nothing drawn."""

    def __init__(self, url: str) -> None:
        self.url, self.frames, self._stop = url, 0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        import httpx

        with (
            httpx.Client(timeout=httpx.Timeout(5.0, read=None)) as c,
            c.stream("GET", f"{self.url}/ui/events", params={"key": KEY}) as r,
        ):
            for line in r.iter_lines():
                if line == "event: frame":
                    self.frames += 1
                if self._stop.is_set():
                    return

    def __enter__(self) -> EventsReader:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()  # the stream ends at its next line (frames or the keep-alive every few seconds)
        self._thread.join(timeout=30)


def run_round(
    answers: Answers, page: Any, warmup_s: float, duration_s: float, events: EventsReader | None = None
) -> dict[str, Any]:
    time.sleep(warmup_s)  # the page connects, the caches settle
    before = robot_cards(page) if page is not None else {}
    frames0 = events.frames if events is not None else 0
    t0 = time.monotonic()
    time.sleep(duration_s)
    t1 = time.monotonic()
    stats = round_stats(answers.between(t0, t1), t1 - t0)
    if events is not None:
        stats["events_frames_per_s"] = (events.frames - frames0) / (t1 - t0)
    if page is not None:
        after = robot_cards(page)
        stats["page_frames_per_s_per_robot"] = {
            s.split("/")[1]: (after[s]["frames"] - before.get(s, {"frames": 0})["frames"]) / (t1 - t0) for s in after
        }
        stats["page_shows"] = {s.split("/")[1]: after[s]["shown"] for s in after}
    return stats


@contextlib.contextmanager
def streaming(store: Path, log_path: Path, robot_ids: list[str], scans: list[bytes]) -> Iterator[tuple[Any, Answers]]:
    """`python -m service` on `store` with `robot_ids` publishing at 10 Hz; every answer collected."""
    svc = ServiceProcess(store, log_path, timeout_s=180, TERRAIN_API_KEY=KEY, TERRAIN_LOG_LEVEL="warning")
    try:
        session = session_for(svc)
        answers = Answers()
        sub = session.declare_subscriber("robot/*/terrain/predicted", answers)
        fleet = RobotFleet(session, robot_ids, scans, rate_hz=10.0).start()
        try:
            yield svc, answers
        finally:
            fleet.stop()
            sub.undeclare()
            session.close()
    finally:
        svc.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", type=Path, default=REPO / "model_store")
    p.add_argument(
        "--rounds", type=int, default=12, help="rounds in all, cycling without the page / with it / its events only"
    )
    p.add_argument("--duration", type=float, default=10.0, help="seconds measured per round")
    p.add_argument("--warmup", type=float, default=3.0, help="seconds before each round's measurement")
    p.add_argument("--quick", action="store_true", help="4 rounds of 6 s")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "ui.json")
    p.add_argument("--screenshot", type=Path, default=REPO / "docs" / "figures" / "operator_view.png")
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.duration = 6, 6.0
    from playwright.sync_api import sync_playwright

    scans = load_scans()
    results: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "settings": {
            "robots": 2,
            "rate_hz": 10.0,
            "rounds": args.rounds,
            "duration_s": args.duration,
            "warmup_s": args.warmup,
            "store": str(args.store),
        },
        "load_average_start": os.getloadavg(),
    }
    rounds: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        browser = launch_chromium(pw)  # launched once: the rounds differ only by the open page
        try:
            with streaming(args.store, Path(tmp) / "service.log", ["r1", "r2"], scans) as (svc, answers):
                for i in range(args.rounds):
                    kind = ("off", "page", "events")[i % 3]
                    with_page = kind == "page"
                    page = open_operator_page(browser, svc.url, KEY) if with_page else None
                    with EventsReader(svc.url) if kind == "events" else contextlib.nullcontext() as events:
                        measured = run_round(answers, page, args.warmup, args.duration, events)
                    stats = {"round": i, "kind": kind, "page_open": with_page, **measured}
                    if page is not None:
                        if i >= args.rounds - 2:
                            args.screenshot.parent.mkdir(parents=True, exist_ok=True)
                            page.screenshot(path=str(args.screenshot))
                        page.close()
                    rounds.append(stats)
                    print(
                        f"round {i} {kind:6s}: inference p50 "
                        f"{stats['inference_p50_ms']:.1f} ms, total p50 {stats['total_p50_ms']:.1f} ms, "
                        f"answers/s {stats['answers_per_s_per_robot']}"
                        + (f", page frames/s {stats['page_frames_per_s_per_robot']}" if with_page else ""),
                        flush=True,
                    )
            # does the page keep up with four robots at 10 Hz? A model fast enough to answer them all
            write_version(Path(tmp) / "tiny_store", 1)
            robots = ["r1", "r2", "r3", "r4"]
            with streaming(Path(tmp) / "tiny_store", Path(tmp) / "tiny.log", robots, scans) as (svc, answers):
                page = open_operator_page(browser, svc.url, KEY, viewport=(1440, 600))
                four = {
                    "model": "the tests' tiny TorchScript model",
                    **run_round(answers, page, args.warmup, args.duration),
                }
                page.close()
                # the same stream read without a browser: does the service deliver every robot's frames?
                with EventsReader(svc.url) as events:
                    four["events_only"] = run_round(answers, None, args.warmup, args.duration, events)
        finally:
            browser.close()
    off = [r for r in rounds if r["kind"] == "off"]
    on = [r for r in rounds if r["kind"] == "page"]
    ev = [r for r in rounds if r["kind"] == "events"]
    med = {k: float(np.median([r["inference_p50_ms"] for r in rs])) for k, rs in (("off", off), ("on", on), ("ev", ev))}
    ratio = med["on"] / med["off"]
    pair_ratios = [b["inference_p50_ms"] / a["inference_p50_ms"] for a, b in zip(off, on, strict=False)]
    results["rounds"] = rounds
    results["four_robots_page_open"] = four
    results["load_average_end"] = os.getloadavg()
    results["summary"] = {
        "inference_p50_ms_page_off": round(med["off"], 2),
        "inference_p50_ms_page_on": round(med["on"], 2),
        "total_p50_ms_page_off": round(float(np.median([r["total_p50_ms"] for r in off])), 2),
        "total_p50_ms_page_on": round(float(np.median([r["total_p50_ms"] for r in on])), 2),
        "ratio_on_over_off": round(ratio, 3),
        # the service's own cost of an open page: its event stream read elsewhere, nothing rendered here
        "inference_p50_ms_events_only": round(med["ev"], 2),
        "ratio_events_only_over_off": round(med["ev"] / med["off"], 3),
        "events_frames_per_s": [round(r["events_frames_per_s"], 2) for r in ev],
        "pair_ratios": [round(r, 3) for r in pair_ratios],  # each page-on round over the page-off round before it
        "median_pair_ratio": round(float(np.median(pair_ratios)), 3),
        "page_off_round_p50s_ms": [round(r["inference_p50_ms"], 1) for r in off],
        "aim_ratio_at_most": AIM_RATIO,
        "within_aim": ratio <= AIM_RATIO,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(
        f"four robots (tiny model), page open: answers/s {four['answers_per_s_per_robot']}, "
        f"page frames/s {four['page_frames_per_s_per_robot']}; events read without a browser: "
        f"{four['events_only']['events_frames_per_s']:.1f} frames/s for "
        f"{sum(four['events_only']['answers_per_s_per_robot'].values()):.1f} answers/s"
    )
    print(f"summary: {json.dumps(results['summary'])}\nwrote {args.out} and {args.screenshot}")
    return 0 if ratio <= AIM_RATIO else 1


if __name__ == "__main__":
    sys.exit(main())
