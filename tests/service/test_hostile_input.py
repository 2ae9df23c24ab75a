"""Hostile input gets a 4xx that says what was wrong, never a 500 (issue 11, item 1), and a manifest
cannot point outside its version folder (item 4)."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest
from svc_testlib import FIXTURE_MODEL, make_settings, serve

from terrain_spec import ManifestError, ModelManifest

BIN = "application/vnd.terrain+bin"  # any type: the JSON header length decides


@pytest.mark.parametrize(
    "path",
    [
        f"/v1/models/{FIXTURE_MODEL}/versions/%C2%B2/predict",  # "²": str.isdigit() says yes, int() says no
        f"/v1/models/{FIXTURE_MODEL}/versions/{'9' * 5000}/predict",  # over int()'s 4300-digit limit
        f"/v2/models/{FIXTURE_MODEL}/versions/%C2%B2/infer",
        f"/v2/models/{FIXTURE_MODEL}/versions/%C2%B2",
    ],
)
def test_odd_versions_are_client_errors(store: Path, path: str) -> None:
    with serve(make_settings(store)) as srv:
        posts = path.endswith(("/predict", "/infer"))
        r = httpx.post(srv.url + path, content=b"\0" * 16) if posts else httpx.get(srv.url + path)
        assert 400 <= r.status_code < 500, (r.status_code, r.text)
        assert r.json()["code"] in ("bad_parameter", "unknown_version"), r.text
        assert httpx.get(srv.url + "/v2/health/live").status_code == 200


def test_v2_json_nested_too_deep_or_with_a_huge_int_is_a_400(store: Path) -> None:
    url = f"/v2/models/{FIXTURE_MODEL}/infer"
    deep = ("[" * 1000 + "]" * 1000).encode()
    huge = json.dumps({"inputs": [{"name": "points", "shape": [1, 4], "datatype": "FP32", "data": [0]}]})
    huge = huge.replace('"shape": [1, 4]', '"shape": [' + "7" * 5000 + ", 4]").encode()
    with serve(make_settings(store)) as srv, httpx.Client(base_url=srv.url, timeout=30) as c:
        for body, headers in (
            (deep, {"Content-Type": "application/json"}),
            (huge, {"Content-Type": "application/json"}),
            (huge + b"\0" * 16, {"Content-Type": BIN, "Inference-Header-Content-Length": str(len(huge))}),
        ):
            r = c.post(url, content=body, headers=headers)
            assert r.status_code == 400, (r.status_code, r.text[:300])
            assert "not valid JSON" in r.json()["detail"] and "Traceback" not in r.text
        odd_length = {"Content-Type": BIN, "Inference-Header-Content-Length": "²".encode("latin-1")}
        r = c.post(url, content=huge, headers=odd_length)
        assert r.status_code == 400, r.text


@pytest.mark.parametrize("model_file", ["../2/model.pt", "/etc/hostname", "."])
def test_a_manifest_cannot_point_outside_its_version_folder(store: Path, model_file: str) -> None:
    vdir = store / FIXTURE_MODEL / "1"
    (store / FIXTURE_MODEL / "2").mkdir()
    (store / FIXTURE_MODEL / "2" / "model.pt").write_bytes((vdir / "model.pt").read_bytes())
    m = ModelManifest.read(vdir)
    m.model_file = model_file
    with pytest.raises(ManifestError, match="outside the version folder"):
        m.verify_file(vdir)
