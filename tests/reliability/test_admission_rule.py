"""The admission rule (service/admission.py) on a hand-driven clock: the count bound, the wait budget, and
the service-time estimate it rests on."""

from __future__ import annotations

import pytest

from service.admission import Admission
from service.errors import ServiceError


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_count_bound_refuses_the_one_over() -> None:
    adm = Admission(3, None, min_inflight=0, clock=Clock())
    held = [adm.enter() for _ in range(3)]
    for cm in held:
        cm.__enter__()
    assert adm.inflight == 3
    with pytest.raises(ServiceError) as exc:
        with adm.enter():
            pass
    assert (exc.value.status, exc.value.code) == (503, "queue_full") and "maximum of 3" in exc.value.detail
    held[0].__exit__(None, None, None)
    with adm.enter():  # one place free again
        assert adm.inflight == 3


def test_service_time_is_the_busy_gap_between_completions() -> None:
    clock = Clock()
    adm = Admission(100, None, min_inflight=0, alpha=0.5, clock=clock)
    assert adm.expected_wait_s() is None  # no completion yet: no estimate, nothing refused by time
    with adm.enter():
        clock.t += 0.2  # a lone request: 200 ms from arrival (busy start) to answer
    assert adm.service_s == pytest.approx(0.2)
    clock.t += 5.0  # idle time is not service time
    a, b = adm.enter(), adm.enter()
    a.__enter__()
    b.__enter__()
    clock.t += 0.1
    a.__exit__(None, None, None)  # the first answer of a burst of two: not a sample
    assert adm.service_s == pytest.approx(0.2)
    clock.t += 0.1
    b.__exit__(None, None, None)  # gap 0.1 since the last completion
    assert adm.service_s == pytest.approx(0.15)  # 0.2 -> 0.15 with alpha 0.5


def test_a_burst_on_a_fresh_service_is_not_refused_for_its_first_answers_latency() -> None:
    """8 requests at once on a cold service: the first answer after 0.3 s, then one every 40 ms. The
    first answer is not the pace; the estimate is the gaps' 40 ms, so 8 in flight wait 360 ms < 500."""
    clock = Clock()
    adm = Admission(100, 0.5, min_inflight=3, clock=clock)
    held = _hold(adm, 8)
    clock.t += 0.3
    held.pop(0).__exit__(None, None, None)
    assert adm.service_s is None  # no estimate yet: nothing refused by time
    for _ in range(4):
        clock.t += 0.04
        held.pop(0).__exit__(None, None, None)
        held += _hold(adm, 1)  # closed-loop clients: each answer brings the next request
    held += _hold(adm, 1)
    assert adm.service_s == pytest.approx(0.04) and adm.inflight == 8
    assert adm.refusal() is None  # a 9th waits (8 + 1) x 40 ms = 360 ms


def test_a_failed_request_frees_its_place_but_is_not_a_completion() -> None:
    clock = Clock()
    adm = Admission(10, None, min_inflight=0, clock=clock)
    with pytest.raises(ValueError):
        with adm.enter():
            clock.t += 3.0
            raise ValueError("a 4xx inside")
    assert adm.inflight == 0 and adm.service_s is None


def test_wait_budget_refuses_when_the_expected_wait_is_over_it() -> None:
    clock = Clock()
    adm = Admission(1000, 0.5, min_inflight=4, alpha=1.0, clock=clock)
    with adm.enter():
        clock.t += 0.1  # 100 ms per request
    held = []
    for _ in range(5):  # the 5th arrives behind 4: (4 + 1) x 0.1 = 0.5 s, the budget exactly, admitted
        cm = adm.enter()
        cm.__enter__()
        held.append(cm)
    assert adm.refusal() is not None  # (5 + 1) x 0.1 = 0.6 s > 0.5 s
    with pytest.raises(ServiceError) as exc:
        with adm.enter():
            pass
    err = exc.value
    assert (err.status, err.code) == (503, "queue_full")
    assert "about 600 ms" in err.detail and "500 ms" in err.detail and "TERRAIN_MAX_QUEUE_WAIT_MS" in err.detail
    assert err.retry_after_s == 1.0
    for cm in held:
        cm.__exit__(None, None, None)
    assert adm.refusal() is None


