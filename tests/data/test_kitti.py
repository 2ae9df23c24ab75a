import numpy as np
import pytest

from terrain.data import kitti


def test_scan_and_label_files_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    scan = rng.normal(size=(500, 4)).astype(np.float32)
    kitti.write_scan(tmp_path / "s.bin", scan)
    assert (tmp_path / "s.bin").read_bytes()[:4] == scan[0, 0].astype("<f4").tobytes()
    assert np.array_equal(kitti.read_scan(tmp_path / "s.bin"), scan)
    sem = rng.integers(0, 260, 500).astype(np.uint16)
    inst = rng.integers(0, 1000, 500).astype(np.uint16)
    kitti.write_label_file(tmp_path / "s.label", sem, inst)
    raw = kitti.read_label_file(tmp_path / "s.label", 500)
    assert np.array_equal(raw, (inst.astype(np.uint32) << 16) | sem)
    got_sem, got_inst = kitti.split_labels(raw)
    assert np.array_equal(got_sem, sem) and np.array_equal(got_inst, inst)


def test_label_bits_split_low_semantic_high_instance():
    sem, inst = kitti.split_labels(np.array([(7 << 16) | 40, 0xFFFF0048], dtype=np.uint32))
    assert sem.tolist() == [40, 0x48] and inst.tolist() == [7, 0xFFFF]


def test_truncated_files_name_file_and_sizes(tmp_path):
    (tmp_path / "s.bin").write_bytes(b"\x00" * 20)
    with pytest.raises(kitti.DataFormatError, match=r"s.bin is 20 bytes, expected a multiple of 16"):
        kitti.read_scan(tmp_path / "s.bin")
    (tmp_path / "s.label").write_bytes(b"\x00" * 8)
    with pytest.raises(kitti.DataFormatError, match=r"s.label is 8 bytes, expected 12 bytes"):
        kitti.read_label_file(tmp_path / "s.label", 3)
    with pytest.raises(FileNotFoundError, match="nope.bin"):
        kitti.read_scan(tmp_path / "nope.bin")


def test_text_files_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :4] = rng.normal(size=(3, 3, 4))
    kitti.write_poses(tmp_path / "poses.txt", poses)
    assert np.allclose(kitti.read_poses(tmp_path / "poses.txt"), poses)
    calib = {"P0": poses[0], "Tr": poses[1]}
    kitti.write_calib(tmp_path / "calib.txt", calib)
    got = kitti.read_calib(tmp_path / "calib.txt")
    assert set(got) == {"P0", "Tr"} and np.allclose(got["Tr"], poses[1])
    kitti.write_times(tmp_path / "times.txt", np.array([0.0, 0.1036, 0.2]))
    assert np.allclose(kitti.read_times(tmp_path / "times.txt"), [0.0, 0.1036, 0.2])


def test_calib_without_tr_and_bad_pose_rows_are_errors(tmp_path):
    (tmp_path / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\n")
    with pytest.raises(kitti.DataFormatError, match="no 'Tr:' line"):
        kitti.read_calib(tmp_path / "calib.txt")
    (tmp_path / "poses.txt").write_text("1 0 0\n")
    with pytest.raises(kitti.DataFormatError, match="line 1: expected 12 numbers, got 3"):
        kitti.read_poses(tmp_path / "poses.txt")


def test_velodyne_pose_is_inv_tr_p_tr():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    tr = np.eye(4)
    tr[:3, :3], tr[:3, 3] = q, [0.1, -0.2, 0.3]
    p = np.eye(4)
    p[:3, 3] = [1.0, 2.0, 3.0]
    v = kitti.velodyne_poses(p[None], tr)[0]
    x_velo = np.array([1.0, 0.5, -0.2, 1.0])
    # a point in frame f's velodyne -> camera f -> camera 0 -> velodyne 0
    assert np.allclose(v @ x_velo, np.linalg.inv(tr) @ p @ tr @ x_velo)


def test_every_real_frame_loads(real_root):
    ds = kitti.SemanticKittiDataset(real_root)
    assert ds.sequences == [f"{i:02d}" for i in range(8)]
    n = 0
    for name in ds.sequences:
        seq = ds.sequence(name)
        assert seq.frames == list(range(10))
        poses = seq.velodyne_poses()
        assert poses.shape[1:] == (4, 4) and np.allclose(poses[0], np.eye(4), atol=1e-6)
        assert len(seq.times()) >= 10
        for f in seq.frames:
            scan = seq.scan(f)
            labels = seq.labels(f)
            assert 100_000 < scan.shape[0] < 140_000 and labels.shape == (scan.shape[0],)
            assert np.isin(40, labels)  # every mini frame sees some road
            n += 1
        vf = seq.voxels(0)
        assert vf.label is None and vf.bin.any() and vf.invalid.any()
        assert not seq.has_voxel_labels(0) and seq.has_voxels(5) and not seq.has_voxels(1)
    assert n == 80


def test_missing_sequence_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="sequences"):
        kitti.SemanticKittiDataset(tmp_path)
