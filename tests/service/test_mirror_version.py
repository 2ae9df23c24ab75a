"""A version exported with test-time mirroring (terrain/model/mirror.py): the real export writes a file that
answers 2 M points per scan, the real service loads it without knowing about mirroring (the manifest's
outputs say 2 M) and answers as the file does offline, one scan at a time and in a batch."""

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from svc_testlib import export_tiny_net, make_settings, offline_answer, serve
from tiny_configs import tiny_grid

from terrain_spec import ModelManifest

OCTET = {"Content-Type": "application/octet-stream"}
NAME = "pointr-terrain"


@pytest.fixture(scope="module")
def mirror_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("mirror") / "model_store"
    export_tiny_net(root, mirror_support_px=2)
    return root


def test_the_service_answers_a_mirrored_version_as_its_file_does(mirror_store: Path, real_scan: np.ndarray) -> None:
    vdir = mirror_store / NAME / "1"
    assert ModelManifest.read(vdir).n_predicted == 2 * tiny_grid().n_predicted
    scans = [real_scan, real_scan[::2].copy()]

    with serve(make_settings(mirror_store, max_batch_size=2, max_queue_delay_ms=50)) as srv, \
            httpx.Client(timeout=60) as c:
        url = f"{srv.url}/v1/models/{NAME}/predict"

        def ask(scan: np.ndarray) -> np.ndarray:
            r = c.post(url, content=scan.tobytes(), headers=OCTET)
            assert r.status_code == 200, r.text
            return np.frombuffer(r.content, "<f4").reshape(-1, 4)

        for scan in scans:  # one at a time
            np.testing.assert_allclose(ask(scan), offline_answer(vdir, scan), atol=1e-4)
        with ThreadPoolExecutor(2) as pool:  # together, so that the batcher may stack them
            for scan, got in zip(scans, pool.map(ask, scans), strict=True):
                np.testing.assert_allclose(got, offline_answer(vdir, scan), atol=1e-4)
