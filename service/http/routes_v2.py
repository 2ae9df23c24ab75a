"""Open Inference Protocol v2 (KServe / Triton) with the binary tensor data extension.

The model looks to a v2 client like this (`GET /v2/models/pointr-terrain`):
    input  `points`    FP32 [N, 4] (x, y, z, remission) or [N, 3]; a leading batch axis of 1 is accepted
    output `predicted` FP32 [K, 4] x, y, z, confidence (confidence >= the manifest's threshold)
    output `extended`  FP32 [N' + K, 4] x, y, z, predicted (finite input rows first, predicted = 0)
The official `tritonclient.http` client works unchanged; errors are `{"error": "<message>"}` (plus
`code`) with the same HTTP statuses as the native API. Request parameter `timeout` (microseconds,
tritonclient's) or `deadline_ms` sets the deadline.
"""

from __future__ import annotations

import asyncio
import json
import time
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response

from service.contract import OUTPUTS, PredictRequest, PredictResult
from service.errors import ServiceError
from service.http.body import receive_body
from service.http.deps import ApiKey, PipelineDep, check_identity_encoding, parse_deadline
from service.http.routes_native import BAD_PARAMETER

health = APIRouter(prefix="/v2/health", tags=["v2"])
guarded = APIRouter(prefix="/v2", tags=["v2"], dependencies=ApiKey, responses=BAD_PARAMETER)
INPUT_NAME = "points"
HEADER_LENGTH = "Inference-Header-Content-Length"

try:
    _VERSION = version("terrain-extension")
except PackageNotFoundError:  # running from a source tree without an install
    _VERSION = "0"

_ERR = {"content": {"application/json": {"schema": {"type": "object", "properties": {"error": {"type": "string"}}}}}}
INFER_OPENAPI: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "v2 inference request: JSON, or (binary tensor extension) a JSON header of "
        "`Inference-Header-Content-Length` bytes followed by the raw FP32 tensor bytes",
        "content": {
            "application/json": {"schema": {"type": "object"}},
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    },
    "responses": {
        "200": {
            "description": "v2 inference response (JSON; binary outputs follow the JSON header)",
            "content": {"application/json": {"schema": {"type": "object"}},
                        "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
        },
        **{str(k): {"description": d, **_ERR} for k, d in (
            (400, "malformed request"), (401, "unauthorized"), (404, "unknown model/version"),
            (413, "too large"), (422, "too few points / needs intensity / bad parameter"), (503, "queue full"),
            (504, "deadline"))},
    },
}


@guarded.get("", summary="Server metadata")
async def server_metadata() -> dict[str, object]:
    return {"name": "terrain-extension", "version": _VERSION, "extensions": ["binary_tensor_data"]}


@health.get("/live", summary="Liveness: the process answers")
async def live() -> dict[str, bool]:
    return {"live": True}


@health.get("/ready", summary="Readiness: a model is loaded and warmed up (503 otherwise)",
            responses={503: {"description": "not ready"}})
async def ready(pipeline: PipelineDep) -> Response:
    if pipeline.ready:
        return Response(content=b'{"ready":true}', media_type="application/json")
    return Response(content=b'{"ready":false}', status_code=503, media_type="application/json")


def _metadata(pipeline: PipelineDep, name: str, version: int | None) -> dict[str, object]:
    lm = pipeline.store.get(name, version)
    return {
        "name": name,
        "versions": [str(v) for v in pipeline.store.versions(name)],
        "platform": "pytorch_libtorch",
        "inputs": [{"name": INPUT_NAME, "datatype": "FP32", "shape": [-1, -1]}],
        "outputs": [{"name": out, "datatype": "FP32", "shape": [-1, 4]} for out in OUTPUTS],
        "parameters": {"version": lm.version, "n_points": lm.manifest.n_points,
                       "confidence_threshold": lm.manifest.confidence_threshold},
    }


@guarded.get("/models/{name}", summary="Model metadata (serving version)", responses={404: _ERR})
async def model_metadata(pipeline: PipelineDep, name: str) -> dict[str, object]:
    return _metadata(pipeline, name, None)


@guarded.get("/models/{name}/versions/{version}", summary="Model metadata (pinned version)", responses={404: _ERR})
async def model_version_metadata(pipeline: PipelineDep, name: str, version: int) -> dict[str, object]:
    return _metadata(pipeline, name, version)


@guarded.get("/models/{name}/ready", summary="Model readiness (200 ready, 404 not loaded)", responses={404: _ERR})
async def model_ready(pipeline: PipelineDep, name: str) -> dict[str, object]:
    pipeline.store.get(name)
    return {"name": name, "ready": True}


@guarded.get("/models/{name}/versions/{version}/ready", summary="Model version readiness", responses={404: _ERR})
async def model_version_ready(pipeline: PipelineDep, name: str, version: int) -> dict[str, object]:
    pipeline.store.get(name, version)
    return {"name": name, "version": str(version), "ready": True}


