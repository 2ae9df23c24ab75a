"""Preprocessing specs against each other, paired: is a sampler setting faster, by how much?

    .venv/bin/python bench/bench_sampler.py [--voxel-m 0.1] [--rounds 5]
    .venv/bin/python bench/bench_sampler.py --spec voxel_m=0.1 --spec voxel_m=0.2,bucket_height=5 --out ...

On every 7th scan of ../shared/data/semantic-kitti-mini (12 real scans): `terrain_spec.preprocess` with
each spec (default: every ROI point into FPS against `--voxel-m`; with `--spec`, PreprocessSpec fields
over 4,096 points), in turn per round (A B A B ...) so that drift of a shared machine falls on all. Per
spec: the median over rounds of the per-round median ms over the scans, and the stages (ROI crop,
thinning, FPS) of one scan. Writes bench/results/sampler.json. Run it alone (`flock /tmp/work/cpu.lock ...`).

With `--against REV`, every spec is also timed with terrain_spec/preprocess.py as it was at git revision
REV, in the same rounds ("SPEC @REV"), and both codes' outputs are checked equal on every scan.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from bench.code_at_rev import module_at  # noqa: E402
from terrain_spec import PreprocessSpec, preprocess  # noqa: E402
from terrain_spec.preprocess import crop_roi, fps_indices, voxel_first  # noqa: E402

MINI = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"


def ms(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - t0))
    return statistics.median(times)


def parse_fields(text: str) -> dict[str, float]:
    """KEY=VALUE,... -> PreprocessSpec fields (ints stay ints)."""
    out: dict[str, float] = {}
    for item in text.split(","):
        key, _, value = item.partition("=")
        out[key] = float(value) if "." in value else int(value)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--voxel-m", type=float, default=0.1)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--spec", action="append", default=[], metavar="KEY=VALUE,...",
                   help="a PreprocessSpec to time (repeat; replaces the default pair)")
    p.add_argument("--against", metavar="REV", help="also time the preprocessing code at this git revision")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "sampler.json")
    args = p.parse_args()
    files = sorted(MINI.glob("*/velodyne/*.bin"))[::7]
    scans = [np.fromfile(f, dtype=np.float32).reshape(-1, 4) for f in files]
    base = PreprocessSpec(n_points=4096)
    if args.spec:
        specs = {text: dataclasses.replace(base, **parse_fields(text)) for text in args.spec}
    else:
        specs = {"every ROI point": base, f"voxel {args.voxel_m:g} m": dataclasses.replace(base, voxel_m=args.voxel_m)}
    runners = {label: (preprocess, spec) for label, spec in specs.items()}
    same: dict[str, bool] = {}
    if args.against:
        old = module_at(args.against, "terrain_spec/preprocess.py")
        for label, spec in specs.items():
            old_spec = old.PreprocessSpec.from_dict(spec.to_dict())
            runners[f"{label} @{args.against}"] = (old.preprocess, old_spec)
            same[f"{label} @{args.against}"] = all(
                np.array_equal(preprocess(s, spec).points_xyz, old.preprocess(s, old_spec).points_xyz) for s in scans
            )
    for s in scans:  # warm: imports, caches
        for fn, spec in runners.values():
            fn(s, spec)
    per_round: dict[str, list[float]] = {k: [] for k in runners}
    for r in range(args.rounds):
        for label in list(runners) if r % 2 == 0 else list(reversed(runners)):  # alternate the order
            fn, spec = runners[label]
            per_round[label].append(statistics.median(ms(lambda s=s, fn=fn, spec=spec: fn(s, spec), 3) for s in scans))
    roi = np.ascontiguousarray(crop_roi(scans[0][:, :3], base))
    stages: dict[str, object] = {"roi_points": int(roi.shape[0])}
    stages["crop_ms"] = ms(lambda: crop_roi(scans[0][:, :3], base), 9)
    for label, spec in specs.items():  # one scan's thinning and FPS under each spec
        kept = roi[voxel_first(roi, spec.voxel_m, spec.roi_min_m, spec.roi_max_m)] if spec.voxel_m > 0 else roi
        stages[label] = {
            "kept_points": int(kept.shape[0]),
            "voxel_ms": ms(lambda spec=spec: voxel_first(roi, spec.voxel_m, spec.roi_min_m, spec.roi_max_m), 9)
            if spec.voxel_m > 0 else 0.0,
            "fps_ms": ms(lambda kept=kept, spec=spec: fps_indices(kept, 4096, spec), 9),
        }
    med = {k: statistics.median(v) for k, v in per_round.items()}
    a, b = list(med.values())[:2]
    result = {
        "machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg()},
        "scans": [str(f.relative_to(REPO.parent)) for f in files],
        "rounds": args.rounds,
        "preprocess_ms_per_round": per_round,
        "preprocess_ms_median": med,
        "speedup": round(a / b, 3),  # the first timed over the second
        **({"against": args.against, "same_points_as_code_at_rev": same,
            "ratio_to_code_at_rev": {k: round(med[k] / med[f"{k} @{args.against}"], 3) for k in specs}}
           if args.against else {}),
        "one_scan_stages": stages,
        "written": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    extra = {"ratio_to_code_at_rev": result["ratio_to_code_at_rev"], "same": same} if same else {}
    print(json.dumps({"preprocess_ms_median": med, "speedup": result["speedup"], "stages": stages, **extra}, indent=1))
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
