"""An intensity version as the default: a scan of x, y, z rows with no version pinned goes to the highest
version that takes x, y, z (ModelStore.get), so clients without intensities keep an answer, and so does a
scan whose intensity column tells nothing (constant, all zeros); a scan with intensities gets the highest
version. Real exports, the real service on a socket, both HTTP protocols."""

import json
import shutil
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from svc_testlib import export_tiny_net, free_port, make_settings, offline_answer, open_zenoh_client, serve

from service.model_store import ModelStore, takes_xyz
from terrain_spec import ModelManifest, PreprocessSpec

OCTET = {"Content-Type": "application/octet-stream"}
NAME = "pointr-terrain"


@pytest.fixture(scope="module")
def store_xyz_then_intensity(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """v1 takes x, y, z; v2 needs intensities (refuses x, y, z scans)."""
    root = tmp_path_factory.mktemp("routing") / "model_store"
    export_tiny_net(root, 1, intensity=False)
    export_tiny_net(root, 2, intensity=True, seed=1)
    return root


def test_takes_xyz_reads_the_preprocessing(store_xyz_then_intensity: Path) -> None:
    v1, v2 = (ModelManifest.read(store_xyz_then_intensity / NAME / str(v)) for v in (1, 2))
    assert takes_xyz(v1) and not takes_xyz(v2)
    v2.preprocess = PreprocessSpec(**{**v2.preprocess.to_dict(), "missing_intensity": "ones"})
    assert takes_xyz(v2)


def test_latest_loads_the_highest_and_the_highest_that_takes_xyz(tmp_path: Path,
                                                                 store_xyz_then_intensity: Path) -> None:
    root = tmp_path / "model_store"
    shutil.copytree(store_xyz_then_intensity, root)
    store = ModelStore(root)
    store.scan()
    assert store.versions(NAME) == [1, 2]
    assert store.get(NAME).version == 2 and store.get(NAME, xyz_only=True).version == 1
    assert store.describe(NAME)["latest"] == 2 and store.describe(NAME)["latest_xyz"] == 1
    # a pinned version is what it is, x, y, z or not
    assert store.get(NAME, 2, xyz_only=True).version == 2

    # another intensity version on top: v1 stays the x, y, z one, v2 (intensity, not the highest) goes
    export_tiny_net(root, 3, intensity=True, seed=2)
    report = store.scan()
    assert store.versions(NAME) == [1, 3] and report.unloaded == [(NAME, 2)] and report.loaded == [(NAME, 3)]
    # a version that takes x, y, z on top of all: it alone is loaded
    export_tiny_net(root, 4, intensity=False, seed=3)
    store.scan()
    assert store.versions(NAME) == [4] and store.describe(NAME)["latest_xyz"] == 4


def test_only_intensity_versions_refuse_xyz_scans_with_the_reason(tmp_path: Path,
                                                                  store_xyz_then_intensity: Path) -> None:
    root = tmp_path / "model_store"
    (root / NAME).mkdir(parents=True)
    shutil.copytree(store_xyz_then_intensity / NAME / "2", root / NAME / "2")
    store = ModelStore(root)
    store.scan()
    assert store.get(NAME, xyz_only=True).version == 2 and store.describe(NAME)["latest_xyz"] is None
    with serve(make_settings(root)) as srv, httpx.Client(timeout=60) as c:
        r = c.post(f"{srv.url}/v1/models/{NAME}/predict?fields=xyz", content=np.zeros((600, 3), "<f4").tobytes(),
                   headers=OCTET)
        assert r.status_code == 422 and r.json()["code"] == "needs_intensity", r.text


def test_the_service_routes_xyz_scans_to_the_version_that_takes_them(store_xyz_then_intensity: Path,
                                                                     real_scan: np.ndarray) -> None:
    root = store_xyz_then_intensity
    xyz = np.ascontiguousarray(real_scan[:, :3])
    with serve(make_settings(root)) as srv, httpx.Client(timeout=60) as c:
        models = c.get(f"{srv.url}/v1/models").json()["models"]
        assert [(m["name"], m["versions"], m["latest"], m["latest_xyz"]) for m in models] == [(NAME, [1, 2], 2, 1)]
        url = f"{srv.url}/v1/models/{NAME}/predict"
        cases = [  # (query, body, the version that must answer, the rows it answers offline)
            ("", real_scan, 2, offline_answer(root / NAME / "2", real_scan)),
            ("?fields=xyz", xyz, 1, offline_answer(root / NAME / "1", xyz)),
        ]
        for query, body, version, want in cases:
            r = c.post(url + query, content=body.tobytes(), headers=OCTET)
            assert r.status_code == 200, r.text
            assert r.headers["X-Model-Version"] == str(version)
            got = np.frombuffer(r.content, "<f4").reshape(-1, 4)
            assert got.shape == want.shape
            np.testing.assert_allclose(got, want, atol=1e-4)

        # intensities that tell nothing (a driver that sends zeros, or one value): answered as x, y, z rows
        for value in (0.0, 0.25):
            flat = real_scan.copy()
            flat[:, 3] = value
            r = c.post(url, content=flat.tobytes(), headers=OCTET)
            assert r.status_code == 200 and r.headers["X-Model-Version"] == "1", r.text
            np.testing.assert_allclose(np.frombuffer(r.content, "<f4").reshape(-1, 4),
                                       offline_answer(root / NAME / "1", flat), atol=1e-4)
        pinned = c.post(f"{srv.url}/v1/models/{NAME}/versions/2/predict", content=flat.tobytes(), headers=OCTET)
        assert pinned.status_code == 200 and pinned.headers["X-Model-Version"] == "2"

        # pinned: the intensity version itself, which refuses x, y, z rows and says why
        r = c.post(f"{srv.url}/v1/models/{NAME}/versions/2/predict?fields=xyz", content=xyz.tobytes(), headers=OCTET)
        assert r.status_code == 422 and r.json()["code"] == "needs_intensity"

        # the KServe v2 protocol: an (N, 3) tensor is a scan of x, y, z rows
        for cols, version in ((3, 1), (4, 2)):
            rows = np.ascontiguousarray(real_scan[:2000, :cols])
            head = json.dumps({"inputs": [{"name": "points", "datatype": "FP32", "shape": list(rows.shape),
                                           "parameters": {"binary_data_size": rows.nbytes}}]}).encode()
            r = c.post(f"{srv.url}/v2/models/{NAME}/infer", content=head + rows.tobytes(),
                       headers={**OCTET, "Inference-Header-Content-Length": str(len(head))})
            assert r.status_code == 200, r.text
            assert r.headers["X-Model-Version"] == str(version)


def test_a_refused_xyz_scan_is_labelled_with_the_version_it_went_to(store_xyz_then_intensity: Path) -> None:
    """The error metrics of an x, y, z request name the version that would have answered it (v1), over HTTP,
    Zenoh queries and Zenoh streams alike, not the latest (v2)."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    few = np.tile(np.array([[5.0, 0.0, -1.0]], "<f4"), (10, 1)).tobytes()  # 10 points: 422 too_few_points
    settings = make_settings(store_xyz_then_intensity, zenoh_enabled=True, zenoh_listen=[endpoint])
    with serve(settings) as srv, httpx.Client(timeout=60) as c:
        r = c.post(f"{srv.url}/v1/models/{NAME}/predict?fields=xyz", content=few, headers=OCTET)
        assert r.status_code == 422 and r.json()["code"] == "too_few_points"
        session = open_zenoh_client(endpoint, queryable_key=f"terrain/{NAME}/predict",
                                    stream_key="robot/probe/lidar/points")
        try:
            replies = list(session.get(f"terrain/{NAME}/predict?fields=xyz", payload=few, timeout=30.0))
            session.put("robot/r1/lidar/points", few, attachment=b'{"fields": "xyz"}')  # a stream scan, refused too
            deadline = time.monotonic() + 30
            while 'transport="zenoh_stream"' not in c.get(f"{srv.url}/metrics").text:
                assert time.monotonic() < deadline, "the refused stream scan was not recorded"
                time.sleep(0.05)
        finally:
            session.close()
        assert len(replies) == 1 and replies[0].err is not None
        assert isinstance(replies[0].err, zenoh.ReplyError)
        metrics = c.get(f"{srv.url}/metrics").text
        for transport in ("http", "zenoh", "zenoh_stream"):
            line = next(m for m in metrics.splitlines() if m.startswith("terrain_request_duration_seconds_count")
                        and f'transport="{transport}"' in m and 'outcome="too_few_points"' in m)
            assert f'model="{NAME}"' in line and 'version="1"' in line, line
