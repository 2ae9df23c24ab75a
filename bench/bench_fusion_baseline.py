"""What a fused version's baseline costs per scan: each store version's `fusion.baseline` settings (v10: the full
baseline, v11: without its ray extension) on the same real scans, interleaved rounds, one thread, alone.

    flock /tmp/work/cpu.lock .venv/bin/python bench/bench_fusion_baseline.py --versions 10,11
    -> bench/results/fusion_baseline.json (median ms per scan per version, and their ratio)
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain_spec import ModelManifest, baseline_points  # noqa: E402

SCANS = sorted((REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences").glob("*/velodyne/000005.bin"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--versions", default="10,11")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "fusion_baseline.json")
    args = p.parse_args()
    specs = {}
    for v in (int(x) for x in args.versions.split(",")):
        fusion = ModelManifest.read(REPO / "model_store" / "pointr-terrain" / str(v)).fusion
        if fusion is None:
            raise SystemExit(f"version {v} has no fusion")
        specs[v] = fusion
    scans = [np.fromfile(s, "<f4").reshape(-1, 4) for s in SCANS]
    for spec in specs.values():
        baseline_points(scans[0], spec)  # scipy loaded, caches warm
    ms: dict[int, list[float]] = {v: [] for v in specs}
    for r in range(args.rounds):
        for v in (list(specs) if r % 2 == 0 else list(reversed(specs))):  # alternate the order
            t0 = time.perf_counter()
            for scan in scans:
                baseline_points(scan, specs[v])
            ms[v].append(1000 * (time.perf_counter() - t0) / len(scans))
    med = {v: statistics.median(x) for v, x in ms.items()}
    first, *rest = med
    out = {"scans": [str(s.relative_to(REPO.parent)) for s in SCANS], "rounds": args.rounds,
           "ms_per_scan_median": {str(v): round(m, 1) for v, m in med.items()},
           "ms_per_scan_rounds": {str(v): [round(x, 1) for x in xs] for v, xs in ms.items()},
           "ratio_to_first": {str(v): round(med[v] / med[first], 3) for v in rest}}
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["ms_per_scan_median"]), json.dumps(out["ratio_to_first"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
