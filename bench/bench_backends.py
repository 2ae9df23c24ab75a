"""Would another inference backend serve the default model faster? TorchScript against ONNX Runtime and
OpenVINO on the same weights, real scans, one thread, batch 1, interleaved rounds, outputs compared.

The served model's checkpoint (its manifest's `training.checkpoint`) is exported to ONNX with
`torch.onnx.export(dynamo=True)` into a temporary folder. Every backend then runs the same preprocessed
real scans, round after round in turn (A B C A B C), in one process. The outputs are compared as sets
of points: the top-k query selection may return the same anchors in another order, so each backend's
points are matched to TorchScript's nearest ones. ONNX Runtime and OpenVINO are not project dependencies:
a backend whose package is missing is reported as such. The export needs the training checkpoint, which
a fresh clone does not have: `bash scripts/train_v8.sh` makes it.

    pip install onnx onnxscript onnxruntime openvino       # into the project's .venv, for this script only
    flock /tmp/work/cpu.lock .venv/bin/python bench/bench_backends.py   # ~1 min -> bench/results/backends.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain_spec import PreprocessSpec, preprocess  # noqa: E402
from terrain_spec.store import latest_version, load_torchscript  # noqa: E402

MINI = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"
Runner = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def backends(version_dir: Path, onnx_path: Path) -> dict[str, Runner | str]:
    """name -> a runner (points (1, N, 3) -> (pred (1, M, 3), conf (1, M))), or why it is unavailable."""
    torch.set_num_threads(1)
    ts = load_torchscript(version_dir / "model.pt")

    def run_ts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            p, c = ts(torch.from_numpy(x))
        return p.numpy(), c.numpy()

    out: dict[str, Runner | str] = {"torchscript": run_ts}
    try:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = so.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
        out["onnxruntime"] = lambda x: tuple(sess.run(None, {"points_xyz": x}))  # type: ignore[assignment]
    except ImportError as exc:
        out["onnxruntime"] = f"not installed ({exc})"
    try:
        import openvino as ov

        compiled = ov.Core().compile_model(str(onnx_path), "CPU", {"INFERENCE_NUM_THREADS": 1,
                                                                  "PERFORMANCE_HINT": "LATENCY",
                                                                  "INFERENCE_PRECISION_HINT": "f32"})

        def run_ov(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            r = compiled(x)
            return r[0], r[1]

        out["openvino"] = run_ov
    except ImportError as exc:
        out["openvino"] = f"not installed ({exc})"
    return out


def export_onnx(checkpoint: Path, path: Path, n_points: int) -> None:
    from terrain.train.train import load_model

    model, _ = load_model(checkpoint)
    example = torch.zeros(1, n_points, 3)
    example[..., 0] = torch.linspace(1.0, 50.0, n_points)
    torch.onnx.export(model.eval(), (example,), str(path), dynamo=True, input_names=["points_xyz"],
                      output_names=["pred_xyz", "confidence"], optimize=True)


def set_distance_m(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance from a point of `a` to its nearest point of `b` (both (M, 3))."""
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].max())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--store", type=Path, default=REPO / "model_store" / "pointr-terrain")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "backends.json")
    args = p.parse_args(argv)
    version_dir = args.store / str(latest_version(args.store))
    manifest = json.loads((version_dir / "manifest.json").read_text())
    spec = PreprocessSpec(**manifest["preprocess"])
    scans = [np.fromfile(MINI / s / "velodyne" / "000004.bin", "<f4").reshape(-1, 4) for s in ("00", "03", "05", "07")]
    xs = [np.ascontiguousarray(preprocess(s, spec).points_xyz)[None] for s in scans]
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = Path(tmp) / "model.onnx"
        t0 = time.perf_counter()
        export_onnx(REPO / manifest["training"]["checkpoint"], onnx_path, spec.n_points)
        export_s = time.perf_counter() - t0
        runners = backends(version_dir, onnx_path)
        ready = {k: v for k, v in runners.items() if callable(v)}
        ref = [ready["torchscript"](x) for x in xs]
        parity = {}
        for name, run in ready.items():
            outs = [run(x) for x in xs]
            parity[name] = {
                "max_point_to_set_m": max(set_distance_m(o[0][0], r[0][0]) for o, r in zip(outs, ref, strict=True)),
                "max_sorted_confidence_diff": max(float(np.abs(np.sort(o[1][0]) - np.sort(r[1][0])).max())
                                                  for o, r in zip(outs, ref, strict=True)),
            }
        times: dict[str, list[float]] = {k: [] for k in ready}
        for _ in range(args.rounds):
            for name, run in ready.items():
                for x in xs:
                    t = time.perf_counter()
                    run(x)
                    times[name].append(1000 * (time.perf_counter() - t))
    ts_ms = statistics.median(times["torchscript"])
    result = {
        "created_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpus": os.cpu_count(),
        "model": f"{manifest['name']}/{manifest['version']}", "threads": 1, "batch": 1,
        "scans": len(xs), "rounds": args.rounds, "onnx_export_s": round(export_s, 1),
        "unavailable": {k: v for k, v in runners.items() if isinstance(v, str)},
        "forward_ms_median": {k: round(statistics.median(v), 2) for k, v in times.items()},
        "forward_ratio_to_torchscript": {k: round(statistics.median(v) / ts_ms, 3) for k, v in times.items()},
        "parity": parity,
    }
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
