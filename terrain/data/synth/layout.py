"""Random street layouts around the sensor, and the occluders that line them.

`random_world` draws one world per sequence: a main road the car drives along (straight, curve,
L-corner, T-junction from the stem or from the side, 4-way crossing, dead end, plus optional extra
side streets at 60-120 deg), varied widths, sidewalks, parking strips and lots, other-ground patches,
mild slopes; then buildings, walls, fences, hedges, trees, poles and parked cars along the roads,
switching style every few tens of metres, so side streets are often only visible through gaps.
"""

from __future__ import annotations

import numpy as np

from terrain.data import labels as L
from terrain.data.synth.roads import Road, offset_polyline, polyline, rasterize_roads
from terrain.data.synth.world import Ground, Primitives, World

KINDS: tuple[str, ...] = ("straight", "curve", "l_corner", "t_stem", "t_side", "cross", "dead_end")
_KIND_P = np.array([0.10, 0.17, 0.15, 0.15, 0.17, 0.15, 0.11])
LEAD_IN_M = 80.0  # main road length behind the car's first pose
EXTENT_XY = (-90.0, 190.0, -140.0, 140.0)
STYLES = ("buildings", "buildings", "buildings", "wall", "fence", "hedge", "open")


class _Placer:
    """Adds primitives only where their footprint is on free ground (terrain/other-ground, unoccupied)."""

    def __init__(self, code: np.ndarray, extent, res_m: float, ground: Ground, ego_xy: np.ndarray) -> None:
        self.code, self.res, self.ground = code, res_m, ground
        self.x0, self.y0 = extent[0], extent[2]
        self.occ = np.zeros(code.shape, dtype=bool)
        self.ego_xy = ego_xy
        self.prims = Primitives()

    def _window(self, poly: np.ndarray):
        h, w = self.code.shape
        r0 = int(np.floor((poly[:, 0].min() - self.x0) / self.res))
        r1 = int(np.ceil((poly[:, 0].max() - self.x0) / self.res)) + 1
        c0 = int(np.floor((poly[:, 1].min() - self.y0) / self.res))
        c1 = int(np.ceil((poly[:, 1].max() - self.y0) / self.res)) + 1
        if r0 < 0 or c0 < 0 or r1 > h or c1 > w:
            return None
        xs = self.x0 + self.res * (np.arange(r0, r1) + 0.5)
        ys = self.y0 + self.res * (np.arange(c0, c1) + 0.5)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        inside = np.ones(X.shape, dtype=bool)
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            inside &= ((b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0])) >= 0
        return (slice(r0, r1), slice(c0, c1)), inside

    def _clear_of_ego(self, center_xy: np.ndarray, yaw: float, half, clearance_m: float = 1.6) -> bool:
        """No part of the footprint within clearance_m of the car's path (the car must fit through)."""
        c, s = np.cos(yaw), np.sin(yaw)
        d = self.ego_xy - center_xy
        lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        return not bool(np.any((np.abs(lx) < half[0] + clearance_m) & (np.abs(ly) < half[1] + clearance_m)))

    def box(self, xy, yaw, half, height, label, allowed=(0, 1), margin=0.2, z_bottom=0.0, clearance_m=1.6) -> bool:
        xy = np.asarray(xy, dtype=np.float64)
        c, s = np.cos(yaw), np.sin(yaw)
        mx, my = (margin, margin) if np.isscalar(margin) else margin
        hx, hy = half[0] + mx, half[1] + my
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        poly = local @ np.array([[c, s], [-s, c]]) + xy
        win = self._window(poly)
        if win is None or not self._clear_of_ego(xy, yaw, half, clearance_m):
            return False
        sl, inside = win
        if not np.isin(self.code[sl][inside], allowed).all() or self.occ[sl][inside].any():
            return False
        self.occ[sl][inside] = True
        zg = self.ground.height(poly)
        self.prims.add_box(xy, yaw, half, (float(zg.min()) - 0.3 + z_bottom, float(zg.max()) + height), label)
        return True

    def tree(self, xy, rng: np.random.Generator, allowed=(0, 1)) -> bool:
        r_trunk = rng.uniform(0.12, 0.3)
        if not self.box(xy, 0.0, (r_trunk, r_trunk), 0.1, L.TRUNK, allowed=allowed, margin=0.3):
            return False
        self.prims.box_xy.pop(), self.prims.box_yaw.pop(), self.prims.box_half.pop()
        self.prims.box_z.pop(), self.prims.box_label.pop()
        zg = float(self.ground.height(np.asarray(xy)[None])[0])
        h_trunk = rng.uniform(1.8, 3.5)
        rc = rng.uniform(1.5, 3.5)
        self.prims.add_cylinder(xy, r_trunk, (zg - 0.3, zg + h_trunk + 0.5 * rc), L.TRUNK)
        self.prims.add_ellipsoid(
            (xy[0], xy[1], zg + h_trunk + 0.8 * rc), (rc, rc, rc * rng.uniform(0.8, 1.3)), L.VEGETATION
        )
        return True

    def bush(self, xy, radius_m: float, height_m: float) -> bool:
        """A low ellipsoid of vegetation on free terrain, its bottom a little into the ground."""
        if not self.box(xy, 0.0, (radius_m, radius_m), 0.1, L.VEGETATION, allowed=(0,), margin=0.1):
            return False
        for lst in (self.prims.box_xy, self.prims.box_yaw, self.prims.box_half, self.prims.box_z, self.prims.box_label):
            lst.pop()
        zg = float(self.ground.height(np.asarray(xy)[None])[0])
        self.prims.add_ellipsoid(
            (xy[0], xy[1], zg + 0.4 * height_m), (radius_m, radius_m, 0.6 * height_m), L.VEGETATION
        )
        return True

    def pole(self, xy, height, label=L.POLE) -> bool:
        if not self.box(xy, 0.0, (0.1, 0.1), 0.1, label, allowed=(0, 1, 2), margin=0.2):
            return False
        for lst in (self.prims.box_xy, self.prims.box_yaw, self.prims.box_half, self.prims.box_z, self.prims.box_label):
            lst.pop()
        zg = float(self.ground.height(np.asarray(xy)[None])[0])
        self.prims.add_cylinder(xy, 0.1, (zg - 0.3, zg + height), label)
        return True


