"""HTTP transport (FastAPI): native binary endpoints under /v1, Open Inference Protocol v2 under /v2."""

from service.http.app import create_app

__all__ = ["create_app"]
