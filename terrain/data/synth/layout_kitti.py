"""The KITTI-like profile of the street layouts (`terrain-data synth --profile kitti`).

Same layout kinds and placement machinery as `layout.py`, tuned towards what the real frames show
(docs/data.md, "Sim versus real"): carriageways of 5-8 m (a quarter 8-11 m, two lanes each way), raised
sidewalks behind a 0.10-0.15 m curb, terrain verges at and a little above road level (a quarter of the
worlds are rural: no sidewalk at all, open grass and bushes beside the road), cars parked at the kerb on
the road itself and others in the lanes, street trees (trunk + crown), poles with signs, bushes, façades
made of several blocks with front yards, gentle grades and small-amplitude roughness.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from terrain.data import labels as L
from terrain.data.synth.layout import (
    _KIND_P,
    EXTENT_XY,
    KINDS,
    LEAD_IN_M,
    _fill_lot,
    _main_road,
    _Placer,
    dead_end_wall,
    make_placer,
)
from terrain.data.synth.roads import Road, offset_polyline, polyline, rasterize_roads
from terrain.data.synth.world import Ground, Relief, World

RES_M = 0.2
MAIN_HALF_WIDTH_M = (2.5, 4.0)  # 5-8 m carriageway
WIDE_HALF_WIDTH_M = (4.0, 5.5)  # 8-11 m, drawn with probability WIDE_P
WIDE_P = 0.25
CURB_M = (0.10, 0.15)
URBAN_STYLES = ("buildings", "buildings", "buildings", "fence", "hedge", "hedge", "vegetation", "vegetation", "open")
RURAL_STYLES = ("vegetation", "vegetation", "open", "open", "fence")
# codes of roads.rasterize_roads: 0 terrain, 1 other-ground, 2 sidewalk, 3 parking, 4 road
_TERRAIN, _OTHER, _SIDEWALK = 0, 1, 2


def random_world_kitti(rng: np.random.Generator, travel_m: float = 12.0, kind: str | None = None) -> World:
    """One KITTI-like world; the car starts at the origin heading +x and drives `travel_m` along the main road."""
    kind = kind or str(rng.choice(KINDS, p=_KIND_P / _KIND_P.sum()))
    hw = rng.uniform(*(WIDE_HALF_WIDTH_M if rng.random() < WIDE_P else MAIN_HALF_WIDTH_M))
    x_c = travel_m + rng.uniform(5.0, 35.0)
    main_pts, others = _main_road(kind, rng, hw, x_c, side_hw_m=MAIN_HALF_WIDTH_M, stem_hw_m=MAIN_HALF_WIDTH_M)
    rural = rng.random() < 0.12
    curb_m = float(rng.uniform(*CURB_M))

    def road(pts, half_width_m: float, **ends) -> Road:
        if rural:
            sidewalk_m, verge_m = 0.0, 0.0  # the terrain beyond the road edge is the verge
        else:
            sidewalk_m = 0.0 if rng.random() < 0.05 else rng.uniform(2.0, 4.5)
            verge_m = rng.uniform(0.5, 2.0) if rng.random() < 0.2 else 0.0
        parking_m = 2.3 if rng.random() < 0.08 else 0.0
        marking = rng.random() < 0.6 and half_width_m > 3.2
        return Road(pts, half_width_m, sidewalk_m, parking_m, marking, verge_m=verge_m, **ends)

    roads = [road(main_pts, hw, open_end=kind == "t_stem")]
    junctions = [np.array([x_c, 0.0])] if kind in ("t_stem", "t_side", "cross") else []
    for pts, w in others:
        roads.append(road(pts, w, open_start=kind == "t_side"))
    arc_main = roads[0].arc_m
    for _ in range(int(rng.choice([0, 1, 2], p=[0.45, 0.4, 0.15]))):
        s_j = LEAD_IN_M + rng.uniform(-15.0, min(60.0, arc_main[-1] - LEAD_IN_M - 5))
        p, t = roads[0].at(s_j)
        if any(np.linalg.norm(p - j) < 18 for j in junctions):
            continue
        h = np.arctan2(t[1], t[0]) + rng.choice([-1.0, 1.0]) * np.deg2rad(rng.uniform(60, 120))
        bend = ("arc", rng.uniform(40, 150), np.deg2rad(rng.uniform(-30, 30)))
        pts = polyline(p, h, [("line", rng.uniform(10, 40)), bend, ("line", 120)])
        roads.append(road(pts, rng.uniform(2.5, 3.75)))
        junctions.append(p)
    lots, patches = [], []
    if rng.random() < 0.15:
        p, t = roads[0].at(LEAD_IN_M + rng.uniform(0, 40))
        n = rng.choice([-1.0, 1.0]) * np.array([-t[1], t[0]])
        length, depth = rng.uniform(15, 35), rng.uniform(10, 25)
        a = p + n * (roads[0].half_width_m + roads[0].parking_m)
        lots.append(np.array([a, a + t * length, a + t * length + n * depth, a + n * depth]))
    if rng.random() < 0.25:
        c = np.array([rng.uniform(0, 50), rng.uniform(-30, 30)])
        sz = rng.uniform(5, 20, 2)
        patches.append(np.array([c, c + [sz[0], 0], c + sz, c + [0, sz[1]]]))
    surface, code = rasterize_roads(roads, EXTENT_XY, RES_M, lots, patches)
    ground = kitti_ground(rng)
    relief = kitti_relief(code, rng, curb_m, verge_lift_m=float(rng.uniform(0.03, 0.2)))
    ego_offset = -hw * (0.5 if hw >= 3.5 else 0.3)
    ego = offset_polyline(main_pts, ego_offset)
    placer = make_placer(code, RES_M, ground, ego, travel_m)
    if kind == "dead_end":
        dead_end_wall(placer, roads[0], rng)
    for r in roads:  # cars first: the kerb lane is on the road, trees and poles stay off it anyway
        for side in (-1.0, 1.0):
            _cars(placer, r, side, rng, junctions)
    for r in roads:
        for side in (-1.0, 1.0):
            _road_side(placer, r, side, rng, rural)
    for poly in lots:
        _fill_lot(placer, poly, rng)
    _scatter(placer, rng, rural)
    info = {
        "kind": kind,
        "profile": "kitti",
        "n_roads": len(roads),
        "main_half_width_m": hw,
        "junction_ahead_m": x_c,
        "ego_offset_m": ego_offset,
        "rural": bool(rural),
        "curb_m": curb_m,
    }
    return World(ground, surface, placer.prims, ego, layout=kind, info=info, relief=relief)


def kitti_ground(rng: np.random.Generator) -> Ground:
    """Gentle grades (sigma 2.5 %, at most 6 %) on most worlds, a change of grade ahead on half of them."""
    grad = (0.0, 0.0)
    if rng.random() < 0.85:
        gx, gy = np.clip(rng.normal(0.0, 0.025, 2), -0.06, 0.06)
        grad = (float(gx), float(gy))
    if rng.random() < 0.5:
        return Ground(0.0, grad, (1.0, 0.0), float(rng.uniform(10, 60)), float(rng.uniform(-0.05, 0.05)))
    return Ground(0.0, grad)


def kitti_relief(code: np.ndarray, rng: np.random.Generator, curb_m: float, verge_lift_m: float) -> Relief:
    """Heights above the ground planes from the ground code raster. Road and parking: a 3 cm crown from the
    edge to 1.5 m in (camber) and 0.5 cm of roughness; sidewalk: one curb up; other-ground 2 cm; terrain: a
    smooth 0..verge_lift_m lift varying over ~10 m, bumps of up to ~20 cm over ~1 m and 6 cm of grass
    roughness (the real terrain has 38 % of its returns 0.1-0.3 m above their 2 m column's lowest one)."""
    h, w = code.shape
    fine = ndimage.gaussian_filter(rng.standard_normal((h, w)).astype(np.float32), 1.0)
    fine /= max(float(fine.std()), 1e-6)
    cell = 5  # 1 m cells: bumps (smoothed over ~1 cell) and the slow lift (over ~5 cells)
    noise = rng.random((2, h // cell + 1, w // cell + 1)).astype(np.float32)
    fields = []
    for k, sigma in enumerate((1.0, 5.0)):
        f = ndimage.gaussian_filter(noise[k], sigma)
        f = (f - f.min()) / max(float(np.ptp(f)), 1e-6)
        fields.append(np.repeat(np.repeat(f, cell, axis=0), cell, axis=1)[:h, :w])
    bumps, lift = fields
    paved = code >= 3
    # paved share of the 3 m window: 0.5 at the edge, 1 from 1.5 m in (cheaper than a distance transform)
    share = ndimage.uniform_filter(paved.astype(np.float32), size=15)
    crown = 0.03 * np.clip(2.0 * share - 1.0, 0.0, 1.0)
    off = crown + 0.005 * np.abs(fine)  # road and parking
    off = np.where(code == _SIDEWALK, curb_m + 0.005 * fine, off)
    off = np.where(code == _OTHER, 0.02 + 0.01 * fine, off)
    terrain = verge_lift_m * lift + 0.2 * bumps + 0.06 * np.abs(fine)
    off = np.where(code == _TERRAIN, terrain, off)
    return Relief(np.clip(off, 0.0, None).astype(np.float32), EXTENT_XY[0], EXTENT_XY[2], RES_M)


def _n(t: np.ndarray, side: float) -> np.ndarray:
    return side * np.array([-t[1], t[0]])


def _road_side(placer: _Placer, road: Road, side: float, rng: np.random.Generator, rural: bool) -> None:
    """Street furniture and what lines one side of a road; the style changes every 20-70 m."""
    styles = RURAL_STYLES if rural else URBAN_STYLES
    total = road.arc_m[-1]
    s = rng.uniform(0, 4)
    style, style_end = str(rng.choice(styles)), s + rng.uniform(20, 70)
    edge = road.half_width_m + road.parking_m  # the kerb
    while s < total:
        if s > style_end:
            style, style_end = str(rng.choice(styles)), s + rng.uniform(20, 70)
        p, t = road.at(s)
        n = _n(t, side)
        if style == "buildings":
            s += _facade(placer, road, side, s, rng)
            continue
        if style in ("fence", "hedge"):
            thick, height, label = {
                "fence": (0.12, rng.uniform(1.0, 2.2), L.FENCE),
                "hedge": (rng.uniform(0.6, 1.4), rng.uniform(0.8, 2.5), L.VEGETATION),
            }[style]
            pc, tc = road.at(s + 1.5)
            back = road.outer_m + (0.3 if not rural else rng.uniform(1.5, 6.0))
            placer.box(
                pc + _n(tc, side) * (back + thick / 2),
                np.arctan2(tc[1], tc[0]),
                (1.5, thick / 2),
                height,
                label,
                margin=(-0.3, 0.05),
            )
            s += 3.0
            if rng.random() < 0.3:
                placer.bush(p + n * (back + thick + rng.uniform(1.5, 4)), rng.uniform(0.5, 1.3), rng.uniform(0.6, 1.8))
            continue
        if style == "vegetation":  # a belt of bushes, trees behind it
            placer.bush(p + n * (road.outer_m + rng.uniform(0.8, 4.0)), rng.uniform(0.8, 2.0), rng.uniform(0.8, 2.5))
            if rng.random() < 0.6:
                placer.tree(p + n * (road.outer_m + rng.uniform(3.0, 9.0)), rng)
            s += rng.uniform(2.5, 5.0)
            continue
        # open: terrain with a few trees and bushes
        if rng.random() < 0.4:
            placer.tree(p + n * (road.outer_m + rng.uniform(1.5, 10)), rng)
        if rng.random() < 0.3:
            placer.bush(p + n * (road.outer_m + rng.uniform(1.0, 8)), rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.2))
        s += rng.uniform(4, 12)
    # street trees on the sidewalk's outer part or in the verge, and poles (some with a sign) at the kerb
    if rng.random() < 0.6:
        at = edge + road.verge_m / 2 if road.verge_m > 0 else road.outer_m - 0.7
        s = rng.uniform(0, 6)
        every = rng.uniform(7, 14)
        while s < total:
            p, t = road.at(s)
            placer.tree(p + _n(t, side) * at, rng, allowed=(0, 1, 2))
            s += every
    if rng.random() < 0.85:
        s = rng.uniform(0, 10)
        every = rng.uniform(12, 30)
        while s < total:
            p, t = road.at(s)
            xy = p + _n(t, side) * (edge + 0.5)
            height = rng.uniform(3, 9)
            if placer.pole(xy, height) and rng.random() < 0.3:
                zg = float(placer.ground.height(xy[None])[0])
                z_sign = zg + rng.uniform(2.0, min(3.0, height - 0.3))
                placer.prims.add_box(
                    xy, np.arctan2(t[1], t[0]) + np.pi / 2, (0.35, 0.04), (z_sign, z_sign + 0.7), L.TRAFFIC_SIGN
                )
            s += every


def _facade(placer: _Placer, road: Road, side: float, s: float, rng: np.random.Generator) -> float:
    """A building of 1-3 blocks with their own setback and height, sometimes behind a front yard with a low
    fence or hedge at the sidewalk; returns the length of road it used."""
    length, depth, height = rng.uniform(8, 25), rng.uniform(8, 16), rng.uniform(5, 18)
    yard = rng.uniform(2.0, 6.0) if rng.random() < 0.4 else rng.uniform(0.2, 1.5)
    n_blocks = int(rng.integers(1, 4))
    part = length / n_blocks
    for b in range(n_blocks):
        pc, tc = road.at(s + (b + 0.5) * part)
        setback = yard + rng.uniform(0.0, 1.2)
        placer.box(
            pc + _n(tc, side) * (road.outer_m + setback + depth / 2),
            np.arctan2(tc[1], tc[0]),
            (part / 2, depth / 2),
            height * rng.uniform(0.75, 1.25),
            L.BUILDING,
            margin=(-0.1, 0.2),
        )
    if yard > 1.8 and rng.random() < 0.6:  # front boundary
        label, thick, h = (L.FENCE, 0.1, rng.uniform(0.6, 1.4)) if rng.random() < 0.5 else (L.VEGETATION, 0.7, 1.2)
        for u in np.arange(0.0, length - 1.0, 3.0):
            pc, tc = road.at(s + u + 1.5)
            placer.box(
                pc + _n(tc, side) * (road.outer_m + 0.3 + thick / 2),
                np.arctan2(tc[1], tc[0]),
                (1.5, thick / 2),
                h,
                label,
                margin=(-0.3, 0.05),
            )
    return length + (rng.uniform(1, 8) if rng.random() < 0.5 else 0.3)


def _cars(placer: _Placer, road: Road, side: float, rng: np.random.Generator, junctions) -> None:
    """Cars parked along the kerb on the road itself (or on a parking strip), and cars in the lanes."""
    if road.parking_m > 0:
        offset, allowed = road.half_width_m + road.parking_m / 2, (3, 4)
    elif road.half_width_m >= 2.75 and rng.random() < 0.3:
        offset, allowed = road.half_width_m - 1.05, (3, 4)
    else:
        offset = None
    total = road.arc_m[-1]
    if offset is not None:
        fill = rng.uniform(0.15, 0.6)
        s = rng.uniform(0, 6)
        while s < total:
            p, t = road.at(s)
            if rng.random() < fill and all(np.linalg.norm(p - j) > 12 for j in junctions):
                _car(placer, p + _n(t, side) * offset, np.arctan2(t[1], t[0]), rng, allowed)
            s += rng.uniform(5.0, 7.0)
    for _ in range(int(rng.random() < 0.15)):  # traffic: a car in the middle of this side's lane
        p, t = road.at(rng.uniform(0, total))
        _car(placer, p + _n(t, side) * road.half_width_m / 2, np.arctan2(t[1], t[0]), rng, (4,))


def _car(placer: _Placer, xy: np.ndarray, yaw: float, rng: np.random.Generator, allowed) -> bool:
    half = (rng.uniform(1.9, 2.45), rng.uniform(0.82, 0.95))
    # 2.8 m clear of the car's own path: a car parked right beside the sensor would take a third of the scan
    height = rng.uniform(1.4, 1.9)
    return placer.box(xy, yaw, half, height, L.CAR, allowed=allowed, margin=0.1, z_bottom=0.45, clearance_m=2.8)


def _scatter(placer: _Placer, rng: np.random.Generator, rural: bool) -> None:
    """Background buildings, trees and bushes on free land, so far views end somewhere."""
    x0, x1, y0, y1 = EXTENT_XY
    p_building = 0.2 if rural else 0.45
    for _ in range(int(rng.integers(30, 70))):
        xy = np.array([rng.uniform(x0 + 20, x1 - 20), rng.uniform(y0 + 20, y1 - 20)])
        u = rng.random()
        if u < p_building:
            placer.box(
                xy,
                rng.uniform(0, np.pi),
                (rng.uniform(4, 15), rng.uniform(4, 12)),
                rng.uniform(4, 20),
                L.BUILDING,
                margin=1.0,
            )
        elif u < p_building + 0.4:
            placer.tree(xy, rng)
        else:
            placer.bush(xy, rng.uniform(0.6, 2.0), rng.uniform(0.8, 2.5))
