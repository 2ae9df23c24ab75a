"""Property-based fuzzing of every endpoint in the OpenAPI schema: no input may produce a 5xx.

Uses schemathesis' schema loader and strategies with plain hypothesis (its pytest plugin does not run
under this pytest version); bounded to a few examples per operation.
"""

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from svc_testlib import make_settings, serve

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import status_code_conformance  # noqa: E402


def test_no_server_errors_on_any_operation(store: Path) -> None:
    with serve(make_settings(store, max_points=50_000, max_body_bytes=1 << 20)) as srv:
        schema = schemathesis.openapi.from_url(srv.url + "/openapi.json")
        operations = [r.ok() for r in schema.get_all_operations()]
        paths = {op.path for op in operations}
        assert {"/v1/models/{name}/predict", "/v2/models/{name}/infer", "/v2/health/ready", "/metrics"} <= paths

        for op in operations:
            @given(case=op.as_strategy())
            @settings(max_examples=6, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True,
                      database=None)
            def check(case) -> None:
                case.call_and_validate(base_url=srv.url, checks=[not_a_server_error, status_code_conformance])

            check()
        answered = sum(
            s.value for m in srv.runtime.metrics.registry.collect() if m.name == "terrain_request_duration_seconds"
            for s in m.samples if s.name.endswith("_count")
        )
        assert answered >= 20  # the fuzzer's requests really reached the endpoints
