"""Client library for the terrain extension service: one `predict` over HTTP and Zenoh.

    from terrain_client import HttpClient
    with HttpClient("http://127.0.0.1:8000") as client:
        pred = client.predict("scan.bin")            # or an (N, 3|4) float32 array, .npy, .pcd
        pred.predicted_xyz, pred.confidence, pred.timing.total_ms

`AsyncHttpClient` is the asyncio twin; `ZenohClient` (extra `zenoh`) speaks the Zenoh queryable
(`ZenohSecurity`: user/password and TLS for a service that requires them).
Errors are the classes of `terrain_client._exceptions` (see its docstring for the hierarchy).
Nothing here imports torch or the service's packages: a robot installs numpy + httpx only.
"""

from ._exceptions import (
    BadRequest,
    DeadlineExceeded,
    InvalidInput,
    NotFound,
    Overloaded,
    PayloadTooLarge,
    ServerError,
    TerrainError,
    TimeoutError,
    TransportError,
    Unauthorized,
    Unprocessable,
    UnsupportedMediaType,
)
from ._http import AsyncHttpClient, HttpClient
from ._models import Health, ModelInfo, Prediction, ServerTiming
from ._retry import RetryPolicy
from ._stream import StreamResult, ZenohStream
from ._zenoh import ZenohClient
from ._zenoh_security import ZenohSecurity
from .io import load_points, save_points

__version__ = "0.1.0"

__all__ = [
    "AsyncHttpClient",
    "BadRequest",
    "DeadlineExceeded",
    "Health",
    "HttpClient",
    "InvalidInput",
    "ModelInfo",
    "NotFound",
    "Overloaded",
    "PayloadTooLarge",
    "Prediction",
    "RetryPolicy",
    "ServerError",
    "ServerTiming",
    "StreamResult",
    "TerrainError",
    "TimeoutError",
    "TransportError",
    "Unauthorized",
    "UnsupportedMediaType",
    "Unprocessable",
    "ZenohClient",
    "ZenohSecurity",
    "ZenohStream",
    "__version__",
    "load_points",
    "save_points",
]
