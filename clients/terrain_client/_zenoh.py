"""Zenoh transport: `ZenohClient` queries `terrain/<model>/predict` (eclipse-zenoh 1.x, optional).

The reply is parsed by `_wire` exactly like an HTTP answer. `submit` is the non-blocking core (a
Zenoh callback delivers the result); `predict` waits on it and retries; the load tester turns
`submit` into asyncio futures.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

from ._base import DEFAULT_MODEL, BaseClient
from ._exceptions import ServerError, TerrainError, TimeoutError, TransportError
from ._models import Prediction
from ._retry import RetryPolicy
from ._wire import PredictCall, parse_zenoh_prediction, zenoh_error, zenoh_selector
from ._zenoh_security import ZenohSecurity

__all__ = ["ZenohClient", "ZenohSecurity", "open_zenoh_session"]

DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)
Result = Prediction | TerrainError


def _require_zenoh() -> Any:
    try:
        import zenoh
    except ImportError as exc:
        raise ImportError(
            "the Zenoh transport needs eclipse-zenoh 1.x: pip install 'terrain-client[zenoh]'"
        ) from exc
    return zenoh


def open_zenoh_session(
    connect: Sequence[str] = DEFAULT_CONNECT, *, mode: str = "client", security: ZenohSecurity | None = None
) -> Any:
    """Open a Zenoh session that connects to `connect` with multicast scouting off (as the service runs).

    `client` mode (the default) fails at once with TransportError when nothing listens there or the
    service refuses the credentials (`security`: user/password, TLS), and its queries are routed by the
    peer it connects to, so the first query needs no warm-up.
    """
    zenoh = _require_zenoh()
    if mode not in ("client", "peer"):
        raise TerrainError(f"mode must be 'client' or 'peer', got {mode!r}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for key, value in security.config_items() if security is not None else ():
        conf.insert_json5(key, value)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        hint = " (check the credentials and TLS files)" if security is not None else ""
        raise TransportError(f"cannot open a Zenoh session to {list(connect)}{hint}: {exc}", transport="zenoh") from exc


class ZenohClient(BaseClient):
    """Predictions over Zenoh queries; the same `predict` and `Prediction` as `HttpClient`.

    >>> with ZenohClient(connect=["tcp/127.0.0.1:7447"]) as client:   # doctest: +SKIP
    ...     pred = client.predict("000000.bin", output="extended")

    `security` logs in to a service that requires it (docs/zenoh.md, "Security").
    """

    transport_name = "zenoh"

    def __init__(
        self,
        *,
        connect: Sequence[str] = DEFAULT_CONNECT,
        mode: str = "client",
        prefix: str = "terrain",
        model: str = DEFAULT_MODEL,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        security: ZenohSecurity | None = None,
        session: Any = None,
    ) -> None:
        super().__init__(model=model, timeout_s=timeout_s, retry=retry)
        self._zenoh = _require_zenoh()
        self.prefix = prefix
        self.connect = tuple(connect)
        self._owns_session = session is None
        if session is None:
            session = open_zenoh_session(self.connect, mode=mode, security=security)
        self.session = session

    def submit(self, call: PredictCall, on_done: Callable[[Result], None]) -> None:
        """Send `call` without blocking; `on_done` gets the Prediction or the error, once, on a Zenoh thread.

        The latency is taken when the first reply arrives, not when the query is closed.
        """
        selector = zenoh_selector(call, prefix=self.prefix)
        t0 = time.perf_counter()
        lock = threading.Lock()
        done = [False]

        def finish(result: Result) -> None:
            with lock:
                if done[0]:
                    return
                done[0] = True
            on_done(result)

        def on_reply(reply: Any) -> None:
            latency_ms = (time.perf_counter() - t0) * 1000.0
            result: Result
            try:
                if reply.ok is not None:
                    sample = reply.ok
                    attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
                    result = parse_zenoh_prediction(call, sample.payload.to_bytes(), attachment,
                                                    latency_ms=latency_ms)
                else:
                    result = zenoh_error(reply.err.payload.to_bytes(), selector=selector)
            except TerrainError as exc:
                result = exc
            except Exception as exc:  # never let a parsing bug vanish inside a Zenoh thread
                result = TerrainError(f"cannot read the reply to {selector}: {exc!r}")
            finish(result)

        def on_close() -> None:
            finish(TransportError(
                f"no Zenoh queryable answered {selector} (is the service running with Zenoh on "
                f"{list(self.connect)}, and is the model name right?)",
                transport="zenoh",
            ))

        try:
            self.session.get(
                selector,
                self._zenoh.handlers.Callback(on_reply, on_close),
                payload=call.body,
                timeout=self.timeout_s,
            )
        except Exception as exc:  # a closed session, a malformed selector
            finish(TransportError(f"Zenoh query {selector} could not be sent: {exc}", transport="zenoh"))

    def predict_call(self, call: PredictCall) -> Prediction:
        """Send an already encoded call, waiting and retrying per the retry policy."""
        started = time.monotonic()
        attempt = 1
        while True:
            box: list[Result] = []
            event = threading.Event()

            def on_done(result: Result, box: list[Result] = box, event: threading.Event = event) -> None:
                box.append(result)
                event.set()

            self.submit(call, on_done)
            if not event.wait(self.timeout_s + 5.0):  # Zenoh's own timeout fires first; this is a backstop
                raise TimeoutError(f"no Zenoh answer within {self.timeout_s} s", transport="zenoh")
            result = box[0]
            if isinstance(result, Prediction):
                return result if attempt == 1 else _with_attempts(result, attempt)
            if not isinstance(result, (ServerError, TransportError)):
                raise result
            delay = self._plan_retry(result, attempt, started, call)
            if delay is None:
                raise result
            time.sleep(delay)
            attempt += 1

    def predict(
        self,
        points: object,
        *,
        model: str | None = None,
        version: int | None = None,
        output: str = "predicted",
        deadline_ms: float | None = None,
        threshold: float | None = None,
    ) -> Prediction:
        """Send one scan ((N, 3|4) array or a .bin/.npy/.pcd path) and return the prediction."""
        call = self._prepare(
            points, model=model, version=version, output=output, deadline_ms=deadline_ms, threshold=threshold
        )
        return self.predict_call(call)

    def close(self) -> None:
        if self._owns_session:
            self.session.close()

    def __enter__(self) -> ZenohClient:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _with_attempts(pred: Prediction, attempts: int) -> Prediction:
    from dataclasses import replace

    return replace(pred, attempts=attempts)
