"""Dynamic int8 quantization of the served model's Linear layers: forward time and output parity.

The served default's weights (from its store folder: manifest + TorchScript file, no training run
needed) are rebuilt as an eager TerrainNet, quantized with `torch.ao.quantization.quantize_dynamic`
({nn.Linear}, qint8), and both are scripted. On 8 real scans (sequences 00/02/04/06, frames 0 and 5,
preprocessed with the manifest's sampler), 1 torch thread, batch 1, `--rounds` interleaved rounds:
median ms per forward, and how far the answers move (largest coordinate and confidence differences,
points kept at the version's threshold, and how many of those differ).

    flock /tmp/work/cpu.lock .venv/bin/python bench/bench_quantize.py   # ~1 min -> bench/results/quantize.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from terrain.model.network import TerrainNet
from terrain.train.train import initial_weights
from terrain_spec.preprocess import PreprocessSpec, preprocess
from terrain_spec.store import latest_version

REPO = Path(__file__).resolve().parents[1]
MINI = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", type=Path, default=REPO / "model_store")
    p.add_argument("--model", default="pointr-terrain")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "quantize.json")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    version = latest_version(args.store / args.model)
    folder = args.store / args.model / str(version)
    manifest = json.loads((folder / "manifest.json").read_text())
    cfg, weights = initial_weights(folder)
    fp32 = TerrainNet(cfg)
    fp32.load_state_dict(weights)
    fp32.eval()
    spec = PreprocessSpec.from_dict(manifest["preprocess"])
    scans = [np.fromfile(MINI / s / "velodyne" / f"{f}.bin", np.float32).reshape(-1, 4)
             for s in ("00", "02", "04", "06") for f in ("000000", "000005")]
    inputs = [torch.from_numpy(preprocess(scan[:, :3].copy(), spec).points_xyz[None]) for scan in scans]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # quantize_dynamic's deprecation notice
        int8 = torch.ao.quantization.quantize_dynamic(fp32, {torch.nn.Linear}, dtype=torch.qint8)
    threshold = float(manifest["confidence_threshold"])
    with torch.no_grad():
        models = {"fp32": torch.jit.script(fp32), "int8": torch.jit.script(int8)}
        for m in models.values():  # warm-up
            for x in inputs[:2]:
                m(x)
        parity = []
        for x in inputs:
            (xyz_a, conf_a), (xyz_b, conf_b) = models["fp32"](x), models["int8"](x)
            kept_a, kept_b = conf_a[0] >= threshold, conf_b[0] >= threshold
            parity.append({"xyz_max_diff_m": round(float((xyz_a - xyz_b).abs().max()), 4),
                           "confidence_max_diff": round(float((conf_a - conf_b).abs().max()), 4),
                           "kept_fp32": int(kept_a.sum()), "kept_int8": int(kept_b.sum()),
                           "kept_differ": int((kept_a ^ kept_b).sum())})
        ms: dict[str, list[float]] = {name: [] for name in models}
        for _ in range(args.rounds):
            for name, m in models.items():
                t0 = time.perf_counter()
                for x in inputs:
                    m(x)
                ms[name].append(1000 * (time.perf_counter() - t0) / len(inputs))
    ratio = float(np.median(np.array(ms["int8"]) / np.array(ms["fp32"])))
    result = {"created_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpus": os.cpu_count(),
              "model": f"{args.model}/{version}", "threshold": threshold, "scans": len(inputs),
              "forward_ms_per_round": {k: [round(v, 2) for v in vs] for k, vs in ms.items()},
              "forward_ms_median": {k: round(float(np.median(vs)), 2) for k, vs in ms.items()},
              "int8_over_fp32_median_ratio": round(ratio, 3), "parity": parity}
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("forward_ms_median", "int8_over_fp32_median_ratio")}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
