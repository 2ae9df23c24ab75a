import numpy as np
import pytest
from scipy.spatial import cKDTree

from terrain.data import ground_truth
from terrain.data.bev import in_mask
from terrain.data.cache import iter_samples
from terrain.data.kitti import SemanticKittiSequence
from terrain.data.targets import TargetConfig, build_targets, remove_covered
from terrain.data.voxels import GRID_SHAPE, occupancy_from_points


def _reference_remove(g, x, d):
    """Brute force: keep g points whose distance to every x point is >= d."""
    dist = np.sqrt(((g[:, None, :] - x[None, :, :]) ** 2).sum(-1)).min(axis=1)
    return g[dist >= d]


@pytest.mark.parametrize("n_g,n_x", [(0, 10), (50, 0), (300, 200), (1000, 50)])
def test_remove_covered_matches_brute_force(n_g, n_x):
    rng = np.random.default_rng(n_g + n_x)
    g = rng.uniform(0, 10, (n_g, 3)).astype(np.float32)
    x = rng.uniform(0, 10, (n_x, 3)).astype(np.float32)
    got = remove_covered(g, x, 1.0)
    want = _reference_remove(g, x, 1.0) if n_x else g
    assert np.array_equal(got, want)


def test_majority_vote_voxelization():
    p = np.array([[1.01, 0.01, 0.01]] * 3 + [[2.01, 0.01, 0.01]] * 2 + [[3.01, 0.01, 0.01]])
    lab = np.array([40, 40, 48, 48, 48, 0], dtype=np.uint16)
    grid = ground_truth.from_points([p], [lab])
    assert grid.sum() == 1 and grid[5, 128, 10]  # road wins 2:1; sidewalk voxel and unlabelled point do not count


def test_aggregated_g_contains_this_frames_road(real_root):
    seq = SemanticKittiSequence(real_root, "00")
    scan, lab = seq.scan(0), seq.labels(0)
    g = ground_truth.aggregate_from_sequence(seq, 0)
    road = scan[np.isin(lab, (40, 44, 60)), :3]
    own = occupancy_from_points(road)
    assert g.shape == GRID_SHAPE
    assert (g & own).sum() > 0.8 * own.sum()  # most voxels the frame sees as road stay road
    assert g.sum() > own.sum()  # later frames add road this frame does not see


def test_targets_on_every_real_frame(real_root):
    n_y_total, n = 0, 0
    for sample in iter_samples(real_root, TargetConfig()):
        m = sample.meta
        n += 1
        assert m["source"] == "real" and m["g_from"] == "aggregated_points"
        assert len(sample.x_xyz) > 1000 and len(sample.g_xyz) > 500, m
        if len(sample.y_xyz):
            d, _ = cKDTree(sample.x_xyz).query(sample.y_xyz)
            assert d.min() >= m["d_y_m"]  # Y keeps no point within d_y of X
            assert in_mask(sample.y_xyz, sample.mask_bev).all()  # every Y point lies inside some mask
        assert sample.g_bev.sum() > 0 and sample.mask_bev.shape == (256, 256)
        n_y_total += len(sample.y_xyz)
    assert n == 80 and n_y_total > 10_000


def test_build_targets_checks_shapes():
    with pytest.raises(ValueError, match=r"g_grid must have shape \(256, 256, 32\)"):
        build_targets(np.zeros((3, 4), np.float32), np.zeros(3, np.uint16), np.zeros((2, 2, 2), bool))
    with pytest.raises(ValueError, match="2 labels for 3 points"):
        build_targets(np.zeros((3, 4), np.float32), np.zeros(2, np.uint16), np.zeros(GRID_SHAPE, bool))


def test_real_poses_align_static_structure_across_frames(real_root):
    """Frame 9's buildings/fences/trunks/poles, moved into frame 0 with the poses, land on frame 0's:
    the check that the aggregation of later frames into G uses inv(Tr) P Tr the right way round."""
    for name in [f"{i:02d}" for i in range(8)]:
        seq = SemanticKittiSequence(real_root, name)

        def static(f, seq=seq):
            scan, lab = seq.scan(f), seq.labels(f)
            p = scan[np.isin(lab, (50, 51, 71, 80)), :3]
            return p[np.linalg.norm(p[:, :2], axis=1) < 30]

        moved = ground_truth.transform_points(static(9), np.linalg.inv(seq.pose(0)) @ seq.pose(9))
        d, _ = cKDTree(static(0)).query(moved)
        assert np.median(d) < 0.15, (name, float(np.median(d)))
