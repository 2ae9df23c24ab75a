"""The wire protocol of docs/contracts.md, without I/O: build requests, parse answers and errors.

Both transports go through here, so an HTTP answer and a Zenoh reply become the same `Prediction`
and the same exception class. Everything is a pure function of bytes and headers, which is what the
unit tests feed it.
"""

from __future__ import annotations

import email.utils
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from ._codec import as_scan_array, decode_rows, encode_rows
from ._exceptions import InvalidInput, ServerError, TerrainError, error_for_status
from ._models import Prediction, ServerTiming

Output = Literal["predicted", "extended"]
OUTPUTS: tuple[str, ...] = ("predicted", "extended")
FIELDS_PREDICTED = ("x", "y", "z", "confidence")
FIELDS_EXTENDED = ("x", "y", "z", "predicted")


@dataclass(frozen=True)
class PredictCall:
    """One predict request, transport-neutral: the encoded scan and its options."""

    model: str
    version: int | None
    output: Output
    deadline_ms: float | None
    fields: Literal["xyz", "xyzi"]
    body: bytes
    n_points: int
    threshold: float | None = None  # confidence cut in [0, 1]; None = the model version's own


@dataclass(frozen=True)
class HttpRequest:
    """What to send over HTTP, for httpx's `Client.request(method, path, ...)`."""

    method: str
    path: str
    params: dict[str, str] = field(default_factory=dict)
    headers: dict[str, str] = field(default_factory=dict)
    content: bytes | None = None


def make_call(
    points: object,
    *,
    model: str,
    version: int | None,
    output: str,
    deadline_ms: float | None,
    threshold: float | None = None,
) -> PredictCall:
    """Check the options and encode `points` ((N, 3) or (N, 4) array-like) into a PredictCall."""
    if output not in OUTPUTS:
        raise InvalidInput(f"output must be one of {OUTPUTS}, got {output!r}")
    if not model or "/" in model or "?" in model:
        raise InvalidInput(f"model must be a plain name like 'pointr-terrain', got {model!r}")
    if version is not None and (isinstance(version, bool) or not isinstance(version, int) or version < 1):
        raise InvalidInput(f"version must be a positive int or None (latest), got {version!r}")
    if deadline_ms is not None and not deadline_ms > 0:
        raise InvalidInput(f"deadline_ms must be > 0 or None, got {deadline_ms!r}")
    if threshold is not None and (isinstance(threshold, bool) or not 0 <= threshold <= 1):
        raise InvalidInput(f"threshold must be a confidence in [0, 1] or None (the model's own), got {threshold!r}")
    arr = as_scan_array(points)
    return PredictCall(
        model=model,
        version=version,
        output=output,  # type: ignore[arg-type]
        deadline_ms=deadline_ms,
        fields="xyzi" if arr.shape[1] == 4 else "xyz",
        body=encode_rows(arr),
        n_points=int(arr.shape[0]),
        threshold=threshold,
    )


