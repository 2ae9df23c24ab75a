"""The complete traversable surface G of a frame, as a (256, 256, 32) bool voxel grid.

Two sources, one result:
- voxel `.label` files (full SemanticKITTI, synthetic): G = voxels whose label is traversable;
- no `.label` (the mini data): aggregate the traversable-labelled points of the frame and of the later
  frames of its sequence, transformed into the frame with the poses, and voxelize them on the same grid.
  A voxel is traversable when traversable points are the majority of the labelled points in it, so
  the odd mislabelled point on a kerb does not paint the sidewalk as road.
"""

from __future__ import annotations

import numpy as np

from terrain.data.kitti import SemanticKittiSequence
from terrain.data.labels import DEFAULT_TRAVERSABLE, UNLABELED, is_traversable
from terrain.data.voxels import GRID_MIN_M, GRID_SHAPE, N_VOXELS, VOXEL_SIZE_M, voxel_centroids


def from_voxel_labels(voxel_labels: np.ndarray, traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE) -> np.ndarray:
    """(256, 256, 32) uint16 voxel labels -> (256, 256, 32) bool traversable grid."""
    if voxel_labels.shape != GRID_SHAPE:
        raise ValueError(f"expected voxel labels of shape {GRID_SHAPE}, got {voxel_labels.shape}")
    return is_traversable(voxel_labels, traversable)


def transform_points(points_xyz: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to (N, 3) points."""
    # elementwise instead of a BLAS matmul: (N, 3) @ (3, 3) through BLAS is slow and thread-hungry
    x, y, z = (np.asarray(points_xyz[:, k], dtype=np.float32) for k in range(3))
    r, t = transform[:3, :3].astype(np.float32), transform[:3, 3].astype(np.float32)
    return np.stack([r[k, 0] * x + r[k, 1] * y + r[k, 2] * z + t[k] for k in range(3)], axis=1)


def from_points(
    points_xyz: list[np.ndarray], labels: list[np.ndarray], traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE
) -> np.ndarray:
    """Voxelize labelled points (already in the target frame) by majority: traversable vs other labels."""
    flats, travs = [], []
    lo = np.asarray(GRID_MIN_M, dtype=np.float32)
    for pts, lab in zip(points_xyz, labels, strict=True):
        ijk = np.floor((np.asarray(pts[:, :3], dtype=np.float32) - lo) / np.float32(VOXEL_SIZE_M)).astype(np.int32)
        keep = (lab != UNLABELED) & np.all((ijk >= 0) & (ijk < np.asarray(GRID_SHAPE, dtype=np.int32)), axis=1)
        ijk = ijk[keep]
        flats.append((ijk[:, 0] * GRID_SHAPE[1] + ijk[:, 1]) * GRID_SHAPE[2] + ijk[:, 2])
        travs.append(is_traversable(lab[keep], traversable))
    flat = np.concatenate(flats) if flats else np.zeros(0, dtype=np.int32)
    is_t = np.concatenate(travs) if travs else np.zeros(0, dtype=bool)
    trav = np.bincount(flat[is_t], minlength=N_VOXELS)
    other = np.bincount(flat[~is_t], minlength=N_VOXELS)
    return ((trav > 0) & (trav >= other)).reshape(GRID_SHAPE)


def frames_points(
    seq: SemanticKittiSequence,
    frame: int,
    max_later_frames: int | None = None,
    _scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
    post_transform: np.ndarray | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The labelled returns of `frame` and its later frames, each moved into `frame`'s sensor frame
    (then by the (4, 4) `post_transform`, e.g. an augmentation's rotation): (points (n, 3), labels (n,))."""
    later = [f for f in seq.frames if f >= frame]
    if max_later_frames is not None:
        later = later[: max_later_frames + 1]
    frame_from_world = np.linalg.inv(seq.pose(frame))
    if post_transform is not None:
        frame_from_world = post_transform @ frame_from_world
    pts_list, lab_list = [], []
    for f in later:
        if _scan_cache is not None and f in _scan_cache:
            scan, lab = _scan_cache[f]
        else:
            scan = seq.scan(f)
            lab = seq.labels(f, scan.shape[0])
            if _scan_cache is not None:
                _scan_cache[f] = (scan, lab)
        keep = lab != UNLABELED
        pts_list.append(transform_points(scan[keep], frame_from_world @ seq.pose(f)))
        lab_list.append(lab[keep])
    return pts_list, lab_list


def aggregate_from_sequence(
    seq: SemanticKittiSequence,
    frame: int,
    traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE,
    max_later_frames: int | None = None,
    _scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> np.ndarray:
    """G for `frame` from its own and later frames' labelled points (no voxel labels needed)."""
    pts_list, lab_list = frames_points(seq, frame, max_later_frames, _scan_cache)
    return from_points(pts_list, lab_list, traversable)


def observed_columns(points_xyz: list[np.ndarray], invalid: np.ndarray | None = None) -> np.ndarray:
    """(256, 256) bool: BEV columns that some frame's return reached (points already in the target
    frame), united with the columns holding a valid voxel of an `.invalid` grid (256, 256, 32), for
    G taken from voxel labels. A prediction on any other column cannot be judged: no frame saw
    whether road is there."""
    from terrain.data.bev import rasterize

    obs = np.zeros(GRID_SHAPE[:2], dtype=bool)
    for pts in points_xyz:
        keep = (pts[:, 2] >= GRID_MIN_M[2]) & (pts[:, 2] < GRID_MIN_M[2] + GRID_SHAPE[2] * VOXEL_SIZE_M)
        obs |= rasterize(pts[keep]) > 0
    if invalid is not None:
        obs |= ~np.asarray(invalid, dtype=bool).all(axis=2)
    return obs


def grid_to_points(grid: np.ndarray) -> np.ndarray:
    """(256, 256, 32) bool -> (Ng, 3) float32 centroids of the set voxels."""
    return voxel_centroids(np.argwhere(grid))
