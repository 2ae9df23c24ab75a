"""`sensor_msgs/msg/PointCloud2` CDR <-> float32 point rows, with `rosbags` doing the CDR.

Decoding accepts what lidar drivers publish: CDR in either byte order (the encapsulation header says
which), point data in either byte order (`is_bigendian`, independent of the CDR's), any field layout
with float32 `x`, `y`, `z` (an `intensity` of any numeric type is kept when present), padding inside
`point_step` and at the end of each row (`row_step`), organised clouds (`height` > 1) and `is_dense`
false (NaN points: the pipeline drops non-finite rows and counts them).

Encoding writes the answers as rmw_zenoh's own publishers would: little-endian CDR, one row
(`height` 1), float32 fields packed in 16-byte points, the input's header (stamp and frame_id).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from rosbags.typesys import Stores, get_typestore

from service.ros2.keys import POINTCLOUD2

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_PointCloud2: Any = TYPESTORE.types[POINTCLOUD2]
_PointField: Any = TYPESTORE.types["sensor_msgs/msg/PointField"]
_FLOAT32 = 7
_NUMPY_TYPE = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}  # PointField datatypes
_TYPE_NAME = {1: "INT8", 2: "UINT8", 3: "INT16", 4: "UINT16", 5: "INT32", 6: "UINT32", 7: "FLOAT32", 8: "FLOAT64"}
BadReason = Literal["bad_cdr", "missing_field", "bad_layout"]


class PointCloudError(ValueError):
    """A message that is not a usable PointCloud2; `reason` is its metric label."""

    def __init__(self, reason: BadReason, detail: str) -> None:
        super().__init__(detail)
        self.reason: BadReason = reason
        self.detail = detail


@dataclass(frozen=True)
class Cloud:
    header: Any  # std_msgs/msg/Header as rosbags made it: the answers carry it back unchanged
    points: np.ndarray  # (N, 4) float32 x, y, z, intensity, or (N, 3) x, y, z when there is no intensity

    @property
    def fields(self) -> str:
        """The pipeline's row layout name (service/contract.py)."""
        return "xyzi" if self.points.shape[1] == 4 else "xyz"


def decode(raw: bytes | memoryview) -> Cloud:
    """PointCloud2 CDR -> header and points; raises PointCloudError naming what is wrong."""
    try:
        msg: Any = TYPESTORE.deserialize_cdr(raw, POINTCLOUD2)
    except Exception as exc:  # noqa: BLE001 - rosbags raises SerdeError, struct/numpy errors on truncation
        raise PointCloudError("bad_cdr", f"not a CDR-encoded {POINTCLOUD2} ({len(raw)} bytes): {exc}") from exc
    return Cloud(msg.header, points_of(msg))


def points_of(msg: Any) -> np.ndarray:
    """The (N, 4|3) float32 rows of a PointCloud2 message object."""
    by_name = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in by_name]
    if missing:
        raise PointCloudError(
            "missing_field", f"PointCloud2 needs float32 fields x, y, z; it has no {missing} (fields: {list(by_name)})"
        )
    for name in ("x", "y", "z"):
        f = by_name[name]
        if f.datatype != _FLOAT32 or f.count != 1:
            raise PointCloudError(
                "missing_field",
                f"field {name!r} must be FLOAT32 (7) with count 1, got {_TYPE_NAME.get(f.datatype, f.datatype)} "
                f"count {f.count}",
            )
    names = ["x", "y", "z"]
    inten = by_name.get("intensity")
    if inten is not None and inten.datatype in _NUMPY_TYPE and inten.count == 1:
        names.append("intensity")
    order = ">" if msg.is_bigendian else "<"
    formats = [order + _NUMPY_TYPE[by_name[n].datatype] for n in names]
    offsets = [int(by_name[n].offset) for n in names]
    end = max(o + np.dtype(f).itemsize for o, f in zip(offsets, formats, strict=True))
    point_step, row_step, width, height = int(msg.point_step), int(msg.row_step), int(msg.width), int(msg.height)
    if point_step < end:
        raise PointCloudError(
            "bad_layout",
            f"point_step {point_step} is smaller than the fields it must hold ({'/'.join(names)} end at byte {end})",
        )
    if height > 1 and row_step < width * point_step:
        raise PointCloudError(
            "bad_layout", f"row_step {row_step} is smaller than width {width} x point_step {point_step}"
        )
    data = msg.data
    need = (height - 1) * row_step + width * point_step if width and height else 0
    if len(data) < need:
        raise PointCloudError(
            "bad_layout",
            f"data holds {len(data)} bytes; {height} row(s) of {width} points of {point_step} bytes "
            f"with row_step {row_step} need {need}",
        )
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    if need == 0:
        return np.empty((0, len(names)), dtype=np.float32)
    grid = np.ndarray((height, width), dtype=dtype, buffer=data, strides=(row_step if height > 1 else 0, point_step))
    out = np.empty((height * width, len(names)), dtype=np.float32)  # (N, 3|4)
    for i, name in enumerate(names):
        out[:, i] = grid[name].reshape(-1)
    return out


def encode(header: Any, rows: np.ndarray, fields: tuple[str, ...]) -> bytes:
    """(K, F) float32 rows named `fields` -> PointCloud2 CDR (little endian), with `header` unchanged."""
    if rows.ndim != 2 or rows.shape[1] != len(fields):
        raise ValueError(f"rows must be (K, {len(fields)}) for fields {fields}, got {rows.shape}")
    packed = np.ascontiguousarray(rows, dtype="<f4")
    point_step = 4 * len(fields)
    msg = _PointCloud2(
        header=header,
        height=1,
        width=packed.shape[0],
        fields=[_PointField(name=n, offset=4 * i, datatype=_FLOAT32, count=1) for i, n in enumerate(fields)],
        is_bigendian=False,
        point_step=point_step,
        row_step=point_step * packed.shape[0],
        data=packed.view(np.uint8).reshape(-1),
        is_dense=bool(np.isfinite(packed).all()),
    )
    return bytes(TYPESTORE.serialize_cdr(msg, POINTCLOUD2, little_endian=True))
