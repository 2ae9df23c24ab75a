"""New versions swap in under load with zero failed requests; broken versions are refused, the old one serves."""

import json
import threading
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
from svc_testlib import FIXTURE_MODEL, make_settings, serve, wait_for, write_version

OCTET = {"Content-Type": "application/octet-stream"}


def stage_version(store: Path, version: int, seed: int, bad_sha256: bool = False) -> Path:
    """Write a version beside the store, then rename it in: it appears atomically, as a deploy would do it.
    `bad_sha256`: its manifest names another file hash, written before the rename (a poller that saw the
    version in between would load a good one)."""
    staged = write_version(store.parent / "staging", version, seed=seed)
    if bad_sha256:
        m = json.loads((staged / "manifest.json").read_text())
        m["sha256"] = "f" * 64
        (staged / "manifest.json").write_text(json.dumps(m))
    dst = store / FIXTURE_MODEL / str(version)
    dst.parent.mkdir(parents=True, exist_ok=True)
    staged.rename(dst)
    return dst


def test_hot_swap_under_load_and_broken_version_refused(store: Path, real_scan: np.ndarray) -> None:
    body = real_scan[:20000].tobytes()
    # no wait budget: a stall of the shared machine may shed a request with 503 (tests/reliability checks
    # that rule); here every request must be answered across the swaps
    with serve(make_settings(store, poll_interval_s=0.05, max_queue_wait_ms=0)) as srv:
        statuses: Counter[int] = Counter()
        versions: list[str] = []
        stop = threading.Event()
        lock = threading.Lock()

        def client() -> None:
            with httpx.Client(base_url=srv.url, timeout=60) as c:
                while not stop.is_set():
                    r = c.post(f"/v1/models/{FIXTURE_MODEL}/predict", content=body, headers=OCTET)
                    with lock:
                        statuses[r.status_code] += 1
                        versions.append(r.headers.get("X-Model-Version", r.text))

        def served(v: str, n: int = 5) -> bool:
            with lock:
                return versions.count(v) >= n

        def refused() -> float:
            return srv.runtime.metrics.registry.get_sample_value(
                "terrain_model_versions_refused_total", {"model": FIXTURE_MODEL, "reason": "bad_hash"}) or 0.0

        threads = [threading.Thread(target=client) for _ in range(4)]
        for t in threads:
            t.start()
        try:
            wait_for(lambda: served("1"), "requests served by version 1")
            stage_version(store, 2, seed=2)
            wait_for(lambda: served("2"), "requests served by version 2 after the swap")
            stage_version(store, 3, seed=3, bad_sha256=True)
            wait_for(lambda: refused() == 1, "version 3 to be refused")
            with lock:
                n_before = versions.count("2")
            wait_for(lambda: served("2", n_before + 5), "version 2 to keep serving after the refusal")
        finally:
            stop.set()
            for t in threads:
                t.join(60)
        assert set(statuses) == {200}, statuses  # zero failed requests
        assert set(versions) == {"1", "2"}
        i_first_2 = versions.index("2")
        assert "1" not in versions[i_first_2 + 8:]  # after the swap (and the requests in flight) only version 2
        assert httpx.get(srv.url + "/v1/models").json()["models"][0]["versions"] == [2]


def test_reload_endpoint_reports_loaded_and_refused(store: Path, real_scan: np.ndarray) -> None:
    with serve(make_settings(store)) as srv:
        stage_version(store, 2, seed=2)
        (store / FIXTURE_MODEL / "5").mkdir()  # no manifest
        report = httpx.post(srv.url + "/v1/admin/reload").json()
        assert report["loaded"] == [{"name": FIXTURE_MODEL, "version": 2}]
        assert report["unloaded"] == [{"name": FIXTURE_MODEL, "version": 1}]
        assert report["refused"][0]["version"] == 5 and "no manifest.json" in report["refused"][0]["detail"]
        r = httpx.post(f"{srv.url}/v1/models/{FIXTURE_MODEL}/predict", content=real_scan[:20000].tobytes(),
                       headers=OCTET)
        assert r.status_code == 200 and r.headers["X-Model-Version"] == "2"


def test_not_ready_without_a_model_until_one_appears(tmp_path: Path) -> None:
    store = tmp_path / "model_store"
    store.mkdir()
    with serve(make_settings(store)) as srv:
        r = httpx.get(srv.url + "/v2/health/ready")
        assert r.status_code == 503 and httpx.get(srv.url + "/v2/health/live").status_code == 200
        r = httpx.post(f"{srv.url}/v1/models/{FIXTURE_MODEL}/predict", content=b"\0" * 16, headers=OCTET)
        assert r.status_code == 404 and r.json()["code"] == "unknown_model"
        stage_version(store, 1, seed=1)
        httpx.post(srv.url + "/v1/admin/reload")
        assert httpx.get(srv.url + "/v2/health/ready").status_code == 200
