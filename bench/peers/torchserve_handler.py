"""TorchServe custom handler: the service's model and preprocessing behind TorchServe's batching.

TorchServe calls `handle(data, context)` with one batch: a list of requests, each a dict whose "body"
(or "data") holds the raw octet-stream scan. It answers each with the same bytes as the service.
The model is not packed into the .mar: `PeerModel` loads the store's version folder named by
TERRAIN_PEER_MODEL_DIR (set by bench/peers/run.py), so every system serves the very same file.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from peer_model import PeerModel


class TerrainHandler:
    def __init__(self) -> None:
        self.model: PeerModel | None = None

    def initialize(self, context: Any) -> None:
        self.model = PeerModel(threads=1)  # 2 workers x 1 thread, as in the configuration

    def handle(self, data: list[dict[str, Any]], context: Any) -> list[bytes]:
        assert self.model is not None
        bodies = [req.get("body") or req.get("data") for req in data]
        inputs = np.stack([self.model.prepare(bytes(b)) for b in bodies])
        pred, conf = self.model.forward(inputs)
        return [self.model.rows(pred[i], conf[i]) for i in range(len(bodies))]