def test_wait_budget_does_not_apply_below_min_inflight() -> None:
    clock = Clock()
    adm = Admission(1000, 0.5, min_inflight=3, alpha=1.0, clock=clock)
    with adm.enter():
        clock.t += 2.0  # one slow request: 2 s estimate, far over the budget
    a, b = adm.enter(), adm.enter()
    a.__enter__()
    b.__enter__()  # 2 in flight < min_inflight 3: still admitted
    assert adm.inflight == 2 and adm.refusal() is None
    c = adm.enter()
    c.__enter__()  # 3 in flight: now the budget applies
    assert adm.refusal() is not None
    assert adm.retry_after_s() == 8.0  # (3 + 1) x 2 s


def test_on_change_sees_every_count() -> None:
    seen: list[int] = []
    adm = Admission(5, None, min_inflight=0, clock=Clock(), on_change=seen.append)
    with adm.enter():
        with adm.enter():
            pass
    assert seen == [1, 2, 1, 0]


def _hold(adm: Admission, n: int) -> list:
    """Enter n places and keep them (a dropped context manager would close, and free its place)."""
    held = [adm.enter() for _ in range(n)]
    for cm in held:
        cm.__enter__()
    return held


def test_a_wait_exactly_at_the_budget_is_admitted_and_the_refusal_gives_both_in_milliseconds() -> None:
    clock = Clock()
    adm = Admission(1000, 0.625, min_inflight=0, alpha=1.0, clock=clock)
    with adm.enter():
        clock.t += 0.125  # 125 ms per request (binary fractions: the products below are exact)
    held = _hold(adm, 4)
    assert adm.expected_wait_s() == 0.625 and adm.refusal() is None  # (4 + 1) x 125 ms: the budget, admitted
    held += _hold(adm, 1)
    err = adm.refusal()
    assert err is not None and (err.status, err.code, err.retry_after_s) == (503, "queue_full", 1.0)
    assert err.detail == (
        "the service is overloaded: a new request would wait about 750 ms, over its budget of 625 ms "
        "(TERRAIN_MAX_QUEUE_WAIT_MS); retry later"
    )


def test_the_count_refusal_says_when_to_retry_one_second_before_any_estimate() -> None:
    clock = Clock()
    adm = Admission(1, None, min_inflight=0, alpha=1.0, clock=clock)
    assert adm.retry_after_s() == 1.0  # nothing measured yet
    held = _hold(adm, 1)
    err = adm.refusal()
    assert err is not None and (err.status, err.code, err.retry_after_s) == (503, "queue_full", 1.0)
    slow = Admission(1, None, min_inflight=0, alpha=1.0, clock=clock)
    with slow.enter():
        clock.t += 2.5
    held += _hold(slow, 1)
    err = slow.refusal()
    assert err is not None and err.retry_after_s == 5.0  # (1 + 1) x 2.5 s, rounded up to whole seconds


def test_by_default_the_estimate_is_a_mean_of_20_then_moves_a_twentieth_of_the_way() -> None:
    clock = Clock()
    adm = Admission(10, None, min_inflight=0, clock=clock)
    with adm.enter():
        clock.t += 1.0
    with adm.enter():
        clock.t += 3.0
    assert adm.service_s == pytest.approx(2.0)  # the mean of the first two
    for _ in range(18):
        with adm.enter():
            clock.t += 2.0
    assert adm.service_s == pytest.approx(2.0)  # 20 samples: mean 2.0
    with adm.enter():
        clock.t += 4.0
    assert adm.service_s == pytest.approx(2.0 + 0.05 * (4.0 - 2.0))
