"""A fused version (a manifest with `fusion`, v10 on) through the real service: its answer is the network's
kept points plus the baseline's points they confirm, as `terrain_spec.fuse` computes it offline, and a
request's threshold moves both."""

import json
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from svc_testlib import make_settings, serve

from service.config import DEFAULT_MODEL, DEFAULT_MODEL_STORE
from terrain_spec import ModelManifest, baseline_evidence, baseline_points, fuse, preprocess
from terrain_spec.fusion import vetoed
from terrain_spec.store import load_torchscript, version_numbers

OCTET = {"Content-Type": "application/octet-stream"}
FUSED = [v for v in version_numbers(DEFAULT_MODEL_STORE / DEFAULT_MODEL)
         if "fusion" in json.loads((DEFAULT_MODEL_STORE / DEFAULT_MODEL / str(v) / "manifest.json").read_text())]
pytestmark = pytest.mark.skipif(not FUSED, reason="no fused version in the shipped store")


@pytest.fixture(scope="module")
def fused_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store holding the newest fused version alone."""
    root = tmp_path_factory.mktemp("fused") / "model_store"
    shutil.copytree(DEFAULT_MODEL_STORE / DEFAULT_MODEL / str(FUSED[-1]), root / DEFAULT_MODEL / str(FUSED[-1]))
    return root


def offline(store: Path, scan: np.ndarray, threshold: float | None = None) -> tuple[np.ndarray, int]:
    """((K, 4) x, y, z, confidence: what the version should answer, computed without the service;
    how many of them are the network's own)."""
    vdir = store / DEFAULT_MODEL / str(FUSED[-1])
    m = ModelManifest.read(vdir)
    assert m.fusion is not None
    module = load_torchscript(vdir / m.model_file)
    with torch.inference_mode():
        pred, conf = module(torch.from_numpy(preprocess(scan, m.preprocess).network_input)[None])
    thr = m.confidence_threshold if threshold is None else threshold
    base_xyz, veto_bev = baseline_evidence(scan, m.fusion)  # veto_bev None unless the manifest has a veto
    xyz, c = fuse(pred[0].numpy(), conf[0].numpy(), thr, base_xyz, m.fusion.gap_m, veto_bev)
    return np.concatenate([xyz, c[:, None]], axis=1), int((conf[0] >= thr).sum())


def assert_same_points(got: np.ndarray, want: np.ndarray) -> None:
    assert got.shape == want.shape and got.shape[0] > 0
    dist, j = cKDTree(want[:, :3]).query(got[:, :3])
    assert dist.max() < 1e-4  # metres: float32 rounding of the forward's threads only
    np.testing.assert_allclose(got[:, 3], want[j, 3], atol=1e-4)


def test_the_service_answers_the_fused_points(fused_store: Path, real_scan: np.ndarray) -> None:
    m = ModelManifest.read(fused_store / DEFAULT_MODEL / str(FUSED[-1]))
    with serve(make_settings(fused_store)) as srv:
        url = f"{srv.url}/v1/models/{DEFAULT_MODEL}/predict"
        r = httpx.post(url, content=real_scan.tobytes(), headers=OCTET, timeout=60)
        assert r.status_code == 200, r.text
        rows = np.frombuffer(r.content, "<f4").reshape(-1, 4)
        want, n_network = offline(fused_store, real_scan)
        assert_same_points(rows, want)
        assert rows.shape[0] > n_network > 0  # the network's kept points and the baseline points they confirm
        assert (rows[:, 3] >= m.confidence_threshold).all()
        assert m.fusion is not None
        if m.fusion.veto != "none":  # v12 on: no answered point where the scan sees something that is not road
            veto_bev = baseline_evidence(real_scan, m.fusion)[1]
            assert veto_bev is not None and veto_bev.any() and not vetoed(rows[:, :3], veto_bev).any()
        # the baseline's own run time is reported beside the stages, and counted in its histogram
        timing = dict(part.split(";dur=") for part in r.headers["Server-Timing"].split(", "))
        assert set(timing) == {"queue", "preprocess", "inference", "baseline", "total"}
        assert 0 < float(timing["baseline"]) < float(timing["total"])
        scrape = httpx.get(f"{srv.url}/metrics", timeout=10).text
        assert f'terrain_baseline_seconds_count{{model="{DEFAULT_MODEL}",version="{FUSED[-1]}"}} 1.0' in scrape

        # a request's threshold cuts the network's points and with them what they confirm
        hi = httpx.post(url, params={"threshold": 0.5}, content=real_scan.tobytes(), headers=OCTET, timeout=60)
        assert hi.status_code == 200 and float(hi.headers["X-Confidence-Threshold"]) == 0.5
        rows_hi = np.frombuffer(hi.content, "<f4").reshape(-1, 4)
        assert_same_points(rows_hi, offline(fused_store, real_scan, 0.5)[0])
        assert rows_hi.shape[0] < rows.shape[0]

        ext = httpx.post(url, params={"output": "extended"}, content=real_scan.tobytes(), headers=OCTET, timeout=60)
        assert int(ext.headers["X-Points"]) == real_scan.shape[0] + rows.shape[0]


def test_a_scan_with_no_road_in_view_gets_the_networks_answer_alone(fused_store: Path) -> None:
    """Points everywhere but no ground the baseline can find (a cloud of points 1-3 m above the sensor):
    the baseline gives nothing, and the answer is still a 200."""
    rng = np.random.default_rng(0)
    scan = np.column_stack([rng.uniform(1, 50, 5000), rng.uniform(-25, 25, 5000), rng.uniform(1, 3, 5000),
                            np.zeros(5000)]).astype(np.float32)
    m = ModelManifest.read(fused_store / DEFAULT_MODEL / str(FUSED[-1]))
    assert m.fusion is not None and baseline_points(scan, m.fusion).shape == (0, 3)
    with serve(make_settings(fused_store)) as srv:
        r = httpx.post(f"{srv.url}/v1/models/{DEFAULT_MODEL}/predict", content=scan.tobytes(), headers=OCTET,
                       timeout=60)
        assert r.status_code == 200, r.text
        assert_same_points_or_empty(np.frombuffer(r.content, "<f4").reshape(-1, 4), offline(fused_store, scan)[0])


def assert_same_points_or_empty(got: np.ndarray, want: np.ndarray) -> None:
    if want.shape[0] == 0:
        assert got.shape == (0, 4)
    else:
        assert_same_points(got, want)
