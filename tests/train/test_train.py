"""Training: a few steps on a tiny hand-made cache lower the loss, resuming equals not stopping."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from fake_cache import write_fake_cache  # noqa: E402
from tiny_configs import tiny_grid, tiny_v1  # noqa: E402

from terrain.model.config import ModelConfig  # noqa: E402
from terrain.train.dataset import TerrainDataset  # noqa: E402
from terrain.train.train import TrainConfig, batch_indices, load_model, lr_at, train  # noqa: E402
from terrain_spec.preprocess import PreprocessSpec, preprocess  # noqa: E402

TINY = tiny_v1(patch_size=16)


@pytest.fixture(scope="module")
def caches(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("caches")
    return write_fake_cache(root / "train", 6, seed=0, empty_every=3), write_fake_cache(root / "val", 2, seed=1)


def _cfg(caches: tuple[Path, Path], out: Path, steps: int, **kw) -> TrainConfig:
    return TrainConfig(
        train_cache=str(caches[0]),
        val_cache=str(caches[1]),
        out_dir=str(out),
        steps=steps,
        batch_size=4,
        lr=2e-3,
        warmup_steps=2,
        n_targets=256,
        val_every=10,
        val_frames=2,
        ckpt_every=5,
        log_every=1,
        progress=False,
        preprocessed_dir=str(out.parent / "pre"),
        threads=1,
        **kw,
    )


def test_dataset_items_match_preprocess_and_mirror(caches: tuple[Path, Path], tmp_path: Path) -> None:
    spec = PreprocessSpec(n_points=256)
    plain = TerrainDataset(caches[0], spec, n_targets=64, preprocessed_dir=tmp_path)
    from terrain.data.cache import TargetCache

    raw = TargetCache(caches[0]).load(0)
    item = plain[0]
    assert np.array_equal(item["points"].numpy(), preprocess(raw.scan_xyzi, spec).points_xyz)
    assert item["y_xyz"].shape == (64, 3) and bool(item["y_valid"])
    assert not bool(plain[2]["y_valid"])  # every third fake frame has no hidden road
    assert plain.preprocessed_path.is_file()
    # a different spec gets its own preprocessed file, never a stale one
    other = TerrainDataset(caches[0], PreprocessSpec(n_points=300), n_targets=64, preprocessed_dir=tmp_path)
    assert other.preprocessed_path != plain.preprocessed_path
    aug = TerrainDataset(caches[0], spec, n_targets=64, augment=True, preprocessed_dir=tmp_path)
    mirrored = [e for e in range(8) if (aug.set_epoch(e) or True) and not torch.equal(aug[0]["points"], item["points"])]
    assert mirrored, "the y -> -y mirror never fired in 8 epochs"
    aug.set_epoch(mirrored[0])
    m = aug[0]
    assert torch.allclose(m["points"][:, 1], -item["points"][:, 1]) and torch.equal(
        m["points"][:, 0], item["points"][:, 0]
    )
    assert torch.equal(m["mask_bev"], torch.flip(item["mask_bev"], dims=[1]))
    table = torch.flip(item["y_near_bev"], dims=[1]) * torch.tensor([1.0, -1.0, 1.0])
    assert torch.allclose(m["y_near_bev"], table, atol=1e-5)


def test_batch_order_is_a_pure_function_of_the_step() -> None:
    assert batch_indices(10, 4, 7, seed=3) == batch_indices(10, 4, 7, seed=3)
    epoch0 = sum((batch_indices(12, 4, s, seed=0) for s in range(3)), [])
    assert sorted(epoch0) == list(range(12))
    r0, r1 = batch_indices(12, 4, 1, 0, rank=0, world=2), batch_indices(12, 4, 1, 0, rank=1, world=2)
    assert sorted(r0 + r1) == sorted(batch_indices(12, 4, 1, 0)) and not set(r0) & set(r1)
    cfg = TrainConfig(steps=100, warmup_steps=10, lr=1.0, min_lr=0.0)
    assert lr_at(0, cfg) == pytest.approx(0.1) and lr_at(10, cfg) == pytest.approx(1.0) and lr_at(100, cfg) < 1e-9


def test_few_steps_lower_the_loss_and_write_the_run_folder(caches: tuple[Path, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    state = train(_cfg(caches, out, steps=20), TINY)
    rows = [h for h in state.history if h["kind"] == "train"]
    first, last = np.mean([r["total"] for r in rows[:3]]), np.mean([r["total"] for r in rows[-3:]])
    assert last < 0.8 * first, f"loss did not drop: {first:.3f} -> {last:.3f}"
    for name in ("ckpt_last.pt", "ckpt_best.pt", "log.csv", "log.json", "loss_curve.png", "config.json"):
        assert (out / name).is_file(), name
    with open(out / "log.csv") as f:
        assert len(list(csv.DictReader(f))) == len(state.history)
    vals = [h for h in json.loads((out / "log.json").read_text()) if h["kind"] == "val"]
    assert [v["step"] for v in vals] == [10, 20] and "t0.0_acc" in vals[-1]
    model, ckpt = load_model(out / "ckpt_last.pt")  # the checkpoint rebuilds its own model
    assert ModelConfig.from_dict(ckpt["model_config"]) == TINY and model.n_points == 256


def test_resume_continues_exactly_where_it_stopped(caches: tuple[Path, Path], tmp_path: Path) -> None:
    full = train(_cfg(caches, tmp_path / "full", steps=8), TINY)
    train(_cfg(caches, tmp_path / "split", steps=8, stop_at_step=5), TINY)  # "killed" after step 5
    resumed = train(_cfg(caches, tmp_path / "split", steps=8), TINY)  # same folder: resumes at step 5
    assert resumed.step == full.step == 8
    loss = {h["step"]: h["total"] for h in full.history if h["kind"] == "train"}
    loss_r = {h["step"]: h["total"] for h in resumed.history if h["kind"] == "train"}
    assert loss_r == pytest.approx(loss, rel=1e-4)
    a, _ = load_model(tmp_path / "full" / "ckpt_last.pt")
    b, _ = load_model(tmp_path / "split" / "ckpt_last.pt")
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.allclose(pa, pb, atol=1e-5), name


TINY_GRID = tiny_grid(n_queries=24, bev_dilations=[1], bev_unet_levels=2)


def test_grid_model_trains_and_sweep_reports_every_threshold(caches: tuple[Path, Path], tmp_path: Path) -> None:
    """The grid layout + BEV U-Net config trains through the same loss, and `terrain-model sweep`
    reports the metrics of its checkpoint at each threshold (fewer points as the threshold rises)."""
    from terrain.train.cli import main

    out = tmp_path / "grid"
    state = train(_cfg(caches, out, steps=12), TINY_GRID)
    rows = [h for h in state.history if h["kind"] == "train"]
    assert all(np.isfinite(r["total"]) for r in rows)
    assert np.mean([r["total"] for r in rows[-3:]]) < np.mean([r["total"] for r in rows[:3]])
    result = tmp_path / "sweep.json"
    ck = str(out / "ckpt_last.pt")
    assert (
        main(
            ["sweep", "--checkpoint", ck, "--cache", str(caches[1]), "--thresholds", "0,0.5,0.9", "--out", str(result)]
        )
        == 0
    )
    (res,) = json.loads(result.read_text())
    assert res["step"] == 12 and res["n_frames"] == 2 and list(res["rows"]) == ["0", "0.5", "0.9"]
    n_pred = [res["rows"][t]["n_pred"] for t in ("0", "0.5", "0.9")]
    assert n_pred[0] == TINY_GRID.n_predicted and n_pred == sorted(n_pred, reverse=True)
    assert all(0.0 <= r["f_score"] <= 1.0 for r in res["rows"].values())
    with pytest.raises(SystemExit, match="comma-separated numbers in"):
        main(["sweep", "--checkpoint", ck, "--cache", str(caches[1]), "--thresholds", "0.5,high"])


def test_cache_specs_parse_or_say_what_is_expected() -> None:
    from terrain.train.dataset import parse_cache_spec

    assert parse_cache_spec("cache/real") == ("cache/real", None, 1)
    assert parse_cache_spec("cache/real:seq=00,03:repeat=5") == ("cache/real", ["00", "03"], 5)
    for bad in ("cache/real:repeat=0", "cache/real:seq=", "cache/real:every=2", ":repeat=2"):
        with pytest.raises(ValueError, match=r"PATH\[:seq=SEQ,SEQ...\]\[:repeat=N\]"):
            parse_cache_spec(bad)


def test_extra_caches_are_mixed_in_and_init_from_starts_from_given_weights(
    caches: tuple[Path, Path], tmp_path: Path
) -> None:
    """A fine-tuning run: starts from another run's weights, trains on the main cache plus some
    sequences of a second one (oversampled), and refuses weights of a different architecture."""
    from terrain.train.dataset import MixedDataset

    base = tmp_path / "base"
    train(_cfg(caches, base, steps=4), TINY)
    extra = f"{caches[1]}:seq=00:repeat=3"
    fine = train(
        _cfg(caches, tmp_path / "fine", steps=1, extra_train_caches=(extra,), init_from=str(base / "ckpt_last.pt")),
        TINY,
    )
    assert fine.step == 1
    cfg = json.loads((tmp_path / "fine" / "config.json").read_text())
    main_ds = TerrainDataset(caches[0], PreprocessSpec(n_points=256), preprocessed_dir=tmp_path / "pre")
    val_ds = TerrainDataset(
        caches[1], PreprocessSpec(n_points=256), preprocessed_dir=tmp_path / "pre", sequences=["00"]
    )
    assert cfg["n_train"] == len(MixedDataset([(main_ds, 1), (val_ds, 3)])) == len(main_ds) + 3 * len(val_ds)
    # zero steps of fine-tuning = the base weights exactly
    same = train(_cfg(caches, tmp_path / "same", steps=0, init_from=str(base / "ckpt_last.pt")), TINY)
    assert same.step == 0
    a, _ = load_model(base / "ckpt_last.pt")
    b, _ = load_model(tmp_path / "same" / "ckpt_last.pt")
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)
    other = ModelConfig.from_dict({**TINY.to_dict(), "dim": 48, "group_dims": [16, 16, 32, 48]})
    with pytest.raises(ValueError, match="model config differs"):
        train(_cfg(caches, tmp_path / "bad", steps=1, init_from=str(base / "ckpt_last.pt")), other)


@pytest.mark.parametrize("key", ["bev_free_space", "bev_ground_relative", "bev_intensity"])
def test_init_from_may_switch_a_new_input_on_and_starts_as_the_initial_model(
    key: str, caches: tuple[Path, Path], tmp_path: Path
) -> None:
    """A new input (free-space channel, ground-relative height, relative intensity) over weights without
    it: its weights start at zero, so the grown model's first forward equals the initial model's (whatever
    the new input's values); switching it off again is refused."""
    base = tmp_path / "base"
    train(_cfg(caches, base, steps=2), TINY)
    grown_cfg = ModelConfig.from_dict({**TINY.to_dict(), key: True})
    train(_cfg(caches, tmp_path / "grown", steps=0, init_from=str(base / "ckpt_last.pt")), grown_cfg)
    a, _ = load_model(base / "ckpt_last.pt")
    b, _ = load_model(tmp_path / "grown" / "ckpt_last.pt")
    assert getattr(b.cfg, key) and not getattr(a.cfg, key)
    x = torch.rand(2, TINY.n_points, 3) * torch.tensor([51.2, 51.2, 3.0]) - torch.tensor([0.0, 25.6, 2.0])
    xb = torch.cat([x, 3.0 * torch.rand(2, TINY.n_points, 1)], dim=-1) if key == "bev_intensity" else x
    with torch.no_grad():
        (pa, ca), (pb, cb) = a.eval()(x), b.eval()(xb)
    # equal up to float rounding (the convolution sums one more, zero-weighted, channel)
    assert torch.allclose(pa, pb, atol=1e-5) and torch.allclose(ca, cb, atol=1e-6)
    with pytest.raises(ValueError, match=rf"differs from this run's in \['{key}'\]"):
        train(_cfg(caches, tmp_path / "shrunk", steps=1, init_from=str(tmp_path / "grown" / "ckpt_last.pt")), TINY)


def test_init_from_may_change_what_is_computed_but_not_a_weight(caches: tuple[Path, Path], tmp_path: Path) -> None:
    """Fewer input points or neighbours (SHAPE_FREE_KEYS) over the same weights start from them unchanged;
    a width change is refused."""
    base = tmp_path / "base"
    train(_cfg(caches, base, steps=2), TINY)
    cheaper = ModelConfig.from_dict({**TINY.to_dict(), "k_group": TINY.k_group // 2})
    train(_cfg(caches, tmp_path / "cheaper", steps=0, init_from=str(base / "ckpt_last.pt")), cheaper)
    a, _ = load_model(base / "ckpt_last.pt")
    b, _ = load_model(tmp_path / "cheaper" / "ckpt_last.pt")
    assert b.cfg.k_group == TINY.k_group // 2
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())
    wider = ModelConfig.from_dict({**TINY.to_dict(), "anchor_dim": TINY.anchor_dim * 2})
    with pytest.raises(ValueError, match=r"differs from this run's in \['anchor_dim'\]"):
        train(_cfg(caches, tmp_path / "wider", steps=1, init_from=str(base / "ckpt_last.pt")), wider)


def test_intensity_dropout_gives_some_items_no_intensities_and_leaves_the_rest(caches: tuple[Path, Path]) -> None:
    """A dropped item's 4th column is 1 everywhere (what a scan of x, y, z is fed); x, y, z, the other items
    and a dataset without augmentation stay as they were."""
    spec = PreprocessSpec(n_points=TINY.n_points, min_points=16, intensity=True)
    plain = TerrainDataset(caches[0], spec, n_targets=64, augment=True, progress=False, anchor_grid=TINY.anchor_grid)
    always = TerrainDataset(caches[0], spec, n_targets=64, augment=True, progress=False, anchor_grid=TINY.anchor_grid,
                            intensity_dropout=1.0)
    half = TerrainDataset(caches[0], spec, n_targets=64, augment=True, progress=False, anchor_grid=TINY.anchor_grid,
                          intensity_dropout=0.5)
    off = TerrainDataset(caches[0], spec, n_targets=64, augment=False, progress=False, anchor_grid=TINY.anchor_grid,
                         intensity_dropout=1.0)
    dropped = 0
    for i in range(len(plain)):
        a, b, h, o = plain[i]["points"], always[i]["points"], half[i]["points"], off[i]["points"]
        assert a.shape[1] == 4 and torch.equal(a[:, :3], b[:, :3]) and torch.equal(a[:, :3], h[:, :3])
        assert torch.all(b[:, 3] == 1.0) and not torch.all(a[:, 3] == 1.0) and not torch.all(o[:, 3] == 1.0)
        same, ones = torch.equal(h, a), bool(torch.all(h[:, 3] == 1.0))
        assert same != ones
        dropped += ones
    assert 0 < dropped < len(plain)
    with pytest.raises(ValueError, match="intensity_dropout must be a probability"):
        TerrainDataset(caches[0], spec, n_targets=64, progress=False, intensity_dropout=1.5)
