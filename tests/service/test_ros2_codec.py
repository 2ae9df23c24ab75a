"""PointCloud2 CDR <-> points (service/ros2/codec.py) on a real KITTI scan, with messages made by rosbags.

The messages are built field by field with rosbags' own types and serializer, in the layouts lidar
drivers publish: either CDR byte order, either point-data byte order, padding inside `point_step`,
padding at the end of rows (`row_step`), organised clouds, with and without intensity.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from service.ros2 import codec
from service.ros2.keys import POINTCLOUD2

TS = codec.TYPESTORE
PointCloud2: Any = TS.types[POINTCLOUD2]
PointField: Any = TS.types["sensor_msgs/msg/PointField"]
Header: Any = TS.types["std_msgs/msg/Header"]
Time: Any = TS.types["builtin_interfaces/msg/Time"]
HEADER = Header(stamp=Time(sec=1_700_000_123, nanosec=456_789), frame_id="velodyne")


def make_cloud(
    points: np.ndarray,
    *,
    intensity: bool,
    data_big_endian: bool,
    point_step: int,
    row_pad: int = 0,
    height: int = 1,
    extra_ring: bool = False,
) -> Any:
    """A PointCloud2 of `points` (N, 4): x, y, z at 0/4/8, intensity when asked (at 12 in a packed 16-byte point,
    else at 16, after a 4-byte gap as PCL's PointXYZI has), an optional uint16 `ring` field after it,
    `point_step` bytes per point, `row_pad` bytes after each row."""
    order = ">" if data_big_endian else "<"
    names, formats, offsets = ["x", "y", "z"], [f"{order}f4"] * 3, [0, 4, 8]
    intensity_at = 12 if point_step == 16 else 16
    if intensity:
        names.append("intensity"), formats.append(f"{order}f4"), offsets.append(intensity_at)
    if extra_ring:
        names.append("ring"), formats.append(f"{order}u2"), offsets.append(intensity_at + 4)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    n = points.shape[0]
    width = n // height
    rec = np.zeros(n, dtype=dtype)
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    if intensity:
        rec["intensity"] = points[:, 3]
    if extra_ring:
        rec["ring"] = np.arange(n) % 64
    row_step = width * point_step + row_pad
    data = np.zeros(height * row_step, dtype=np.uint8)
    raw_rows = rec.view(np.uint8).reshape(height, width * point_step)
    data.reshape(height, row_step)[:, : width * point_step] = raw_rows
    datatypes = {"x": 7, "y": 7, "z": 7, "intensity": 7, "ring": 4}
    fields = [
        PointField(name=nm, offset=o, datatype=datatypes[nm], count=1) for nm, o in zip(names, offsets, strict=True)
    ]
    return PointCloud2(
        header=HEADER,
        height=height,
        width=width,
        fields=fields,
        is_bigendian=data_big_endian,
        point_step=point_step,
        row_step=row_step,
        data=data,
        is_dense=False,
    )


def cdr(msg: Any, little_endian: bool = True) -> bytes:
    return bytes(TS.serialize_cdr(msg, POINTCLOUD2, little_endian=little_endian))


@pytest.mark.parametrize("cdr_little", [True, False], ids=["cdr_le", "cdr_be"])
@pytest.mark.parametrize("data_big", [False, True], ids=["data_le", "data_be"])
@pytest.mark.parametrize("intensity", [True, False], ids=["xyzi", "xyz"])
@pytest.mark.parametrize("point_step", [16, 32], ids=["packed", "padded"])
def test_kitti_scan_round_trips_through_rosbags_cdr(
    real_scan: np.ndarray, cdr_little: bool, data_big: bool, intensity: bool, point_step: int
) -> None:
    msg = make_cloud(real_scan, intensity=intensity, data_big_endian=data_big, point_step=point_step)
    raw = cdr(msg, cdr_little)
    assert raw[:2] == (b"\x00\x01" if cdr_little else b"\x00\x00")  # the encapsulation rosbags wrote
    cloud = codec.decode(raw)
    expected = real_scan if intensity else real_scan[:, :3]
    np.testing.assert_array_equal(cloud.points, expected)
    assert cloud.points.dtype == np.float32
    assert cloud.fields == ("xyzi" if intensity else "xyz")
    assert (cloud.header.stamp.sec, cloud.header.stamp.nanosec, cloud.header.frame_id) == (
        1_700_000_123,
        456_789,
        "velodyne",
    )


def test_organised_cloud_with_row_padding_and_extra_fields(real_scan: np.ndarray) -> None:
    points = real_scan[: 64 * 1024]
    msg = make_cloud(
        points, intensity=True, data_big_endian=False, point_step=24, row_pad=8, height=64, extra_ring=True
    )
    cloud = codec.decode(cdr(msg))
    np.testing.assert_array_equal(cloud.points, points)


def test_nan_points_of_a_non_dense_cloud_pass_through(real_scan: np.ndarray) -> None:
    points = real_scan[:1000].copy()
    points[::7, :3] = np.nan
    cloud = codec.decode(cdr(make_cloud(points, intensity=True, data_big_endian=False, point_step=20)))
    np.testing.assert_array_equal(np.isnan(cloud.points), np.isnan(points))


@pytest.mark.parametrize("fields", [("x", "y", "z", "confidence"), ("x", "y", "z", "predicted")])
def test_encoded_answers_deserialize_with_rosbags(real_scan: np.ndarray, fields: tuple[str, ...]) -> None:
    rows = real_scan[:5000]
    raw = codec.encode(HEADER, rows, fields)
    msg: Any = TS.deserialize_cdr(raw, POINTCLOUD2)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        (n, 4 * i, 7, 1) for i, n in enumerate(fields)
    ]
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 5000, 16, 16 * 5000)
    assert not msg.is_bigendian and msg.is_dense
    assert msg.header == HEADER
    np.testing.assert_array_equal(np.frombuffer(msg.data.tobytes(), "<f4").reshape(-1, 4), rows)


def _bad(reason: str, raw: bytes) -> codec.PointCloudError:
    with pytest.raises(codec.PointCloudError) as info:
        codec.decode(raw)
    assert info.value.reason == reason, info.value
    return info.value


def test_truncated_cdr_is_bad_cdr(real_scan: np.ndarray) -> None:
    raw = cdr(make_cloud(real_scan[:100], intensity=True, data_big_endian=False, point_step=20))
    for cut in (0, 3, 40, len(raw) // 2, len(raw) - 1):
        _bad("bad_cdr", raw[:cut])
    _bad("bad_cdr", b"\x07\x07" + raw[2:])  # an encapsulation that is neither CDR_LE nor CDR_BE


def test_missing_or_mistyped_xyz_is_missing_field(real_scan: np.ndarray) -> None:
    msg = make_cloud(real_scan[:100], intensity=True, data_big_endian=False, point_step=20)
    no_z = PointCloud2(**{**msg.__dict__, "fields": [f for f in msg.fields if f.name != "z"]})
    assert "'z'" in _bad("missing_field", cdr(no_z)).detail
    f64 = [
        PointField(name=f.name, offset=f.offset, datatype=8 if f.name == "x" else f.datatype, count=1)
        for f in msg.fields
    ]
    assert "FLOAT64" in _bad("missing_field", cdr(PointCloud2(**{**msg.__dict__, "fields": f64}))).detail


def test_point_step_smaller_than_the_fields_is_bad_layout(real_scan: np.ndarray) -> None:
    msg = make_cloud(real_scan[:100], intensity=True, data_big_endian=False, point_step=20)
    short = PointCloud2(**{**msg.__dict__, "point_step": 12, "row_step": 1200})
    assert "point_step 12" in _bad("bad_layout", cdr(short)).detail
    too_few = PointCloud2(**{**msg.__dict__, "width": 101})  # data holds 100 points
    assert "need" in _bad("bad_layout", cdr(too_few)).detail
    rows = make_cloud(real_scan[:128], intensity=False, data_big_endian=False, point_step=16, height=2)
    narrow = PointCloud2(**{**rows.__dict__, "row_step": 16 * 64 - 4})
    assert "row_step" in _bad("bad_layout", cdr(narrow)).detail
