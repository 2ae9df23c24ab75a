"""Open Inference Protocol v2: the official tritonclient.http client, unchanged, against a real server."""

import json
from pathlib import Path

import httpx
import numpy as np
import pytest
from svc_testlib import FIXTURE_MODEL, make_settings, serve

tritonclient_http = pytest.importorskip("tritonclient.http")
from tritonclient.utils import InferenceServerException  # noqa: E402


@pytest.fixture
def server(store: Path):
    with serve(make_settings(store, max_points=200_000)) as srv:
        yield srv


@pytest.fixture
def client(server):
    c = tritonclient_http.InferenceServerClient(server.url.removeprefix("http://"), network_timeout=60)
    yield c
    c.close()


def _input(points: np.ndarray, binary: bool = True):
    inp = tritonclient_http.InferInput("points", list(points.shape), "FP32")
    inp.set_data_from_numpy(points, binary_data=binary)
    return inp


def test_health_and_metadata(client) -> None:
    assert client.is_server_live() and client.is_server_ready()
    assert client.is_model_ready(FIXTURE_MODEL) and client.is_model_ready(FIXTURE_MODEL, "1")
    assert not client.is_model_ready("nope") and not client.is_model_ready(FIXTURE_MODEL, "3")
    meta = client.get_model_metadata(FIXTURE_MODEL)
    assert meta["name"] == FIXTURE_MODEL and meta["versions"] == ["1"]
    assert meta["inputs"][0]["name"] == "points" and meta["inputs"][0]["datatype"] == "FP32"
    assert [o["name"] for o in meta["outputs"]] == ["predicted", "extended"]
    assert client.get_model_metadata(FIXTURE_MODEL, "1")["name"] == FIXTURE_MODEL
    assert "binary_tensor_data" in client.get_server_metadata()["extensions"]


def test_infer_binary_and_json_equal_the_native_api(server, client, real_scan: np.ndarray) -> None:
    native = httpx.post(f"{server.url}/v1/models/{FIXTURE_MODEL}/predict", content=real_scan.tobytes(),
                        headers={"Content-Type": "application/octet-stream"}, timeout=60)
    expected = np.frombuffer(native.content, "<f4").reshape(-1, 4)

    outputs = [tritonclient_http.InferRequestedOutput("predicted", binary_data=True)]
    res = client.infer(FIXTURE_MODEL, [_input(real_scan)], outputs=outputs)
    assert res.get_response()["model_version"] == "1"
    np.testing.assert_allclose(res.as_numpy("predicted"), expected, rtol=1e-6, atol=1e-6)

    small = real_scan[:3000]  # JSON tensors, both outputs, pinned version, [N, 3] input
    xyz = np.ascontiguousarray(small[:, :3])
    res = client.infer(FIXTURE_MODEL, [_input(xyz, binary=False)], model_version="1", outputs=[
        tritonclient_http.InferRequestedOutput("predicted", binary_data=False),
        tritonclient_http.InferRequestedOutput("extended", binary_data=False),
    ])
    pred, ext = res.as_numpy("predicted"), res.as_numpy("extended")
    assert pred.shape[1] == 4 and ext.shape == (3000 + pred.shape[0], 4)
    assert np.allclose(ext[:3000, :3], xyz) and (ext[:3000, 3] == 0).all() and (ext[3000:, 3] == 1).all()

    res = client.infer(FIXTURE_MODEL, [_input(small)])  # no outputs requested: all of them, binary
    pred_all, ext_all = res.as_numpy("predicted"), res.as_numpy("extended")
    assert pred_all.ndim == 2 and pred_all.shape[1] == 4 and ext_all.shape == (3000 + pred_all.shape[0], 4)
    np.testing.assert_array_equal(ext_all[3000:, :3], pred_all[:, :3])  # extended = the scan, then predictions


@pytest.mark.parametrize(
    ("make", "status", "text"),
    [
        (lambda: _input(np.zeros((10, 4), np.float32)), "422", "at least 32"),
        (lambda: _input(np.zeros((10, 5), np.float32)), "400", "[N, 4] or [N, 3]"),
        (lambda: _bad_dtype(), "400", "FP32"),
    ],
)
def test_errors_reach_the_client_with_status_and_message(client, make, status: str, text: str) -> None:
    with pytest.raises(InferenceServerException) as exc:
        client.infer(FIXTURE_MODEL, [make()])
    assert exc.value.status() == status and text in exc.value.message()


