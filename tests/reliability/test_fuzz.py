"""Generated bad input against `python -m service` (issue 11, "must show"): a bounded run of the fuzzer
of bench/fuzz.py (600 HTTP requests, 100 Zenoh queries, 60 stream samples, a fixed seed). No 5xx, no
hang, healthy after every batch."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
from fuzz_run import FUZZ_SERVICE_ENV, FuzzPlan, HttpTarget, run_all
from service_proc import ServiceProcess
from svc_testlib import write_version

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    tmp = tmp_path_factory.mktemp("fuzz")
    write_version(tmp / "model_store", 1)
    svc = ServiceProcess(tmp / "model_store", tmp / "service.log", timeout_s=90, **FUZZ_SERVICE_ENV)
    try:
        yield svc
    finally:
        svc.stop()


def test_generated_bad_input_gets_no_5xx_and_no_hang(service: ServiceProcess) -> None:
    plan = FuzzPlan(
        n_http=600,
        n_queries=100,
        n_samples=60,
        seed=11,
        batch_http=150,
        batch_queries=50,
        batch_samples=30,
        workers=8,
        timeout_s=10.0,
    )
    result = run_all(plan, HttpTarget(service.url, lambda: service.proc.poll() is None), service.zenoh_endpoint)
    for part in ("http", "zenoh_queries", "zenoh_streams"):
        tally = result[part]
        report = json.dumps({k: tally[k] for k in ("fault_examples", "by_category")}, indent=1)[:6000]
        assert tally["faults"] == 0 and tally["unhealthy_batches"] == 0, f"{part}: {report}\n{service.log_tail()}"
        assert tally["hangs"] == 0
    http = result["http"]
    assert http["requests"] >= 600  # kept-alive cases add their follow-up requests
    assert http["answers_5xx"] == http["answers_504_deadline_asked"]  # only 504s a short deadline asked for
    kinds = {"native_lengths", "v2_json", "v2_bomb", "lying_length", "chunked", "slow", "raw", "keepalive"}
    assert set(http["by_category"]) >= kinds
    assert result["zenoh_queries"]["requests"] >= 100
    assert result["zenoh_streams"]["requests"] >= 60
