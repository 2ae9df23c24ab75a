"""`terrain-model crossval` end to end: a tiny model trained on synthetic + real pairs, folds of real sequences."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fake_cache import write_fake_cache  # noqa: E402
from tiny_configs import tiny_grid  # noqa: E402

from terrain.train import crossval  # noqa: E402

REAL_ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "semantic-kitti-mini"
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")


@pytest.fixture(scope="module")
def caches(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if not (REAL_ROOT / "sequences").is_dir():
        pytest.skip(f"real data not found at {REAL_ROOT}")
    from terrain.data.cache import build_cache
    from terrain.data.real_pairs import PairConfig, build_pairs_cache
    from terrain.data.targets import TargetConfig

    root = tmp_path_factory.mktemp("cv")
    tc = TargetConfig(max_later_frames=2)
    real = root / "real"
    build_cache(REAL_ROOT, real, tc, sequences=["04", "05"], progress=False)
    pairs = root / "pairs"
    build_pairs_cache(REAL_ROOT, pairs, PairConfig(variants=1), tc, sequences=["04", "05"], progress=False)
    return {"synth": write_fake_cache(root / "synth", 4, seed=0), "real": real, "pairs": pairs, "root": root}


def _args(caches: dict[str, Path], out: Path) -> list[str]:
    model = [f"{k}={json.dumps(v)}" for k, v in tiny_grid().to_dict().items()]
    return [
        "--folds", "04/05",
        "--train-cache", str(caches["synth"]),
        "--extra-train-cache", f"{caches['pairs']}:repeat=2",
        "--extra-train-cache", str(caches["real"]),
        "--eval-cache", str(caches["real"]),
        "--out", str(out),
        "--steps", "3", "--batch-size", "2", "--threads", "1", "--figures", "1", "--final",
        "--preprocessed-dir", str(caches["root"] / "pre"),
        *[a for m in model for a in ("--model", m)],
    ]  # fmt: skip


def test_folds_train_on_other_sequences_and_score_on_their_own(caches: dict[str, Path], tmp_path: Path) -> None:
    from terrain.train.cli import main

    out = tmp_path / "cv"
    assert main(["crossval", *_args(caches, out)]) == 0
    doc = json.loads((out / "crossval.json").read_text())
    runs = doc["runs"]
    assert set(runs) == {"fold0", "fold1", "final"}
    f0 = runs["fold0"]
    assert f0["test"] == ["04"] and f0["train_sequences"] == ["05"]
    # every real cache is cut to the fold's training sequences; the synthetic one is used whole
    assert f0["extras"] == [f"{caches['pairs']}:seq=05:repeat=2", f"{caches['real']}:seq=05"]
    assert f0["threshold"] in crossval.THRESHOLDS and f0["step"] == 3
    # the threshold is the best observed-cell F on the training sequence, over the whole sweep
    best = max(f0["threshold_sweep"].values(), key=lambda r: r["f_score"])
    assert f0["threshold_sweep"][f"{f0['threshold']:g}"] == best
    for name, seq in (("fold0", "04"), ("fold1", "05")):
        scenes = runs[name]["per_scene"]
        assert set(scenes) == {"model", "baseline-scan"}
        assert [r["scene"] for r in scenes["model"]] == [f"{seq}/{f:06d}" for f in range(10)]
        # real samples know their observed columns, so the observed-cell metric is defined for the baseline
        assert runs[name]["mean"]["baseline-scan"]["acc_obs"] is not None
    assert runs["final"]["train_sequences"] == ["04", "05"] and "per_scene" not in runs["final"]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["crossval_real_folds"]) == {"fold0", "fold1"} and "final_threshold" in summary
    assert summary["crossval_real_mean"]["model"]["within_0.4_pct"] is not None
    md = (out / "crossval.md").read_text()
    assert "fold0 (04)" in md and "mean of 2 folds" in md and "acc obs" in md
    figures = [p.name for p in (out / "figures").iterdir()]
    assert any(n.startswith("fold0_0") for n in figures)
    assert f"fold0_worst_{f0['worst_scene'].replace('/', '_')}.png" in figures

    # rerunning finds every run finished: the same folds, no retraining (checkpoints untouched)
    mtime = (out / "fold0" / "ckpt_last.pt").stat().st_mtime
    assert main(["crossval", *_args(caches, out)]) == 0
    assert (out / "fold0" / "ckpt_last.pt").stat().st_mtime == mtime
    again = json.loads((out / "crossval.json").read_text())["runs"]
    assert again["fold0"]["mean"] == f0["mean"]

    # a top-k cut: every point at a k over M is the cut at confidence 0; fewer points, fewer predictions
    ckpt, real = out / "fold0" / "ckpt_last.pt", str(caches["real"])
    every = crossval.threshold_sweep(ckpt, real, ["04"], thresholds=(0.0,))["0"]
    cut = crossval.threshold_sweep(ckpt, real, ["04"], top_k=(5, 100_000))
    assert set(cut) == {"5", "100000"}
    assert cut["100000"] == every
    assert cut["5"]["n_pred"] <= 5 < every["n_pred"]
    # a coverage floor: at a threshold nothing passes, each scan still keeps its floor_k most confident
    floor = crossval.threshold_sweep(ckpt, real, ["04"], thresholds=(1.01,), floor_k=5)["1.01"]
    assert floor == cut["5"]


def test_fold_mean_weights_folds_equally_and_reads_json_nulls() -> None:
    def fold(v: float | None) -> dict:
        row = {k: v for k, _, _ in crossval.TABLE}
        return {"name": "f", "test": ["00"], "threshold": 0.5, "mean": {"model": row, "baseline-scan": row}}

    mean = crossval.fold_mean([fold(1.0), fold(3.0), fold(None)])
    assert mean["model"]["acc_obs"] == 2.0
    assert math.isnan(crossval.fold_mean([fold(None)])["model"]["cd_m"])


@pytest.mark.parametrize("bad", ["00,01", "00/00", "00//", "/"])
def test_folds_must_be_disjoint_and_at_least_two(bad: str) -> None:
    with pytest.raises(SystemExit, match="--folds"):
        crossval.parse_folds(bad)
