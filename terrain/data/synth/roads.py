"""Road centrelines and their rasterisation into a labelled ground map.

A road is a polyline with a half width, optional parking strips and sidewalks on both sides, and an
optional dashed centre marking. Each road is rasterised on its own (distance to its centreline via a
Euclidean distance transform), then roads are merged by priority road > parking > sidewalk, so a
narrow street's sidewalk never paints over the wide road it joins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from terrain.data import labels as L
from terrain.data.synth.world import SurfaceMap

_NONE, _OTHER, _SIDEWALK, _PARKING, _ROAD = 0, 1, 2, 3, 4
_CODE_LABEL = {_NONE: L.TERRAIN, _OTHER: L.OTHER_GROUND, _SIDEWALK: L.SIDEWALK, _PARKING: L.PARKING, _ROAD: L.ROAD}


@dataclass
class Road:
    points_xy: np.ndarray  # (P, 2) centreline, densely sampled
    half_width_m: float
    sidewalk_m: float = 2.0
    parking_m: float = 0.0
    center_marking: bool = True
    open_start: bool = False  # the road starts inside another road: paint nothing behind its first point
    open_end: bool = False  # ... ends inside another road: paint nothing beyond its last point
    verge_m: float = 0.0  # terrain strip between the road (or parking) edge and the sidewalk

    @property
    def arc_m(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points_xy, axis=0), axis=1))])

    def at(self, s_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(point (2,), unit tangent (2,)) at arc length s (clamped to the road)."""
        arc = self.arc_m
        s = float(np.clip(s_m, 0, arc[-1]))
        p = np.array([np.interp(s, arc, self.points_xy[:, 0]), np.interp(s, arc, self.points_xy[:, 1])])
        k = int(np.clip(np.searchsorted(arc, s), 1, len(arc) - 1))
        t = self.points_xy[k] - self.points_xy[k - 1]
        return p, t / (np.linalg.norm(t) + 1e-12)

    @property
    def outer_m(self) -> float:
        """Distance from the centreline to the outer edge of the sidewalk."""
        return self.half_width_m + self.parking_m + self.verge_m + self.sidewalk_m


def polyline(start_xy, heading_rad: float, pieces: list[tuple], step_m: float = 0.5) -> np.ndarray:
    """Chain of ("line", length) and ("arc", radius, signed angle) pieces -> (P, 2) points."""
    pts = [np.asarray(start_xy, dtype=np.float64)]
    h = heading_rad
    for piece in pieces:
        if piece[0] == "line":
            n = max(1, int(np.ceil(piece[1] / step_m)))
            for _ in range(n):
                pts.append(pts[-1] + (piece[1] / n) * np.array([np.cos(h), np.sin(h)]))
        elif piece[0] == "arc":
            radius, angle = piece[1], piece[2]
            n = max(1, int(np.ceil(abs(angle) * radius / step_m)))
            for _ in range(n):
                h_mid = h + 0.5 * angle / n
                chord = 2 * radius * np.sin(abs(angle) / n / 2)
                pts.append(pts[-1] + chord * np.array([np.cos(h_mid), np.sin(h_mid)]))
                h += angle / n
        else:
            raise ValueError(f"unknown polyline piece {piece[0]!r}")
    return np.asarray(pts)


