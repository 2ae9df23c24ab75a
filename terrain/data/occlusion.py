"""Hide parts of a real scan on purpose, so that a labelled frame carries its own hidden-road targets.

Three ways a robot loses sight of road, each a pure function of a scan (N, 4) and its labels (N,):
- `apply_occluders`: boxes shaped like cars, vans, walls or hedges. Every lidar ray (sensor origin ->
  return) that enters a box before reaching its return is blocked: the return is removed and replaced
  by the box surface point where the ray enters it, with the occluder's label. This is the ray test in
  spherical coordinates taken to its exact limit (a return is in the shadow iff its own ray, i.e. its
  azimuth/elevation, meets the box nearer than its range); returns beside or in front of a box keep.
- `truncate_range`: drop every return farther than a horizontal range (beyond sensor range).
- `remove_branch`: drop everything in an azimuth sector beyond a distance (a side road around a
  corner, with whatever stands on it).
The road removed by any of them is not in the scan any more but stays in G, so it becomes target Y.
All distances in metres, angles in radians, sensor frame (x forward, y left, z up, origin at the lidar).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrain.data.labels import BUILDING, CAR, FENCE, TRUCK, VEGETATION


@dataclass(frozen=True)
class Box:
    """An upright box: centre (x, y) on the ground at height `z0_m` (its bottom), yaw about z."""

    cx_m: float
    cy_m: float
    z0_m: float
    length_m: float  # along the yaw direction
    width_m: float
    height_m: float
    yaw_rad: float
    label: int  # semantic id of its surface returns

    def to_local(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) sensor-frame points -> (N, 3) box frame (origin at the bottom centre, x along length)."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        dx, dy = xyz[:, 0] - self.cx_m, xyz[:, 1] - self.cy_m
        return np.stack([c * dx + s * dy, -s * dx + c * dy, xyz[:, 2] - self.z0_m], axis=1)


# Occluder shapes: (length, width, height) ranges in metres and the label of their returns.
OCCLUDER_KINDS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float], int]] = {
    "car": ((3.8, 4.9), (1.7, 1.9), (1.4, 1.6), CAR),
    "van": ((4.8, 6.5), (1.9, 2.2), (2.0, 2.8), TRUCK),
    "wall": ((6.0, 18.0), (0.25, 0.5), (1.8, 3.5), BUILDING),
    "fence": ((5.0, 15.0), (0.1, 0.2), (1.2, 2.0), FENCE),
    "hedge": ((4.0, 12.0), (0.8, 1.5), (1.2, 2.2), VEGETATION),
}


def ray_box_entry(xyz: np.ndarray, box: Box) -> np.ndarray:
    """(N,) float: fraction t in (0, 1) of each ray origin -> point where it enters `box`; inf if it
    does not meet the box before the point (slab test in the box frame; the origin is the sensor)."""
    p = box.to_local(np.asarray(xyz, dtype=np.float64))
    o = box.to_local(np.zeros((1, 3)))[0]  # the sensor in the box frame
    d = p - o
    lo = np.array([-box.length_m / 2, -box.width_m / 2, 0.0])
    hi = np.array([box.length_m / 2, box.width_m / 2, box.height_m])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    # a ray parallel to a slab: inside it (all t allowed) or outside (none)
    par = d == 0
    inside = (o >= lo) & (o <= hi)
    t_near = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_far = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    t_enter = t_near.max(axis=1)
    t_exit = t_far.min(axis=1)
    hit = (t_enter <= t_exit) & (t_enter > 0.0) & (t_enter < 1.0)
    return np.where(hit, t_enter, np.inf)


def apply_occluders(
    scan_xyzi: np.ndarray, labels: np.ndarray, boxes: list[Box], surface_intensity: float = 0.2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scan as the lidar would see it with `boxes` in the scene.

    Returns (scan (N, 4), labels (N,), hidden (N,) bool = returns of the input that are now blocked).
    A blocked return becomes the box surface point on its ray (the box's label, `surface_intensity`):
    a ray that hit something still hits something, only nearer, so the row count is unchanged."""
    xyz = np.asarray(scan_xyzi[:, :3], dtype=np.float64)
    t = np.full(len(xyz), np.inf)
    lab_new = np.asarray(labels).copy()
    for box in boxes:
        tb = ray_box_entry(xyz, box)
        nearer = tb < t
        t[nearer] = tb[nearer]
        lab_new[nearer] = box.label
    hidden = np.isfinite(t)
    out = np.array(scan_xyzi, dtype=np.float32, copy=True)
    out[hidden, :3] = (xyz[hidden] * t[hidden, None]).astype(np.float32)
    out[hidden, 3] = surface_intensity
    return out, lab_new, hidden


