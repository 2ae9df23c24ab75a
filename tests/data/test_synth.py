import json

import numpy as np
import pytest

from terrain.data import labels as L
from terrain.data.cache import TargetCache, build_cache
from terrain.data.kitti import SemanticKittiDataset, SemanticKittiSequence
from terrain.data.synth.groundtruth import occluded_from, voxel_labels
from terrain.data.synth.layout import KINDS, random_world
from terrain.data.synth.lidar import LidarConfig
from terrain.data.synth.raycast import cast_rays, scan_world
from terrain.data.synth.scenes import wall_hides_side_street
from terrain.data.synth.world import Ground, Primitives, SurfaceMap, World
from terrain.data.synth.writer import SynthConfig, generate_dataset
from terrain.data.voxels import voxel_centroids

SMALL = SynthConfig(n_frames=2, lidar=LidarConfig.reduced(16, 360))


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    generate_dataset(root, 1, seed=7, config=SMALL, progress=False, start=1)
    return root


def test_synthetic_sequences_load_through_the_real_reader(small_dataset):
    ds = SemanticKittiDataset(small_dataset)
    assert ds.sequences == ["01"]
    for name in ds.sequences:
        seq = ds.sequence(name)
        assert seq.frames == [0, 1]
        poses = seq.velodyne_poses()
        assert np.allclose(poses[0], np.eye(4), atol=1e-9)
        step = json.loads((seq.path / "world.json").read_text())["step_m"]
        assert np.linalg.norm(poses[1][:3, 3]) == pytest.approx(step, abs=0.05)  # moved along the road
        for f in seq.frames:
            scan, lab = seq.scan(f), seq.labels(f)
            assert lab.shape == (scan.shape[0],) and np.isin(lab, list(L.LABEL_NAMES)).all()
            vf = seq.voxels(f)
            assert vf.label is not None and np.isin(L.ROAD, vf.label)
            assert not (vf.bin & vf.occluded).any()  # a voxel with a return is not hidden
            assert not (vf.invalid & ~vf.occluded).any()


def test_generation_is_deterministic(small_dataset, tmp_path):
    generate_dataset(tmp_path, 1, seed=7, config=SMALL, progress=False, start=1)
    for rel in ("velodyne/000001.bin", "labels/000001.label", "voxels/000001.label", "poses.txt"):
        assert (tmp_path / "sequences/01" / rel).read_bytes() == (small_dataset / "sequences/01" / rel).read_bytes()


def test_resume_skips_complete_sequences(small_dataset):
    path = small_dataset / "sequences/01/velodyne/000000.bin"
    before = path.stat().st_mtime_ns
    generate_dataset(small_dataset, 1, seed=7, config=SMALL, progress=False, start=1)
    assert path.stat().st_mtime_ns == before


def test_synthetic_cache_uses_voxel_labels(small_dataset, tmp_path):
    m = build_cache(small_dataset, tmp_path, progress=False)
    assert m["complete"] and m["source"] == "synthetic" and m["n_entries"] == 2
    cache = TargetCache(tmp_path)
    s = cache.load(0)
    assert s.meta["g_from"] == "voxel_labels" and len(s.g_xyz) > 1000
    labels = SemanticKittiSequence(small_dataset, "01").voxel_labels(0)
    ijk = np.floor((s.g_xyz - [0.0, -25.6, -2.0]) / 0.2).astype(int)
    assert np.isin(labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]], L.DEFAULT_TRAVERSABLE).all()


@pytest.mark.parametrize("kind", KINDS)
def test_hdl64e_point_counts_in_range(kind):
    """The real sensor config: 64 x 2083 rays give about 100k-130k points on every layout."""
    rng = np.random.default_rng(KINDS.index(kind))
    lidar = LidarConfig()
    world = random_world(rng, travel_m=10.0, kind=kind)
    scan = scan_world(world, world.ego_pose(80.0, lidar.mount_height_m), lidar, rng)
    assert lidar.n_beams == 64 and lidar.n_columns == 2083
    assert 100_000 <= len(scan.xyzi) <= 130_000
    assert np.degrees(lidar.elevations_rad).max() == pytest.approx(2.0)
    assert np.degrees(lidar.elevations_rad).min() == pytest.approx(-24.9)
    r = np.linalg.norm(scan.xyzi[:, :3], axis=1)
    assert r.max() <= lidar.max_range_m + 0.2 and np.isin(L.ROAD, scan.label)


