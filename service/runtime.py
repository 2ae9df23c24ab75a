"""One running service, the root of it all: the model store, the pipeline (batcher, threads) and the
metrics, with the HTTP server and the Zenoh transport started beside each other as its peers.

`serve()` (what `python -m service` runs): `start()` loads the store, starts the pipeline and Zenoh;
uvicorn then serves HTTP until SIGTERM / Ctrl-C, stops accepting, drains open connections
(TERRAIN_DRAIN_S, service/http/server.py) and finishes the requests it accepted (up to
TERRAIN_GRACEFUL_TIMEOUT_S); `stop()` then stops Zenoh (which finishes its own
in-flight queries while the event loop still runs), drains the batcher and joins the threads.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
import threading
from typing import Any

import torch
import uvicorn

from service.config import Settings
from service.http import routes_ui
from service.http.app import create_app
from service.http.door import Door
from service.http.server import DrainingServer, guarded_protocol
from service.metrics import Metrics
from service.model_store import ModelStore
from service.operator_view import OperatorView
from service.pipeline import Pipeline

log = logging.getLogger("service.runtime")
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class ServiceRuntime:
    """Owns everything stateful and the transports that serve it."""

    def __init__(self, settings: Settings | None = None) -> None:
        self.settings = settings or Settings()
        s = self.settings
        self.metrics = Metrics(s.max_batch_size)
        warmup = tuple(sorted({1, s.max_batch_size})) if s.warmup else ()
        self.store = ModelStore(
            s.model_store, policy=s.version_policy, versions=s.versions, metrics=self.metrics,
            warmup_batch_sizes=warmup,
        )
        self.pipeline = Pipeline(self.store, s, self.metrics)
        self.view = OperatorView()  # the /ui page's latest robot results (service/operator_view.py)
        self.http = DrainingServer(uvicorn.Config(
            create_app(self.pipeline, self.view), host=s.http_host, port=s.http_port, log_level=s.log_level,
            lifespan="off", timeout_graceful_shutdown=int(s.graceful_timeout_s), access_log=False,
            http=guarded_protocol(
                s.header_timeout_s, frozenset({routes_ui.EVENTS_PATH}), door=Door(self.pipeline).refusal
            ),
        ), drain_s=s.drain_s, on_shutdown=self.view.close)  # end the pages' endless event streams first
        self.zenoh: Any = None  # service.zenoh_transport.ZenohTransport when enabled
        self.ros: Any = None  # service.ros2.bridge.RosBridge on the Zenoh session when TERRAIN_ROS_ENABLED

    def run(self, sockets: list[socket.socket] | None = None) -> bool:
        """`serve()` on a new event loop of uvicorn's choice (uvloop when installed); True when HTTP had started."""
        with asyncio.Runner(loop_factory=self.http.config.get_loop_factory()) as runner:
            runner.run(self.serve(sockets))
        return bool(self.http.started)

    async def serve(self, sockets: list[socket.socket] | None = None) -> None:
        """Start, serve HTTP and Zenoh until told to exit (a signal, or `http.should_exit`), stop."""
        caught: list[int] = []
        main = threading.current_thread() is threading.main_thread()

        def on_signal(sig: int, _frame: object) -> None:  # outside uvicorn's own handling: start-up, stop
            caught.append(sig)
            self.http.should_exit = True

        previous = {sig: signal.signal(sig, on_signal) for sig in _STOP_SIGNALS} if main else {}
        try:
            await self.start()
            try:
                await self.http.serve(sockets)
            finally:
                await self.stop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            for caught_sig in dict.fromkeys(caught):  # exit as the signal says, as uvicorn alone would
                signal.raise_signal(caught_sig)

    async def start(self) -> None:
        s = self.settings
        torch.set_num_threads(s.torch_threads)
        report = await asyncio.to_thread(self.store.scan)
        if self.store.ready:
            log.info("serving %s from %s", ", ".join(f"{n} v{self.store.versions(n)}" for n in self.store.names()),
                     s.model_store)
        else:
            log.error("no loadable model in %s (refused: %s); not ready until one appears", s.model_store,
                      report.refused)
        self.pipeline.start()
        self.store.start_polling(s.poll_interval_s)
        if s.zenoh_enabled:
            self._start_zenoh(asyncio.get_running_loop())

    def _start_zenoh(self, loop: asyncio.AbstractEventLoop) -> None:
        from service.zenoh_transport import ZenohTransport  # imported only when enabled: zenoh is a native library

        transport = ZenohTransport(self.settings, self.pipeline, loop, self.metrics, self.view)
        transport.start()
        self.zenoh = transport
        log.info("zenoh transport started (mode %s, listen %s, connect %s)", self.settings.zenoh_mode,
                 self.settings.zenoh_listen, self.settings.zenoh_connect)
        if self.settings.ros_enabled:
            from service.ros2.bridge import RosBridge  # imported only when enabled: rosbags loads its type store

            bridge = RosBridge(transport.session, self.settings, self.pipeline, loop, self.metrics, self.view)
            bridge.start()
            self.ros = bridge

    async def stop(self) -> None:
        if self.ros is not None:  # before Zenoh: it publishes on Zenoh's session
            try:
                await asyncio.to_thread(self.ros.stop)
            except Exception:
                log.exception("ROS 2 bridge did not stop cleanly")
            self.ros = None
        if self.zenoh is not None:
            try:
                await asyncio.to_thread(self.zenoh.stop)  # a thread: it may wait for predictions on this loop
            except Exception:
                log.exception("zenoh transport did not stop cleanly")
            self.zenoh = None
        await asyncio.to_thread(self.store.stop_polling)
        await asyncio.to_thread(self.pipeline.stop)
        log.info("service stopped")
