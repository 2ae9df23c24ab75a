"""The Zenoh wire protocol of the service, as pure functions (no session, no I/O).

Kept apart from the transport so the selector parsing, the attachments and the key derivation of
`docs/contracts.md` (Zenoh section) can be tested without a network, and so clients and the
benchmark can import the same definitions:

- queryable `<prefix>/<model>/predict`, selector parameters `output`, `fields`, `version`,
  `deadline_ms`, `threshold` (all optional), payload = float32 LE scan rows;
- reply attachment = UTF-8 JSON `{"model", "version", "fields", "points", "dropped_nonfinite",
  "timing_ms", "threshold"}`; errors = `reply_err` with UTF-8 JSON `{"status", "code", "detail"}`;
- streams: `robot/<id>/lidar/points` -> `robot/<id>/terrain/<output>`, attachment as the
  queryable's plus `seq`/`stamp` echoed and `source_key`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.contract import MAX_DEADLINE_MS, OUTPUTS, PredictRequest, deadline_at
from service.errors import ServiceError, bad_parameter

if TYPE_CHECKING:
    from service.contract import PredictResult

# Key chunks a Zenoh key expression may use as wildcards or DSL; a model name must have none.
_NON_CONCRETE = ("*", "$", "?", "#")


class QueryParams(BaseModel):
    """Selector parameters of a predict query. Declared with the same types and limits as the HTTP
    query parameters (service/http/routes_native.py), so pydantic gives the same error messages."""

    model_config = ConfigDict(extra="ignore", frozen=True)

    output: Literal["predicted", "extended"] = "predicted"
    fields: Literal["xyzi", "xyz"] = "xyzi"
    version: int | None = None  # HTTP: the /versions/{version}/ path segment
    deadline_ms: Annotated[float | None, Field(gt=0, le=MAX_DEADLINE_MS)] = None
    threshold: Annotated[float | None, Field(ge=0, le=1)] = None  # None: the model version's threshold

    def request(self, model: str, received_at: float) -> PredictRequest:
        """The pipeline's request for a query on `<prefix>/<model>/predict` received at `received_at`."""
        deadline = deadline_at(self.deadline_ms, received_at)
        return PredictRequest(
            model, self.version, (self.output,), self.fields, deadline, received_at, threshold=self.threshold
        )


def parse_query_params(get: Callable[[str], str | None]) -> QueryParams:
    """Validate the selector parameters read through `get(name) -> str | None` (e.g. `Parameters.get`).

    Unknown parameters are ignored, as HTTP ignores unknown query parameters; an empty value counts
    as absent. Raises ServiceError(422, "bad_parameter") with the detail HTTP's validation handler
    writes (service/http/app.py): `<name>: <pydantic message> (got <input>)`, joined by "; ".
    """
    raw = {name: v for name in QueryParams.model_fields if (v := get(name))}
    try:
        return QueryParams.model_validate(raw)
    except ValidationError as exc:
        parts = [
            f"{'.'.join(str(x) for x in e['loc']) or 'request'}: {e['msg']} (got {e.get('input')!r})"
            for e in exc.errors()
        ]
        raise ServiceError(422, "bad_parameter", "; ".join(parts)) from None


def queryable_key(prefix: str) -> str:
    """The one key expression the service declares: it serves every model of the store, including
    models and versions that appear at run time, and answers unknown models with 404 (a queryable
    per concrete model name could not: a query for an unknown one would just time out)."""
    return f"{prefix.strip('/')}/*/predict"


def model_from_key(key: str, prefix: str) -> str:
    """`<prefix>/<model>/predict` -> `<model>`. Raises 422 for a key with wildcards in the model chunk."""
    head = prefix.strip("/") + "/"
    if not key.startswith(head) or not key.endswith("/predict"):
        raise bad_parameter("key", f"of the form {head}<model>/predict", key)
    model = key[len(head) : -len("/predict")]
    if not model or "/" in model or any(c in model for c in _NON_CONCRETE):
        raise bad_parameter("key", f"one concrete model, {head}<model>/predict (no wildcards)", key)
    return model