def _fmt_ms(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


def _auth_headers(api_key: str | None) -> dict[str, str]:
    return {"X-API-Key": api_key} if api_key else {}


def http_predict_request(call: PredictCall, *, api_key: str | None = None) -> HttpRequest:
    """POST /v1/models/{name}[/versions/{v}]/predict with the scan as an octet-stream body."""
    path = f"/v1/models/{call.model}"
    if call.version is not None:
        path += f"/versions/{call.version}"
    params: dict[str, str] = {"fields": call.fields, "output": call.output}
    headers = {"Content-Type": "application/octet-stream", "Accept": "application/octet-stream"}
    if call.deadline_ms is not None:
        params["deadline_ms"] = _fmt_ms(call.deadline_ms)
        headers["X-Deadline-Ms"] = _fmt_ms(call.deadline_ms)
    if call.threshold is not None:
        params["threshold"] = f"{call.threshold:g}"
    headers.update(_auth_headers(api_key))
    return HttpRequest("POST", path + "/predict", params=params, headers=headers, content=call.body)


def http_get_request(path: str, *, api_key: str | None = None) -> HttpRequest:
    """A JSON GET (model listing, health)."""
    return HttpRequest("GET", path, headers={"Accept": "application/json", **_auth_headers(api_key)})


def parse_server_timing(header: str | None) -> ServerTiming:
    """Parse `queue;dur=1.2, preprocess;dur=18.0, ...` (RFC Server-Timing) into a ServerTiming.

    Metrics without a `dur` and malformed numbers are skipped rather than failing the prediction:
    timings are diagnostics, the points are the answer.
    """
    phases: dict[str, float] = {}
    for metric in (header or "").split(","):
        parts = [p.strip() for p in metric.split(";")]
        name = parts[0]
        if not name:
            continue
        for param in parts[1:]:
            key, _, value = param.partition("=")
            if key.strip().lower() == "dur":
                try:
                    phases[name] = float(value.strip().strip('"'))
                except ValueError:
                    pass
    return _timing_from_dict(phases)


def _timing_from_dict(phases: Mapping[str, Any]) -> ServerTiming:
    clean: dict[str, float] = {}
    for k, v in phases.items():
        try:
            clean[str(k)] = float(v)
        except (TypeError, ValueError):
            continue
    return ServerTiming(
        queue_ms=clean.pop("queue", None),
        preprocess_ms=clean.pop("preprocess", None),
        inference_ms=clean.pop("inference", None),
        total_ms=clean.pop("total", None),
        baseline_ms=clean.pop("baseline", None),
        other=clean,
    )


def parse_retry_after(value: str | None, *, now_s: float | None = None) -> float | None:
    """Retry-After as seconds from now: delta-seconds or an HTTP date; None if absent or unreadable."""
    if value is None or not value.strip():
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    now = time.time() if now_s is None else now_s
    return max(0.0, when.timestamp() - now)


def _lower(headers: Mapping[str, str]) -> dict[str, str]:
    return {k.lower(): v for k, v in headers.items()}


def _error_body(body: bytes) -> tuple[str | None, str | None]:
    """(code, detail) from a JSON error body; FastAPI's {"detail": ...} shape is accepted too."""
    try:
        obj = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        text = body.decode("utf-8", "replace").strip()
        return None, text[:500] or None
    if not isinstance(obj, dict):
        return None, str(obj)[:500]
    code = obj.get("code")
    detail = obj.get("detail")
    if isinstance(detail, dict):  # {"detail": {"code": ..., "detail": ...}} from HTTPException(detail=dict)
        code = code or detail.get("code")
        detail = detail.get("detail", detail)
    if detail is not None and not isinstance(detail, str):
        detail = json.dumps(detail)
    return (str(code) if code else None), detail


def http_error(status: int, headers: Mapping[str, str], body: bytes) -> ServerError:
    """The typed exception for a non-2xx HTTP answer, carrying the server's code and detail."""
    h = _lower(headers)
    code, detail = _error_body(body)
    return error_for_status(
        status,
        code=code,
        detail=detail or f"HTTP {status} without an error body",
        transport="http",
        retry_after_s=parse_retry_after(h.get("retry-after")),
    )


def _number_header(h: Mapping[str, str], name: str, kind: type[int] | type[float], default: Any) -> Any:
    """Header `name` parsed as `kind` (int or float), `default` when absent; a malformed one is a TerrainError."""
    raw = h.get(name)
    if raw is None:
        return default
    try:
        return kind(raw)
    except ValueError as exc:
        what = "an integer" if kind is int else "a number"
        raise TerrainError(f"server sent a {name} header that is not {what}: {raw!r}") from exc


def prediction_from_rows(
    body: bytes,
    *,
    fields: tuple[str, ...],
    n_points: int | None,
    model: str,
    version: int,
    timing: ServerTiming,
    dropped_nonfinite: int,
    transport: str,
    latency_ms: float = 0.0,
    attempts: int = 1,
    threshold: float | None = None,
) -> Prediction:
    """Decode the answer's float32 rows according to its field list (`x,y,z,confidence` or `x,y,z,predicted`)."""
    try:
        rows = decode_rows(body, len(fields))
    except ValueError as exc:
        raise TerrainError(f"malformed answer from the server: {exc} (fields {','.join(fields)})") from exc
    if n_points is not None and rows.shape[0] != n_points:
        raise TerrainError(f"server announced {n_points} points but sent {rows.shape[0]} rows")
    common = dict(
        model=model,
        version=version,
        timing=timing,
        dropped_nonfinite=dropped_nonfinite,
        latency_ms=latency_ms,
        transport=transport,
        attempts=attempts,
        threshold=threshold,
    )
    if fields == FIELDS_PREDICTED:
        return Prediction(predicted_xyz=rows[:, :3].copy(), confidence=rows[:, 3].copy(), **common)  # type: ignore[arg-type]
    if fields == FIELDS_EXTENDED:
        flags = rows[:, 3] > 0.5  # (N + K,) True = predicted
        return Prediction(
            predicted_xyz=rows[flags, :3].copy(),
            confidence=None,
            extended_xyz=rows[:, :3].copy(),
            is_predicted=flags,
            **common,  # type: ignore[arg-type]
        )
    raise TerrainError(f"unexpected answer fields {fields}; expected {FIELDS_PREDICTED} or {FIELDS_EXTENDED}")


def _fields_tuple(raw: object, default: Output) -> tuple[str, ...]:
    if raw is None:
        return FIELDS_EXTENDED if default == "extended" else FIELDS_PREDICTED
    if isinstance(raw, str):
        return tuple(f.strip() for f in raw.split(",") if f.strip())
    if isinstance(raw, (list, tuple)):
        return tuple(str(f) for f in raw)
    raise TerrainError(f"server sent fields as {type(raw).__name__}, expected a list or a comma string")


def parse_http_prediction(
    call: PredictCall, headers: Mapping[str, str], body: bytes, *, latency_ms: float = 0.0, attempts: int = 1
) -> Prediction:
    """A 200 answer (X-Points, X-Fields, X-Model-*, Server-Timing headers + float32 rows) -> Prediction."""
    h = _lower(headers)
    return prediction_from_rows(
        body,
        fields=_fields_tuple(h.get("x-fields"), call.output),
        n_points=_number_header(h, "x-points", int, -1) if "x-points" in h else None,
        model=h.get("x-model-name", call.model),
        version=_number_header(h, "x-model-version", int, call.version or 0),
        timing=parse_server_timing(h.get("server-timing")),
        dropped_nonfinite=_number_header(h, "x-dropped-nonfinite", int, 0),
        threshold=_number_header(h, "x-confidence-threshold", float, None),
        transport="http",
        latency_ms=latency_ms,
        attempts=attempts,
    )


# --- Zenoh ---------------------------------------------------------------------------------------------


def zenoh_selector(call: PredictCall, *, prefix: str = "terrain") -> str:
    """`terrain/<model>/predict?output=...;fields=...[;version=...][;deadline_ms=...]`."""
    params = [f"output={call.output}", f"fields={call.fields}"]
    if call.version is not None:
        params.append(f"version={call.version}")
    if call.deadline_ms is not None:
        params.append(f"deadline_ms={_fmt_ms(call.deadline_ms)}")
    if call.threshold is not None:
        params.append(f"threshold={call.threshold:g}")
    return f"{prefix.strip('/')}/{call.model}/predict?" + ";".join(params)


def parse_attachment(raw: bytes | None) -> dict[str, Any]:
    """The reply attachment's UTF-8 JSON object ({} when absent)."""
    if not raw:
        return {}
    try:
        obj = json.loads(bytes(raw).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise TerrainError(f"reply attachment is not UTF-8 JSON: {bytes(raw)[:80]!r}") from exc
    if not isinstance(obj, dict):
        raise TerrainError(f"reply attachment must be a JSON object, got {type(obj).__name__}")
    return obj


def parse_zenoh_prediction(
    call: PredictCall, payload: bytes, attachment: bytes | None, *, latency_ms: float = 0.0, attempts: int = 1
) -> Prediction:
    """A Zenoh reply (rows payload + JSON attachment with model/version/fields/timing_ms) -> Prediction."""
    meta = parse_attachment(attachment)
    points = meta.get("points")
    return prediction_from_rows(
        payload,
        fields=_fields_tuple(meta.get("fields"), call.output),
        n_points=int(points) if points is not None else None,
        model=str(meta.get("model", call.model)),
        version=int(meta.get("version", call.version or 0)),
        timing=_timing_from_dict(meta.get("timing_ms") or {}),
        dropped_nonfinite=int(meta.get("dropped_nonfinite", 0)),
        threshold=float(meta["threshold"]) if isinstance(meta.get("threshold"), (int, float)) else None,
        transport="zenoh",
        latency_ms=latency_ms,
        attempts=attempts,
    )


def zenoh_error(payload: bytes, *, selector: str = "") -> TerrainError:
    """A Zenoh `reply_err`: the service's JSON {status, code, detail}, or Zenoh's own (e.g. b"Timeout")."""
    from ._exceptions import TimeoutError, TransportError

    text = bytes(payload).decode("utf-8", "replace").strip()
    try:
        obj = json.loads(text)
    except ValueError:
        obj = None
    if isinstance(obj, dict) and "status" in obj:
        status = int(obj["status"])
        retry_after = obj.get("retry_after_s", obj.get("retry_after"))
        return error_for_status(
            status,
            code=str(obj.get("code") or "") or None,
            detail=str(obj.get("detail") or f"status {status}"),
            transport="zenoh",
            retry_after_s=float(retry_after) if retry_after is not None else None,
        )
    if text.lower() == "timeout":
        return TimeoutError(f"Zenoh query {selector} timed out", transport="zenoh")
    return TransportError(f"Zenoh query {selector} failed: {text[:300]}", transport="zenoh")


__all__ = [
    "HttpRequest",
    "PredictCall",
    "http_error",
    "http_get_request",
    "http_predict_request",
    "make_call",
    "parse_attachment",
    "parse_http_prediction",
    "parse_retry_after",
    "parse_server_timing",
    "parse_zenoh_prediction",
    "prediction_from_rows",
    "zenoh_error",
    "zenoh_selector",
]