def _bad(detail: str, code: str = "bad_request") -> ServiceError:
    return ServiceError(400, code, detail)


def parse_infer_request(
    body: bytes | bytearray, header_length: str | None, max_points: int
) -> tuple[dict[str, Any], np.ndarray]:
    """Split JSON header / binary data and return (request JSON, (N, 3|4) float32 points)."""
    if header_length is not None:
        try:
            n_json = int(header_length)
        except ValueError:
            raise _bad(f"{HEADER_LENGTH} must be an integer, got {header_length!r}") from None
        if not 0 < n_json <= len(body):
            raise _bad(f"{HEADER_LENGTH} is {n_json} but the body has {len(body)} bytes")
        head, binary = body[:n_json], body[n_json:]
    else:
        head, binary = body, b""
    try:
        req = json.loads(head)
    except (ValueError, RecursionError) as exc:  # bad UTF-8 or JSON, an int over 4300 digits, nesting too deep
        reason = "nests too deep" if isinstance(exc, RecursionError) else str(exc)
        raise _bad(f"inference request header is not valid JSON: {reason}") from None
    if not isinstance(req, dict) or not isinstance(req.get("inputs"), list) or len(req["inputs"]) != 1:
        raise _bad(f"expected a JSON object with exactly one input named {INPUT_NAME!r}")
    inp = req["inputs"][0]
    if not isinstance(inp, dict) or inp.get("name") != INPUT_NAME:
        raise _bad(f"the input must be named {INPUT_NAME!r}, got {inp.get('name') if isinstance(inp, dict) else inp!r}")
    if inp.get("datatype") != "FP32":
        raise _bad(f"input {INPUT_NAME!r} must be FP32, got {inp.get('datatype')!r}", "bad_dtype")
    shape = inp.get("shape")
    if not (isinstance(shape, list) and all(isinstance(s, int) and s >= 0 for s in shape)):
        raise _bad(f"input shape must be a list of non-negative integers, got {shape!r}", "bad_shape")
    if len(shape) == 3 and shape[0] == 1:
        shape = shape[1:]
    if len(shape) != 2 or shape[1] not in (3, 4):
        raise _bad(f"input {INPUT_NAME!r} must have shape [N, 4] or [N, 3] (or [1, N, C]), got {inp['shape']}",
                   "bad_shape")
    n, c = shape
    if n > max_points:
        raise ServiceError(413, "too_large", f"input has {n} points; the maximum is {max_points}")
    params = inp.get("parameters") or {}
    if not isinstance(params, dict):
        raise _bad("input parameters must be an object")
    if "binary_data_size" in params:
        size = params["binary_data_size"]
        if size != 4 * n * c or len(binary) != size:
            raise ServiceError(400, "bad_length", f"input {INPUT_NAME!r} of shape {shape} needs {4 * n * c} bytes; "
                               f"binary_data_size is {size} and the body holds {len(binary)} bytes after the header")
        points = np.frombuffer(binary, dtype="<f4").reshape(n, c).astype(np.float32)
    else:
        if "data" not in inp:
            raise _bad(f"input {INPUT_NAME!r} has neither data nor parameters.binary_data_size")
        try:
            flat = np.asarray(inp["data"], dtype=np.float32).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise _bad(f"input data must be numbers: {exc}") from None
        if flat.size != n * c:
            raise ServiceError(400, "bad_length", f"input of shape {shape} needs {n * c} values, got {flat.size}")
        points = flat.reshape(n, c)
    return req, points


def _requested_outputs(req: dict[str, Any]) -> list[tuple[str, bool]]:
    """[(output name, binary?)]; no `outputs` = all of them (the v2 rule)."""
    params = req.get("parameters") or {}
    default_binary = bool(params.get("binary_data_output", False)) if isinstance(params, dict) else False
    outs = req.get("outputs")
    if outs is None:
        return [(o, default_binary) for o in OUTPUTS]
    if not isinstance(outs, list) or not outs:
        raise _bad("outputs must be a non-empty list")
    result = []
    for o in outs:
        name = o.get("name") if isinstance(o, dict) else None
        if name not in OUTPUTS:
            raise _bad(f"unknown output {name!r}; this model has {list(OUTPUTS)}")
        p = o.get("parameters") or {}
        result.append((name, bool(p.get("binary_data", default_binary)) if isinstance(p, dict) else default_binary))
    return result


def _deadline(req: dict[str, Any], request: Request, now: float) -> float | None:
    params = req.get("parameters") or {}
    if not isinstance(params, dict):
        raise _bad("request parameters must be an object")
    if "timeout" in params:  # tritonclient's timeout, microseconds
        try:
            return parse_deadline(float(params["timeout"]) / 1000.0, None, now)
        except (TypeError, ValueError):
            detail = f"timeout must be microseconds, got {params['timeout']!r}"
            raise ServiceError(422, "bad_parameter", detail) from None
    ms = params.get("deadline_ms")
    if ms is not None and not isinstance(ms, (int, float)):
        raise ServiceError(422, "bad_parameter", f"deadline_ms must be a number, got {ms!r}")
    return parse_deadline(ms, request.headers.get("x-deadline-ms"), now)


