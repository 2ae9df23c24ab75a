"""A version whose network also takes each point's relative intensity (ModelConfig.bev_intensity,
PreprocessSpec.intensity): exported by the real export, served by the real service, its answer the same as
the TorchScript file's offline on the same x, y, z, intensity rows; a scan without intensities is refused
with a message that says what is missing, and the service stays up, unless the version's manifest says
`missing_intensity: "ones"` (a network trained with intensity dropout), which answers it with relative
intensity 1 everywhere."""

from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
from svc_testlib import export_tiny_net, make_settings, offline_answer, serve
from tiny_configs import tiny_grid

from terrain.model.network import TerrainNet
from terrain_spec import ModelManifest, preprocess

OCTET = {"Content-Type": "application/octet-stream"}
NAME = "pointr-terrain"


@pytest.fixture(scope="module")
def intensity_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("intensity") / "model_store"
    torch.manual_seed(0)
    cfg = tiny_grid(bev_intensity=True)
    net = TerrainNet(cfg).eval()
    with torch.no_grad():  # the intensity input's weights (grown from zero in a fine-tune) made to matter
        net.queries.bev.point[0].weight[:, -1].normal_(0.0, 1.0)
    for version, missing in ((1, "refuse"), (2, "ones")):
        export_tiny_net(root, version, net=net, intensity=True, missing_intensity=missing)
    return root


def test_its_manifest_names_four_input_columns(intensity_store: Path) -> None:
    m = ModelManifest.read(intensity_store / NAME / "1")
    assert m.preprocess.intensity and m.inputs[0].shape == (-1, m.preprocess.n_points, 4)


def test_the_service_feeds_it_the_relative_intensity(intensity_store: Path, real_scan: np.ndarray) -> None:
    vdir = intensity_store / NAME / "1"

    dimmer = real_scan.copy()
    dimmer[:, 3] = np.where(np.arange(len(dimmer)) % 2 == 0, 0.0, dimmer[:, 3])  # other intensities, same x, y, z
    with serve(make_settings(intensity_store, version_policy="all")) as srv, httpx.Client(timeout=60) as c:
        url = f"{srv.url}/v1/models/{NAME}/versions/1/predict"
        answers = []
        for scan in (real_scan, dimmer):
            r = c.post(url, content=scan.tobytes(), headers=OCTET)
            assert r.status_code == 200, r.text
            got = np.frombuffer(r.content, "<f4").reshape(-1, 4)
            want = offline_answer(vdir, scan)
            assert got.shape == want.shape
            np.testing.assert_allclose(got, want, atol=1e-4)
            answers.append(got)
        # the intensities reach the network: the same x, y, z with other intensities answer differently
        assert answers[0].shape != answers[1].shape or not np.allclose(answers[0], answers[1], atol=1e-4)

        r = c.post(f"{url}?fields=xyz", content=np.ascontiguousarray(real_scan[:, :3]).tobytes(), headers=OCTET)
        assert r.status_code == 422 and r.json()["code"] == "needs_intensity"
        assert "intensity" in r.json()["detail"] and "rows of 3 values" in r.json()["detail"]
        assert c.get(f"{srv.url}/v2/health/ready").status_code == 200


def test_a_version_that_takes_missing_intensities_as_ones_answers_rows_of_x_y_z(
    intensity_store: Path, real_scan: np.ndarray
) -> None:
    vdir = intensity_store / NAME / "2"
    m = ModelManifest.read(vdir)
    assert m.preprocess.missing_intensity == "ones"
    ones = real_scan.copy()
    ones[:, 3] = 1.0  # the same relative intensity, 1, as an x, y, z scan is fed
    want = offline_answer(vdir, ones)
    xyz = np.ascontiguousarray(real_scan[:, :3])
    assert np.array_equal(preprocess(xyz, m.preprocess).network_input, preprocess(ones, m.preprocess).network_input)
    with serve(make_settings(intensity_store, version_policy="all")) as srv, httpx.Client(timeout=60) as c:
        r = c.post(f"{srv.url}/v1/models/{NAME}/versions/2/predict?fields=xyz", content=xyz.tobytes(), headers=OCTET)
        assert r.status_code == 200, r.text
        np.testing.assert_allclose(np.frombuffer(r.content, "<f4").reshape(-1, 4), want, atol=1e-4)
