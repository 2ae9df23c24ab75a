"""Retries and error mapping of the HTTP twins, over httpx.MockTransport (no network)."""

from __future__ import annotations

import asyncio
import json

import httpx
import numpy as np
import pytest
from terrain_client import (
    AsyncHttpClient,
    BadRequest,
    HttpClient,
    Overloaded,
    RetryPolicy,
    TimeoutError,
    TransportError,
)

SCAN = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)


def _ok(request: httpx.Request) -> httpx.Response:
    body = np.column_stack([np.ones((3, 3)), np.full(3, 0.8)]).astype("<f4").tobytes()
    return httpx.Response(200, content=body, headers={
        "X-Points": "3", "X-Fields": "x,y,z,confidence", "X-Model-Name": "pointr-terrain",
        "X-Model-Version": "1", "X-Dropped-Nonfinite": "0", "Server-Timing": "total;dur=5"})


def _full(retry_after: str = "0") -> httpx.Response:
    return httpx.Response(503, headers={"Retry-After": retry_after},
                          content=json.dumps({"code": "queue_full", "detail": "queue is full (64/64)"}).encode())


class Script:
    """Answers with the queued responses in order, then with 200s; records what was asked."""

    def __init__(self, *responses: httpx.Response) -> None:
        self.responses = list(responses)
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        return self.responses.pop(0) if self.responses else _ok(request)


@pytest.fixture
def sleeps(monkeypatch):
    """Record the retry waits instead of sleeping them."""
    waited: list[float] = []
    monkeypatch.setattr("terrain_client._http.time.sleep", waited.append)

    async def fake_async_sleep(s: float) -> None:
        waited.append(s)

    monkeypatch.setattr("terrain_client._http.asyncio.sleep", fake_async_sleep)
    return waited


def test_503_is_retried_and_retry_after_is_a_floor_on_the_wait(sleeps):
    script = Script(_full("2"), _full("0"))
    policy = RetryPolicy(max_attempts=3, backoff_s=0.01, jitter=0.0)
    with HttpClient(transport=httpx.MockTransport(script), retry=policy) as client:
        pred = client.predict(SCAN)
    assert pred.attempts == 3 and len(script.requests) == 3
    assert sleeps == [2.0, 0.02]  # Retry-After 2 s beats the 10 ms backoff; then the doubled backoff
    sent = script.requests[0]
    assert sent.url.path == "/v1/models/pointr-terrain/predict"
    assert sent.headers["content-type"] == "application/octet-stream"
    assert sent.content == SCAN.astype("<f4").tobytes()


def test_retries_give_up_with_the_last_typed_error(sleeps):
    script = Script(_full("1"), _full("1"), _full("1"))
    with HttpClient(transport=httpx.MockTransport(script), retry=RetryPolicy(max_attempts=2)) as client:
        with pytest.raises(Overloaded) as info:
            client.predict(SCAN)
    assert info.value.retry_after_s == 1.0 and "queue is full" in info.value.detail
    assert len(script.requests) == 2 and len(sleeps) == 1


def test_retry_after_is_capped(sleeps):
    script = Script(_full("3600"))
    policy = RetryPolicy(max_attempts=2, retry_after_max_s=0.5, jitter=0.0, backoff_s=0.01)
    with HttpClient(transport=httpx.MockTransport(script), retry=policy) as client:
        client.predict(SCAN)
    assert sleeps == [0.5]


def test_client_errors_are_not_retried(sleeps):
    bad = httpx.Response(400, content=json.dumps({"code": "bad_length", "detail": "17 bytes"}).encode())
    script = Script(bad)
    with HttpClient(transport=httpx.MockTransport(script)) as client, pytest.raises(BadRequest, match="17 bytes"):
        client.predict(SCAN)
    assert len(script.requests) == 1 and sleeps == []


def test_no_retry_past_the_requests_deadline(sleeps):
    script = Script(_full("5"))
    with HttpClient(transport=httpx.MockTransport(script)) as client, pytest.raises(Overloaded):
        client.predict(SCAN, deadline_ms=1000)  # a 5 s wait cannot fit into a 1 s budget
    assert len(script.requests) == 1 and sleeps == []
    assert script.requests[0].url.params["deadline_ms"] == "1000"


def test_transport_failures_are_typed():
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)

    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("timed out", request=request)

    with HttpClient(transport=httpx.MockTransport(refuse)) as client, pytest.raises(TransportError, match="refused"):
        client.predict(SCAN)
    with HttpClient(transport=httpx.MockTransport(slow)) as client, pytest.raises(TimeoutError):
        client.predict(SCAN)


def test_api_key_is_sent_as_x_api_key():
    script = Script()
    with HttpClient(transport=httpx.MockTransport(script), api_key="s3cret-key-0123456") as client:
        client.predict(SCAN)
    assert script.requests[0].headers["x-api-key"] == "s3cret-key-0123456"


def test_async_twin_behaves_like_the_sync_client(sleeps):
    script = Script(_full("0"))

    async def go():
        async with AsyncHttpClient(transport=httpx.MockTransport(script),
                                   retry=RetryPolicy(backoff_s=0.01, jitter=0.0)) as client:
            return await client.predict(SCAN, output="predicted", version=1)

    pred = asyncio.run(go())
    assert pred.attempts == 2 and pred.n_predicted == 3 and pred.timing.total_ms == 5.0
    assert script.requests[-1].url.path == "/v1/models/pointr-terrain/versions/1/predict"
    assert sleeps == [0.01]


def test_sync_and_async_twins_have_the_same_public_methods():
    def public(cls: type) -> set[str]:
        return {n for n in dir(cls) if not n.startswith("_")} - {"close", "aclose"}

    assert public(HttpClient) == public(AsyncHttpClient)


def test_retry_policy_refuses_nonsense():
    with pytest.raises(ValueError, match="max_attempts"):
        RetryPolicy(max_attempts=0)
    with pytest.raises(ValueError, match="jitter"):
        RetryPolicy(jitter=1.5)


def test_transport_errors_are_retried_only_when_asked(sleeps):
    calls: list[int] = []

    def flaky(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        if len(calls) <= 2:
            raise httpx.ConnectError("connection reset", request=request)
        return _ok(request)

    with HttpClient(transport=httpx.MockTransport(flaky)) as client, pytest.raises(TransportError):
        client.predict(SCAN)
    assert len(calls) == 1
    calls.clear()
    policy = RetryPolicy(max_attempts=3, retry_transport_errors=True, backoff_s=0.01, jitter=0.0)
    with HttpClient(transport=httpx.MockTransport(flaky), retry=policy) as client:
        assert client.predict(SCAN).attempts == 3
    assert sleeps == [0.01, 0.02]