def truncate_range(scan_xyzi: np.ndarray, max_range_m: float) -> np.ndarray:
    """(N,) bool: returns kept when the sensor sees only to `max_range_m` (horizontal range)."""
    return np.hypot(scan_xyzi[:, 0], scan_xyzi[:, 1]) <= max_range_m


def remove_branch(scan_xyzi: np.ndarray, azimuth_rad: float, half_width_rad: float, from_m: float) -> np.ndarray:
    """(N,) bool: returns kept when everything in the sector azimuth +- half_width beyond `from_m`
    (horizontal range) is hidden: a side road around a corner, with what stands on it."""
    az = np.arctan2(scan_xyzi[:, 1], scan_xyzi[:, 0])
    dev = np.abs((az - azimuth_rad + np.pi) % (2 * np.pi) - np.pi)
    far = np.hypot(scan_xyzi[:, 0], scan_xyzi[:, 1]) > from_m
    return ~((dev <= half_width_rad) & far)


def road_direction(road_xy: np.ndarray, at_xy: np.ndarray, radius_m: float = 6.0) -> float:
    """Yaw (rad) of the principal axis of the road points within `radius_m` of `at_xy` (0 if too few)."""
    near = road_xy[np.hypot(road_xy[:, 0] - at_xy[0], road_xy[:, 1] - at_xy[1]) < radius_m]
    if len(near) < 10:
        return 0.0
    c = near - near.mean(axis=0)
    w, v = np.linalg.eigh(c.T @ c)
    ax = v[:, int(np.argmax(w))]
    return float(np.arctan2(ax[1], ax[0]))


def random_occluders(
    rng: np.random.Generator,
    scan_xyzi: np.ndarray,
    road_mask: np.ndarray,
    n: int,
    range_m: tuple[float, float] = (6.0, 35.0),
) -> list[Box]:
    """`n` boxes near the road at ranges drawn uniformly in `range_m` (not per road point, which would
    crowd them next to the sensor where the road is sampled densest): cars and vans on the road
    (aligned with the local road direction, shifted sideways, so parked or in a lane), walls, fences
    and hedges beside it (2-6 m off); each stands on the local road height, so it blocks slopes too."""
    road_xyz = np.asarray(scan_xyzi[road_mask, :3], dtype=np.float64)
    road_xy = road_xyz[:, :2]
    r = np.hypot(road_xy[:, 0], road_xy[:, 1]) if len(road_xy) else np.zeros(0)
    ok = (r >= range_m[0]) & (r <= range_m[1])
    pool, pool_r = road_xy[ok], r[ok]
    boxes: list[Box] = []
    if len(pool) == 0:
        return boxes
    kinds = list(OCCLUDER_KINDS)
    probs = np.array([0.4, 0.2, 0.15, 0.1, 0.15])
    for _ in range(n):
        kind = kinds[int(rng.choice(len(kinds), p=probs))]
        (l0, l1), (w0, w1), (h0, h1), label = OCCLUDER_KINDS[kind]
        at = pool[int(np.argmin(np.abs(pool_r - rng.uniform(pool_r.min(), pool_r.max()))))]
        yaw = road_direction(road_xy, at) + float(rng.normal(0.0, 0.1))
        if kind in ("wall", "fence", "hedge"):  # beside the road, along it
            side = rng.choice([-1.0, 1.0]) * rng.uniform(2.0, 6.0)
        else:
            side = float(rng.normal(0.0, 1.5))
        centre = at + side * np.array([-np.sin(yaw), np.cos(yaw)])
        if np.hypot(*centre) < 3.0:  # never on the robot itself
            continue
        near = np.hypot(road_xy[:, 0] - at[0], road_xy[:, 1] - at[1]) < 3.0
        ground_z_m = float(np.median(road_xyz[near, 2])) - 0.05  # stands on the local road surface
        boxes.append(
            Box(
                float(centre[0]),
                float(centre[1]),
                ground_z_m,
                float(rng.uniform(l0, l1)),
                float(rng.uniform(w0, w1)),
                float(rng.uniform(h0, h1)),
                yaw,
                label,
            )
        )
    return boxes
