import numpy as np
import pytest

from terrain.data import voxels as vox


def _reference_pack(occ: np.ndarray) -> bytes:
    """Slow, obviously correct packer: flat C-order index n -> byte n // 8, bit 7 - n % 8."""
    out = bytearray(vox.PACKED_BYTES)
    for n in np.flatnonzero(occ.reshape(-1)):
        out[n // 8] |= 1 << (7 - n % 8)
    return bytes(out)


def test_bit_order_matches_a_hand_made_pattern():
    occ = np.zeros(vox.GRID_SHAPE, dtype=bool)
    occ[0, 0, 0] = True  # flat 0 -> byte 0, MSB
    occ[0, 0, 7] = True  # flat 7 -> byte 0, LSB
    occ[0, 0, 9] = True  # flat 9 -> byte 1, bit 6
    occ[0, 1, 0] = True  # flat 32 -> byte 4, MSB (z is the fastest axis)
    occ[1, 0, 0] = True  # flat 8192 -> byte 1024, MSB
    packed = vox.pack_bits(occ)
    assert packed[0] == 0b1000_0001
    assert packed[1] == 0b0100_0000
    assert packed[4] == 0x80
    assert packed[1024] == 0x80
    assert np.count_nonzero(packed) == 4


def test_pack_matches_reference_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    occ = rng.random(vox.GRID_SHAPE) < 0.001
    assert vox.pack_bits(occ).tobytes() == _reference_pack(occ)
    path = tmp_path / "000000.bin"
    vox.write_voxel_bits(path, occ)
    assert path.stat().st_size == 256 * 256 * 32 // 8
    assert np.array_equal(vox.read_voxel_bits(path), occ)


def test_real_voxel_file_round_trips_byte_for_byte(real_root, tmp_path):
    src = real_root / "sequences" / "00" / "voxels" / "000000.bin"
    occ = vox.read_voxel_bits(src)
    assert 1000 < occ.sum() < occ.size // 4  # a real scan occupies some, not most, voxels
    vox.write_voxel_bits(tmp_path / "x.bin", occ)
    assert (tmp_path / "x.bin").read_bytes() == src.read_bytes()


def test_labels_round_trip_little_endian(tmp_path):
    rng = np.random.default_rng(1)
    lab = rng.integers(0, 260, vox.GRID_SHAPE).astype(np.uint16)
    vox.write_voxel_labels(tmp_path / "a.label", lab)
    raw = (tmp_path / "a.label").read_bytes()
    assert len(raw) == 2 * lab.size and raw[:2] == int(lab[0, 0, 0]).to_bytes(2, "little")
    assert np.array_equal(vox.read_voxel_labels(tmp_path / "a.label"), lab)


def test_truncated_and_missing_files_name_file_and_sizes(tmp_path):
    path = tmp_path / "000000.invalid"
    path.write_bytes(b"\x00" * 1000)
    with pytest.raises(vox.VoxelFormatError, match=r"000000.invalid is 1000 bytes, expected 262144 bytes"):
        vox.read_voxel_bits(path)
    with pytest.raises(FileNotFoundError, match=r"missing.label.*expected 4194304 bytes"):
        vox.read_voxel_labels(tmp_path / "missing.label")


def test_centroids_and_indices_are_inverse():
    ijk = np.array([[0, 0, 0], [255, 255, 31], [10, 128, 5]])
    c = vox.voxel_centroids(ijk)
    assert np.allclose(c[0], [0.1, -25.5, -1.9]) and np.allclose(c[1], [51.1, 25.5, 4.3])
    back, inside = vox.voxel_indices(c)
    assert np.array_equal(back, ijk) and inside.all()
    _, inside = vox.voxel_indices(np.array([[51.2, 0, 0], [0, -25.61, 0], [0, 0, 4.4]]))
    assert not inside.any()
