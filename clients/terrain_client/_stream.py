"""Zenoh streams: publish scans on `robot/<id>/lidar/points`, get predictions on `robot/<id>/terrain/<output>`.

The service keeps only the newest waiting scan per robot (stale ones are dropped and counted on its
side), so a robot publishing faster than the model runs gets fewer, fresher answers; `seq` in the
attachment, echoed back, tells which scan an answer belongs to.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from ._codec import as_scan_array, encode_rows
from ._exceptions import InvalidInput, TerrainError
from ._models import Prediction
from ._wire import PredictCall, parse_zenoh_prediction
from ._zenoh import DEFAULT_CONNECT, ZenohSecurity, open_zenoh_session

__all__ = ["StreamResult", "ZenohStream"]


@dataclass(frozen=True)
class StreamResult:
    """One published prediction: the Prediction plus the echoed `seq`/`stamp` and the keys."""

    prediction: Prediction
    seq: int | None
    stamp: float | None  # the robot's send stamp (seconds, time.time()), echoed
    key: str  # where it was published, robot/<id>/terrain/<output>
    source_key: str | None  # the scan's key, robot/<id>/lidar/points
    received_s: float  # time.time() when it arrived here


class ZenohStream:
    """One robot's scan stream. `on_result` runs on a Zenoh thread for every prediction received.

    >>> with ZenohStream("r1", on_result=print) as stream:   # doctest: +SKIP
    ...     stream.publish(scan, seq=0)
    """

    def __init__(
        self,
        robot_id: str,
        *,
        on_result: Callable[[StreamResult], None],
        on_error: Callable[[TerrainError], None] | None = None,
        output: str = "predicted",
        connect: Sequence[str] = DEFAULT_CONNECT,
        mode: str = "client",
        security: ZenohSecurity | None = None,
        session: Any = None,
    ) -> None:
        if not robot_id or any(c in robot_id for c in "/*$?#"):
            raise InvalidInput(f"robot_id must be one plain key chunk like 'r1', got {robot_id!r}")
        if output not in ("predicted", "extended"):
            raise InvalidInput(f"output must be 'predicted' or 'extended', got {output!r}")
        self.scan_key = f"robot/{robot_id}/lidar/points"
        self.result_key = f"robot/{robot_id}/terrain/{output}"
        self._output = output
        self._on_result = on_result
        self._on_error = on_error
        self._owns_session = session is None
        self.session = session if session is not None else open_zenoh_session(connect, mode=mode, security=security)
        self._lock = threading.Lock()
        self.received = 0
        self._publisher = self.session.declare_publisher(self.scan_key)
        self._subscriber = self.session.declare_subscriber(self.result_key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        received_s = time.time()
        try:
            att_raw = sample.attachment.to_bytes() if sample.attachment is not None else None
            meta = json.loads(att_raw.decode()) if att_raw else {}
            call = PredictCall(model=str(meta.get("model", "")), version=None, output=self._output,  # type: ignore[arg-type]
                               deadline_ms=None, fields="xyzi", body=b"", n_points=0)
            pred = parse_zenoh_prediction(call, sample.payload.to_bytes(), att_raw)
            result = StreamResult(prediction=pred, seq=meta.get("seq"), stamp=meta.get("stamp"),
                                  key=str(sample.key_expr), source_key=meta.get("source_key"), received_s=received_s)
        except (TerrainError, ValueError) as exc:
            if self._on_error is not None:
                self._on_error(exc if isinstance(exc, TerrainError) else TerrainError(str(exc)))
            return
        with self._lock:
            self.received += 1
        self._on_result(result)

    def publish(self, points: object, *, seq: int | None = None, stamp: float | None = None) -> float:
        """Publish one scan ((N, 3|4) array); returns the stamp sent (time.time() if not given)."""
        arr = as_scan_array(points)
        stamp = time.time() if stamp is None else stamp
        meta: dict[str, Any] = {"stamp": stamp}
        if seq is not None:
            meta["seq"] = int(seq)
        if arr.shape[1] == 3:
            meta["fields"] = "xyz"
        self._publisher.put(encode_rows(arr), attachment=json.dumps(meta).encode())
        return stamp

    def close(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()
        if self._owns_session:
            self.session.close()

    def __enter__(self) -> ZenohStream:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
