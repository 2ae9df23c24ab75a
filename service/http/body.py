"""Receiving a request body so that slow or stalled clients cannot hold the service.

- A body is read before the request takes an inference place (service/admission.py), so a client
  that sends headers and then stalls holds only an upload place.
- Upload places are bounded in total and per client address (`UploadGate`). One host's stalled
  uploads then lock out that host alone (503 too_many_uploads).
- After a grace period a body must keep arriving at a minimum average rate, or it is cut off with
  408. A stalled upload ends in seconds instead of `body_timeout_s` (the absolute cap).
- Content-Length is checked against the limit before anything is read (413). A chunked body is
  counted while it streams.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from fastapi import Request
from starlette.requests import ClientDisconnect

from service.config import Settings
from service.contract import too_large
from service.errors import ServiceError

__all__ = ["BODY_REQUESTED", "UploadGate", "UploadPolicy", "read_body", "receive_body"]
BODY_REQUESTED = "terrain_body_requested"  # scope key: the app has started to read the body


@dataclass(frozen=True)
class UploadPolicy:
    """How fast a body must arrive: within `grace_s` + received / `min_rate_bps`, never beyond `timeout_s`."""

    timeout_s: float = 30.0
    grace_s: float = 2.0
    min_rate_bps: float = 0.0  # 0 = no rate rule, only timeout_s

    @classmethod
    def from_settings(cls, s: Settings) -> UploadPolicy:
        return cls(s.body_timeout_s, s.upload_grace_s, s.min_upload_rate_bps)

    def deadline(self, start: float, n_received: int) -> float:
        """The monotonic time by which the next bytes must have arrived, given `n_received` so far."""
        cap = start + self.timeout_s
        if self.min_rate_bps <= 0:
            return cap
        return min(cap, start + self.grace_s + n_received / self.min_rate_bps)


class UploadGate:
    """Bounds the bodies being received at once: `max_total` in all, `max_per_client` per client address."""

    def __init__(self, max_total: int, max_per_client: int) -> None:
        self.max_total = max_total
        self.max_per_client = max_per_client
        self.active = 0
        self._per_client: dict[str, int] = {}

    @contextlib.contextmanager
    def enter(self, client: str) -> Iterator[None]:
        """Hold one upload place for `client` (its address) or raise 503 too_many_uploads. Event-loop only."""
        held = self._per_client.get(client, 0)
        if held >= self.max_per_client:
            raise ServiceError(
                503,
                "too_many_uploads",
                f"this client address already sends {held} request bodies at once, the maximum "
                f"(TERRAIN_MAX_UPLOADS_PER_CLIENT={self.max_per_client}); finish one first",
                retry_after_s=1.0,
            )
        if self.active >= self.max_total:
            raise ServiceError(
                503,
                "too_many_uploads",
                f"the service receives its maximum of {self.max_total} request bodies at once "
                "(TERRAIN_MAX_UPLOADS); retry later",
                retry_after_s=1.0,
            )
        self.active += 1
        self._per_client[client] = held + 1
        try:
            yield
        finally:
            self.active -= 1
            left = self._per_client[client] - 1
            if left:
                self._per_client[client] = left
            else:
                del self._per_client[client]


async def receive_body(request: Request, max_bytes: int, limit_text: str) -> bytearray:
    """`read_body` under an upload place of the client's address, with the app's policy (create_app sets both)."""
    gate: UploadGate = request.app.state.uploads
    client = request.client.host if request.client is not None else "unknown"
    with gate.enter(client):
        return await read_body(request, max_bytes, limit_text, request.app.state.upload_policy)


async def read_body(request: Request, max_bytes: int, limit_text: str, policy: UploadPolicy) -> bytearray:
    """The request body, refusing with 413 before reading past `max_bytes`, 408 when it arrives too slowly.

    `limit_text` explains the limit in the error, e.g. "400000 points of 16 bytes".
    """
    declared = request.headers.get("content-length")
    n_declared = None
    if declared is not None:
        try:
            n_declared = int(declared)
        except ValueError:
            raise ServiceError(400, "bad_request", f"Content-Length must be an integer, got {declared!r}") from None
        if n_declared > max_bytes:
            raise too_large(n_declared, max_bytes, limit_text)
    # from here on the body is asked for: uvicorn answers an `Expect: 100-continue` with 100 Continue
    request.scope[BODY_REQUESTED] = True
    if n_declared is not None and n_declared >= 0:
        return await _read_exact(request, n_declared, policy)
    buf = bytearray()
    start = time.monotonic()
    with _body_read_errors(lambda: len(buf), start, policy):
        async with asyncio.timeout_at(_loop_deadline(policy.deadline(start, 0))) as timer:
            async for chunk in request.stream():
                buf += chunk
                if len(buf) > max_bytes:
                    raise ServiceError(
                        413,
                        "too_large",
                        f"body exceeds the maximum of {max_bytes} bytes ({limit_text}); stopped reading",
                    )
                timer.reschedule(_loop_deadline(policy.deadline(start, len(buf))))
    return buf


async def _read_exact(request: Request, n_bytes: int, policy: UploadPolicy) -> bytearray:
    """Read a body of known length into one preallocated buffer (one copy per chunk; a scan is MBs).

    The buffer's untouched pages are not resident (the allocator maps large zeroed blocks lazily), so
    a stalled client that declared 16 MB costs what it sent, not what it declared.
    """
    buf = bytearray(n_bytes)
    view = memoryview(buf)
    pos = 0
    start = time.monotonic()
    try:
        with _body_read_errors(lambda: pos, start, policy):
            async with asyncio.timeout_at(_loop_deadline(policy.deadline(start, 0))) as timer:
                async for chunk in request.stream():
                    end = pos + len(chunk)
                    if end > n_bytes:
                        raise ServiceError(400, "bad_request", f"body is longer than its Content-Length {n_bytes}")
                    view[pos:end] = chunk
                    pos = end
                    timer.reschedule(_loop_deadline(policy.deadline(start, pos)))
    finally:
        view.release()
    if pos != n_bytes:
        raise ServiceError(400, "bad_request", f"body is {pos} bytes, its Content-Length says {n_bytes}")
    return buf


def _loop_deadline(monotonic_s: float) -> float:
    """time.monotonic() seconds -> the running loop's clock (they are the same clock on CPython's loops)."""
    loop = asyncio.get_running_loop()
    return loop.time() + (monotonic_s - time.monotonic())


@contextlib.contextmanager
def _body_read_errors(n_received: Callable[[], int], start: float, policy: UploadPolicy) -> Iterator[None]:
    """A client that disconnects (400) or is too slow (408) while its body streams in, as ServiceErrors
    that say how many bytes had arrived and which rule it broke."""
    try:
        yield
    except ClientDisconnect:
        raise ServiceError(
            400, "client_disconnected", f"the client went away after {n_received()} body bytes"
        ) from None
    except TimeoutError:
        elapsed = time.monotonic() - start
        if policy.min_rate_bps > 0 and elapsed < policy.timeout_s - 1e-3:
            rule = (
                f"after a grace of {policy.grace_s:g} s a body must arrive at {policy.min_rate_bps:.0f} bytes/s "
                "or more (TERRAIN_UPLOAD_GRACE_S, TERRAIN_MIN_UPLOAD_RATE_BPS)"
            )
        else:
            rule = f"a body must arrive within {policy.timeout_s:g} s (TERRAIN_BODY_TIMEOUT_S)"
        raise ServiceError(
            408, "request_timeout", f"received {n_received()} body bytes in {elapsed:.1f} s; {rule}; gave up"
        ) from None
