"""The shipped default model (model_store/pointr-terrain) through the real service, as `python -m service` serves it."""

import json
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest
from scipy.spatial import cKDTree
from svc_testlib import make_settings, serve

from service.config import DEFAULT_MODEL, DEFAULT_MODEL_STORE
from terrain_spec import ModelManifest
from terrain_spec.store import latest_version

OCTET = {"Content-Type": "application/octet-stream"}
pytestmark = pytest.mark.skipif(not (DEFAULT_MODEL_STORE / DEFAULT_MODEL).is_dir(), reason="no shipped model yet")


@pytest.fixture
def shipped_store(tmp_path: Path) -> Path:
    root = tmp_path / "model_store"
    shutil.copytree(DEFAULT_MODEL_STORE / DEFAULT_MODEL, root / DEFAULT_MODEL)
    return root


def latest(store: Path) -> int:
    return latest_version(store / DEFAULT_MODEL)


def test_shipped_model_serves_a_real_scan_and_swaps_versions(shipped_store: Path, real_scan: np.ndarray) -> None:
    v = latest(shipped_store)
    manifest = ModelManifest.read(shipped_store / DEFAULT_MODEL / str(v))
    with serve(make_settings(shipped_store)) as srv:
        url = f"{srv.url}/v1/models/{DEFAULT_MODEL}/predict"
        r = httpx.post(url, content=real_scan.tobytes(), headers=OCTET, timeout=60)
        assert r.status_code == 200 and r.headers["X-Model-Version"] == str(v)
        rows = np.frombuffer(r.content, "<f4").reshape(-1, 4)
        # at most M network points, and a fused version's confirmed baseline points (terrain_spec/fusion.py)
        assert rows.shape[0] == int(r.headers["X-Points"]) <= manifest.max_points
        assert (rows[:, 3] >= manifest.confidence_threshold).all() and np.isfinite(rows).all()
        ext = httpx.post(url, params={"output": "extended"}, content=real_scan.tobytes(), headers=OCTET, timeout=60)
        assert int(ext.headers["X-Points"]) == real_scan.shape[0] + rows.shape[0]

        # a new version = a copied folder (renamed in, manifest version bumped); a broken one = corrupted bytes
        src = shipped_store / DEFAULT_MODEL / str(v)
        for new, corrupt in ((v + 1, True), (v + 2, False)):
            staged = shipped_store.parent / f"staged-{new}"
            shutil.copytree(src, staged)
            m = json.loads((staged / "manifest.json").read_text())
            m["version"] = new
            (staged / "manifest.json").write_text(json.dumps(m))
            if corrupt:
                data = bytearray((staged / manifest.model_file).read_bytes())
                data[len(data) // 2] ^= 0xFF
                (staged / manifest.model_file).write_bytes(bytes(data))
            staged.rename(shipped_store / DEFAULT_MODEL / str(new))
            report = httpx.post(srv.url + "/v1/admin/reload", timeout=120).json()
            if corrupt:
                assert report["refused"][0]["version"] == new and "sha256" in report["refused"][0]["detail"]
            else:
                assert report["loaded"] == [{"name": DEFAULT_MODEL, "version": new}]
        r2 = httpx.post(url, content=real_scan.tobytes(), headers=OCTET, timeout=60)
        assert r2.status_code == 200 and r2.headers["X-Model-Version"] == str(v + 2)
        assert np.allclose(np.frombuffer(r2.content, "<f4").reshape(-1, 4), rows, atol=1e-5)  # same weights


def test_shipped_store_answers_xyz_scans_with_the_highest_version_that_takes_them(
    shipped_store: Path, real_scan: np.ndarray
) -> None:
    """The default version needs intensities (v13, v15); a scan of x, y, z rows goes to `latest_xyz`."""
    from service.model_store import takes_xyz

    versions = sorted(int(p.name) for p in (shipped_store / DEFAULT_MODEL).iterdir() if p.name.isdigit())
    manifests = {v: ModelManifest.read(shipped_store / DEFAULT_MODEL / str(v)) for v in versions}
    xyz_version = max(v for v in versions if takes_xyz(manifests[v]))
    xyz = np.ascontiguousarray(real_scan[:, :3])
    with serve(make_settings(shipped_store)) as srv, httpx.Client(timeout=60) as c:
        (entry,) = c.get(f"{srv.url}/v1/models").json()["models"]
        assert entry["latest"] == versions[-1] and entry["latest_xyz"] == xyz_version
        url = f"{srv.url}/v1/models/{DEFAULT_MODEL}"
        r = c.post(f"{url}/predict", content=real_scan.tobytes(), headers=OCTET)
        assert r.status_code == 200 and r.headers["X-Model-Version"] == str(versions[-1])
        r = c.post(f"{url}/predict?fields=xyz", content=xyz.tobytes(), headers=OCTET)
        assert r.status_code == 200 and r.headers["X-Model-Version"] == str(xyz_version)
        pinned = c.post(f"{url}/versions/{xyz_version}/predict?fields=xyz", content=xyz.tobytes(), headers=OCTET)
        assert pinned.status_code == 200 and pinned.content == r.content
        # a driver that sends zero intensities: as x, y, z rows too (v15 would read relative intensity 1)
        zeros = real_scan.copy()
        zeros[:, 3] = 0.0
        r = c.post(f"{url}/predict", content=zeros.tobytes(), headers=OCTET)
        assert r.status_code == 200 and r.headers["X-Model-Version"] == str(xyz_version)
        assert r.content == pinned.content


def test_shipped_model_batched_forward_equals_single_forwards(shipped_store: Path, real_scan: np.ndarray) -> None:
    from service.model_store import ModelStore
    from terrain_spec import preprocess

    store = ModelStore(shipped_store)
    store.scan()
    lm = store.get(DEFAULT_MODEL)
    xs = np.stack([preprocess(real_scan[i::4], lm.manifest.preprocess).network_input for i in range(4)])  # (4, n, 3|4)
    pred_b, conf_b = lm.forward(xs)
    thr = lm.manifest.confidence_threshold
    for i in range(4):
        pred_1, conf_1 = lm.forward(xs[i : i + 1])
        # The model picks its best-scored anchor cells with a top-k: cells whose scores tie within
        # float32 rounding (which differs with the batch shape) may come out in another order, or
        # swap at the k-th place. So compare what the service returns: the kept points, as sets.
        keep_b, keep_1 = conf_b[i] >= thr, conf_1[0] >= thr
        assert keep_b.sum() == keep_1.sum() > 0
        dist, j = cKDTree(pred_b[i][keep_b]).query(pred_1[0][keep_1])
        assert dist.max() < 1e-4  # metres; float32 rounding only
        np.testing.assert_allclose(conf_b[i][keep_b][j], conf_1[0][keep_1], atol=1e-4)
