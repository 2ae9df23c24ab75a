"""HTTP transport: `HttpClient` and its async twin `AsyncHttpClient` (same methods, same results).

All request building and answer parsing lives in `_HttpBase` / `_wire`; the twins only move bytes
through httpx and sleep between retries (time.sleep vs asyncio.sleep).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Mapping
from types import TracebackType
from typing import Any

import httpx

from ._base import DEFAULT_MODEL, BaseClient
from ._exceptions import ServerError, TerrainError, TimeoutError, TransportError
from ._models import Health, ModelInfo, Prediction
from ._retry import RetryPolicy
from ._wire import (
    HttpRequest,
    PredictCall,
    http_error,
    http_get_request,
    http_predict_request,
    parse_http_prediction,
)

__all__ = ["AsyncHttpClient", "HttpClient"]

DEFAULT_URL = "http://127.0.0.1:8000"


class _HttpBase(BaseClient):
    """URL, API key and the pure parts of every HTTP call."""

    transport_name = "http"

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        model: str = DEFAULT_MODEL,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
    ) -> None:
        super().__init__(model=model, timeout_s=timeout_s, retry=retry)
        if not url.startswith(("http://", "https://")):
            raise TerrainError(f"url must start with http:// or https://, got {url!r}")
        self.url = url.rstrip("/")
        self.api_key = api_key

    def _predict_request(self, call: PredictCall) -> HttpRequest:
        return http_predict_request(call, api_key=self.api_key)

    def _get_request(self, path: str) -> HttpRequest:
        return http_get_request(path, api_key=self.api_key)

    @staticmethod
    def _check(response: httpx.Response) -> None:
        if response.status_code >= 400:
            raise http_error(response.status_code, response.headers, response.content)

    @staticmethod
    def _json(response: httpx.Response) -> Any:
        _HttpBase._check(response)
        try:
            return response.json()
        except json.JSONDecodeError as exc:
            raise TerrainError(f"{response.request.url} answered non-JSON: {response.text[:200]!r}") from exc

    @staticmethod
    def _models(obj: Mapping[str, Any]) -> list[ModelInfo]:
        try:
            return [ModelInfo.from_json(m) for m in obj["models"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise TerrainError(f"malformed /v1/models answer ({exc!r}): {str(obj)[:200]}") from exc

    @staticmethod
    def _model(obj: Mapping[str, Any]) -> ModelInfo:
        try:
            return ModelInfo.from_json(obj)
        except (KeyError, TypeError, ValueError) as exc:
            raise TerrainError(f"malformed /v1/models/<name> answer ({exc!r}): {str(obj)[:200]}") from exc

    @staticmethod
    def _translate(exc: httpx.HTTPError, url: str) -> TransportError:
        if isinstance(exc, httpx.TimeoutException):
            return TimeoutError(f"no answer from {url} within the timeout: {exc!r}", transport="http")
        return TransportError(f"cannot reach {url}: {exc!r}", transport="http")


class HttpClient(_HttpBase):
    """Blocking HTTP client.

    >>> with HttpClient("http://127.0.0.1:8000") as client:   # doctest: +SKIP
    ...     pred = client.predict("000000.bin")
    ...     pred.predicted_xyz.shape, pred.timing.total_ms
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        model: str = DEFAULT_MODEL,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        super().__init__(url, model=model, timeout_s=timeout_s, retry=retry, api_key=api_key)
        self._client = httpx.Client(base_url=self.url, timeout=self.timeout_s, transport=transport)

    def _send(self, req: HttpRequest) -> httpx.Response:
        try:
            return self._client.request(
                req.method, req.path, params=req.params, headers=req.headers, content=req.content
            )
        except httpx.HTTPError as exc:
            raise self._translate(exc, self.url + req.path) from exc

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

    def predict_call(self, call: PredictCall) -> Prediction:
        """Send an already encoded call (the load tester encodes its scans once, up front)."""
        req = self._predict_request(call)
        started = time.monotonic()
        attempt = 1
        while True:
            t0 = time.perf_counter()
            try:
                response = self._send(req)
                self._check(response)
                latency_ms = (time.perf_counter() - t0) * 1000.0
                return parse_http_prediction(call, response.headers, response.content,
                                             latency_ms=latency_ms, attempts=attempt)
            except (ServerError, TransportError) as exc:
                delay = self._plan_retry(exc, attempt, started, call)
                if delay is None:
                    raise
            time.sleep(delay)
            attempt += 1

    def models(self) -> list[ModelInfo]:
        """All models the server holds, with their versions."""
        return self._models(self._json(self._send(self._get_request("/v1/models"))))

    def model_info(self, name: str | None = None) -> ModelInfo:
        """One model's entry plus its latest manifest's metrics and description."""
        return self._model(self._json(self._send(self._get_request(f"/v1/models/{name or self.model}"))))

    def health(self) -> Health:
        """Liveness and readiness (Open Inference Protocol `/v2/health/live` and `/ready`)."""
        live = self._send(self._get_request("/v2/health/live")).status_code == 200
        ready = self._send(self._get_request("/v2/health/ready")).status_code == 200
        return Health(live=live, ready=ready)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> HttpClient:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class AsyncHttpClient(_HttpBase):
    """The asyncio twin of `HttpClient`: the same methods, awaited."""

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        model: str = DEFAULT_MODEL,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        max_connections: int = 100,
    ) -> None:
        super().__init__(url, model=model, timeout_s=timeout_s, retry=retry, api_key=api_key)
        limits = httpx.Limits(max_connections=max_connections, max_keepalive_connections=max_connections)
        self._client = httpx.AsyncClient(
            base_url=self.url, timeout=self.timeout_s, transport=transport, limits=limits
        )

    async def _send(self, req: HttpRequest) -> httpx.Response:
        try:
            return await self._client.request(
                req.method, req.path, params=req.params, headers=req.headers, content=req.content
            )
        except httpx.HTTPError as exc:
            raise self._translate(exc, self.url + req.path) from exc

    async def predict(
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
        return await self.predict_call(call)

    async def predict_call(self, call: PredictCall) -> Prediction:
        """Send an already encoded call (the load tester encodes its scans once, up front)."""
        req = self._predict_request(call)
        started = time.monotonic()
        attempt = 1
        while True:
            t0 = time.perf_counter()
            try:
                response = await self._send(req)
                self._check(response)
                latency_ms = (time.perf_counter() - t0) * 1000.0
                return parse_http_prediction(call, response.headers, response.content,
                                             latency_ms=latency_ms, attempts=attempt)
            except (ServerError, TransportError) as exc:
                delay = self._plan_retry(exc, attempt, started, call)
                if delay is None:
                    raise
            await asyncio.sleep(delay)
            attempt += 1

    async def models(self) -> list[ModelInfo]:
        """All models the server holds, with their versions."""
        return self._models(self._json(await self._send(self._get_request("/v1/models"))))

    async def model_info(self, name: str | None = None) -> ModelInfo:
        """One model's entry plus its latest manifest's metrics and description."""
        return self._model(self._json(await self._send(self._get_request(f"/v1/models/{name or self.model}"))))

    async def health(self) -> Health:
        """Liveness and readiness (Open Inference Protocol `/v2/health/live` and `/ready`)."""
        live = (await self._send(self._get_request("/v2/health/live"))).status_code == 200
        ready = (await self._send(self._get_request("/v2/health/ready"))).status_code == 200
        return Health(live=live, ready=ready)

    async def aclose(self) -> None:
        await self._client.aclose()

    async def __aenter__(self) -> AsyncHttpClient:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()