def _bad_dtype():
    inp = tritonclient_http.InferInput("points", [10, 4], "FP64")
    inp.set_data_from_numpy(np.zeros((10, 4), np.float64))
    return inp


def test_unknown_model_and_version(client) -> None:
    inp = _input(np.zeros((100, 4), np.float32))
    with pytest.raises(InferenceServerException) as exc:
        client.infer("nope", [inp])
    assert exc.value.status() == "404" and "unknown model" in exc.value.message()
    with pytest.raises(InferenceServerException) as exc:
        client.infer(FIXTURE_MODEL, [inp], model_version="9")
    assert exc.value.status() == "404" and "no loaded version 9" in exc.value.message()


SHORT_BINARY = json.dumps(
    {"inputs": [{"name": "points", "datatype": "FP32", "shape": [2, 4], "parameters": {"binary_data_size": 32}}]}
).encode()  # announces 32 bytes of tensor data, 8 follow


def test_raw_protocol_errors_are_4xx_json(server) -> None:
    url = f"{server.url}/v2/models/{FIXTURE_MODEL}/infer"
    for body, headers, code, text in [
        (b"not json", {}, "bad_request", "not valid JSON"),
        (b'{"inputs": []}', {}, "bad_request", "exactly one input named 'points'"),
        (SHORT_BINARY + b"\0" * 8, {"Inference-Header-Content-Length": str(len(SHORT_BINARY))}, "bad_length",
         "32 bytes"),
        (b'{"inputs": [{"name": "points", "datatype": "FP32", "shape": [1, 4], "data": [1, 2]}]}', {}, "bad_length",
         "needs 4 values, got 2"),
        (b"{}", {"Inference-Header-Content-Length": "999"}, "bad_request", "is 999 but the body has 2 bytes"),
    ]:  # fmt: skip
        r = httpx.post(url, content=body, headers=headers)
        assert r.status_code == 400, (body, r.text)
        err = r.json()
        assert err["code"] == code and text in err["error"] and err["error"] == err["detail"], r.text


def test_large_json_tensors_in_and_out(client, real_scan: np.ndarray) -> None:
    """A whole scan as JSON (MBs, parsed and encoded off the event loop) equals the binary answer."""
    ext = [tritonclient_http.InferRequestedOutput("extended", binary_data=False)]
    res_json = client.infer(FIXTURE_MODEL, [_input(real_scan, binary=False)], outputs=ext)
    ext_bin = [tritonclient_http.InferRequestedOutput("extended", binary_data=True)]
    res_bin = client.infer(FIXTURE_MODEL, [_input(real_scan, binary=True)], outputs=ext_bin)
    a, b = res_json.as_numpy("extended"), res_bin.as_numpy("extended")
    assert a.shape == b.shape and a.shape[0] > real_scan.shape[0]
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_a_threshold_parameter_replaces_the_manifests_and_is_answered(server, real_scan: np.ndarray) -> None:
    """`parameters.threshold` (confidence in [0, 1]) cuts the rows; the response says which one was used."""
    url = f"{server.url}/v2/models/{FIXTURE_MODEL}/infer"
    pts = real_scan.astype(np.float32)

    def infer(params: dict) -> httpx.Response:
        req = {"inputs": [{"name": "points", "datatype": "FP32", "shape": list(pts.shape),
                           "data": pts.reshape(-1).tolist()}], "parameters": params}  # fmt: skip
        return httpx.post(url, content=json.dumps(req), timeout=60)

    every, some = infer({"threshold": 0.0}).json(), infer({"threshold": 0.6}).json()
    assert every["parameters"]["threshold"] == 0.0 and some["parameters"]["threshold"] == 0.6
    conf_every = np.asarray(every["outputs"][0]["data"]).reshape(-1, 4)[:, 3]
    conf_some = np.asarray(some["outputs"][0]["data"]).reshape(-1, 4)[:, 3]
    assert len(conf_some) == int(np.count_nonzero(conf_every >= 0.6)) and np.all(conf_some >= 0.6)
    for bad in (1.5, "0.5", True):
        r = infer({"threshold": bad})
        assert r.status_code == 422 and r.json()["code"] == "bad_parameter", r.text
        assert "threshold must be a number in [0, 1]" in r.json()["detail"], r.text
