"""Two versions of a model in the store, side by side in one process: equal outputs, and which is faster.

For a version that should compute the same thing as another (an export with faster code, the same
weights and the same manifest), this checks the claim and times it:
1. **Outputs**: every real frame of ../shared (semantic-kitti-mini and -long) preprocessed with version
   A's spec, run through both TorchScript files at batch 1; counts the frames whose outputs are equal
   bit for bit, and the largest difference on the others.
2. **Forward time**: per thread count and batch size, `--rounds` rounds over a subset of those frames,
   the two versions alternating which goes first (so a warm cache or a drifting host favours neither);
   the median ms per scan of each and the median and every paired ratio B / A.

    flock /tmp/work/cpu.lock .venv/bin/python bench/bench_versions.py --a 7 --b 8   # ~2 min
Writes bench/results/model_v<A>_v<B>_paired.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from terrain_spec import preprocess
from terrain_spec.preprocess import PreprocessSpec
from terrain_spec.store import load_torchscript

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def real_frames() -> list[Path]:
    files = sorted((DATA / "semantic-kitti-mini" / "sequences").glob("*/velodyne/*.bin"))
    files += sorted((DATA / "semantic-kitti-long" / "sequences").glob("*/velodyne/*.bin"))
    if not files:
        raise SystemExit(f"no SemanticKITTI frames under {DATA}")
    return files


def outputs_equal(a: torch.jit.ScriptModule, b: torch.jit.ScriptModule, xs: list[torch.Tensor]) -> dict:
    equal, worst, shapes = 0, 0.0, "all outputs"
    with torch.inference_mode():
        for x in xs:
            pa, pb = a(x), b(x)
            if any(u.shape != v.shape for u, v in zip(pa, pb, strict=True)):
                # another number of outputs (a mirrored version answers 2 M): compare B's first M slots
                pb = tuple(v[:, : u.shape[1]] for u, v in zip(pa, pb, strict=True))
                shapes = "b's first M of its outputs"
            if all(torch.equal(u, v) for u, v in zip(pa, pb, strict=True)):
                equal += 1
            else:
                worst = max(worst, max(float((u - v).abs().max()) for u, v in zip(pa, pb, strict=True)))
    return {"frames": len(xs), "equal_bit_for_bit": equal, "largest_difference_elsewhere": worst, "compared": shapes}


def paired_times(a: torch.jit.ScriptModule, b: torch.jit.ScriptModule, xs_a: list[torch.Tensor],
                 xs_b: list[torch.Tensor], batch: int, rounds: int) -> dict:
    """Median ms per scan of A on `xs_a` and B on `xs_b` (the same frames, each version's own input)."""
    batches = {key: [torch.cat(xs[i:i + batch]) for i in range(0, len(xs) - batch + 1, batch)]
               for key, xs in (("a", xs_a), ("b", xs_b))}
    times: dict[str, list[float]] = {"a": [], "b": []}
    with torch.inference_mode():
        for key, m in (("a", a), ("b", b)):  # one warm-up pass each
            m(batches[key][0])
        for r in range(rounds):
            order = (("a", a), ("b", b)) if r % 2 == 0 else (("b", b), ("a", a))
            for key, m in order:
                t0 = time.perf_counter()
                for x in batches[key]:
                    m(x)
                times[key].append(1000 * (time.perf_counter() - t0) / (len(batches[key]) * batch))
    ratios = [tb / ta for ta, tb in zip(times["a"], times["b"], strict=True)]
    return {
        "ms_per_scan_a": round(float(np.median(times["a"])), 2),
        "ms_per_scan_b": round(float(np.median(times["b"])), 2),
        "median_ratio_b_over_a": round(float(np.median(ratios)), 3), "paired_ratios": [round(v, 3) for v in ratios],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", type=Path, default=REPO / "model_store")
    p.add_argument("--model", default="pointr-terrain")
    p.add_argument("--a", type=int, required=True, help="the reference version")
    p.add_argument("--b", type=int, required=True, help="the version compared with it")
    p.add_argument("--threads", default="1,2", help="torch thread counts to time, comma-separated")
    p.add_argument("--batches", default="1,4", help="batch sizes to time, comma-separated")
    p.add_argument("--frames", type=int, default=12, help="real frames per timing round")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    folder = args.store / args.model
    specs = [PreprocessSpec(**json.loads((folder / str(v) / "manifest.json").read_text())["preprocess"])
             for v in (args.a, args.b)]
    # versions whose networks take other input columns (an intensity version against an x, y, z one) each
    # get their own input; otherwise both get A's, so that their outputs can be compared
    same_input = specs[0].n_inputs == specs[1].n_inputs
    ma, mb = (load_torchscript(folder / str(v) / "model.pt") for v in (args.a, args.b))
    files = real_frames()
    xs_a, xs_b = [], []
    for f in files:
        scan = np.fromfile(f, "<f4").reshape(-1, 4)
        xs_a.append(torch.from_numpy(preprocess(scan, specs[0]).network_input)[None])
        xs_b.append(xs_a[-1] if same_input else torch.from_numpy(preprocess(scan, specs[1]).network_input)[None])
    torch.set_num_threads(1)
    inputs = f"inputs preprocessed with v{args.a}'s spec" if same_input else "each version's input from its own spec"
    result: dict = {
        "what": f"{args.model} v{args.a} (a) against v{args.b} (b), one process, {args.rounds} rounds alternating "
                f"which goes first, {args.frames} real frames per round; {inputs}",
        "created_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "loadavg_start": list(os.getloadavg()),
        "outputs": outputs_equal(ma, mb, xs_a) if same_input else "not compared: the versions take other inputs",
        "forward": {},
    }
    step = max(1, len(files) // args.frames)
    subset_a, subset_b = xs_a[::step][: args.frames], xs_b[::step][: args.frames]
    for threads in (int(v) for v in args.threads.split(",")):
        torch.set_num_threads(threads)
        for batch in (int(v) for v in args.batches.split(",")):
            key = f"threads_{threads}_batch_{batch}"
            result["forward"][key] = paired_times(ma, mb, subset_a, subset_b, batch, args.rounds)
            print(key, json.dumps(result["forward"][key]), flush=True)
    result["loadavg_end"] = list(os.getloadavg())
    out = args.out or REPO / "bench" / "results" / f"model_v{args.a}_v{args.b}_paired.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print("outputs:", json.dumps(result["outputs"]), f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