def _main_road(
    kind: str,
    rng: np.random.Generator,
    hw: float,
    x_c: float,
    side_hw_m: tuple[float, float] = (2.5, 5.5),
    stem_hw_m: tuple[float, float] = (2.75, 6.0),
) -> tuple[np.ndarray, list]:
    """Main centreline (starting LEAD_IN_M behind the car, heading +x) and the other roads' pieces;
    the crossing road's half width is drawn from `side_hw_m` (`stem_hw_m` for the T-junction's top)."""
    start = (-LEAD_IN_M, 0.0)
    side = rng.choice([-1.0, 1.0])
    others: list[tuple[np.ndarray, float]] = []  # (points, half width)
    hw2 = rng.uniform(*side_hw_m)
    tilt = np.deg2rad(rng.uniform(-25, 25))
    if kind == "straight":
        pts = polyline(start, 0.0, [("line", LEAD_IN_M + 190)])
    elif kind == "curve":
        radius = rng.uniform(20, 110)
        angle = side * np.deg2rad(rng.uniform(30, 95))
        pts = polyline(
            start, 0.0, [("line", LEAD_IN_M + rng.uniform(3, x_c * 0.6)), ("arc", radius, angle), ("line", 150)]
        )
    elif kind == "l_corner":
        r_f = rng.uniform(hw + 1, hw + 9)
        pts = polyline(start, 0.0, [("line", LEAD_IN_M + x_c - r_f), ("arc", r_f, side * np.pi / 2), ("line", 150)])
    elif kind in ("t_stem", "dead_end"):
        pts = polyline(start, 0.0, [("line", LEAD_IN_M + x_c)])
        if kind == "t_stem":
            h = np.pi / 2 + tilt
            d = np.array([np.cos(h), np.sin(h)])
            others.append((polyline(np.array([x_c, 0.0]) - 150 * d, h, [("line", 300)]), rng.uniform(*stem_hw_m)))
    else:  # t_side, cross
        pts = polyline(start, 0.0, [("line", LEAD_IN_M + 190)])
        h = side * (np.pi / 2 + tilt)
        d = np.array([np.cos(h), np.sin(h)])
        if kind == "cross":
            others.append((polyline(np.array([x_c, 0.0]) - 150 * d, h, [("line", 300)]), hw2))
        else:
            others.append((polyline((x_c, 0.0), h, [("line", 150)]), hw2))
    return pts, others


