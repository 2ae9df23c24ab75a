"""Vectorized ray casting of a `World` with a `LidarConfig` sensor.

All rays of a scan share one origin, so each primitive only needs testing against the azimuth
columns it can cover: we compute that column interval from the primitive's corners in the sensor
frame and run the exact intersection on the (beams, columns) slab of rays. The ground is analytic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrain.data import labels as L
from terrain.data.synth.lidar import LidarConfig
from terrain.data.synth.world import World, rotate

GROUND = -1  # placeholder label: resolved from the surface map after casting

_REMISSION = {  # rough per-class reflectivity (remission in [0, 1])
    L.ROAD: 0.25,
    L.PARKING: 0.25,
    L.LANE_MARKING: 0.75,
    L.SIDEWALK: 0.3,
    L.OTHER_GROUND: 0.3,
    L.BUILDING: 0.35,
    L.FENCE: 0.3,
    L.VEGETATION: 0.45,
    L.TRUNK: 0.35,
    L.TERRAIN: 0.4,
    L.POLE: 0.4,
    L.TRAFFIC_SIGN: 0.9,
    L.CAR: 0.5,
}


# KITTI-fitted remission (`LidarConfig(intensity="kitti")`), measured on the mini set per class: share of
# returns with remission exactly 0 (dark paint, glass, poles), and mean and spread of the others at short range.
_KITTI_REMISSION = {  # label: (zero share, mean, std)
    L.CAR: (0.56, 0.27, 0.21),
    L.ROAD: (0.06, 0.26, 0.09),
    L.PARKING: (0.05, 0.30, 0.08),
    L.LANE_MARKING: (0.02, 0.42, 0.16),
    L.SIDEWALK: (0.03, 0.30, 0.08),
    L.OTHER_GROUND: (0.07, 0.30, 0.09),
    L.BUILDING: (0.05, 0.38, 0.13),
    L.FENCE: (0.08, 0.33, 0.12),
    L.VEGETATION: (0.07, 0.33, 0.12),
    L.TRUNK: (0.08, 0.36, 0.13),
    L.TERRAIN: (0.02, 0.35, 0.08),
    L.POLE: (0.28, 0.30, 0.16),
    L.TRAFFIC_SIGN: (0.09, 0.48, 0.26),
}
_GROUND_LABELS = (L.ROAD, L.PARKING, L.LANE_MARKING, L.SIDEWALK, L.OTHER_GROUND, L.TERRAIN)


def kitti_remission(sem: np.ndarray, range_m: np.ndarray, up_cos: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N,) remission in [0, 1] like KITTI's: a per-class draw, weaker at grazing incidence on the ground
    (real road falls from 0.25 within 15 m to 0.03 beyond 30 m) and a little weaker with range (buildings
    0.38 -> 0.27); `up_cos` is |cos| of the ray's angle to the vertical, the ground's incidence cosine."""
    zero = np.full(1 << 16, 0.05, dtype=np.float32)
    mean = np.full(1 << 16, 0.3, dtype=np.float32)
    std = np.full(1 << 16, 0.12, dtype=np.float32)
    for k, (z, m, sd) in _KITTI_REMISSION.items():
        zero[k], mean[k], std[k] = z, m, sd
    base = mean[sem] + std[sem] * rng.standard_normal(sem.shape).astype(np.float32)
    on_ground = np.isin(sem, _GROUND_LABELS)
    grazing = np.where(on_ground, np.clip(up_cos / 0.2, 0.0, 1.0) ** 1.2, 1.0)
    fade = np.clip(1.0 - 0.6 * range_m / 80.0, 0.3, 1.0)
    rem = np.clip(base, 0.0, 1.0) * grazing * fade
    rem[rng.random(sem.shape) < zero[sem]] = 0.0
    return np.round(rem, 2)  # KITTI stores remission in steps of 0.01


@dataclass(frozen=True)
class Scan:
    xyzi: np.ndarray  # (N, 4) float32, sensor frame
    label: np.ndarray  # (N,) uint16 semantic ids
    range_image_m: np.ndarray  # (n_beams, n_columns) float32 true hit range, inf where no return


def _columns(lidar: LidarConfig, az: np.ndarray, margin: int = 1) -> np.ndarray:
    """Column indices covering azimuths `az` (relative to their first element, so wrap-safe)."""
    n = lidar.n_columns
    rel = (az - az[0] + np.pi) % (2 * np.pi) - np.pi
    lo, hi = az[0] + rel.min(), az[0] + rel.max()
    if hi - lo > np.pi:
        return np.arange(n)
    c_lo = int(np.floor((lo + np.pi) * n / (2 * np.pi))) - margin
    c_hi = int(np.floor((hi + np.pi) * n / (2 * np.pi))) + margin
    if c_hi - c_lo + 1 >= n:
        return np.arange(n)
    return np.arange(c_lo, c_hi + 1) % n


