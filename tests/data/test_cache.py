import json

import numpy as np
import pytest

from terrain.data.cache import CacheFormatError, TargetCache, TargetSample, build_cache, load_sample, save_sample


def _sample(rng, n=100):
    return TargetSample(
        scan_xyzi=rng.normal(size=(n, 4)).astype(np.float32),
        scan_label=rng.integers(0, 260, n).astype(np.uint16),
        x_xyz=rng.normal(size=(20, 3)).astype(np.float32),
        g_xyz=rng.normal(size=(30, 3)).astype(np.float32),
        y_xyz=np.zeros((0, 3), np.float32),
        mask_bev=rng.integers(0, 4, (256, 256)).astype(np.int32),
        g_bev=rng.random((256, 256)) < 0.1,
        meta={"sequence": "00", "frame": 3, "source": "real", "d_y_m": 1.0},
    )


def test_sample_round_trips_with_contract_dtypes(tmp_path):
    s = _sample(np.random.default_rng(0))
    save_sample(tmp_path / "00" / "000003.npz", s)
    got = load_sample(tmp_path / "00" / "000003.npz")
    for key in ("scan_xyzi", "scan_label", "x_xyz", "g_xyz", "y_xyz", "mask_bev", "g_bev"):
        assert np.array_equal(getattr(got, key), getattr(s, key)) and getattr(got, key).dtype == getattr(s, key).dtype
    assert got.meta == s.meta
    with np.load(tmp_path / "00" / "000003.npz", allow_pickle=False) as z:  # plain numpy can read it, no pickle
        assert json.loads(str(z["meta_json"]))["frame"] == 3
    assert not list(tmp_path.rglob("*.tmp"))


def test_missing_key_and_wrong_manifest_are_errors(tmp_path):
    np.savez_compressed(tmp_path / "bad.npz", scan_xyzi=np.zeros((1, 4), np.float32))
    with pytest.raises(CacheFormatError, match="lacks keys"):
        load_sample(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError, match="terrain-data targets"):
        TargetCache(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"kind": "something-else"}))
    with pytest.raises(CacheFormatError, match="not a target cache"):
        TargetCache(tmp_path)


def test_build_cache_writes_manifest_and_resumes(real_root, tmp_path):
    m = build_cache(real_root, tmp_path, sequences=["03"], progress=False)
    assert m["complete"] and m["n_entries"] == 10 and m["params"]["d_y_m"] == 1.0
    assert m["params"]["traversable"] == [40, 44, 60] and m["dataset_root"] == str(real_root.resolve())
    cache = TargetCache(tmp_path)
    assert len(cache) == 10 and cache.entries[4]["frame"] == 4 and cache.entries[4]["sequence"] == "03"
    s = cache.load(-1)
    assert s.scan_xyzi.shape[1] == 4 and s.mask_bev.shape == (256, 256) and s.meta["frame"] == 9
    with pytest.raises(IndexError, match="out of range for 10 entries"):
        cache.load(10)
    stamp = (tmp_path / "03" / "000000.npz").stat().st_mtime_ns
    (tmp_path / "03" / "000009.npz").unlink()
    m2 = build_cache(real_root, tmp_path, sequences=["03"], progress=False)
    assert (tmp_path / "03" / "000000.npz").stat().st_mtime_ns == stamp  # existing samples are kept
    assert m2["n_entries"] == 10 and (tmp_path / "03" / "000009.npz").is_file()
    assert [e["n_y"] for e in m2["entries"]] == [e["n_y"] for e in m["entries"]]
    before = (tmp_path / "manifest.json").read_bytes()
    build_cache(real_root, tmp_path, sequences=["03"], progress=False)  # nothing to do: manifest untouched
    assert (tmp_path / "manifest.json").read_bytes() == before


def test_real_observed_columns_come_from_the_frames_that_built_g(real_root, tmp_path):
    from terrain.data import ground_truth
    from terrain.data.cache import make_sample
    from terrain.data.kitti import SemanticKittiDataset
    from terrain.data.targets import TargetConfig

    seq = SemanticKittiDataset(real_root).sequence("03")
    config = TargetConfig(max_later_frames=3)
    assert seq.has_voxels(0)  # frame 0 has an .invalid file, whose whole-sequence view must not count
    s = make_sample(seq, 0, config, config.make_segmenter(), "real")
    pts, _ = ground_truth.frames_points(seq, 0, 3)
    np.testing.assert_array_equal(s.observed_bev, ground_truth.observed_columns(pts))
    assert s.g_bev[s.observed_bev].any() and not s.g_bev[~s.observed_bev].any()  # all of G was observed
    # the sample round-trips with its optional array; a sample without one loads it as None
    save_sample(tmp_path / "a.npz", s)
    np.testing.assert_array_equal(load_sample(tmp_path / "a.npz").observed_bev, s.observed_bev)
    s.observed_bev = None
    save_sample(tmp_path / "b.npz", s)
    assert load_sample(tmp_path / "b.npz").observed_bev is None
