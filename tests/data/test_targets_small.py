"""Y = G \\ X and its masks on hand-made point sets small enough to reason about (and for mutation
testing to run in seconds): which G points the d_y buffer removes, which scan points count as X, and
that the masks cover Y's clusters and nothing else. The real-frame checks are in test_targets.py."""

from __future__ import annotations

import numpy as np
import pytest

from terrain.data.bev import mask_ids
from terrain.data.labels import ROAD, SIDEWALK
from terrain.data.masks import MorphologySegmenter
from terrain.data.targets import TargetConfig, build_targets, remove_covered
from terrain.data.voxels import GRID_SHAPE, voxel_centroids

BUILDING = 50
# four G voxels (i, j, k); their centroids are 0.2 i + 0.1, -25.6 + 0.2 j + 0.1, -2.0 + 0.2 k + 0.1
NEAR, BESIDE, FAR, EDGE = (50, 128, 3), (50, 140, 3), (100, 128, 3), (0, 128, 3)


def _g_grid() -> np.ndarray:
    g = np.zeros(GRID_SHAPE, dtype=bool)
    for ijk in (NEAR, BESIDE, FAR, EDGE):
        g[ijk] = True
    return g


def _centroid(ijk: tuple[int, int, int]) -> np.ndarray:
    return voxel_centroids(np.array([ijk]))[0]


def _scan(rows: list[tuple[np.ndarray, int]]) -> tuple[np.ndarray, np.ndarray]:
    xyz = np.array([p for p, _ in rows], dtype=np.float64)  # float64 on purpose: X must come back float32
    return np.column_stack([xyz, np.zeros(len(rows))]), np.array([lab for _, lab in rows], dtype=np.uint16)


def _rows(a: np.ndarray) -> set[tuple[float, ...]]:
    return {tuple(map(float, r)) for r in a}


def test_remove_covered_keeps_a_g_point_at_d_y_or_beyond_and_drops_one_closer() -> None:
    x = np.array([[0.0, 0.0, 0.0]], np.float32)
    g = np.array([[0.5, 0.0, 0.0], [0.0, 0.999, 0.0], [0.0, 0.0, 1.0], [1.5, 0.0, 0.0]], np.float32)
    assert remove_covered(g, x, 1.0).tolist() == [[0.0, 0.0, 1.0], [1.5, 0.0, 0.0]]  # exactly 1 m: not covered
    assert remove_covered(g, x, 0.4).tolist() == g.tolist()  # a smaller buffer removes nothing here
    assert remove_covered(g, x, 1.6).tolist() == []
    assert remove_covered(g, np.zeros((0, 3), np.float32), 1.0).tolist() == g.tolist()  # no X: all of G
    assert remove_covered(g[:1], x, 1.0).tolist() == []  # a lone G point is tested like any other
    assert remove_covered(g[:0], x, 1.0).shape == (0, 3)  # no G: no Y


def test_y_is_g_without_the_points_within_d_y_of_a_traversable_scan_point_inside_the_volume() -> None:
    near, far, edge = _centroid(NEAR), _centroid(FAR), _centroid(EDGE)
    scan, labels = _scan(
        [
            (near + [0, 0.5, 0], ROAD),  # 0.5 m from NEAR (covers it), 1.9 m from BESIDE (does not)
            (far + [0, 0.3, 0], BUILDING),  # not traversable: not X, so FAR stays in Y
            (edge + [-0.4, 0, 0], ROAD),  # x = -0.3 m: road, but outside the volume, so not X
            (near + [0, 0, 0.6], SIDEWALK),  # not traversable by default
        ]
    )
    t = build_targets(scan, labels, _g_grid())
    assert t.x_xyz.dtype == np.float32 and t.x_xyz.tolist() == [(near + [0, 0.5, 0]).astype(np.float32).tolist()]
    assert _rows(t.g_xyz) == _rows(voxel_centroids(np.array([NEAR, BESIDE, FAR, EDGE])))
    assert t.y_xyz.dtype == np.float32 and _rows(t.y_xyz) == _rows(voxel_centroids(np.array([BESIDE, FAR, EDGE])))
    # the buffer is the config's: 2 m also covers BESIDE
    wide = build_targets(scan, labels, _g_grid(), TargetConfig(d_y_m=2.0))
    assert _rows(wide.y_xyz) == _rows(voxel_centroids(np.array([FAR, EDGE])))
    # and so are the traversable classes: with sidewalk as the only one, the sidewalk point is X instead
    side = build_targets(scan, labels, _g_grid(), TargetConfig(traversable=(SIDEWALK,)))
    assert side.x_xyz.tolist() == [(near + [0, 0, 0.6]).astype(np.float32).tolist()]
    assert _rows(side.y_xyz) == _rows(voxel_centroids(np.array([BESIDE, FAR, EDGE])))


