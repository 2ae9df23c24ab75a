"""Voxel files of a synthetic frame from the world's true surfaces (not from the scan).

`.label`: every ground column gets the surface label of the world (so road no beam reached is still
road), objects fill the voxels inside them; `.bin`: voxels holding scan points; `.occluded`: voxels
behind the first hit along their ray from this frame's sensor (or outside the beams' field of view);
`.invalid`: voxels occluded from every sensor position of the sequence.
"""

from __future__ import annotations

import numpy as np

from terrain.data.labels import UNLABELED, is_traversable
from terrain.data.synth.lidar import LidarConfig
from terrain.data.synth.world import World, rotate
from terrain.data.voxels import GRID_MIN_M, GRID_SHAPE, N_VOXELS, VOXEL_SIZE_M

_NX, _NY, _NZ = GRID_SHAPE


def _centroids_1d(axis: int) -> np.ndarray:
    return GRID_MIN_M[axis] + VOXEL_SIZE_M * (np.arange(GRID_SHAPE[axis]) + 0.5)


def all_centroids() -> np.ndarray:
    """(256, 256, 32, 3) float32 centroids of the whole grid."""
    x, y, z = (_centroids_1d(a).astype(np.float32) for a in range(3))
    return np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1)


def _sensor_to_world(p: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return rotate(p, pose[:3, :3], pose[:3, 3])


def _fill_box(lab, pose, world, i) -> None:
    pr = world.prims
    corners = pr.box_corners(i)
    z0, z1 = pr.box_z[i]
    c3 = np.concatenate([np.c_[corners, np.full(4, z0)], np.c_[corners, np.full(4, z1)]])
    block = _block(c3, pose)
    if block is None:
        return
    sl, pts_s = block
    pw = _sensor_to_world(pts_s, pose)
    (cx, cy), yaw, (hx, hy) = pr.box_xy[i], pr.box_yaw[i], pr.box_half[i]
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = pw[..., 0] - cx, pw[..., 1] - cy
    in_xy = (np.abs(c * dx + s * dy) <= hx) & (np.abs(-s * dx + c * dy) <= hy)
    inside = in_xy & (pw[..., 2] >= z0) & (pw[..., 2] <= z1)
    lab[sl][inside] = pr.box_label[i]


def _block(points_w: np.ndarray, pose: np.ndarray):
    """Sub-block of the grid covering the sensor-frame bounding box of `points_w` (+ its centroids)."""
    ps = (points_w - pose[:3, 3]) @ pose[:3, :3]
    lo = np.floor((ps.min(axis=0) - np.asarray(GRID_MIN_M)) / VOXEL_SIZE_M).astype(int) - 1
    hi = np.ceil((ps.max(axis=0) - np.asarray(GRID_MIN_M)) / VOXEL_SIZE_M).astype(int) + 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.asarray(GRID_SHAPE))
    if np.any(hi <= lo):
        return None
    axes = [_centroids_1d(a)[lo[a] : hi[a]] for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return (slice(lo[0], hi[0]), slice(lo[1], hi[1]), slice(lo[2], hi[2])), pts


def voxel_labels(world: World, pose: np.ndarray, mount_height_m: float = 1.73) -> np.ndarray:
    """(256, 256, 32) uint16 labels of the world's true surfaces in the frame with world_from_sensor `pose`."""
    lab = np.zeros(GRID_SHAPE, dtype=np.uint16)
    pr = world.prims
    for i in range(pr.n_boxes):
        _fill_box(lab, pose, world, i)
    for i in range(len(pr.cyl_label)):
        (cx, cy), r, (z0, z1) = pr.cyl_xy[i], pr.cyl_r[i], pr.cyl_z[i]
        ring = np.array([[cx + dx, cy + dy, z] for dx in (-r, r) for dy in (-r, r) for z in (z0, z1)])
        block = _block(ring, pose)
        if block is None:
            continue
        sl, pts = block
        pw = _sensor_to_world(pts, pose)
        inside = (np.hypot(pw[..., 0] - cx, pw[..., 1] - cy) <= max(r, 0.1)) & (pw[..., 2] >= z0) & (pw[..., 2] <= z1)
        lab[sl][inside] = pr.cyl_label[i]
    for i in range(len(pr.ell_label)):
        c3, r3 = np.asarray(pr.ell_c[i]), np.asarray(pr.ell_r[i])
        block = _block(np.array([c3 - r3, c3 + r3]), pose)
        if block is None:
            continue
        sl, pts = block
        pw = _sensor_to_world(pts, pose)
        inside = np.sum(((pw - c3) / r3) ** 2, axis=-1) <= 1.0
        lab[sl][inside] = pr.ell_label[i]
    # ground: one voxel per column, at the surface height under the column's centre
    x, y = np.meshgrid(_centroids_1d(0), _centroids_1d(1), indexing="ij")
    z = np.full(x.shape, -mount_height_m)
    for _ in range(3):
        pw = _sensor_to_world(np.stack([x, y, z], axis=-1), pose)
        z = z + (world.ground_height(pw[..., :2]) - pw[..., 2]) / pose[2, 2]
    pw = _sensor_to_world(np.stack([x, y, z], axis=-1), pose)
    ground_lab = world.surface.lookup(pw[..., :2])
    k = np.floor((z - GRID_MIN_M[2]) / VOXEL_SIZE_M).astype(np.int64)
    ok = (k >= 0) & (k < _NZ)
    ii, jj = np.nonzero(ok)
    kk = k[ok]
    current = lab[ii, jj, kk]
    g = ground_lab[ok]
    write = (current == UNLABELED) | is_traversable(g)
    lab[ii[write], jj[write], kk[write]] = g[write]
    return lab


_PROJ_CACHE: dict = {}


def _project(p: np.ndarray, lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(M, 3) sensor-frame points -> (beam, column, range_m, outside field of view) per point."""
    r = np.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2 + p[:, 2] ** 2)
    az = np.arctan2(p[:, 1], p[:, 0])
    el = np.arcsin(np.clip(p[:, 2] / np.maximum(r, 1e-9), -1, 1))
    elev = lidar.elevations_rad
    order = np.argsort(elev)
    e_sorted = elev[order]
    pos = np.clip(np.searchsorted(e_sorted, el), 1, len(e_sorted) - 1)
    nearer = np.where(np.abs(el - e_sorted[pos - 1]) < np.abs(el - e_sorted[pos]), pos - 1, pos)
    half_gap = np.deg2rad(0.5)
    out_of_fov = (el > elev.max() + half_gap) | (el < elev.min() - half_gap) | (r < lidar.min_range_m)
    return order[nearer], lidar.column_of(az), r, out_of_fov


def occluded_from(
    range_image_m: np.ndarray,
    lidar: LidarConfig,
    sensor_from_grid: np.ndarray | None = None,
    candidates: np.ndarray | None = None,
) -> np.ndarray:
    """(256, 256, 32) bool: voxels a sensor with this range image cannot see.

    `sensor_from_grid` (4, 4) maps this grid's frame into the sensor's frame (None: the frame's own
    sensor, whose projection of the grid is computed once and cached); `candidates` restricts the
    test to a bool mask (others come back False).
    """
    margin = 0.5 * VOXEL_SIZE_M * np.sqrt(3)
    if sensor_from_grid is None and candidates is None:
        key = (lidar.n_beams, lidar.n_columns, tuple(lidar.elevations_rad.round(6)), lidar.min_range_m)
        if key not in _PROJ_CACHE:
            _PROJ_CACHE.clear()
            _PROJ_CACHE[key] = _project(all_centroids().reshape(-1, 3).astype(np.float64), lidar)
        beam, col, r, out_of_fov = _PROJ_CACHE[key]
        return (out_of_fov | (r > range_image_m[beam, col] + margin)).reshape(GRID_SHAPE)
    flat = np.arange(N_VOXELS) if candidates is None else np.flatnonzero(candidates.reshape(-1))
    ijk = np.unravel_index(flat, GRID_SHAPE)
    c = [np.float32(GRID_MIN_M[a]) + np.float32(VOXEL_SIZE_M) * (ijk[a].astype(np.float32) + 0.5) for a in range(3)]
    if sensor_from_grid is not None:  # elementwise: a (M, 3) @ (3, 3) BLAS call is slow on a busy machine
        r, t = sensor_from_grid[:3, :3].astype(np.float32), sensor_from_grid[:3, 3].astype(np.float32)
        c = [r[k, 0] * c[0] + r[k, 1] * c[1] + r[k, 2] * c[2] + t[k] for k in range(3)]
    beam, col, rng_m, out_of_fov = _project(np.stack(c, axis=1), lidar)
    out = np.zeros(N_VOXELS, dtype=bool)
    out[flat] = out_of_fov | (rng_m > range_image_m[beam, col] + margin)
    return out.reshape(GRID_SHAPE)
