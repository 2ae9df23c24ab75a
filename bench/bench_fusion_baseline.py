"""What a fused version's baseline costs per scan: each store version's `fusion.baseline` settings (v10: the full
baseline, v11: without its ray extension) on the same real scans, interleaved rounds, one thread, alone.

    flock /tmp/work/cpu.lock .venv/bin/python bench/bench_fusion_baseline.py --versions 10,11 [--against REV]
    -> bench/results/fusion_baseline.json (median ms per scan per version, and their ratio)

--against REV also times terrain_spec/baseline.py as it was at git revision REV, in the same interleaved
rounds (entries "V@REV"), and checks that both codes give the same points on every scan.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.code_at_rev import module_at  # noqa: E402
from terrain_spec import ModelManifest, baseline_points  # noqa: E402

SCANS = sorted((REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences").glob("*/velodyne/000005.bin"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--versions", default="10,11")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--against", metavar="REV", help="also time the baseline's code at this git revision")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "fusion_baseline.json")
    args = p.parse_args()
    runners: dict[str, Callable[[np.ndarray], np.ndarray]] = {}
    old_cls = module_at(args.against, "terrain_spec/baseline.py").GeometricBaseline if args.against else None
    for v in (int(x) for x in args.versions.split(",")):
        fusion = ModelManifest.read(REPO / "model_store" / "pointr-terrain" / str(v)).fusion
        if fusion is None:
            raise SystemExit(f"version {v} has no fusion")
        runners[str(v)] = lambda scan, f=fusion: baseline_points(scan, f)
        if old_cls is not None:
            runners[f"{v}@{args.against}"] = old_cls(fusion.baseline).predict
    scans = [np.fromfile(s, "<f4").reshape(-1, 4) for s in SCANS]
    first_points = {name: [run(scan) for scan in scans] for name, run in runners.items()}  # warm, and compared
    same = {name: all(np.array_equal(a, b) for a, b in zip(first_points[name.split("@")[0]], pts, strict=True))
            for name, pts in first_points.items() if "@" in name}
    ms: dict[str, list[float]] = {name: [] for name in runners}
    for r in range(args.rounds):
        for name in list(runners) if r % 2 == 0 else list(reversed(runners)):  # alternate the order
            t0 = time.perf_counter()
            for scan in scans:
                runners[name](scan)
            ms[name].append(1000 * (time.perf_counter() - t0) / len(scans))
    med = {name: statistics.median(x) for name, x in ms.items()}
    first, *rest = med
    out = {"scans": [str(s.relative_to(REPO.parent)) for s in SCANS], "rounds": args.rounds,
           "ms_per_scan_median": {name: round(m, 1) for name, m in med.items()},
           "ms_per_scan_rounds": {name: [round(x, 1) for x in xs] for name, xs in ms.items()},
           "ratio_to_first": {name: round(med[name] / med[first], 3) for name in rest}}
    if args.against:
        out["ratio_to_code_at_rev"] = {name: round(med[name] / med[f"{name}@{args.against}"], 3)
                                       for name in med if "@" not in name}
        out["same_points_as_code_at_rev"] = same
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["ms_per_scan_median"]), json.dumps(out.get("ratio_to_code_at_rev", out["ratio_to_first"])),
          json.dumps(same) if same else "")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
