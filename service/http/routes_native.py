"""Native binary API (contracts.md): POST a KITTI `.bin` scan, get float32 rows back.

    curl --data-binary @000000.bin -H 'Content-Type: application/octet-stream' \
         'http://127.0.0.1:8000/v1/models/pointr-terrain/predict?output=predicted' -o predicted.bin
"""

from __future__ import annotations

import asyncio
import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Query, Request, Response

from service.contract import MAX_DEADLINE_MS, PredictRequest, PredictResult
from service.http.body import receive_body
from service.http.deps import ApiKey, PipelineDep, check_octet_stream, parse_deadline

ERROR_SCHEMA = {
    "type": "object",
    "properties": {"code": {"type": "string"}, "detail": {"type": "string"}},
    "required": ["code", "detail"],
}
# Our 422 body is {"code": "bad_parameter", "detail": "..."}, not FastAPI's default validation schema.
BAD_PARAMETER: dict[int | str, dict[str, Any]] = {
    422: {"description": "bad_parameter", "content": {"application/json": {"schema": ERROR_SCHEMA}}},
    401: {"description": "unauthorized", "content": {"application/json": {"schema": ERROR_SCHEMA}}},
}
router = APIRouter(prefix="/v1", tags=["native"], dependencies=ApiKey, responses=BAD_PARAMETER)
_ERRORS = {
    400: "bad_length: the body is not a whole number of float32 rows (the detail names expected and actual sizes)",
    401: "unauthorized: API key configured and missing or wrong",
    404: "unknown_model / unknown_version",
    408: "request_timeout: the body arrived too slowly (TERRAIN_UPLOAD_GRACE_S, TERRAIN_MIN_UPLOAD_RATE_BPS, "
         "TERRAIN_BODY_TIMEOUT_S)",
    413: "too_large: more than TERRAIN_MAX_POINTS points or TERRAIN_MAX_BODY_BYTES bytes (refused before reading)",
    415: "unsupported_media_type: Content-Type is not application/octet-stream",
    422: "too_few_points (fewer finite points in the region of interest than the model needs) / needs_intensity "
    "(the version takes each point's intensity and the rows hold x, y, z only) / bad_parameter",
    503: "queue_full (with Retry-After seconds: too many in flight, or the expected wait is over "
         "TERRAIN_MAX_QUEUE_WAIT_MS) / too_many_uploads / shutting_down",
    504: "deadline_exceeded: the deadline passed before the request ran",
}
PREDICT_OPENAPI: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "float32 little-endian rows: x, y, z, remission (fields=xyzi, a KITTI .bin) "
        "or x, y, z (fields=xyz)",
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
    },
    "responses": {
        "200": {
            "description": "float32 LE rows, 4 per point: x,y,z,confidence (output=predicted) or x,y,z,predicted "
            "(output=extended: the finite input rows with predicted=0, then the predicted rows with predicted=1). "
            "Headers X-Points, X-Fields, X-Model-Name, X-Model-Version, X-Dropped-Nonfinite, Server-Timing.",
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
        },
        **{str(k): {"description": v, "content": {"application/json": {"schema": ERROR_SCHEMA}}}
           for k, v in _ERRORS.items()},
    },
}


def server_timing(timing_ms: dict[str, float]) -> str:
    keys = ("queue", "preprocess", "inference", "baseline", "total")  # baseline: fused versions only
    return ", ".join(f"{k};dur={timing_ms[k]:.2f}" for k in keys if k in timing_ms)


def result_response(result: PredictResult) -> Response:
    return Response(
        content=result.encode(),
        media_type="application/octet-stream",
        headers={
            "X-Points": str(result.rows.shape[0]),
            "X-Fields": ",".join(result.fields),
            "X-Model-Name": result.model,
            "X-Model-Version": str(result.version),
            "X-Dropped-Nonfinite": str(result.dropped_nonfinite),
            "Server-Timing": server_timing(result.timing_ms),
            **({"X-Confidence-Threshold": f"{result.threshold:g}"} if result.threshold is not None else {}),
        },
    )