def offset_polyline(points_xy: np.ndarray, offset_m: float) -> np.ndarray:
    """Shift a polyline sideways by offset_m (positive = left of travel direction)."""
    t = np.gradient(points_xy, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
    return points_xy + offset_m * np.stack([-t[:, 1], t[:, 0]], axis=1)


def rasterize_roads(
    roads: list[Road],
    extent_xy: tuple[float, float, float, float],
    res_m: float = 0.2,
    lots: list[np.ndarray] | None = None,
    other_ground: list[np.ndarray] | None = None,
) -> tuple[SurfaceMap, np.ndarray]:
    """Roads (+ parking lots, other-ground patches as (4, 2) polygons) -> (surface map, (H, W) code raster)."""
    x0, x1, y0, y1 = extent_xy
    h, w = int(round((x1 - x0) / res_m)), int(round((y1 - y0) / res_m))
    code = np.zeros((h, w), dtype=np.uint8)
    road_count = np.zeros((h, w), dtype=np.uint8)
    marking = np.zeros((h, w), dtype=bool)
    for polys, value in ((other_ground or [], _OTHER), (lots or [], _PARKING)):
        for poly in polys:
            code = np.maximum(code, np.where(_polygon_mask(poly, x0, y0, res_m, (h, w)), value, 0).astype(np.uint8))
    for road in roads:
        dense = polyline_resample(road.points_xy, res_m * 0.5)
        r = np.floor((dense[:, 0] - x0) / res_m).astype(np.int64)
        c = np.floor((dense[:, 1] - y0) / res_m).astype(np.int64)
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        if not ok.any():
            continue
        # work in the road's bounding window only
        m = int(np.ceil(road.outer_m / res_m)) + 2
        r0, r1 = max(r[ok].min() - m, 0), min(r[ok].max() + m + 1, h)
        c0, c1 = max(c[ok].min() - m, 0), min(c[ok].max() + m + 1, w)
        center = np.ones((r1 - r0, c1 - c0), dtype=bool)
        arc_img = np.zeros((r1 - r0, c1 - c0))
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
        center[r[ok] - r0, c[ok] - c0] = False
        arc_img[r[ok] - r0, c[ok] - c0] = arc[ok]
        dist, (ir, ic) = ndimage.distance_transform_edt(center, return_indices=True)
        dist = dist * res_m
        cut = _beyond_ends(road, dense, x0 + res_m * (np.arange(r0, r1) + 0.5), y0 + res_m * (np.arange(c0, c1) + 0.5))
        dist[cut] = np.inf
        sub = np.zeros_like(center, dtype=np.uint8)
        sub[dist < road.outer_m] = _SIDEWALK
        if road.verge_m > 0:
            sub[dist < road.half_width_m + road.parking_m + road.verge_m] = _NONE
        sub[dist < road.half_width_m + road.parking_m] = _PARKING
        is_road = dist < road.half_width_m
        sub[is_road] = _ROAD
        win = (slice(r0, r1), slice(c0, c1))
        code[win] = np.maximum(code[win], sub)
        road_count[win] += is_road
        if road.center_marking:
            s_near = arc_img[ir, ic]
            marking[win] |= (dist < 0.11) & ((s_near % 6.0) < 3.0)
    labels = _lut(code)
    labels[marking & (code == _ROAD) & (road_count == 1)] = L.LANE_MARKING
    return SurfaceMap(labels=labels, x0=x0, y0=y0, res_m=res_m), code


def _beyond_ends(road: Road, dense: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(len(xs), len(ys)) bool: pixels behind an open start or beyond an open end of the road."""
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    cut = np.zeros(X.shape, dtype=bool)
    for is_open, p, q in ((road.open_start, dense[0], dense[1]), (road.open_end, dense[-1], dense[-2])):
        if is_open and len(dense) > 1:
            t = (p - q) / (np.linalg.norm(p - q) + 1e-12)  # pointing out of the road at this end
            cut |= (X - p[0]) * t[0] + (Y - p[1]) * t[1] > 0
    return cut


def _lut(code: np.ndarray) -> np.ndarray:
    lut = np.zeros(8, dtype=np.uint16)
    for k, v in _CODE_LABEL.items():
        lut[k] = v
    return lut[code]


def polyline_resample(points_xy: np.ndarray, step_m: float) -> np.ndarray:
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_xy, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1] + 1e-9, step_m)
    return np.stack([np.interp(s, arc, points_xy[:, 0]), np.interp(s, arc, points_xy[:, 1])], axis=1)


def _polygon_mask(poly: np.ndarray, x0: float, y0: float, res_m: float, shape: tuple[int, int]) -> np.ndarray:
    """Convex polygon (K, 2) -> (H, W) bool raster (pixel centres inside), computed in its bounding box."""
    h, w = shape
    out = np.zeros(shape, dtype=bool)
    r0 = max(int(np.floor((poly[:, 0].min() - x0) / res_m)), 0)
    r1 = min(int(np.ceil((poly[:, 0].max() - x0) / res_m)) + 1, h)
    c0 = max(int(np.floor((poly[:, 1].min() - y0) / res_m)), 0)
    c1 = min(int(np.ceil((poly[:, 1].max() - y0) / res_m)) + 1, w)
    if r1 <= r0 or c1 <= c0:
        return out
    xs = x0 + res_m * (np.arange(r0, r1) + 0.5)
    ys = y0 + res_m * (np.arange(c0, c1) + 0.5)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    inside = np.ones(X.shape, dtype=bool)
    sign = np.sign(_cross2(poly[1] - poly[0], poly[2] - poly[1]))
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        inside &= sign * ((b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0])) >= 0
    out[r0:r1, c0:c1] = inside
    return out


def _cross2(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])
