"""The Zenoh endpoint of the service: a predict queryable and robot scan streams.

Zenoh calls our handlers on its own threads. They must return quickly (a blocked callback thread
stalls every other query and sample of the session), so a handler only copies the payload out,
validates the parameters, and hands the work to the service's asyncio loop with
`run_coroutine_threadsafe`; the pipeline batches it with the HTTP requests. Replies and stream
publications (MBs, `CongestionControl.BLOCK`, so they may wait for the network) go out from a
small thread pool, never from Zenoh's threads nor the event loop.

Every query is finalized (`with query:`) exactly once, whatever happens: a query that is never
dropped leaves its caller waiting until its timeout.

The runtime (service/runtime.py) starts and stops it beside the HTTP server. See docs/zenoh.md for the
key expressions, parameters and attachments.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import threading
import time
from collections import OrderedDict
from typing import Any

import zenoh

from service.config import Settings
from service.contract import PredictRequest, PredictResult
from service.errors import ServiceError
from service.operator_view import OperatorView
from service.zenoh_protocol import (
    error_payload,
    is_own_output,
    model_from_key,
    parse_query_params,
    queryable_key,
    result_attachment,
)
from service.zenoh_security import open_endpoints, security_conf
from service.zenoh_streams import LatestOnlyScheduler, StreamFrame, StreamWorker

log = logging.getLogger(__name__)

_Answer = concurrent.futures.Future[tuple[PredictResult, bytes]]  # a query's result and reply attachment
_REPLY_THREADS = 2  # per pool; replies are memcpy + socket writes: two keep one slow caller from blocking others


def zenoh_config(settings: Settings) -> zenoh.Config:
    """Session configuration from the settings: mode, listen/connect endpoints, multicast scouting, and the
    security sections (usrpwd, TLS, access control) of service/zenoh_security.py."""
    conf: dict[str, Any] = {
        "mode": settings.zenoh_mode,
        "connect": {"endpoints": list(settings.zenoh_connect)},
        "scouting": {"multicast": {"enabled": bool(settings.zenoh_multicast_scouting)}},
        **security_conf(settings),
    }
    if settings.zenoh_mode != "client":  # a client does not listen
        conf["listen"] = {"endpoints": list(settings.zenoh_listen)}
    return zenoh.Config.from_json5(json.dumps(conf))


_Asked = tuple[str | None, int | None, bool]  # a query's model, version and "x, y, z rows", for its labels


class ZenohTransport:
    """Serves `Pipeline.predict` over Zenoh: queryable `<prefix>/*/predict` and the scan streams."""

    def __init__(self, settings: Settings, pipeline: Any, loop: asyncio.AbstractEventLoop, metrics: Any,
                 view: OperatorView | None = None) -> None:
        self._settings = settings
        self._view = view  # the operator page's hub: offered each published stream result
        self._pipeline = pipeline
        self._loop = loop
        self._metrics = metrics
        self._session: zenoh.Session | None = None
        self._queryable: Any = None
        self._subscriber: Any = None
        self._io = concurrent.futures.ThreadPoolExecutor(_REPLY_THREADS, thread_name_prefix="zenoh-reply")
        # stream publications on their own threads: a congested subscriber (BLOCK) must not delay replies
        self._pub_io = concurrent.futures.ThreadPoolExecutor(_REPLY_THREADS, thread_name_prefix="zenoh-publish")
        self._inflight = 0  # queries accepted and not yet finalized
        self._inflight_cv = threading.Condition()
        self._accepting = False
        self._streams: LatestOnlyScheduler | None = None
        self._publishers: OrderedDict[str, Any] = OrderedDict()
        self._publishers_lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("ZenohTransport is not started")
        return self._session

    def start(self) -> None:
        """Open the session and declare the queryable and the stream subscriber."""
        if self._session is not None:
            return
        s = self._settings
        try:
            self._session = zenoh.open(zenoh_config(s))
        except zenoh.ZError as exc:
            security = ", and the TERRAIN_ZENOH_ security settings" if security_conf(s) else ""
            raise RuntimeError(
                f"cannot open the Zenoh session (TERRAIN_ZENOH_MODE={s.zenoh_mode}, TERRAIN_ZENOH_LISTEN="
                f"{json.dumps(s.zenoh_listen)}, TERRAIN_ZENOH_CONNECT={json.dumps(s.zenoh_connect)}{security}): {exc}"
            ) from exc
        if open_eps := open_endpoints(s):
            log.warning(
                "zenoh listens on %s without authentication: anyone who reaches it can query and stream "
                "(docs/zenoh.md, Security: TERRAIN_ZENOH_DICTIONARY_FILE or TERRAIN_ZENOH_TLS_MTLS)",
                open_eps,
            )
        self._accepting = True
        key = queryable_key(s.zenoh_prefix)
        # complete=True: this queryable answers every key it matches (404 for unknown models), so with
        # several replicas on one Zenoh network a query (default target BEST_MATCHING) runs on one of them
        # instead of on all of them with the duplicates thrown away by consolidation.
        self._queryable = self._session.declare_queryable(key, self._on_query, complete=True)
        worker = StreamWorker(
            pipeline=self._pipeline,
            model=s.zenoh_stream_model,
            outputs=tuple(s.zenoh_stream_outputs),
            publish=self._publish,
            io=self._pub_io,
            on_drop=self._count_drop,
            on_result=lambda result: self._record("zenoh_stream", result),
            on_error=lambda exc, received_s, xyz_only: self._record("zenoh_stream", exc, s.zenoh_stream_model, None,
                                                                    received_s, xyz_only=xyz_only),
            on_published=self._offer_view if self._view is not None else None,
        )
        streams = "off"
        if s.zenoh_stream_enabled:  # off on load-balanced replicas: one consumer per stream keeps "latest only"
            self._streams = LatestOnlyScheduler(self._loop, worker.process, self._count_drop,
                                                max_streams=self._settings.zenoh_max_streams)
            self._subscriber = self._session.declare_subscriber(s.zenoh_stream_key, self._on_sample)
            streams = f"{s.zenoh_stream_key} -> {s.zenoh_stream_outputs}"
        log.info(
            "zenoh %s listening on %s (connect %s): queryable %s, streams %s",
            s.zenoh_mode,
            s.zenoh_listen,
            s.zenoh_connect,
            key,
            streams,
        )

    def stop(self, timeout_s: float | None = None) -> None:
        """Stop accepting, finish the accepted queries and stream scans (up to `timeout_s`), close.

        Safe to call from any thread. Called from the event loop's own thread it cannot wait for
        work that needs that loop, so it then only waits for replies already being sent; use
        `await aclose()` there instead.
        """
        if self._session is None:
            return
        timeout = self._settings.graceful_timeout_s if timeout_s is None else timeout_s
        self._stop_accepting()
        if _on_loop_thread(self._loop):
            timeout = 0.0
        self._wait_drained(timeout)
        self._close()

    async def aclose(self, timeout_s: float | None = None) -> None:
        """`stop()` for coroutines running on the service loop: waits without blocking the loop."""
        if self._session is None:
            return
        timeout = self._settings.graceful_timeout_s if timeout_s is None else timeout_s
        self._stop_accepting()
        await asyncio.to_thread(self._wait_drained, timeout)
        self._close()

    def _stop_accepting(self) -> None:
        self._accepting = False
        for entity in (self._subscriber, self._queryable):
            if entity is not None:
                try:
                    entity.undeclare()
                except zenoh.ZError:  # already undeclared / session gone
                    pass
        self._subscriber = self._queryable = None
        if self._streams is not None:
            self._streams.close()

    def _wait_drained(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        if self._streams is not None and not self._streams.wait_idle(timeout_s):
            log.warning("zenoh stop: stream scans still in flight after %.1f s", timeout_s)
        with self._inflight_cv:
            while self._inflight and (remaining := end - time.monotonic()) > 0:
                self._inflight_cv.wait(remaining)
            if self._inflight:
                log.warning("zenoh stop: %d queries still unanswered after %.1f s", self._inflight, timeout_s)

    def _close(self) -> None:
        self._io.shutdown(wait=True, cancel_futures=False)
        self._pub_io.shutdown(wait=True, cancel_futures=False)
        with self._publishers_lock:
            pubs = list(self._publishers.values())
            self._publishers.clear()
        for pub in pubs:
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        session, self._session = self._session, None
        if session is not None:
            session.close()
        log.info("zenoh transport closed")

    # ------------------------------------------------------------------ queryable

    def _on_query(self, query: zenoh.Query) -> None:
        """Zenoh thread: parse, schedule on the loop, return. Never raises, never blocks long."""
        received_s = time.monotonic()
        with self._inflight_cv:
            self._inflight += 1
        # model, version and whether the scan is of x, y, z rows: the version an error is labelled with
        asked: _Asked = (None, None, False)
        try:
            key = str(query.key_expr)
            if not self._accepting:
                raise ServiceError(503, "shutting_down", "the service is shutting down", retry_after_s=1.0)
            model = model_from_key(key, self._settings.zenoh_prefix)
            asked = (model, None, False)
            params = parse_query_params(query.parameters.get)
            asked = (model, params.version, params.fields == "xyz")
            payload = query.payload.to_bytes() if query.payload is not None else b""
            coro = self._predict_query(params.request(model, received_s), payload)
            try:
                fut = asyncio.run_coroutine_threadsafe(coro, self._loop)
            except RuntimeError:  # loop closed
                coro.close()
                raise ServiceError(503, "shutting_down", "the service is shutting down", retry_after_s=1.0) from None
        except ServiceError as exc:
            self._submit_reply(query, None, exc, asked, received_s)
            return
        except Exception as exc:  # noqa: BLE001 - a Zenoh callback must never raise
            log.exception("zenoh query %s: unexpected error", query.key_expr)
            self._submit_reply(query, None, _internal(exc), asked, received_s)
            return
        fut.add_done_callback(lambda f: self._submit_reply(query, f, None, asked, received_s))

    async def _predict_query(self, req: PredictRequest, payload: bytes) -> tuple[PredictResult, bytes]:
        """Loop thread: the prediction and its reply attachment."""
        (result,) = await self._pipeline.predict(req, payload)
        return result, json.dumps(result_attachment(result), separators=(",", ":")).encode()

    def _submit_reply(self, query: zenoh.Query, fut: _Answer | None, exc: ServiceError | None,
                      asked: _Asked, received_s: float) -> None:
        try:
            self._io.submit(self._reply, query, fut, exc, asked, received_s)
        except RuntimeError:  # pool shut down (stop timed out): answer inline rather than leave it hanging
            self._reply(query, fut, exc, asked, received_s)

    def _reply(self, query: zenoh.Query, fut: _Answer | None, exc: ServiceError | None,
               asked: _Asked, received_s: float) -> None:
        """IO thread: record and send the one reply, and finalize the query."""
        try:
            with query:
                if exc is None and fut is not None:
                    try:
                        result, attachment = fut.result()
                    except ServiceError as e:
                        exc = e
                    except concurrent.futures.CancelledError:
                        exc = ServiceError(503, "shutting_down", "the service is shutting down", retry_after_s=1.0)
                    except Exception as e:  # noqa: BLE001
                        log.exception("zenoh query %s: pipeline failed", query.key_expr)
                        exc = _internal(e)
                    else:
                        self._record("zenoh", result)
                        query.reply(str(query.key_expr), result.encode(), attachment=attachment)
                        return
                assert exc is not None
                self._record("zenoh", exc, asked[0], asked[1], received_s, xyz_only=asked[2])
                query.reply_err(error_payload(exc))
        except zenoh.ZError as e:  # the caller went away or timed out: nothing left to tell it
            log.info("zenoh reply to %s failed: %s", query, e)
        except Exception:  # noqa: BLE001 - an IO thread must survive anything
            log.exception("zenoh reply failed")
        finally:
            with self._inflight_cv:
                self._inflight -= 1
                self._inflight_cv.notify_all()

    # ------------------------------------------------------------------ streams

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: copy the scan out and offer it to the latest-only scheduler."""
        try:
            key = str(sample.key_expr)
            if is_own_output(key):
                return
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            frame = StreamFrame(key=key, payload=sample.payload.to_bytes(), attachment=attachment)
            if len(frame.payload) > self._settings.max_body_bytes:
                log.warning(
                    "stream %s: %d-byte scan over the %d-byte limit dropped",
                    key,
                    len(frame.payload),
                    self._settings.max_body_bytes,
                )
                self._count_drop("too_large")
                return
            if self._streams is not None:
                self._streams.offer(frame)
        except Exception:  # noqa: BLE001 - a Zenoh callback must never raise
            log.exception("stream sample on %s: unexpected error", sample.key_expr)
            self._count_drop("internal_error")

    def _publish(self, key: str, payload: bytes, attachment: bytes) -> None:
        """IO thread: put one prediction on `key` (declared once, congestion control BLOCK)."""
        with self._publishers_lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._publishers[key] = pub
                while len(self._publishers) > 1024:  # robots come and go: keep the declarations bounded
                    _, old = self._publishers.popitem(last=False)
                    old.undeclare()
            else:
                self._publishers.move_to_end(key)
        pub.put(payload, attachment=attachment)

    def _offer_view(self, frame: StreamFrame, fields: str, result: PredictResult) -> None:
        if self._view is not None:
            self._view.offer(frame.key, "zenoh", frame.payload, fields, result)

    def _count_drop(self, reason: str) -> None:
        try:
            self._metrics.stream_frame_dropped(reason)
        except Exception:  # noqa: BLE001 - metrics must never break the transport
            log.debug("could not count a dropped stream frame", exc_info=True)

    def _record(self, transport: str, outcome: PredictResult | ServiceError, model: str | None = None,
                version: int | None = None, received_s: float = 0.0, *, xyz_only: bool = False) -> None:
        """The one record of each query and stream scan, where it is answered (or dropped)."""
        try:
            if isinstance(outcome, PredictResult):
                self._metrics.observe_result(transport, outcome)
            else:
                labels = self._pipeline.store.metric_labels(model, version, xyz_only=xyz_only)
                self._metrics.observe_error(transport, outcome, time.monotonic() - received_s, *labels)
        except Exception:  # noqa: BLE001 - metrics must never break the transport
            log.debug("could not record a request", exc_info=True)


def _internal(exc: BaseException) -> ServiceError:
    """What HTTP answers for an unexpected exception (service/http/app.py): logged here, generic on the wire."""
    log.error("unexpected error answering a Zenoh query", exc_info=exc)
    return ServiceError(500, "internal_error", "unexpected server error (logged)")


def _on_loop_thread(loop: asyncio.AbstractEventLoop) -> bool:
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False
