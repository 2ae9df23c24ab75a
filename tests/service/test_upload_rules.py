"""The upload rules of service/http/body.py without a server: when the next body bytes are due (the rate
rule, `UploadPolicy`), the 408 / 400 a stalled or vanished upload gets, and the upload places (`UploadGate`).
Through real sockets: tests/reliability/test_slow_clients.py."""

from __future__ import annotations

import re
import time

import pytest
from starlette.requests import ClientDisconnect

from service.config import Settings
from service.errors import ServiceError
from service.http.body import UploadGate, UploadPolicy, _body_read_errors

RATE = UploadPolicy(timeout_s=30.0, grace_s=2.0, min_rate_bps=1000.0)


def test_without_a_rate_the_next_bytes_are_due_by_the_absolute_timeout() -> None:
    p = UploadPolicy(timeout_s=30.0, grace_s=2.0, min_rate_bps=0.0)
    assert p.deadline(100.0, 0) == p.deadline(100.0, 10**9) == 130.0


def test_with_a_rate_the_next_bytes_are_due_after_the_grace_plus_what_arrived_at_that_rate_never_past_the_timeout():
    assert RATE.deadline(100.0, 0) == 102.0
    assert RATE.deadline(100.0, 5000) == 107.0  # 5000 bytes at 1000 bytes/s buy 5 s more
    assert RATE.deadline(100.0, 28_000) == 130.0  # exactly the cap
    assert RATE.deadline(100.0, 50_000) == 130.0


def test_the_policy_is_the_settings_body_timeout_grace_and_rate() -> None:
    s = Settings(body_timeout_s=12.0, upload_grace_s=3.0, min_upload_rate_bps=5000.0)
    assert UploadPolicy.from_settings(s) == UploadPolicy(timeout_s=12.0, grace_s=3.0, min_rate_bps=5000.0)


def _error(policy: UploadPolicy, exc: BaseException, elapsed_s: float, n_received: int = 1234) -> ServiceError:
    with (
        pytest.raises(ServiceError) as info,
        _body_read_errors(lambda: n_received, time.monotonic() - elapsed_s, policy),
    ):
        raise exc
    return info.value


def test_a_slow_body_is_408_naming_the_rate_rule_before_the_timeout_and_the_timeout_at_it() -> None:
    e = _error(RATE, TimeoutError(), 5.0)
    assert (e.status, e.code) == (408, "request_timeout")
    assert re.fullmatch(
        r"received 1234 body bytes in 5\.\d s; after a grace of 2 s a body must arrive at 1000 bytes/s or more "
        r"\(TERRAIN_UPLOAD_GRACE_S, TERRAIN_MIN_UPLOAD_RATE_BPS\); gave up",
        e.detail,
    ), e.detail
    timeout = "a body must arrive within 30 s (TERRAIN_BODY_TIMEOUT_S); gave up"
    at_cap = _error(RATE, TimeoutError(), 30.0)  # the absolute cap ended it, whatever the rate
    assert (at_cap.status, at_cap.code) == (408, "request_timeout") and at_cap.detail.endswith(timeout), at_cap.detail
    no_rate = _error(UploadPolicy(timeout_s=30.0, grace_s=2.0, min_rate_bps=0.0), TimeoutError(), 5.0)
    assert re.fullmatch(r"received 1234 body bytes in 5\.\d s; " + re.escape(timeout), no_rate.detail), no_rate.detail


def test_a_client_that_leaves_mid_body_is_400_client_disconnected_with_the_bytes_received() -> None:
    e = _error(RATE, ClientDisconnect(), 1.0, n_received=77)
    assert (e.status, e.code, e.detail) == (400, "client_disconnected", "the client went away after 77 body bytes")


def test_upload_places_are_bounded_per_client_address_and_in_total_and_freed_on_exit() -> None:
    gate = UploadGate(max_total=3, max_per_client=2)
    with gate.enter("10.0.0.1"), gate.enter("10.0.0.1"):
        with pytest.raises(ServiceError) as per_client, gate.enter("10.0.0.1"):
            pass
        e = per_client.value
        assert (e.status, e.code, e.retry_after_s) == (503, "too_many_uploads", 1.0)
        assert e.detail == (
            "this client address already sends 2 request bodies at once, the maximum "
            "(TERRAIN_MAX_UPLOADS_PER_CLIENT=2); finish one first"
        )
        with gate.enter("10.0.0.2"):  # another host still gets the last place ...
            assert gate.active == 3
            with pytest.raises(ServiceError) as total, gate.enter("10.0.0.3"):  # ... and then none is left
                pass
        e = total.value
        assert (e.status, e.code, e.retry_after_s) == (503, "too_many_uploads", 1.0)
        assert (
            e.detail
            == "the service receives its maximum of 3 request bodies at once (TERRAIN_MAX_UPLOADS); retry later"
        )
        assert gate.active == 2
    with pytest.raises(RuntimeError), gate.enter("10.0.0.1"):  # a failed upload frees its place too
        raise RuntimeError("the body broke")
    assert gate.active == 0 and gate._per_client == {}
    with gate.enter("10.0.0.1"), gate.enter("10.0.0.1"):  # both places of that host are back
        assert gate.active == 2


def test_any_positive_rate_is_a_rule_even_one_byte_per_second() -> None:
    slow = UploadPolicy(timeout_s=30.0, grace_s=2.0, min_rate_bps=1.0)
    assert slow.deadline(100.0, 0) == 102.0 and slow.deadline(100.0, 3) == 105.0
