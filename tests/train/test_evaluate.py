"""`terrain-model eval` end to end on a small real-format cache and a real TorchScript model store."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from terrain.data.cache import TargetCache, TargetSample, save_sample
from terrain.model.metrics import scene_metrics
from terrain.train import evaluate as E
from terrain.train.eval_report import json_safe
from terrain_spec import ManifestError, ModelManifest, PreprocessSpec, TensorSpec, sha256_file

GROUND_Z_M = -1.73
N_POINTS, M = 256, 64
# torch 2.13 deprecates torch.jit.script, which is still how the model store's files are made.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")


def straight_road_sample(seq: str, frame: int, visible_m: float = 20.0) -> TargetSample:
    """A straight road seen to `visible_m`: X = its visible points, G = the whole road's voxel centroids."""
    xs, ys = np.meshgrid(np.arange(0.05, visible_m, 0.1), np.arange(-3.45, 3.5, 0.1), indexing="ij")
    road = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, GROUND_Z_M)])
    wx, wz = np.meshgrid(np.arange(0.0, visible_m, 0.1), np.arange(-1.7, -0.7, 0.1), indexing="ij")
    walls = [np.column_stack([wx.ravel(), np.full(wx.size, s * 3.7), wz.ravel()]) for s in (-1, 1)]
    scan_xyz = np.vstack([road, *walls])
    labels = np.concatenate([np.full(len(road), 40), np.full(len(scan_xyz) - len(road), 51)]).astype(np.uint16)
    ii, jj = np.mgrid[0:256, 0:256]
    g_bev = np.abs(-25.6 + 0.2 * jj + 0.1) < 3.6
    g = np.column_stack([0.2 * ii[g_bev] + 0.1, -25.6 + 0.2 * jj[g_bev] + 0.1, np.full(g_bev.sum(), -1.7)])
    y = g[g[:, 0] > visible_m + 1.0]
    mask = np.zeros((256, 256), dtype=np.int32)
    mask[(0.2 * ii + 0.1 > visible_m + 1.0) & g_bev] = 1
    meta = {"sequence": seq, "frame": frame, "source": "synthetic", "d_y_m": 1.0}
    scan = np.column_stack([scan_xyz, np.full(len(scan_xyz), 0.3)]).astype(np.float32)
    return TargetSample(
        scan, labels, road.astype(np.float32), g.astype(np.float32), y.astype(np.float32), mask, g_bev, meta
    )


def write_cache(root: Path, samples: list[TargetSample]) -> Path:
    entries = []
    for s in samples:
        rel = f"{s.meta['sequence']}/{s.meta['frame']:06d}.npz"
        save_sample(root / rel, s)
        entries.append({"path": rel, "sequence": s.meta["sequence"], "frame": s.meta["frame"]})
    manifest = {"kind": "terrain-target-cache", "format_version": 1, "source": "synthetic", "entries": entries}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


