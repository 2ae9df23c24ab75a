"""A robot's side of the Zenoh stream: publish a folder of KITTI scans at 10 Hz, print each answer.

    python examples/robot_stream.py --scans ../shared/data/semantic-kitti-mini/sequences/00/velodyne \
        --connect tcp/127.0.0.1:7447 --robot-id r1 --rate 10

Scans go to `robot/<id>/lidar/points` with `{"seq", "stamp"}` attached; the service publishes the
prediction on `robot/<id>/terrain/predicted` with `seq`/`stamp` echoed, so the latency printed per
frame is (arrival here - stamp sent). The service keeps only the newest waiting scan per robot: when
the model is slower than the robot, some frames get no answer ("dropped" in the summary).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
from terrain_client import StreamResult, TerrainError, ZenohStream, load_points


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scans", required=True, help="folder of .bin scans")
    p.add_argument("--connect", action="append", default=None, help="Zenoh endpoint, default tcp/127.0.0.1:7447")
    p.add_argument("--robot-id", default="r1")
    p.add_argument("--rate", type=float, default=10.0, help="scans per second (default 10, the HDL-64's rate)")
    p.add_argument("--frames", type=int, default=None, help="frames to send (default: every scan once; max 10000)")
    p.add_argument("--output", choices=("predicted", "extended"), default="predicted")
    p.add_argument("--grace", type=float, default=3.0, help="seconds to wait for answers after the last scan")
    p.add_argument("--json", default=None, help="write per-frame latencies here")
    args = p.parse_args(argv)

    files = sorted(Path(args.scans).glob("*.bin"))
    if not files:
        print(f"no .bin scans in {args.scans}", file=sys.stderr)
        return 2
    scans = [load_points(f) for f in files]  # read up front: the loop below should only publish
    n_frames = min(args.frames if args.frames is not None else len(scans), 10_000)

    sent_at: dict[int, float] = {}
    answers: dict[int, dict] = {}
    lock = threading.Lock()

    def on_result(res: StreamResult) -> None:
        if res.seq is None or res.stamp is None:
            return
        latency_ms = (res.received_s - res.stamp) * 1000.0
        pred = res.prediction
        with lock:
            answers[res.seq] = {"seq": res.seq, "latency_ms": round(latency_ms, 1), "points": pred.n_predicted,
                                "server_total_ms": pred.timing.total_ms}
        print(f"frame {res.seq:4d}: {pred.n_predicted:5d} predicted points  latency {latency_ms:7.1f} ms  "
              f"(server {pred.timing.total_ms or float('nan'):6.1f} ms: queue {pred.timing.queue_ms or 0:.1f}, "
              f"preprocess {pred.timing.preprocess_ms or 0:.1f}, inference {pred.timing.inference_ms or 0:.1f})",
              flush=True)

    def on_error(exc: TerrainError) -> None:
        print(f"bad answer: {exc}", file=sys.stderr, flush=True)

    try:
        stream = ZenohStream(args.robot_id, on_result=on_result, on_error=on_error, output=args.output,
                             connect=args.connect or ["tcp/127.0.0.1:7447"])
    except TerrainError as exc:
        print(f"robot_stream: {exc}", file=sys.stderr)
        return 3
    print(f"publishing {n_frames} scans at {args.rate:g} Hz on {stream.scan_key}, "
          f"listening on {stream.result_key}", flush=True)
    with stream:
        time.sleep(0.3)  # let the subscription reach the service before the first scan
        t0 = time.perf_counter()
        for seq in range(n_frames):
            due = t0 + seq / args.rate
            time.sleep(max(0.0, due - time.perf_counter()))
            sent_at[seq] = stream.publish(scans[seq % len(scans)], seq=seq)
        deadline = time.monotonic() + args.grace
        while time.monotonic() < deadline:
            with lock:
                if n_frames - 1 in answers:
                    break
            time.sleep(0.05)
    lat = np.array([a["latency_ms"] for a in answers.values()])
    summary = {
        "frames_sent": n_frames,
        "answers": len(answers),
        "dropped": n_frames - len(answers),
        "latency_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                       "max": float(lat.max())} if lat.size else None,
    }
    print(json.dumps(summary), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({**summary, "frames": sorted(answers.values(),
                                                                            key=lambda a: a["seq"])}, indent=2))
    return 0 if answers else 1


if __name__ == "__main__":
    sys.exit(main())
