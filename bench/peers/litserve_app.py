"""LitServe app: the service's model and preprocessing behind LitServe's batching workers.

    TERRAIN_PEER_MODEL_DIR=model_store/pointr-terrain/5 PYTHONPATH=.:bench/peers \
        .venv-peers/bin/python bench/peers/litserve_app.py --port 8100

LitServe hands `decode_request` the parsed JSON by default. A scan is a raw octet-stream body, so
the one override is in `_prepare_request`: octet-stream bodies are passed on as bytes (they cross to
the worker processes through LitServe's queues, pickled, as any payload does). No
`from __future__ import annotations` here: LitServe compares `decode_request`'s annotation to a class.
"""

import argparse
from typing import Any

import litserve as ls
import numpy as np
from fastapi import Request, Response
from litserve import server as ls_server
from peer_model import PeerModel

_json_or_form = ls_server.BaseRequestHandler._prepare_request


async def _prepare_request(self: Any, request: Any, request_type: Any) -> Any:
    if request_type == Request and request.headers.get("Content-Type", "") == "application/octet-stream":
        return await request.body()
    return await _json_or_form(self, request, request_type)


ls_server.BaseRequestHandler._prepare_request = _prepare_request


class TerrainAPI(ls.LitAPI):
    def setup(self, device: str) -> None:
        self.model = PeerModel(threads=1)

    def decode_request(self, request: Request) -> np.ndarray:  # `request` is the body's bytes (above)
        return self.model.prepare(request)

    def batch(self, inputs: list[np.ndarray]) -> np.ndarray:
        return np.stack(inputs)

    def predict(self, x: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        pred, conf = self.model.forward(x)
        return [(pred[i], conf[i]) for i in range(len(pred))]

    def unbatch(self, output: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
        return output

    def encode_response(self, output: tuple[np.ndarray, np.ndarray]) -> Response:
        return Response(content=self.model.rows(*output), media_type="application/octet-stream")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--max-batch-size", type=int, default=8)
    p.add_argument("--batch-timeout-s", type=float, default=0.005)
    args = p.parse_args()
    api = TerrainAPI(max_batch_size=args.max_batch_size, batch_timeout=args.batch_timeout_s)
    server = ls.LitServer(api, accelerator="cpu", workers_per_device=args.workers, timeout=60)
    server.run(host="127.0.0.1", port=args.port, generate_client_file=False, log_level="warning")


if __name__ == "__main__":
    main()
