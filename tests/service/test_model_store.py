"""Loading, verifying, refusing and swapping versions in the model store."""

import json
from pathlib import Path

import numpy as np
import pytest
from svc_testlib import FIXTURE_MODEL, N_PREDICTED, copy_version, write_version

from service.errors import ServiceError
from service.metrics import Metrics
from service.model_store import ModelStore, synthetic_batch
from terrain_spec import ModelManifest, sha256_file


def refused(metrics: Metrics, reason: str) -> float:
    v = metrics.registry.get_sample_value(
        "terrain_model_versions_refused_total", {"model": FIXTURE_MODEL, "reason": reason}
    )
    return v or 0.0


def test_loads_latest_and_checks_shapes_on_a_forward(store: Path) -> None:
    write_version(store, 3, seed=3)
    ms = ModelStore(store)
    report = ms.scan()
    assert report.loaded == [(FIXTURE_MODEL, 3)] and ms.ready
    lm = ms.get(FIXTURE_MODEL)
    assert lm.version == 3 and ms.versions(FIXTURE_MODEL) == [3]
    pred, conf = lm.forward(synthetic_batch(lm.manifest, 2))
    assert pred.shape == (2, N_PREDICTED, 3) and conf.shape == (2, N_PREDICTED)


def test_policy_all_and_specific(store: Path) -> None:
    write_version(store, 2, seed=2)
    write_version(store, 5, seed=5)
    all_ = ModelStore(store, policy="all")
    all_.scan()
    assert all_.versions(FIXTURE_MODEL) == [1, 2, 5] and all_.get(FIXTURE_MODEL).version == 5
    assert all_.get(FIXTURE_MODEL, 2).version == 2
    specific = ModelStore(store, policy="specific", versions=[1, 2])
    specific.scan()
    assert specific.versions(FIXTURE_MODEL) == [1, 2] and specific.get(FIXTURE_MODEL).version == 2


def test_unknown_model_and_version_are_404(store: Path) -> None:
    ms = ModelStore(store)
    ms.scan()
    with pytest.raises(ServiceError) as exc:
        ms.get("nope")
    assert (exc.value.status, exc.value.code) == (404, "unknown_model") and FIXTURE_MODEL in exc.value.detail
    with pytest.raises(ServiceError) as exc:
        ms.get(FIXTURE_MODEL, 7)
    assert (exc.value.status, exc.value.code) == (404, "unknown_version") and "[1]" in exc.value.detail


def _corrupt_hash(vdir: Path) -> None:
    m = json.loads((vdir / "manifest.json").read_text())
    m["sha256"] = "0" * 64
    (vdir / "manifest.json").write_text(json.dumps(m))


def _unloadable(vdir: Path) -> None:
    (vdir / "model.pt").write_bytes(b"this is not a torchscript archive")
    m = ModelManifest.read(vdir)
    m.sha256 = sha256_file(vdir / "model.pt")  # hash right, file wrong
    m.write(vdir)


@pytest.mark.parametrize(
    ("break_it", "reason", "message"),
    [
        (_corrupt_hash, "bad_hash", "does not match the manifest"),
        (_unloadable, "unloadable", "torch.jit.load failed"),
        (lambda v: (v / "manifest.json").write_text("{not json"), "bad_manifest", "unreadable manifest"),
    ],
)
def test_broken_new_version_is_refused_and_the_old_keeps_serving(
    store: Path, break_it, reason: str, message: str, caplog: pytest.LogCaptureFixture
) -> None:
    ms = ModelStore(store)
    ms.scan()
    old = ms.get(FIXTURE_MODEL)
    break_it(copy_version(store, 1, 2))
    report = ms.scan()
    assert report.loaded == [] and report.refused[0][:2] == (FIXTURE_MODEL, 2) and message in report.refused[0][2]
    assert ms.get(FIXTURE_MODEL) is old
    assert refused(ms.metrics, reason) == 1
    assert any("refusing model" in r.message and reason in r.message for r in caplog.records)
    ms.scan()  # unchanged: not retried, not counted again
    assert refused(ms.metrics, reason) == 1


