"""One running service: model store + pipeline (batcher, threads) + metrics + the Zenoh transport.

The HTTP app's lifespan calls `start()` / `stop()`, so whatever runs uvicorn (the `python -m service`
entry point, a test) gets the whole service. `stop()` runs after uvicorn stopped accepting and
finished the HTTP requests it had accepted; it then stops Zenoh (which finishes its own in-flight
queries while the event loop still runs), drains the batcher and joins the threads.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import torch

from service.config import Settings
from service.metrics import Metrics
from service.model_store import ModelStore
from service.pipeline import Pipeline

log = logging.getLogger("service.runtime")


class ServiceRuntime:
    """Owns everything stateful; `app.state.runtime` in the HTTP app."""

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
        self.zenoh: Any = None  # service.zenoh_transport.ZenohTransport when enabled
        self.started = False

    @property
    def ready(self) -> bool:
        """A model is loaded (verified, warmed up) and the pipeline runs."""
        return self.started and self.store.ready

    def models(self) -> list[dict[str, object]]:
        """`GET /v1/models` entries: name, versions, latest, n_points, n_predicted, confidence_threshold."""
        out = []
        for name in self.store.names():
            try:
                out.append(self.store.describe(name))
            except Exception:  # unloaded between names() and describe(): skip it
                continue
        return out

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
        self.started = True

    def _start_zenoh(self, loop: asyncio.AbstractEventLoop) -> None:
        from service.zenoh_transport import ZenohTransport  # imported only when enabled: zenoh is a native library

        transport = ZenohTransport(self.settings, self.pipeline, loop, self.metrics)
        transport.start()
        self.zenoh = transport
        log.info("zenoh transport started (mode %s, listen %s, connect %s)", self.settings.zenoh_mode,
                 self.settings.zenoh_listen, self.settings.zenoh_connect)

    async def stop(self) -> None:
        self.started = False
        if self.zenoh is not None:
            try:
                await asyncio.to_thread(self.zenoh.stop)  # a thread: it may wait for predictions on this loop
            except Exception:
                log.exception("zenoh transport did not stop cleanly")
            self.zenoh = None
        await asyncio.to_thread(self.store.stop_polling)
        await asyncio.to_thread(self.pipeline.stop)
        log.info("service stopped")