def test_wall_hides_side_street():
    """No scan point behind the wall, yet the voxel labels hold the side street behind it."""
    world = wall_hides_side_street(wall_y_m=7.0, street_x_m=25.0)
    lidar = LidarConfig()
    pose = world.ego_pose(80.0, lidar.mount_height_m)  # at x = 0, y = -2, heading +x
    scan = scan_world(world, pose, lidar, np.random.default_rng(0))
    y_world = scan.xyzi[:, 1] + pose[1, 3]
    behind = (y_world > 7.3) & (scan.xyzi[:, 0] > -10) & (scan.xyzi[:, 0] < 60)
    assert behind.sum() == 0
    assert (scan.label == L.BUILDING).sum() > 2000  # the wall itself is seen
    lab = voxel_labels(world, pose, lidar.mount_height_m)
    road = np.argwhere(lab == L.ROAD)
    c = voxel_centroids(road) + pose[:3, 3].astype(np.float32)
    street = (c[:, 1] > 9.0) & (np.abs(c[:, 0] - 25.0) < 3.0)
    assert street.sum() > 300  # the hidden street is in the ground truth
    occ = occluded_from(scan.range_image_m, lidar)
    assert occ[road[street][:, 0], road[street][:, 1], road[street][:, 2]].all()


def _march(origin, d, inside_fn, t_max=60.0, step=0.002):
    """Slow reference: sample the ray every `step` metres; first t inside any solid (inf if none)."""
    t = np.arange(0.0, t_max, step)
    hit = inside_fn(origin + t[:, None] * d)
    return float(t[np.argmax(hit)]) if hit.any() else np.inf


def test_ray_caster_matches_marching_reference():
    ground = Ground(0.0, (0.02, -0.01), (1.0, 0.0), 20.0, 0.05)
    prims = Primitives()
    prims.add_box((12.0, 3.0), 0.4, (2.0, 1.0), (-1.0, 2.5), L.CAR)
    prims.add_cylinder((8.0, -4.0), 0.5, (-1.0, 5.0), L.POLE)
    prims.add_ellipsoid((15.0, -8.0, 3.0), (2.0, 2.0, 1.5), L.VEGETATION)
    surface = SurfaceMap(np.full((10, 10), L.ROAD, dtype=np.uint16), -100.0, -100.0, 20.0)
    world = World(ground, surface, prims, np.array([[0.0, 0.0], [1.0, 0.0]]))
    lidar = LidarConfig.reduced(8, 90)
    pose = np.eye(4)
    pose[2, 3] = 1.73
    t, lab = cast_rays(world, pose, lidar)

    def inside(p):  # (T, 3) -> (T,) bool
        c, s = np.cos(0.4), np.sin(0.4)
        dx, dy, z = p[:, 0] - 12.0, p[:, 1] - 3.0, p[:, 2]
        in_box = (np.abs(c * dx + s * dy) <= 2.0) & (np.abs(-s * dx + c * dy) <= 1.0) & (z >= -1.0) & (z <= 2.5)
        in_cyl = (np.hypot(p[:, 0] - 8.0, p[:, 1] + 4.0) <= 0.5) & (z >= -1.0) & (z <= 5.0)
        in_ell = (((p - [15.0, -8.0, 3.0]) / [2.0, 2.0, 1.5]) ** 2).sum(axis=1) <= 1.0
        return in_box | in_cyl | in_ell | (z <= ground.height(p[:, :2]))

    dirs = lidar.directions
    rng = np.random.default_rng(0)
    picks = [(b, c) for b in range(lidar.n_beams) for c in range(lidar.n_columns) if t[b, c] < 60]
    hits_objects = [bc for bc in picks if lab[bc] != -1]
    chosen = hits_objects + [picks[i] for i in rng.choice(len(picks), 15, replace=False)]
    assert len(hits_objects) >= 5
    for b, c in chosen:
        want = _march(pose[:3, 3], dirs[b, c], inside)
        assert t[b, c] == pytest.approx(want, abs=0.01), (b, c, lab[b, c])


def test_t_junction_stem_paints_nothing_beyond_the_crossing_road():
    from terrain.data.synth.roads import Road, polyline, rasterize_roads

    stem = Road(polyline((-50.0, 0.0), 0.0, [("line", 50.0)]), 3.0, sidewalk_m=3.0, parking_m=2.3, open_end=True)
    cross = Road(polyline((0.0, -50.0), np.pi / 2, [("line", 100.0)]), 3.0, sidewalk_m=1.0)
    surface, _ = rasterize_roads([stem, cross], (-60.0, 60.0, -60.0, 60.0), 0.2)
    beyond = surface.lookup(np.array([[x, 0.0] for x in (2.9, 3.5, 4.5, 6.0, 9.0)]))  # past the crossing road
    assert beyond.tolist() == [L.ROAD, L.SIDEWALK, L.TERRAIN, L.TERRAIN, L.TERRAIN]
    beside = surface.lookup(np.array([[-10.0, y] for y in (1.0, 4.0, 6.5, 9.0)]))  # across the stem
    assert beside.tolist() == [L.ROAD, L.PARKING, L.SIDEWALK, L.TERRAIN]


def test_balanced_generation_cycles_layouts(tmp_path):
    config = SynthConfig(n_frames=1, lidar=LidarConfig.reduced(8, 128), kinds=("cross", "l_corner"), balanced=True)
    summaries = generate_dataset(tmp_path, 3, seed=1, config=config, progress=False)
    assert [s["layout"] for s in summaries] == ["cross", "l_corner", "cross"]