def _threshold(req: dict[str, Any]) -> float | None:
    """The request parameter `threshold` (confidence in [0, 1]); None = the model version's own."""
    params = req.get("parameters") or {}
    t = params.get("threshold") if isinstance(params, dict) else None
    if t is None:
        return None
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t <= 1:
        raise ServiceError(422, "bad_parameter", f"threshold must be a number in [0, 1], got {t!r}")
    return float(t)


_OFFLOAD_BYTES = 256 * 1024  # JSON work above this size runs in a thread, not on the event loop


def encode_infer_response(
    name: str, req: dict[str, Any], outputs: list[tuple[str, bool]], results: list[PredictResult]
) -> tuple[bytes, int | None]:
    """(body, JSON header length or None when the body is all JSON) of a v2 inference response."""
    head: dict[str, Any] = {"model_name": name, "model_version": str(results[0].version), "outputs": []}
    if "id" in req:
        head["id"] = req["id"]
    head["parameters"] = {"dropped_nonfinite": results[0].dropped_nonfinite,
                          **({"threshold": results[0].threshold} if results[0].threshold is not None else {}),
                          **{f"timing_{k}_ms": round(v, 3) for k, v in results[0].timing_ms.items()}}
    blobs = []
    for (out, binary), res in zip(outputs, results, strict=True):
        entry: dict[str, Any] = {"name": out, "datatype": "FP32", "shape": list(res.rows.shape)}
        if binary:
            blob = res.encode()
            entry["parameters"] = {"binary_data_size": len(blob)}
            blobs.append(blob)
        else:
            entry["data"] = res.rows.astype("<f4", copy=False).reshape(-1).tolist()
        head["outputs"].append(entry)
    head_bytes = json.dumps(head, separators=(",", ":")).encode()
    if not blobs:
        return head_bytes, None
    return b"".join([head_bytes, *blobs]), len(head_bytes)


async def _infer(request: Request, pipeline: PipelineDep, name: str, version: int | None) -> Response:
    t0 = time.monotonic()
    s = pipeline.settings
    check_identity_encoding(request)
    pipeline.check(PredictRequest(name, version))  # 404 before reading a body we could not use
    pipeline.refuse_early()  # 503 before reading a body we could not serve in time
    # the body is read before admission: a slow upload holds an upload place, not an inference place
    body = await receive_body(request, s.max_body_bytes, f"TERRAIN_MAX_BODY_BYTES={s.max_body_bytes}")
    with pipeline.admission():  # the JSON parse (a tensor of up to max_points rows) counts as in flight
        header_length = request.headers.get(HEADER_LENGTH)
        # only sizes the offload decision; parse_infer_request refuses a malformed header with a 400
        plain_int = header_length is not None and header_length.isascii() and header_length.isdigit()
        json_bytes = len(body) if header_length is None else int(header_length[:18]) if plain_int else 0
        if json_bytes > _OFFLOAD_BYTES:  # a big JSON tensor: parse it off the event loop
            req, points = await asyncio.to_thread(parse_infer_request, body, header_length, s.max_points)
        else:
            req, points = parse_infer_request(body, header_length, s.max_points)
        del body
        outputs = _requested_outputs(req)
        deadline = _deadline(req, request, t0)
        preq = PredictRequest(
            name, version, tuple(o for o, _ in outputs), deadline=deadline, received_at=t0, threshold=_threshold(req)
        )
        results = await pipeline.predict(preq, points)
    pipeline.metrics.observe_result("v2", results[0])
    json_rows = sum(r.rows.shape[0] for (_, binary), r in zip(outputs, results, strict=True) if not binary)
    if json_rows * 16 > _OFFLOAD_BYTES:
        content, n_head = await asyncio.to_thread(encode_infer_response, name, req, outputs, results)
    else:
        content, n_head = encode_infer_response(name, req, outputs, results)
    headers = {"X-Model-Name": name, "X-Model-Version": str(results[0].version)}
    if n_head is None:
        return Response(content=content, media_type="application/json", headers=headers)
    headers[HEADER_LENGTH] = str(n_head)
    return Response(content=content, media_type="application/octet-stream", headers=headers)


@guarded.post("/models/{name}/infer", summary="Infer (serving version)", openapi_extra=INFER_OPENAPI,
              response_class=Response)
async def infer(request: Request, pipeline: PipelineDep, name: str) -> Response:
    return await _infer(request, pipeline, name, None)


@guarded.post("/models/{name}/versions/{version}/infer", summary="Infer (pinned version)",
              openapi_extra=INFER_OPENAPI, response_class=Response)
async def infer_version(request: Request, pipeline: PipelineDep, name: str, version: int) -> Response:
    return await _infer(request, pipeline, name, version)