class FixedModel(torch.nn.Module):
    """A TorchScript-able stand-in with the store interface: fixed points, fixed confidences."""

    def __init__(self, pred_xyz: torch.Tensor, confidence: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("pred", pred_xyz)
        self.register_buffer("conf", confidence)

    def forward(self, points_xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = points_xyz.shape[0]
        return self.pred.unsqueeze(0).expand(b, -1, -1).contiguous(), self.conf.unsqueeze(0).expand(b, -1).contiguous()


def fixed_points() -> tuple[np.ndarray, np.ndarray]:
    """M points: even ones on the hidden road (conf 0.9), odd ones far off it (conf 0.2)."""
    k = np.arange(M)
    on_road = np.column_stack([22.0 + 0.45 * k, np.zeros(M), np.full(M, -1.7)])
    off_road = np.column_stack([30.0 + 0.1 * k, np.full(M, 15.0), np.full(M, -1.7)])
    pts = np.where((k % 2 == 0)[:, None], on_road, off_road).astype(np.float32)
    conf = np.where(k % 2 == 0, 0.9, 0.2).astype(np.float32)
    return pts, conf


def write_store(store: Path, threshold: float = 0.5, version: int = 3) -> Path:
    pts, conf = fixed_points()
    vdir = store / "fixed" / str(version)
    vdir.mkdir(parents=True)
    torch.jit.script(FixedModel(torch.from_numpy(pts), torch.from_numpy(conf))).save(str(vdir / "model.pt"))
    ModelManifest(
        name="fixed",
        version=version,
        model_file="model.pt",
        sha256=sha256_file(vdir / "model.pt"),
        inputs=[TensorSpec("points_xyz", "float32", (-1, N_POINTS, 3))],
        outputs=[TensorSpec("pred_xyz", "float32", (-1, M, 3)), TensorSpec("confidence", "float32", (-1, M))],
        preprocess=PreprocessSpec(n_points=N_POINTS, min_points=64),
        confidence_threshold=threshold,
        description="fixed test model",
    ).write(vdir)
    return vdir


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "synth-val"
    return write_cache(root, [straight_road_sample("90", 0), straight_road_sample("90", 1, 25.0)])


def parse(argv: list[str]):
    import argparse

    p = argparse.ArgumentParser()
    E.add_arguments(p)
    return p.parse_args(argv)


def test_store_predictor_runs_the_service_pipeline_and_filters_by_confidence(tmp_path: Path, cache_dir: Path) -> None:
    write_store(tmp_path / "store")
    pred = E.store_predictor(tmp_path / "store", "fixed")  # latest version = 3
    assert pred.name == "fixed/3" and pred.threshold == 0.5
    sample = TargetCache(cache_dir).load(0)
    out = pred.predict(sample)
    pts, conf = fixed_points()
    np.testing.assert_array_equal(out, pts[conf >= 0.5])
    m = scene_metrics(out, sample)
    assert m["acc"] == 1.0 and m["n_pred"] == M // 2
    low = E.store_predictor(tmp_path / "store", "fixed", threshold=0.1)
    assert len(low.predict(sample)) == M


def test_too_few_points_in_the_roi_is_an_empty_prediction(tmp_path: Path) -> None:
    write_store(tmp_path / "store")
    pred = E.store_predictor(tmp_path / "store", "fixed")
    behind = np.column_stack([-np.ones((100, 1)), np.zeros((100, 3))]).astype(np.float32)  # all at x = -1 m
    assert pred.predict_scan(behind).shape == (0, 3)


def test_a_tampered_model_file_is_refused(tmp_path: Path) -> None:
    vdir = write_store(tmp_path / "store")
    with open(vdir / "model.pt", "ab") as f:
        f.write(b"x")
    with pytest.raises(ManifestError, match="sha256"):
        E.store_predictor(tmp_path / "store", "fixed", 3)


def test_eval_writes_tables_json_and_figures(tmp_path: Path, cache_dir: Path) -> None:
    write_store(tmp_path / "store")
    out = tmp_path / "out"
    args = parse(
        ["--cache", str(cache_dir), "--store", str(tmp_path / "store"), "--model", "fixed", "--out", str(out)]
        + ["--figures", "1", "--figure-scenes", "90/000001", "--no-progress", "--oracle"]
    )
    assert E.run(args) == 0
    doc = json.loads((out / "metrics.json").read_text())
    cache = doc["caches"]["synth-val"]
    assert cache["n_scenes"] == 2
    assert set(cache["mean"]) == {"fixed/3", "baseline-scan", "baseline-privileged", "oracle-Y"}
    oracle = cache["mean"]["oracle-Y"]  # Y itself, subsampled to M: on G, at distance 0 from G
    assert oracle["acc"] == 1.0 and oracle["cd_pt_m"] == 0.0 and oracle["n_pred"] == M
    model_mean = cache["mean"]["fixed/3"]
    assert model_mean["acc"] == 1.0 and model_mean["n_pred"] == M // 2
    scenes = [row["scene"] for row in cache["per_scene"]["fixed/3"]]
    assert scenes == ["90/000000", "90/000001"]
    # the baseline gets the model's M points and puts them on the continued road
    base = cache["mean"]["baseline-scan"]
    assert base["n_pred"] == M and base["acc"] == 1.0 and base["cd_pt_m"] < 0.1
    md = (out / "metrics.md").read_text()
    assert "| fixed/3 | 1.000 |" in md and "fixed/3 beats baseline-scan on" in md
    assert "fixed/3 against the acceptance criteria (issue 3) — acc >= 0.9: yes; cd_pt <= 0.2: yes" in md
    assert "| 90/000001 |" in (out / "per_scene.md").read_text()
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert figs == ["synth-val_90_000000.png", "synth-val_90_000001.png"]
    assert (out / "figures" / figs[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_undefined_metrics_become_null_in_json(tmp_path: Path, cache_dir: Path) -> None:
    write_store(tmp_path / "store", threshold=1.0)  # nothing passes: empty predictions everywhere
    out = tmp_path / "out"
    args = parse(["--cache", str(cache_dir), "--store", str(tmp_path / "store"), "--model", "fixed"])
    args.out, args.baseline, args.figures, args.no_progress = str(out), "none", 0, True
    assert E.run(args) == 0
    text = (out / "metrics.json").read_text()
    mean = json.loads(text)["caches"]["synth-val"]["mean"]["fixed/3"]
    assert mean["acc"] is None and mean["cd_m"] == "inf" and mean["n_scenes_empty_pred"] == 2
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert "| fixed/3 | n/a | n/a | 0.0 | 0.0 | inf |" in (out / "metrics.md").read_text()


def test_limit_spreads_scenes_evenly() -> None:
    assert E.select_indices(10, 3) == [0, 4, 9]
    assert E.select_indices(3, None) == [0, 1, 2]
    assert E.select_indices(2, 5) == [0, 1]


def test_json_safe_maps_non_finite_values() -> None:
    assert json_safe({"a": [math.nan, math.inf, -math.inf, 1.5]}) == {"a": [None, "inf", "-inf", 1.5]}


def test_checkpoint_predictor_equals_preprocess_forward_filter(tmp_path: Path, cache_dir: Path) -> None:
    from terrain.model.config import ModelConfig
    from terrain.model.network import TerrainNet
    from terrain_spec import preprocess

    cfg = ModelConfig(
        n_points=256, n_mid=64, n_proxies=32, k_group=8, group_dims=(16, 16, 32, 32), dim=32, heads=2,
        enc_depth=1, k_geo=4, n_queries=8, patch_size=4, global_dim=32,
    )  # fmt: skip
    torch.manual_seed(0)
    net = TerrainNet(cfg).eval()
    torch.save({"model": net.state_dict(), "model_config": cfg.to_dict()}, tmp_path / "ckpt.pt")
    sample = TargetCache(cache_dir).load(0)
    with torch.no_grad():
        xyz, conf = net(torch.from_numpy(preprocess(sample.scan_xyzi, PreprocessSpec(n_points=256)).points_xyz)[None])
    thr = float(conf[0].median())
    want = xyz[0][conf[0] >= thr].numpy()
    assert 0 < len(want) < 32  # the filter really filters
    pred = E.checkpoint_predictor(tmp_path / "ckpt.pt", threshold=thr)
    assert pred.n_predicted == 32
    np.testing.assert_allclose(pred.predict(sample), want, rtol=0, atol=1e-5)


def test_eval_can_take_some_sequences_of_a_cache(tmp_path: Path) -> None:
    """`--cache PATH:seq=A,B` evaluates only those sequences (e.g. the real sequences a fine-tuned
    model never saw); repeat= and unknown sequences are refused with a message."""
    root = write_cache(tmp_path / "real", [straight_road_sample(s, 0) for s in ("00", "01", "04")])
    write_store(tmp_path / "store")
    out = tmp_path / "out"
    base = ["--store", str(tmp_path / "store"), "--model", "fixed", "--out", str(out), "--no-progress"]
    assert E.run(parse(["--cache", f"{root}:seq=01,04", "--figures", "0", "--baseline", "none", *base])) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert [r["scene"] for r in doc["caches"]["real-01-04"]["per_scene"]["fixed/3"]] == ["01/000000", "04/000000"]
    with pytest.raises(SystemExit, match="repeat= is for training"):
        E.run(parse(["--cache", f"{root}:repeat=2", *base]))
    with pytest.raises(SystemExit, match=r"no frame of the sequences \['07'\]"):
        E.run(parse(["--cache", f"{root}:seq=07", "--figures", "0", *base]))


def test_eval_compares_store_versions_side_by_side(tmp_path: Path, cache_dir: Path) -> None:
    write_store(tmp_path / "store", version=3)
    write_store(tmp_path / "store", threshold=1.0, version=4)  # a version that keeps nothing
    out = tmp_path / "out"
    argv = ["--cache", str(cache_dir), "--store", str(tmp_path / "store"), "--model", "fixed", "--out", str(out)]
    assert E.run(parse([*argv, "--version", "4", "--version", "3", "--baseline", "none", "--figures", "0"])) == 0
    mean = json.loads((out / "metrics.json").read_text())["caches"]["synth-val"]["mean"]
    assert list(mean) == ["fixed/4", "fixed/3"]
    assert mean["fixed/3"]["n_pred"] == M // 2 and mean["fixed/4"]["n_scenes_empty_pred"] == 2