def test_wrong_output_shape_is_refused(store: Path) -> None:
    ms = ModelStore(store)
    ms.scan()
    vdir = write_version(store, 2, emit=N_PREDICTED - 1)  # manifest says M=64, the module emits 63
    report = ms.scan()
    assert "manifest says" in report.refused[0][2] and refused(ms.metrics, "wrong_shapes") == 1
    assert ms.get(FIXTURE_MODEL).version == 1 and vdir.is_dir()


def test_refused_version_is_retried_once_its_files_change(store: Path) -> None:
    ms = ModelStore(store)
    ms.scan()
    vdir = copy_version(store, 1, 2)
    good = (vdir / "model.pt").read_bytes()
    (vdir / "model.pt").write_bytes(good[: len(good) // 2])  # a copy still in progress
    assert ms.scan().refused and ms.get(FIXTURE_MODEL).version == 1
    (vdir / "model.pt").write_bytes(good)  # the copy completes
    assert ms.scan().loaded == [(FIXTURE_MODEL, 2)] and ms.get(FIXTURE_MODEL).version == 2


def test_swap_keeps_the_old_object_intact_for_holders(store: Path) -> None:
    ms = ModelStore(store)
    ms.scan()
    held = ms.get(FIXTURE_MODEL)
    write_version(store, 2, seed=9)
    report = ms.scan()
    assert report.loaded == [(FIXTURE_MODEL, 2)] and report.unloaded == [(FIXTURE_MODEL, 1)]
    x = synthetic_batch(held.manifest, 1)
    pred_old, _ = held.forward(x)  # an in-flight request still runs on version 1
    pred_new, _ = ms.get(FIXTURE_MODEL).forward(x)
    assert held.version == 1 and not np.allclose(pred_old, pred_new)


def test_missing_store_is_not_ready_but_does_not_crash(tmp_path: Path) -> None:
    ms = ModelStore(tmp_path / "nothing-here")
    assert ms.scan().loaded == [] and not ms.ready


def test_polling_picks_up_a_new_version(store: Path) -> None:
    import time

    ms = ModelStore(store)
    ms.scan()
    ms.start_polling(0.05)
    try:
        copy_version(store, 1, 2)
        t_end = time.monotonic() + 30
        while ms.get(FIXTURE_MODEL).version != 2 and time.monotonic() < t_end:
            time.sleep(0.02)
        assert ms.get(FIXTURE_MODEL).version == 2
    finally:
        ms.stop_polling()


def _fused(vdir: Path) -> Path:
    m = json.loads((vdir / "manifest.json").read_text())
    m["fusion"] = {"kind": "baseline-agreement", "gap_m": 1.6, "baseline": {"n_points": 256}}
    (vdir / "manifest.json").write_text(json.dumps(m))
    return vdir


def test_a_fused_version_runs_its_baseline_before_it_serves(store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ms = ModelStore(store)
    ms.scan()
    old = ms.get(FIXTURE_MODEL)

    def broken(scan: np.ndarray, spec: object) -> np.ndarray:
        raise RuntimeError("no ground plane solver")

    monkeypatch.setattr("service.model_store.baseline_evidence", broken)
    _fused(copy_version(store, 1, 2))
    report = ms.scan()
    assert report.refused[0][:2] == (FIXTURE_MODEL, 2) and "the fusion with the baseline failed" in report.refused[0][2]
    assert "no ground plane solver" in report.refused[0][2] and refused(ms.metrics, "fusion_failed") == 1
    assert ms.get(FIXTURE_MODEL) is old

    monkeypatch.undo()
    _fused(copy_version(store, 1, 3))
    assert ms.scan().loaded == [(FIXTURE_MODEL, 3)]
    assert ms.get(FIXTURE_MODEL).manifest.fusion is not None
    assert ms.describe(FIXTURE_MODEL)["max_points"] == N_PREDICTED + 256