def _to_sensor(points_w: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return (points_w - pose[:3, 3]) @ pose[:3, :3]


def _update(t_best, lab_best, cols, t_new, label) -> None:
    sub_t = t_best[:, cols]
    better = t_new < sub_t
    if better.any():
        sub_t[better] = t_new[better]
        t_best[:, cols] = sub_t
        sub_l = lab_best[:, cols]
        sub_l[better] = label
        lab_best[:, cols] = sub_l


def cast_rays(world: World, pose: np.ndarray, lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free first hits: ((B, C) range in metres, inf = none; (B, C) int32 label, GROUND = ground)."""
    dirs_s = lidar.directions
    dirs_w = rotate(dirs_s, pose[:3, :3])  # (B, C, 3)
    o = pose[:3, 3]
    t_best = world.intersect_ground(o, dirs_w)
    lab_best = np.full(t_best.shape, GROUND, dtype=np.int32)
    pr = world.prims
    reach = lidar.max_range_m + 30.0
    for i in range(pr.n_boxes):
        corners = pr.box_corners(i)
        if np.min(np.linalg.norm(corners - o[:2], axis=1)) > reach:
            continue
        z0, z1 = pr.box_z[i]
        c3 = np.concatenate([np.c_[corners, np.full(4, z0)], np.c_[corners, np.full(4, z1)]])
        cs = _to_sensor(c3, pose)
        cols = _columns(lidar, np.arctan2(cs[:, 1], cs[:, 0]))
        d = dirs_w[:, cols]
        (cx, cy), yaw, (hx, hy) = pr.box_xy[i], pr.box_yaw[i], pr.box_half[i]
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy = c * (o[0] - cx) + s * (o[1] - cy), -s * (o[0] - cx) + c * (o[1] - cy)
        dx, dy = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
        zc, hz = 0.5 * (z0 + z1), 0.5 * (z1 - z0)
        tnear = np.full(dx.shape, -np.inf)
        tfar = np.full(dx.shape, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for oo, dd, h in ((ox, dx, hx), (oy, dy, hy), (o[2] - zc, d[..., 2], hz)):
                dd = np.where(np.abs(dd) < 1e-12, 1e-12, dd)
                t1, t2 = (-h - oo) / dd, (h - oo) / dd
                tnear = np.maximum(tnear, np.minimum(t1, t2))
                tfar = np.minimum(tfar, np.maximum(t1, t2))
        hit = (tnear <= tfar) & (tnear > 1e-6)
        _update(t_best, lab_best, cols, np.where(hit, tnear, np.inf), pr.box_label[i])
    for i in range(len(pr.cyl_label)):
        (cx, cy), r, (z0, z1) = pr.cyl_xy[i], pr.cyl_r[i], pr.cyl_z[i]
        dist = np.hypot(cx - o[0], cy - o[1])
        if dist > reach or dist <= r:
            continue
        cs = _to_sensor(np.array([[cx, cy, z0], [cx, cy, z1]]), pose)
        az = np.arctan2(cs[:, 1], cs[:, 0])
        half = np.arcsin(min(1.0, r / dist))
        cols = _columns(lidar, np.array([az[0], az[0] - half, az[0] + half, az[1] - half, az[1] + half]))
        d = dirs_w[:, cols]
        px, py = o[0] - cx, o[1] - cy
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = 2 * (px * d[..., 0] + py * d[..., 1])
        disc = b * b - 4 * a * (px * px + py * py - r * r)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        z = o[2] + t * d[..., 2]
        hit = (disc > 0) & (t > 0) & (z >= z0) & (z <= z1)
        _update(t_best, lab_best, cols, np.where(hit, t, np.inf), pr.cyl_label[i])
    for i in range(len(pr.ell_label)):
        c3, r3 = np.asarray(pr.ell_c[i]), np.asarray(pr.ell_r[i])
        dist = np.hypot(*(c3[:2] - o[:2]))
        rmax = float(r3[:2].max())
        if dist > reach or dist <= rmax:
            continue
        cs = _to_sensor(c3[None], pose)[0]
        az0 = np.arctan2(cs[1], cs[0])
        half = np.arcsin(min(1.0, rmax / dist))
        cols = _columns(lidar, np.array([az0, az0 - half, az0 + half]))
        d = dirs_w[:, cols] / r3
        p = (o - c3) / r3
        a = np.sum(d * d, axis=-1)
        b = 2 * (d @ p)
        disc = b * b - 4 * a * (p @ p - 1.0)
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        hit = (disc > 0) & (t > 0)
        _update(t_best, lab_best, cols, np.where(hit, t, np.inf), pr.ell_label[i])
    return t_best, lab_best


def scan_world(world: World, pose: np.ndarray, lidar: LidarConfig, rng: np.random.Generator) -> Scan:
    """Simulate one revolution: first hits, ground labels, range limits, noise, dropout, remission."""
    t, lab = cast_rays(world, pose, lidar)
    dirs_s = lidar.directions
    ground = (lab == GROUND) & (t <= lidar.max_range_m)
    if ground.any():
        hit_w = pose[:3, 3] + t[ground][:, None] * rotate(dirs_s[ground], pose[:3, :3])
        lab[ground] = world.surface.lookup(hit_w[:, :2])
    valid = np.isfinite(t) & (t >= lidar.min_range_m) & (t <= lidar.max_range_m)
    range_image = np.where(valid, t, np.inf).astype(np.float32)
    p_drop = lidar.dropout + lidar.far_dropout * np.clip(t / lidar.max_range_m, 0, 1) ** 2
    keep = valid & (rng.random(t.shape) >= p_drop)
    r = t[keep] + rng.normal(0.0, lidar.range_noise_m, size=int(keep.sum()))
    xyz = dirs_s[keep] * r[:, None]
    sem = lab[keep].astype(np.uint16)
    if lidar.intensity == "kitti":
        up_cos = np.abs(rotate(dirs_s[keep], pose[:3, :3])[:, 2])
        rem = kitti_remission(sem, r, up_cos, rng)
    else:
        lut = np.full(1 << 16, 0.3, dtype=np.float32)
        for k, v in _REMISSION.items():
            lut[k] = v
        rem = np.clip(lut[sem] * (1.0 - 0.3 * r / lidar.max_range_m) + rng.normal(0, 0.05, sem.shape), 0, 1)
    xyzi = np.concatenate([xyz, rem[:, None]], axis=1).astype(np.float32)
    return Scan(xyzi=xyzi, label=sem, range_image_m=range_image)
