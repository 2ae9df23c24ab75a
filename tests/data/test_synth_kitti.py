"""The KITTI-like profile of the synthetic generator (`terrain-data synth --profile kitti`)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from terrain.data import labels as L
from terrain.data.cli import main
from terrain.data.synth.layout_kitti import CURB_M, random_world_kitti
from terrain.data.synth.lidar import KITTI_ELEVATIONS_DEG, LidarConfig
from terrain.data.synth.raycast import cast_rays, scan_world
from terrain.data.synth.world import Ground, Primitives, Relief, SurfaceMap, World
from terrain.data.synth.writer import SynthConfig, generate_dataset

SMALL_KITTI = SynthConfig(n_frames=1, lidar=replace(LidarConfig.reduced(16, 360), intensity="kitti"), profile="kitti")
X_CUT_M = -40.0  # on the lead-in straight of every layout (main road along +x, centred on y = 0)


@pytest.fixture(scope="module")
def worlds():
    return [random_world_kitti(np.random.default_rng([11, i]), travel_m=8.0) for i in range(6)]


def _cross_section(world: World, x_m: float = X_CUT_M, half_span_m: float = 25.0, step_m: float = 0.05):
    y = np.arange(-half_span_m, half_span_m, step_m)
    xy = np.stack([np.full_like(y, x_m), y], axis=1)
    return y, world.surface.lookup(xy), world.relief.lookup(xy)


def _road_width_m(labels: np.ndarray, y: np.ndarray) -> float:
    """Width of the contiguous road (road, lane marking) around y = 0."""
    road = np.isin(labels, (L.ROAD, L.LANE_MARKING))
    c = int(np.argmin(np.abs(y)))
    assert road[c], "the centre of the main road is not road"
    lo, hi = c, c
    while lo > 0 and road[lo - 1]:
        lo -= 1
    while hi < len(road) - 1 and road[hi + 1]:
        hi += 1
    return float(y[hi] - y[lo] + (y[1] - y[0]))


def test_kitti_profile_is_seeded_and_differs_from_default(tmp_path):
    a, b, d = tmp_path / "a", tmp_path / "b", tmp_path / "d"
    generate_dataset(a, 1, seed=5, config=SMALL_KITTI, progress=False)
    generate_dataset(b, 1, seed=5, config=SMALL_KITTI, progress=False)
    generate_dataset(d, 1, seed=5, config=replace(SMALL_KITTI, profile="default"), progress=False)
    for rel in ("velodyne/000000.bin", "labels/000000.label", "voxels/000000.label", "poses.txt"):
        assert (a / "sequences/00" / rel).read_bytes() == (b / "sequences/00" / rel).read_bytes()
    assert (a / "sequences/00/velodyne/000000.bin").read_bytes() != (
        d / "sequences/00/velodyne/000000.bin"
    ).read_bytes()
    assert json.loads((a / "sequences/00/world.json").read_text())["profile"] == "kitti"
    assert json.loads((a / "synth.json").read_text())["config"]["profile"] == "kitti"


def test_unknown_profile_and_intensity_model_are_refused():
    with pytest.raises(ValueError, match="profile must be one of"):
        SynthConfig(profile="carla")
    with pytest.raises(ValueError, match="intensity model"):
        LidarConfig(intensity="shiny")
    with pytest.raises(ValueError, match="expected n_upper"):
        LidarConfig(elevations_deg=(1.0, 0.0))


def test_roads_are_kitti_street_widths(worlds):
    widths = []
    for w in worlds:
        y, lab, _ = _cross_section(w)
        widths.append(_road_width_m(lab, y))
        assert 2 * w.info["main_half_width_m"] == pytest.approx(widths[-1], abs=0.45)
    assert all(4.6 <= v <= 11.4 for v in widths), widths
    assert np.median(widths) <= 8.4, widths  # most streets are one lane each way


def test_curbs_sidewalks_and_verges_have_their_labels_and_heights(worlds):
    n_sidewalk = n_verge = 0
    for w in worlds:
        y, lab, off = _cross_section(w)
        road = np.isin(lab, (L.ROAD, L.LANE_MARKING, L.PARKING))
        assert off[road].max() <= 0.05  # camber + roughness only
        beside = ~road & (np.abs(y) < 2 * w.info["main_half_width_m"] + 6)
        side = lab == L.SIDEWALK
        if side.any():
            n_sidewalk += 1
            curb = w.info["curb_m"]
            assert CURB_M[0] <= curb <= CURB_M[1]
            assert np.all(np.abs(off[side] - curb) <= 0.03)  # one curb up, a few mm of roughness
        verge = beside & (lab == L.TERRAIN)
        if verge.any():
            n_verge += 1
            assert 0.0 <= off[verge].min() and off[verge].max() <= 0.45  # at and a little above the road
        assert set(np.unique(lab[beside])) <= {L.SIDEWALK, L.TERRAIN, L.PARKING, L.OTHER_GROUND}
    assert n_sidewalk >= 3 and n_verge >= 2


def test_scan_sees_the_curb(worlds):
    """Sidewalk returns lie one curb above the ground planes, road returns on them."""
    lidar = LidarConfig.kitti()
    w = next(w for w in worlds if (_cross_section(w)[1] == L.SIDEWALK).any())
    pose = w.ego_pose(80.0, lidar.mount_height_m)
    scan = scan_world(w, pose, lidar, np.random.default_rng(0))
    p = scan.xyzi[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    near = np.hypot(scan.xyzi[:, 0], scan.xyzi[:, 1]) < 15
    above = p[:, 2] - w.ground.height(p[:, :2])
    for label, want in ((L.SIDEWALK, w.info["curb_m"]), (L.ROAD, 0.02)):
        sel = near & (scan.label == label)
        assert sel.sum() > 200
        assert np.median(above[sel]) == pytest.approx(want, abs=0.02), label


def test_objects_of_the_kitti_streets(worlds):
    n_cars_on_road = n_trees = n_bushes = n_poles = 0
    for w in worlds:
        pr = w.prims
        for i in range(pr.n_boxes):
            if pr.box_label[i] == L.CAR:
                n_cars_on_road += int(w.surface.lookup(np.asarray(pr.box_xy[i])[None])[0] in (L.ROAD, L.LANE_MARKING))
        crowns = [c for c, r, lab in zip(pr.ell_c, pr.ell_r, pr.ell_label, strict=True) if lab == L.VEGETATION]
        n_trees += sum(lab == L.TRUNK for lab in pr.cyl_label)
        n_poles += sum(lab == L.POLE for lab in pr.cyl_label)
        n_bushes += sum(1 for c in crowns if c[2] - w.ground.height(np.asarray(c[:2])[None])[0] < 1.2)
    assert n_cars_on_road >= 3  # parked at the kerb or in a lane, on the road itself
    assert n_trees >= 20 and n_bushes >= 20 and n_poles >= 10


def test_kitti_beam_table():
    lidar = LidarConfig.kitti()
    el = np.degrees(lidar.elevations_rad)
    assert lidar.n_beams == 64 and len(KITTI_ELEVATIONS_DEG) == 64
    assert np.all(np.diff(el) < 0)  # top beam first, strictly down
    assert 2.0 <= el[0] <= 3.0 and -25.0 <= el[-1] <= -23.0
    upper, lower = -np.diff(el[:32]), -np.diff(el[32:])
    assert 0.25 <= upper.mean() <= 0.4 and 0.4 <= lower.mean() <= 0.6  # upper block finer than lower
    assert upper.max() < lower.min() + 0.1


def _flat_road_world() -> World:
    surface = SurfaceMap(np.full((10, 10), L.ROAD, dtype=np.uint16), -200.0, -200.0, 40.0)
    return World(Ground(), surface, Primitives(), np.array([[0.0, 0.0], [1.0, 0.0]]))


def test_range_noise_dropout_and_intensity_are_bounded():
    lidar = LidarConfig.kitti()
    world = _flat_road_world()
    pose = np.eye(4)
    pose[2, 3] = lidar.mount_height_m
    scan = scan_world(world, pose, lidar, np.random.default_rng(3))
    xyz = scan.xyzi[:, :3].astype(np.float64)
    r = np.linalg.norm(xyz, axis=1)
    true_r = lidar.mount_height_m / (-xyz[:, 2] / r)  # the ray's true hit on the flat ground
    err = r - true_r
    assert np.abs(err).max() < 6 * lidar.range_noise_m
    assert err.std() == pytest.approx(lidar.range_noise_m, rel=0.1)
    n_rays = int(np.isfinite(scan.range_image_m).sum())
    kept = len(xyz) / n_rays
    assert 1 - lidar.dropout - lidar.far_dropout <= kept <= 1 - lidar.dropout + 0.01
    rem = scan.xyzi[:, 3]
    assert rem.min() >= 0.0 and rem.max() <= 1.0
    near, far = np.hypot(xyz[:, 0], xyz[:, 1]) < 12, np.hypot(xyz[:, 0], xyz[:, 1]) > 30
    assert 0.2 <= rem[near].mean() <= 0.3 and rem[far].mean() < 0.08  # KITTI road: 0.25 near, 0.03 far
    assert 0.03 <= (rem == 0).mean() <= 0.1


def test_relief_ray_cast_matches_marching_reference():
    """A 0.15 m kerb and a sloped, bumpy verge on tilted planes: the sampled intersection agrees with a fine march."""
    ground = Ground(0.0, (0.02, -0.01), (1.0, 0.0), 20.0, 0.04)
    n = 200
    yy = -20.0 + 0.2 * (np.arange(n) + 0.5)
    off = np.zeros((n, n), dtype=np.float32)
    off[:, yy > 4.0] = 0.15  # kerb at y = 4 m
    off[:, yy > 7.0] = 0.05 + 0.1 * (np.sin(yy[yy > 7.0]) ** 2)  # verge beyond the sidewalk
    relief = Relief(off, -20.0, -20.0, 0.2)
    surface = SurfaceMap(np.full((4, 4), L.ROAD, dtype=np.uint16), -40.0, -40.0, 20.0)
    world = World(ground, surface, Primitives(), np.array([[0.0, 0.0], [1.0, 0.0]]), relief=relief)
    lidar = LidarConfig.reduced(16, 180)
    pose = np.eye(4)
    pose[2, 3] = 1.73
    t, _ = cast_rays(world, pose, lidar)
    dirs = lidar.directions
    checked = 0
    for b, c in np.argwhere(np.isfinite(t) & (t < 25)):
        d = dirs[b, c]
        s = np.arange(0.0, 30.0, 0.002)
        p = pose[:3, 3] + s[:, None] * d
        under = p[:, 2] <= world.ground_height(p[:, :2])
        if not under.any():
            continue
        want = s[np.argmax(under)]
        # The hit is reported within one sample of where the ray first goes under the surface (a kerb face
        # falls between two samples), or later only where the ray went under by less than one sample's descent
        # (a bump narrower than the sample spacing, touched at grazing incidence).
        spacing = relief.max_m / abs(d[2]) / 12  # of the 12 samples between the lifted and the base plane
        skipped = (s >= want) & (s < t[b, c])
        depth = float((world.ground_height(p[skipped, :2]) - p[skipped, 2]).max(initial=0.0))
        assert t[b, c] >= want - spacing, (b, c, t[b, c], want)
        assert t[b, c] <= want + spacing or depth <= abs(d[2]) * spacing + 0.005, (b, c, t[b, c], want, depth)
        checked += 1
    assert checked > 300


def test_cli_profile_kitti(tmp_path, capsys):
    out = tmp_path / "k"
    args = ["synth", "--out", str(out), "--sequences", "1", "--frames", "1", "--reduced-lidar", "--profile", "kitti"]
    assert main(args) == 0
    cfg = json.loads((out / "synth.json").read_text())["config"]
    assert cfg["profile"] == "kitti" and cfg["lidar"]["intensity"] == "kitti"
    with pytest.raises(SystemExit):
        main(["synth", "--out", str(out), "--profile", "carla"])
    assert "invalid choice" in capsys.readouterr().err
