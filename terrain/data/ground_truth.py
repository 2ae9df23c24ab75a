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
from terrain.data.voxels import GRID_SHAPE, N_VOXELS, voxel_centroids, voxel_indices


def from_voxel_labels(voxel_labels: np.ndarray, traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE) -> np.ndarray:
    """(256, 256, 32) uint16 voxel labels -> (256, 256, 32) bool traversable grid."""
    if voxel_labels.shape != GRID_SHAPE:
        raise ValueError(f"expected voxel labels of shape {GRID_SHAPE}, got {voxel_labels.shape}")
    return is_traversable(voxel_labels, traversable)


def transform_points(points_xyz: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to (N, 3) points."""
    pts = np.asarray(points_xyz, dtype=np.float64)[:, :3]
    return pts @ transform[:3, :3].T + transform[:3, 3]


def from_points(
    points_xyz: list[np.ndarray], labels: list[np.ndarray], traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE
) -> np.ndarray:
    """Voxelize labelled points (already in the target frame) by majority: traversable vs other labels."""
    trav = np.zeros(N_VOXELS, dtype=np.int64)
    other = np.zeros(N_VOXELS, dtype=np.int64)
    for pts, lab in zip(points_xyz, labels, strict=True):
        ijk, inside = voxel_indices(pts)
        keep = inside & (lab != UNLABELED)
        flat = np.ravel_multi_index(ijk[keep].T, GRID_SHAPE)
        is_t = is_traversable(lab[keep], traversable)
        trav += np.bincount(flat[is_t], minlength=N_VOXELS)
        other += np.bincount(flat[~is_t], minlength=N_VOXELS)
    return ((trav > 0) & (trav >= other)).reshape(GRID_SHAPE)


def aggregate_from_sequence(
    seq: SemanticKittiSequence,
    frame: int,
    traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE,
    max_later_frames: int | None = None,
    _scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> np.ndarray:
    """G for `frame` from its own and later frames' labelled points (no voxel labels needed)."""
    later = [f for f in seq.frames if f >= frame]
    if max_later_frames is not None:
        later = later[: max_later_frames + 1]
    world_from_frame = seq.pose(frame)
    frame_from_world = np.linalg.inv(world_from_frame)
    pts_list, lab_list = [], []
    for f in later:
        if _scan_cache is not None and f in _scan_cache:
            scan, lab = _scan_cache[f]
        else:
            scan = seq.scan(f)
            lab = seq.labels(f, scan.shape[0])
            if _scan_cache is not None:
                _scan_cache[f] = (scan, lab)
        pts_list.append(transform_points(scan[:, :3], frame_from_world @ seq.pose(f)))
        lab_list.append(lab)
    return from_points(pts_list, lab_list, traversable)


def grid_to_points(grid: np.ndarray) -> np.ndarray:
    """(256, 256, 32) bool -> (Ng, 3) float32 centroids of the set voxels."""
    return voxel_centroids(np.argwhere(grid))
