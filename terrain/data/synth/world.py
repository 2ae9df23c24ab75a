"""A synthetic world: ground heightfield, labelled ground surface map, and solid primitives.

Everything is in a world frame (metres, z up). The ground is two planes meeting at a straight crease
(a mild slope that may steepen or flatten ahead), so ray-ground intersection stays analytic. The
ground's semantic label (road, sidewalk, parking, terrain, ...) comes from a raster. Occluders are
yaw-rotated boxes (buildings, walls, fences, hedges, cars), vertical cylinders (poles, trunks) and
axis-aligned ellipsoids (tree crowns, bushes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from terrain.data.labels import TERRAIN


def rotate(points: np.ndarray, rot: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
    """points (..., 3) -> points @ rot.T + shift, elementwise: small (3, 3) BLAS products on big arrays
    are slow and thread-hungry on a shared machine."""
    out = np.empty(points.shape, dtype=np.result_type(points.dtype, np.float32))
    for k in range(3):
        out[..., k] = rot[k, 0] * points[..., 0] + rot[k, 1] * points[..., 1] + rot[k, 2] * points[..., 2]
        if shift is not None:
            out[..., k] += shift[k]
    return out


@dataclass(frozen=True)
class Ground:
    """z = base_z + grad . xy + crease_delta * max(0, crease_dir . xy - crease_u)."""

    base_z: float = 0.0
    grad: tuple[float, float] = (0.0, 0.0)
    crease_dir: tuple[float, float] = (1.0, 0.0)
    crease_u: float = 1e9
    crease_delta: float = 0.0

    def height(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        g, e = np.asarray(self.grad), np.asarray(self.crease_dir)
        u = xy @ e
        return self.base_z + xy @ g + self.crease_delta * np.maximum(0.0, u - self.crease_u)

    def normal(self, xy: np.ndarray) -> np.ndarray:
        """(3,) unit up-normal of the ground at one point."""
        g = np.asarray(self.grad, dtype=np.float64)
        if float(np.asarray(xy) @ np.asarray(self.crease_dir)) > self.crease_u:
            g = g + self.crease_delta * np.asarray(self.crease_dir)
        n = np.array([-g[0], -g[1], 1.0])
        return n / np.linalg.norm(n)

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Ray parameter t >= 0 of the first ground hit of each ray (inf where none). dirs (..., 3)."""
        o = np.asarray(origin, dtype=np.float64)
        g, e = np.asarray(self.grad), np.asarray(self.crease_dir)
        best = np.full(dirs.shape[:-1], np.inf)
        u_o = o[:2] @ e
        u_d = dirs[..., :2] @ e
        for plane_g, c, below in (
            (g, self.base_z, True),
            (g + self.crease_delta * e, self.base_z - self.crease_delta * self.crease_u, False),
        ):
            denom = dirs[..., 2] - dirs[..., :2] @ plane_g
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (c + o[:2] @ plane_g - o[2]) / denom
            u = u_o + t * u_d
            ok = (t > 0) & ((u <= self.crease_u) if below else (u > self.crease_u))
            best = np.where(ok & (t < best), t, best)
        return best


@dataclass
class SurfaceMap:
    """Raster of ground labels; pixel (r, c) covers x0 + res r .. and y0 + res c ..; outside -> terrain."""

    labels: np.ndarray  # (H, W) uint16
    x0: float
    y0: float
    res_m: float

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        r = np.floor((xy[..., 0] - self.x0) / self.res_m).astype(np.int64)
        c = np.floor((xy[..., 1] - self.y0) / self.res_m).astype(np.int64)
        h, w = self.labels.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.full(r.shape, TERRAIN, dtype=np.uint16)
        out[ok] = self.labels[r[ok], c[ok]]
        return out


@dataclass
class Relief:
    """Small heights (m, >= 0) above the `Ground` planes on a raster like `SurfaceMap`'s: curbs (raised
    sidewalks), verges a little above the road, roughness. Outside the raster: 0. `max_m` bounds the raster,
    so a ray only needs searching between the planes lifted by 0 and by max_m."""

    offset_m: np.ndarray  # (H, W) float32
    x0: float
    y0: float
    res_m: float

    def __post_init__(self) -> None:
        if self.offset_m.ndim != 2 or float(self.offset_m.min(initial=0.0)) < 0.0:
            raise ValueError("Relief.offset_m must be a 2-D raster of heights >= 0 m")
        self.max_m = float(self.offset_m.max(initial=0.0))

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        r = np.floor((xy[..., 0] - self.x0) / self.res_m).astype(np.int64)
        c = np.floor((xy[..., 1] - self.y0) / self.res_m).astype(np.int64)
        h, w = self.offset_m.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.zeros(r.shape, dtype=np.float64)
        out[ok] = self.offset_m[r[ok], c[ok]]
        return out