async def _predict(
    request: Request, pipeline: PipelineDep, name: str, version: int | None, fields: str, output: str,
    deadline_ms: float | None, x_deadline_ms: str | None, threshold: float | None,
) -> Response:
    t0 = time.monotonic()
    deadline = parse_deadline(deadline_ms, x_deadline_ms, t0)
    check_octet_stream(request)
    req = PredictRequest(name, version, (output,), fields, deadline, received_at=t0, threshold=threshold)
    pipeline.check(req)  # 404 before reading a body we could not use
    pipeline.refuse_early()  # 503 before reading a body we could not serve in time
    # the body is read before admission: a slow upload holds an upload place, not an inference place
    # no local name for the body: the pipeline holds the only reference and drops it once preprocessed
    (result,) = await pipeline.predict(req, await receive_body(request, *pipeline.body_limit(fields)))
    pipeline.metrics.observe_result("http", result)
    return result_response(result)


FieldsQ = Annotated[Literal["xyzi", "xyz"], Query(description="row layout of the body: xyzi (KITTI .bin) or xyz")]
OutputQ = Annotated[Literal["predicted", "extended"], Query(description="predicted road points, or the extended cloud")]
DeadlineQ = Annotated[float | None, Query(gt=0, le=MAX_DEADLINE_MS, description="relative deadline in ms (else 504)")]
DeadlineH = Annotated[str | None, Header(description="relative deadline in ms, if not given as deadline_ms")]
ThresholdQ = Annotated[
    float | None,
    Query(ge=0, le=1, description="keep points with confidence >= this (default: the model version's threshold)"),
]


@router.post("/models/{name}/predict", summary="Predict terrain (serving version)", openapi_extra=PREDICT_OPENAPI,
             response_class=Response)
async def predict(
    request: Request, pipeline: PipelineDep, name: str, fields: FieldsQ = "xyzi", output: OutputQ = "predicted",
    deadline_ms: DeadlineQ = None, x_deadline_ms: DeadlineH = None, threshold: ThresholdQ = None,
) -> Response:
    return await _predict(request, pipeline, name, None, fields, output, deadline_ms, x_deadline_ms, threshold)


@router.post("/models/{name}/versions/{version}/predict", summary="Predict terrain (pinned version)",
             openapi_extra=PREDICT_OPENAPI, response_class=Response)
async def predict_version(
    request: Request, pipeline: PipelineDep, name: str, version: int, fields: FieldsQ = "xyzi",
    output: OutputQ = "predicted", deadline_ms: DeadlineQ = None, x_deadline_ms: DeadlineH = None,
    threshold: ThresholdQ = None,
) -> Response:
    return await _predict(request, pipeline, name, version, fields, output, deadline_ms, x_deadline_ms, threshold)


@router.get("/models", summary="List loaded models and versions")
async def list_models(pipeline: PipelineDep) -> dict[str, list[dict[str, object]]]:
    return {"models": pipeline.store.describe_all()}


@router.get("/models/{name}", summary="One model: versions, sizes, threshold, metrics and description",
            responses={404: {"description": "unknown_model",
                             "content": {"application/json": {"schema": ERROR_SCHEMA}}}})
async def get_model(pipeline: PipelineDep, name: str) -> dict[str, object]:
    entry = pipeline.store.describe(name)
    manifest = pipeline.store.get(name).manifest
    return {**entry, "metrics": manifest.metrics, "description": manifest.description}


@router.post("/admin/reload", summary="Scan the model store now (load new versions, refuse broken ones)")
async def reload_store(pipeline: PipelineDep) -> dict[str, list[dict[str, object]]]:
    report = await asyncio.to_thread(pipeline.store.scan)
    return report.to_dict()
