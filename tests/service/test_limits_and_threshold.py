"""Limits at their exact boundary, and a manifest threshold that is not 0.5, through the real HTTP server."""

from __future__ import annotations

import re
import socket
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
from svc_testlib import FIXTURE_MODEL, make_settings, serve, write_version

from terrain_spec import ModelManifest, preprocess
from terrain_spec.store import load_torchscript

OCTET = {"Content-Type": "application/octet-stream"}
MAX_POINTS = 5000


def _scan(n: int, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(1, 50, n), rng.uniform(-25, 25, n), rng.uniform(-1.9, 2, n)])
    return np.column_stack([xyz, np.zeros(n)]).astype("<f4").tobytes()


def _chunks(body: bytes, size: int = 8192):
    for i in range(0, len(body), size):
        yield body[i : i + size]


def test_413_starts_one_row_over_the_point_limit_with_and_without_content_length(store: Path) -> None:
    url_path = f"/v1/models/{FIXTURE_MODEL}/predict"
    with serve(make_settings(store, max_points=MAX_POINTS)) as srv:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            at_limit, over = _scan(MAX_POINTS), _scan(MAX_POINTS + 1)
            assert len(at_limit) == 16 * MAX_POINTS
            assert c.post(url_path, content=at_limit, headers=OCTET).status_code == 200  # exactly the limit
            r = c.post(url_path, content=over, headers=OCTET)
            assert r.status_code == 413 and r.json()["code"] == "too_large", r.text
            # refused from Content-Length alone, naming the size, the limit and what the limit means
            means = f"{MAX_POINTS} points of 16 bytes, {srv.runtime.settings.max_body_bytes} bytes"
            limit = f"the maximum is {16 * MAX_POINTS} bytes ({means})"
            assert r.json()["detail"] == f"body is {16 * MAX_POINTS + 16} bytes; {limit}", r.text
            # chunked (no Content-Length): the limit is enforced while reading, at the same boundary
            assert c.post(url_path, content=_chunks(at_limit), headers=OCTET).status_code == 200
            r = c.post(url_path, content=_chunks(over), headers=OCTET)
            assert r.status_code == 413 and r.json()["code"] == "too_large", r.text
            stopped = f"body exceeds the maximum of {16 * MAX_POINTS} bytes ({means}); stopped reading"
            assert r.json()["detail"] == stopped, r.text


def test_the_manifests_threshold_decides_which_rows_come_back(tmp_path: Path) -> None:
    store = tmp_path / "model_store"
    vdir = write_version(store, 1, threshold=0.8, seed=3)  # seed 3: 3 confidences in [0.5, 0.8)
    manifest = ModelManifest.read(vdir)
    body = _scan(3000, seed=3)
    points = preprocess(np.frombuffer(body, "<f4").reshape(-1, 4), manifest.preprocess).points_xyz
    module = load_torchscript(vdir / "model.pt")
    with torch.inference_mode():
        pred, conf = module(torch.from_numpy(points)[None])
    expected = torch.cat([pred[0], conf[0, :, None]], dim=1)[conf[0] >= 0.8].numpy()
    between = int(((conf >= 0.5) & (conf < 0.8)).sum())
    assert len(expected) > 0 and between > 0, "the fixture needs rows a 0.5 threshold would keep and 0.8 drops"
    with serve(make_settings(store)) as srv:
        r = httpx.post(f"{srv.url}/v1/models/{FIXTURE_MODEL}/predict", content=body, headers=OCTET, timeout=30)
    assert r.status_code == 200, r.text
    rows = np.frombuffer(r.content, "<f4").reshape(-1, 4)
    assert int(r.headers["X-Points"]) == len(expected) == len(rows)
    order = np.lexsort(rows.T[::-1]), np.lexsort(expected.T[::-1])
    np.testing.assert_allclose(rows[order[0]], expected[order[1]], atol=1e-4)
    assert (rows[:, 3] >= 0.8).all()


@pytest.mark.parametrize("n_sent", [0, 16])  # 0: the headers and then nothing, the clock runs from the start
@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_body_that_stops_arriving_is_408_naming_the_bytes_received(store: Path, framing: str, n_sent: int) -> None:
    head = f"POST /v1/models/{FIXTURE_MODEL}/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
    if framing == "chunked":  # one 16-byte chunk (or none), then nothing
        chunk = b"10\r\n" + b"\0" * 16 + b"\r\n" if n_sent else b""
        request = (head + "Transfer-Encoding: chunked\r\n\r\n").encode() + chunk
    else:
        request = (head + "Content-Length: 1600\r\n\r\n").encode() + b"\0" * n_sent
    with serve(make_settings(store, body_timeout_s=0.3)) as srv:
        host, port = srv.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=10) as s:
            s.sendall(request)
            data = b""
            while b"gave up" not in data and (more := s.recv(65536)):  # the head and body may come apart
                data += more
            answer = data.decode(errors="replace")
        assert srv.runtime.pipeline.inflight == 0  # bodies are read before admission: no slot was taken
    assert answer.startswith("HTTP/1.1 408"), answer
    # the elapsed time is at least the timeout; how much more depends on the machine's load
    detail = (rf'"detail":"received {n_sent} body bytes in (0\.[3-9]|[1-9]\d*\.\d) s; a body must arrive within '
              r'0\.3 s \(TERRAIN_BODY_TIMEOUT_S\); gave up"')
    assert re.search(detail, answer), answer