def error_payload(exc: ServiceError) -> bytes:
    """`reply_err` payload: the same status, code and detail as the HTTP error response."""
    body: dict[str, Any] = {"status": int(exc.status), "code": exc.code, "detail": exc.detail}
    retry = getattr(exc, "retry_after_s", None)
    if retry is not None:
        body["retry_after_s"] = retry
    return json.dumps(body).encode()


def parse_error_payload(payload: bytes) -> ServiceError:
    """Client side of `error_payload` (tests, bench, clients): the same status, code, detail and Retry-After."""
    d = json.loads(payload.decode())
    retry = d.get("retry_after_s")
    return ServiceError(
        int(d["status"]), str(d["code"]), str(d["detail"]), retry_after_s=float(retry) if retry is not None else None
    )


def result_attachment(result: PredictResult, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Attachment of a reply or stream sample (contracts.md), `extra` merged in (seq, stamp, source_key)."""
    att: dict[str, Any] = {
        "model": result.model,
        "version": int(result.version),
        "fields": list(result.fields),
        "points": int(result.rows.shape[0]),
        "dropped_nonfinite": int(result.dropped_nonfinite),
        "timing_ms": {k: round(float(v), 3) for k, v in result.timing_ms.items()},
    }
    if result.threshold is not None:
        att["threshold"] = float(result.threshold)
    if extra:
        att.update(extra)
    return att


def derived_key(source_key: str, output: str) -> str:
    """`robot/<id>/lidar/points` -> `robot/<id>/terrain/<output>`.

    A source key that does not end in `lidar/points` (a custom stream key expression) gets
    `/terrain/<output>` appended instead, so every source still maps to its own output key.
    """
    tail = "lidar/points"
    if source_key == tail:
        return f"terrain/{output}"
    if source_key.endswith("/" + tail):
        return f"{source_key[: -len(tail)]}terrain/{output}"
    return f"{source_key}/terrain/{output}"


def is_own_output(key: str) -> bool:
    """True for keys this service publishes: a stream key like `robot/**` must not feed them back."""
    return any(key == f"terrain/{o}" or key.endswith(f"/terrain/{o}") for o in OUTPUTS)


@dataclass(frozen=True)
class StreamMeta:
    """The optional JSON attachment of a stream scan: `{"fields": "xyz", "seq": int, "stamp": float}`."""

    fields: str = "xyzi"
    seq: int | None = None
    stamp: float | None = None

    def echo(self) -> dict[str, Any]:
        return {"seq": self.seq, "stamp": self.stamp}


def parse_stream_meta(attachment: bytes | None) -> StreamMeta:
    """Parse a stream scan's attachment. Raises ServiceError(422, "bad_parameter") on a bad one."""
    if not attachment:
        return StreamMeta()
    try:
        d = json.loads(attachment.decode())
    except (ValueError, RecursionError) as exc:  # bad UTF-8 or JSON, an int over 4300 digits, nesting too deep
        reason = "nests too deep" if isinstance(exc, RecursionError) else str(exc)
        raise bad_parameter("attachment", f"UTF-8 JSON ({reason})", attachment[:40]) from None
    if not isinstance(d, dict):
        raise bad_parameter("attachment", "a JSON object", type(d).__name__)
    fields = d.get("fields", "xyzi")
    if not isinstance(fields, str):
        raise bad_parameter("fields", "'xyzi' or 'xyz'", fields)
    seq = d.get("seq")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int)):
        raise bad_parameter("seq", "an integer", seq)
    stamp = d.get("stamp")
    if stamp is not None and (isinstance(stamp, bool) or not isinstance(stamp, int | float)):
        raise bad_parameter("stamp", "a number", stamp)
    return StreamMeta(fields=fields, seq=seq, stamp=None if stamp is None else float(stamp))