def random_world(rng: np.random.Generator, travel_m: float = 12.0, kind: str | None = None) -> World:
    """One random world; the car starts at the origin heading +x and drives `travel_m` along the main road."""
    kind = kind or str(rng.choice(KINDS, p=_KIND_P / _KIND_P.sum()))
    hw = rng.uniform(2.75, 6.5)
    x_c = travel_m + rng.uniform(5.0, 35.0)
    main_pts, others = _main_road(kind, rng, hw, x_c)

    def sidewalk() -> float:
        return 0.0 if rng.random() < 0.2 else rng.uniform(1.2, 4.0)

    roads = [
        Road(
            main_pts,
            hw,
            sidewalk(),
            2.3 if rng.random() < 0.3 else 0.0,
            rng.random() < 0.7 and hw > 3.2,
            open_end=kind == "t_stem",
        )
    ]
    junctions = [np.array([x_c, 0.0])] if kind in ("t_stem", "t_side", "cross") else []
    for pts, w in others:
        roads.append(
            Road(
                pts,
                w,
                sidewalk(),
                2.3 if rng.random() < 0.2 else 0.0,
                rng.random() < 0.5 and w > 3.2,
                open_start=kind == "t_side",
            )
        )
    # extra side streets off the main road, ahead of or beside the car
    arc_main = roads[0].arc_m
    for _ in range(int(rng.choice([0, 1, 2], p=[0.45, 0.4, 0.15]))):
        s_j = LEAD_IN_M + rng.uniform(-15.0, min(60.0, arc_main[-1] - LEAD_IN_M - 5))
        p, t = roads[0].at(s_j)
        if any(np.linalg.norm(p - j) < 18 for j in junctions):
            continue
        side = rng.choice([-1.0, 1.0])
        h = np.arctan2(t[1], t[0]) + side * np.deg2rad(rng.uniform(60, 120))
        w = rng.uniform(2.5, 4.5)
        bend = ("arc", rng.uniform(40, 150), np.deg2rad(rng.uniform(-30, 30)))
        roads.append(
            Road(polyline(p, h, [("line", rng.uniform(10, 40)), bend, ("line", 120)]), w, sidewalk(), 0.0, False)
        )
        junctions.append(p)
    lots, patches = [], []
    if rng.random() < 0.3:  # a parking lot beside the main road
        s_l = LEAD_IN_M + rng.uniform(0, 40)
        p, t = roads[0].at(s_l)
        n = rng.choice([-1.0, 1.0]) * np.array([-t[1], t[0]])
        length, depth = rng.uniform(15, 35), rng.uniform(10, 25)
        a = p + n * (roads[0].half_width_m + roads[0].parking_m)
        lots.append(np.array([a, a + t * length, a + t * length + n * depth, a + n * depth]))
    if rng.random() < 0.25:
        c = np.array([rng.uniform(0, 50), rng.uniform(-30, 30)])
        sz = rng.uniform(5, 20, 2)
        patches.append(np.array([c, c + [sz[0], 0], c + sz, c + [0, sz[1]]]))
    surface, code = rasterize_roads(roads, EXTENT_XY, 0.2, lots, patches)
    ground = _random_ground(rng)
    ego_offset = -hw * (0.5 if hw >= 3.5 else 0.3)
    ego = offset_polyline(main_pts, ego_offset)
    placer = make_placer(code, 0.2, ground, ego, travel_m)
    if kind == "dead_end":
        dead_end_wall(placer, roads[0], rng)
    for k, road in enumerate(roads):
        for side in (-1.0, 1.0):
            _line_road_side(placer, road, side, rng, junctions, main=(k == 0))
    for poly in lots:
        _fill_lot(placer, poly, rng)
    _scatter(placer, rng)
    info = {
        "kind": kind,
        "n_roads": len(roads),
        "main_half_width_m": hw,
        "junction_ahead_m": x_c,
        "ego_offset_m": ego_offset,
    }
    return World(ground, surface, placer.prims, ego, layout=kind, info=info)


def make_placer(code: np.ndarray, res_m: float, ground: Ground, ego: np.ndarray, travel_m: float) -> _Placer:
    """The placer of a world, kept clear of the ego path `ego` (K, 2) over the drive."""
    ego_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ego, axis=0), axis=1))])
    near = ego[(ego_arc > LEAD_IN_M - 6) & (ego_arc < LEAD_IN_M + travel_m + 6)]
    return _Placer(code, EXTENT_XY, res_m, ground, near)


def dead_end_wall(placer: _Placer, road: Road, rng: np.random.Generator) -> None:
    """A building across the end of a dead-end road."""
    p, t = road.at(1e9)
    depth = rng.uniform(6, 15)
    placer.box(
        p + t * (road.outer_m + 0.5 + depth / 2),
        np.arctan2(t[1], t[0]),
        (depth / 2, road.outer_m + rng.uniform(3, 10)),
        rng.uniform(3, 15),
        L.BUILDING,
    )


def _random_ground(rng: np.random.Generator) -> Ground:
    grad = (0.0, 0.0)
    if rng.random() < 0.6:
        gx, gy = np.clip(rng.normal(0.0, 0.02, 2), -0.05, 0.05)
        grad = (float(gx), float(gy))
    if rng.random() < 0.4:
        return Ground(0.0, grad, (1.0, 0.0), float(rng.uniform(12, 60)), float(rng.uniform(-0.06, 0.06)))
    return Ground(0.0, grad)