@dataclass
class Primitives:
    """Solid occluders, as parallel arrays (one row per primitive)."""

    # boxes: centre xy, yaw (rad), half extents along the box's own x/y, world z range, label
    box_xy: list = field(default_factory=list)
    box_yaw: list = field(default_factory=list)
    box_half: list = field(default_factory=list)
    box_z: list = field(default_factory=list)
    box_label: list = field(default_factory=list)
    cyl_xy: list = field(default_factory=list)
    cyl_r: list = field(default_factory=list)
    cyl_z: list = field(default_factory=list)
    cyl_label: list = field(default_factory=list)
    ell_c: list = field(default_factory=list)  # centre xyz
    ell_r: list = field(default_factory=list)  # semi-axes xyz
    ell_label: list = field(default_factory=list)

    def add_box(self, xy, yaw, half_xy, z_range, label) -> None:
        self.box_xy.append(tuple(xy))
        self.box_yaw.append(float(yaw))
        self.box_half.append(tuple(half_xy))
        self.box_z.append(tuple(z_range))
        self.box_label.append(int(label))

    def add_cylinder(self, xy, r, z_range, label) -> None:
        self.cyl_xy.append(tuple(xy))
        self.cyl_r.append(float(r))
        self.cyl_z.append(tuple(z_range))
        self.cyl_label.append(int(label))

    def add_ellipsoid(self, c, radii, label) -> None:
        self.ell_c.append(tuple(c))
        self.ell_r.append(tuple(radii))
        self.ell_label.append(int(label))

    def box_corners(self, i: int) -> np.ndarray:
        """(4, 2) footprint corners of box i."""
        (cx, cy), yaw, (hx, hy) = self.box_xy[i], self.box_yaw[i], self.box_half[i]
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])

    @property
    def n_boxes(self) -> int:
        return len(self.box_label)


@dataclass
class World:
    ground: Ground
    surface: SurfaceMap
    prims: Primitives
    ego_path_xy: np.ndarray  # (P, 2) the lane the car drives along, sampled densely
    layout: str = "custom"
    info: dict = field(default_factory=dict)
    relief: Relief | None = None  # curbs, verges, roughness on top of the ground planes (None: flat planes)

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        """Height (m) of the ground surface: the planes plus the relief where there is one."""
        z = self.ground.height(xy)
        return z if self.relief is None else z + self.relief.lookup(xy)

    def intersect_ground(self, origin: np.ndarray, dirs: np.ndarray, n_steps: int = 12) -> np.ndarray:
        """Ray parameter of the first hit of the ground surface (planes + relief); inf where none.

        With a relief, each ray is sampled between its hits of the planes lifted by max_m and by 0 (the
        surface lies between them), the first sample under the surface is found, and the crossing is
        interpolated linearly between it and the sample before: exact on flat cells, and a curb face is
        hit between the last sample above and the first below it."""
        t_bot = self.ground.intersect(origin, dirs)
        if self.relief is None or self.relief.max_m <= 0.0:
            return t_bot
        g = self.ground
        lifted = Ground(g.base_z + self.relief.max_m, g.grad, g.crease_dir, g.crease_u, g.crease_delta)
        t_top = lifted.intersect(origin, dirs)
        sel = np.flatnonzero(np.isfinite(t_bot).reshape(-1))
        if sel.size == 0:
            return t_bot
        d = dirs.reshape(-1, 3)[sel]
        tb = t_bot.reshape(-1)[sel]
        tt = np.minimum(t_top.reshape(-1)[sel], tb)
        tt = np.where(np.isfinite(tt), tt, tb)
        frac = np.linspace(0.0, 1.0, n_steps + 1, dtype=np.float32)
        ts = tt[:, None] + (tb - tt)[:, None] * frac[None, :]  # (M, K + 1)
        o = np.asarray(origin, dtype=np.float64)
        rel = self.relief
        r = np.floor((o[0] - rel.x0 + ts * d[:, 0:1]) / rel.res_m).astype(np.int32)
        c = np.floor((o[1] - rel.y0 + ts * d[:, 1:2]) / rel.res_m).astype(np.int32)
        n_r, n_c = rel.offset_m.shape
        inside = (r >= 0) & (r < n_r) & (c >= 0) & (c < n_c)
        offset = np.where(inside, rel.offset_m[np.clip(r, 0, n_r - 1), np.clip(c, 0, n_c - 1)], 0.0)
        # height above the planes along the ray: linear from max_m at t_top to 0 at t_bot (exact on one plane)
        gap = rel.max_m * (1.0 - frac)[None, :] - offset  # > 0 above the surface
        below = gap <= 0.0
        k = np.argmax(below, axis=1)
        rows = np.arange(len(k))
        k_prev = np.maximum(k - 1, 0)
        g0, g1 = gap[rows, k_prev], gap[rows, k]
        t0, t1 = ts[rows, k_prev], ts[rows, k]
        with np.errstate(divide="ignore", invalid="ignore"):
            w_1 = np.where(k > 0, g0 / (g0 - g1), 0.0)
        t_hit = t0 + np.clip(np.nan_to_num(w_1), 0.0, 1.0) * (t1 - t0)
        out = t_bot.reshape(-1).copy()
        out[sel] = t_hit
        return out.reshape(t_bot.shape)

    def ego_pose(self, s_m: float, mount_height_m: float) -> np.ndarray:
        """(4, 4) world_from_sensor at arc length s along the ego path, tilted with the ground."""
        p = self.ego_path_xy
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        if not 0 <= s_m <= arc[-1]:
            raise ValueError(f"arc length {s_m} outside the ego path [0, {arc[-1]:.1f}] m")
        xy = np.array([np.interp(s_m, arc, p[:, 0]), np.interp(s_m, arc, p[:, 1])])
        k = int(np.clip(np.searchsorted(arc, s_m), 1, len(p) - 1))
        tangent = p[k] - p[k - 1]
        yaw = float(np.arctan2(tangent[1], tangent[0]))
        n = self.ground.normal(xy)
        fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        fwd = fwd - n * (fwd @ n)
        fwd /= np.linalg.norm(fwd)
        left = np.cross(n, fwd)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2] = fwd, left, n
        pose[:3, 3] = [xy[0], xy[1], float(self.ground.height(xy))] + n * mount_height_m
        return pose
