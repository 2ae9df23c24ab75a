"""Why the service sets OMP_WAIT_POLICY=PASSIVE: TorchScript forward time alone and beside a
preprocessing loop (what the service runs concurrently), per OpenMP wait policy and thread count.

    .venv/bin/python bench/omp_wait_policy.py      # -> bench/results/omp_wait_policy.json

Each configuration runs in its own process (the policy is read when torch loads OpenMP).
Medians of 15 forwards alone and 30 beside the loop, batch 1, the shipped model, a real scan.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCAN = ROOT.parent / "shared/data/semantic-kitti-mini/sequences/00/velodyne/000000.bin"
CONFIGS = [("default", 1), ("PASSIVE", 1), ("default", 2), ("PASSIVE", 2)]

CHILD = r"""
import json, sys, threading, time, warnings
warnings.simplefilter("ignore")
import numpy as np, torch
from terrain_spec import PreprocessSpec, decode_scan, preprocess
threads, model_path, scan_path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
torch.set_num_threads(threads)
model = torch.jit.load(model_path)
pts = decode_scan(open(scan_path, "rb").read())
spec = PreprocessSpec()
x = torch.from_numpy(preprocess(pts, spec).points_xyz)[None]
stop = threading.Event()
count = [0]
def loop():
    while not stop.is_set():
        preprocess(pts, spec); count[0] += 1
def timed(n):
    out = []
    for _ in range(n):
        t = time.perf_counter(); model(x); out.append((time.perf_counter() - t) * 1e3)
    return float(np.median(out))
with torch.inference_mode():
    for _ in range(3): model(x)
    alone = timed(15)
    th = threading.Thread(target=loop); th.start()
    t0 = time.perf_counter(); beside = timed(30); elapsed = time.perf_counter() - t0
    stop.set(); th.join()
print(json.dumps({"forward_alone_ms": alone, "forward_beside_preprocess_ms": beside,
                  "preprocess_per_s": count[0] / elapsed, "forward_per_s": 30 / elapsed}))
"""


def main() -> int:
    model = ROOT / "model_store/pointr-terrain/1/model.pt"
    rows = []
    for policy, threads in CONFIGS:
        env = dict(os.environ)
        env.pop("OMP_WAIT_POLICY", None)
        if policy != "default":
            env["OMP_WAIT_POLICY"] = policy
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(threads), str(model), str(SCAN)],
            env=env, capture_output=True, text=True, check=True,
        ).stdout
        row = {"omp_wait_policy": policy, "torch_threads": threads, **json.loads(out.strip().splitlines()[-1])}
        rows.append(row)
        print(json.dumps(row))
    result = {"load_average": os.getloadavg(), "cpus": os.cpu_count(), "results": rows}
    dest = ROOT / "bench/results/omp_wait_policy.json"
    dest.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
