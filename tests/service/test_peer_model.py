"""bench/peers/peer_model.py, the adapter the TorchServe handler and the LitServe app run: its answer to
a real scan is the service's `output=predicted` body, byte for byte (the peer benchmark's equality check
then compares servers, not adapters)."""

import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from svc_testlib import make_settings, serve

from terrain_spec import PreprocessError

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench" / "peers"))
from peer_model import MODEL_DIR_ENV, PeerModel  # noqa: E402


def test_peer_model_answers_as_the_service(store: Path, real_scan: np.ndarray) -> None:
    peer = PeerModel(store / "pointr-terrain" / "1")
    body = real_scan.tobytes()
    pred, conf = peer.forward(peer.prepare(body)[None])
    with serve(make_settings(store)) as srv:
        r = httpx.post(f"{srv.url}/v1/models/pointr-terrain/versions/1/predict", content=body,
                       headers={"Content-Type": "application/octet-stream"}, timeout=60)
    assert r.status_code == 200
    assert peer.rows(pred[0], conf[0]) == r.content
    assert len(r.content) > 0 and peer.threshold == float(r.headers["X-Confidence-Threshold"])


def test_peer_model_reads_its_folder_from_the_environment(store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(MODEL_DIR_ENV, str(store / "pointr-terrain" / "1"))
    peer = PeerModel()
    assert (peer.name, peer.version) == ("pointr-terrain", 1)
    with pytest.raises(PreprocessError):  # a scan with nothing in the region of interest is refused, not served
        peer.prepare(np.full((10, 4), 500.0, "<f4").tobytes())
