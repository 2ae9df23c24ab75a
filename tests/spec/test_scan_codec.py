import numpy as np
import pytest

from terrain_spec import ScanFormatError, decode_scan, encode_scan


def test_round_trip_xyzi_and_xyz():
    rng = np.random.default_rng(0)
    for n_fields in (3, 4):
        pts = rng.normal(size=(1000, n_fields)).astype(np.float32)
        assert np.array_equal(decode_scan(encode_scan(pts), n_fields), pts)


def test_little_endian_on_the_wire():
    buf = encode_scan(np.array([[1.0, 2.0, 3.0, 4.0]], dtype=np.float32))
    assert buf[:4] == np.float32(1.0).astype("<f4").tobytes() == b"\x00\x00\x80\x3f"


def test_length_not_multiple_of_point_size_names_sizes():
    with pytest.raises(ScanFormatError, match=r"17 bytes.*point size 16"):
        decode_scan(b"\x00" * 17)