def _line_road_side(placer: _Placer, road: Road, side: float, rng, junctions, main: bool) -> None:
    """Occluders along one side of a road; the style changes every 25-80 m."""
    total = road.arc_m[-1]
    s = rng.uniform(0, 4)
    style, style_end = str(rng.choice(STYLES)), s + rng.uniform(25, 80)
    lamp_every = rng.uniform(15, 35) if rng.random() < 0.6 else np.inf
    next_lamp = rng.uniform(0, 10)
    while s < total:
        if s > style_end:
            style, style_end = str(rng.choice(STYLES)), s + rng.uniform(25, 80)
        p, t = road.at(s)
        n = side * np.array([-t[1], t[0]])
        if style == "buildings":
            length, depth, height = rng.uniform(8, 30), rng.uniform(8, 18), rng.uniform(4, 18)
            pc, tc = road.at(s + length / 2)
            nc = side * np.array([-tc[1], tc[0]])
            setback = rng.uniform(0.3, 5.0)
            placer.box(
                pc + nc * (road.outer_m + setback + depth / 2),
                np.arctan2(tc[1], tc[0]),
                (length / 2, depth / 2),
                height,
                L.BUILDING,
            )
            s += length + (rng.uniform(1, 8) if rng.random() < 0.5 else 0.3)
            continue
        if style in ("wall", "fence", "hedge"):
            seg = 3.0
            thick, height, label = {
                "wall": (0.3, rng.uniform(2.0, 4.0), L.BUILDING),
                "fence": (0.12, rng.uniform(1.2, 2.2), L.FENCE),
                "hedge": (0.9, rng.uniform(1.0, 2.5), L.VEGETATION),
            }[style]
            pc, tc = road.at(s + seg / 2)
            nc = side * np.array([-tc[1], tc[0]])
            placer.box(
                pc + nc * (road.outer_m + 0.4 + thick / 2),
                np.arctan2(tc[1], tc[0]),
                (seg / 2, thick / 2),
                height,
                label,
                margin=(-0.3, 0.05),
            )
            s += seg
        else:  # open: trees and bushes on the terrain
            if rng.random() < 0.6:
                placer.tree(p + n * (road.outer_m + rng.uniform(1.5, 8)), rng)
            s += rng.uniform(4, 12)
        if s > next_lamp:
            placer.pole(p + n * (road.outer_m - 0.4), rng.uniform(5, 8))
            next_lamp = s + lamp_every
    _park_cars(placer, road, side, rng, junctions)


def _park_cars(placer: _Placer, road: Road, side: float, rng, junctions) -> None:
    if road.parking_m > 0:
        offset = road.half_width_m + road.parking_m / 2
    elif road.half_width_m >= 4.0 and rng.random() < 0.6:
        offset = road.half_width_m - 1.1
    else:
        return
    fill = rng.uniform(0.2, 0.85)
    total = road.arc_m[-1]
    s = rng.uniform(0, 6)
    while s < total:
        p, t = road.at(s)
        if rng.random() < fill and all(np.linalg.norm(p - j) > 12 for j in junctions):
            n = side * np.array([-t[1], t[0]])
            half = (rng.uniform(1.9, 2.5), rng.uniform(0.8, 1.0))
            placer.box(
                p + n * offset,
                np.arctan2(t[1], t[0]),
                half,
                rng.uniform(1.4, 1.9),
                L.CAR,
                allowed=(3, 4),
                margin=0.1,
                z_bottom=0.45,
            )
        s += rng.uniform(5.5, 7.5)


def _fill_lot(placer: _Placer, poly: np.ndarray, rng) -> None:
    a, b, d = poly[0], poly[1], poly[3]
    t = (b - a) / np.linalg.norm(b - a)
    n = (d - a) / np.linalg.norm(d - a)
    fill = rng.uniform(0.2, 0.8)
    for u in np.arange(1.5, np.linalg.norm(b - a) - 1.5, 2.6):
        for v in np.arange(5.0, np.linalg.norm(d - a) - 2.5, 6.0):
            if rng.random() < fill:
                placer.box(
                    a + t * u + n * v,
                    np.arctan2(n[1], n[0]),
                    (2.2, 0.9),
                    rng.uniform(1.4, 1.8),
                    L.CAR,
                    allowed=(3,),
                    margin=0.1,
                    z_bottom=0.45,
                )


def _scatter(placer: _Placer, rng) -> None:
    """Background buildings and trees on free land, so far views end somewhere."""
    x0, x1, y0, y1 = EXTENT_XY
    for _ in range(int(rng.integers(20, 60))):
        xy = np.array([rng.uniform(x0 + 20, x1 - 20), rng.uniform(y0 + 20, y1 - 20)])
        if rng.random() < 0.5:
            placer.box(
                xy,
                rng.uniform(0, np.pi),
                (rng.uniform(4, 15), rng.uniform(4, 12)),
                rng.uniform(4, 20),
                L.BUILDING,
                margin=1.0,
            )
        else:
            placer.tree(xy, rng)