def test_masks_give_each_separate_y_cluster_its_own_id_and_leave_the_rest_unmasked() -> None:
    scan, labels = _scan([(_centroid(NEAR) + [0, 0.5, 0], ROAD)])
    t = build_targets(scan, labels, _g_grid())
    assert t.mask_bev.shape == (256, 256) and t.mask_bev.dtype == np.int32
    ids = mask_ids(t.y_xyz, t.mask_bev)
    assert (ids > 0).all() and len(set(ids.tolist())) == 3  # BESIDE, FAR and EDGE: 12+ pixels apart
    assert set(np.unique(t.mask_bev).tolist()) == {0, *ids.tolist()}
    assert t.mask_bev[NEAR[:2]] == 0  # covered by the scan: no target, no mask
    assert np.count_nonzero(t.mask_bev) == 3  # the closing does not grow single pixels
    g_bev = np.zeros((256, 256), bool)
    for i, j, _ in (NEAR, BESIDE, FAR, EDGE):
        g_bev[i, j] = True
    assert t.g_bev.dtype == bool and np.array_equal(t.g_bev, g_bev)


def test_a_given_segmenter_gets_the_bev_image_of_y_and_its_clusters_become_the_masks() -> None:
    seen: list[np.ndarray] = []

    class Recorder:
        name = "recorder"

        def segment(self, occupancy_bev: np.ndarray) -> np.ndarray:
            seen.append(occupancy_bev.copy())
            return np.where(occupancy_bev, 7, 0).astype(np.int64)

    scan, labels = _scan([(_centroid(NEAR) + [0, 0.5, 0], ROAD)])
    t = build_targets(scan, labels, _g_grid(), segmenter=Recorder())
    (image,) = seen
    assert sorted(zip(*np.nonzero(image), strict=True)) == [(0, 128), (50, 140), (100, 128)]
    assert t.mask_bev.dtype == np.int32 and set(np.unique(t.mask_bev).tolist()) == {0, 7}


def test_the_config_builds_its_segmenter_and_saves_its_classes_as_a_list() -> None:
    cfg = TargetConfig(d_y_m=1.5, traversable=(ROAD, SIDEWALK), segmenter_options={"closing_radius_px": 5})
    seg = cfg.make_segmenter()
    assert isinstance(seg, MorphologySegmenter) and seg.closing_radius_px == 5
    d = cfg.to_dict()
    assert d["traversable"] == [ROAD, SIDEWALK] and d["d_y_m"] == 1.5 and d["segmenter"] == "morphology"
    assert d["segmenter_options"] == {"closing_radius_px": 5} and d["max_later_frames"] == 50
    with pytest.raises(FileNotFoundError, match="SAM checkpoint /nonexistent/sam.pth does not exist"):
        TargetConfig(segmenter="sam", segmenter_options={"checkpoint": "/nonexistent/sam.pth"}).make_segmenter()
    with pytest.raises(ValueError, match="unknown segmenter 'watershed'"):
        TargetConfig(segmenter="watershed", segmenter_options={}).make_segmenter()
    default = TargetConfig()
    assert (default.d_y_m, default.segmenter, default.segmenter_options) == (
        1.0,
        "morphology",
        {"closing_radius_px": 3},
    )


def test_build_targets_names_a_wrong_grid_shape_or_label_count() -> None:
    with pytest.raises(ValueError, match=r"^g_grid must have shape \(256, 256, 32\), got \(2, 2, 2\)$"):
        build_targets(np.zeros((3, 4), np.float32), np.zeros(3, np.uint16), np.zeros((2, 2, 2), bool))
    with pytest.raises(ValueError, match="^2 labels for 3 points$"):
        build_targets(np.zeros((3, 4), np.float32), np.zeros(2, np.uint16), np.zeros(GRID_SHAPE, bool))
