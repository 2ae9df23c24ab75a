"""A non-learned baseline: extend the visible road geometrically, the way a robotics engineer would.

The network must beat this, or it earns nothing. It lives in the contract package because served
models may also use it: a manifest's `fusion` (terrain_spec/fusion.py) keeps the baseline's points
where the network agrees with them, so the service runs it beside the network (numpy + scipy).

Same call shape as the model: a raw scan (N, 4) -> predicted points (K, 3), K <= n_points, sensor
frame, metres. It works on the 0.2 m bird's-eye-view grid of the scene-completion volume (docs/contracts.md):

1. Visible road. Scan-only variant (what a deployed robot has, no labels): RANSAC ground plane,
   ground points = within `ground_band_m` of it, a column is road-like when it holds ground points
   and no obstacle point (`obstacle_min_m` .. `obstacle_max_m` above the plane); keep the connected
   region the vehicle stands on. It cannot tell road from a sidewalk at curb height, so it is
   over-inclusive. Privileged variant (`predict_from_road`): the labelled road points X of the scan
   instead, an upper bound on what better segmentation could give.
2. Close gaps (morphological closing): holes behind parked cars, between far lidar rings.
3. Extrapolate: every road pixel on the frontier to unobserved space casts a ray along the local
   dominant road direction (principal axis of the road pixels in a window around it, used only
   where the road is elongated and the pixel sits at its end, not its side), until the ray leaves
   the volume or meets an observed non-road column (a wall, a car, a verge). Rays from the whole
   width of a road end form a strip of the observed width: straight roads continue beyond range,
   the visible stubs of side roads continue into the occlusion.
4. Output cells = (closed road | rays), minus the d_y buffer around the visible road points (the
   same rule that made Y = G minus X), as pixel centres on the ground plane, farthest-point
   subsampled to at most `n_points`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from terrain_spec.baseline_config import BaselineConfig
from terrain_spec.grid import (
    BEV_ORIGIN_XY_M,
    BEV_PIXEL_M,
    BEV_SHAPE,
    VOLUME_MAX_M,
    VOLUME_MIN_M,
    bev_pixels,
    pixels_image,
    rasterize,
)


@dataclass(frozen=True)
class Plane:
    """Ground plane z = a x + b y + c (metres)."""

    a: float
    b: float
    c: float

    def z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.a * x + self.b * y + self.c


def _disk(r: int) -> np.ndarray:
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy) <= r * r


def _disk_dilation(img: np.ndarray, r2: int) -> np.ndarray:
    """(H, W) bool -> its dilation by the disk x^2 + y^2 <= r2 (px^2); nothing outside the image is set.

    The disk is a stack of horizontal runs, half-width isqrt(r2 - dy^2) at row offset dy; a run is a
    window sum of the row's cumulative sum, and the stack is an OR of row-shifted images. Exact, and
    about 10x faster than a Euclidean distance transform for the 3 m closings (1.6 against 16 ms per
    closing on 256 x 256 here): the baseline's largest cost was those transforms."""
    r = math.isqrt(r2)
    h, w = img.shape
    csum = np.zeros((h, w + 2 * r + 1), dtype=np.int32)  # csum[:, k] = sum of img[:, : k - r]
    np.cumsum(img, axis=1, dtype=np.int32, out=csum[:, r + 1 : w + r + 1])
    csum[:, w + r + 1 :] = csum[:, w + r : w + r + 1]
    out = np.zeros_like(img, dtype=bool)
    runs: dict[int, np.ndarray] = {}
    for dy in range(-r, r + 1):
        half = math.isqrt(r2 - dy * dy)
        run = runs.get(half)
        if run is None:  # any(img[:, j - half : j + half + 1]) for every column j
            run = runs[half] = csum[:, r + 1 + half : r + 1 + half + w] != csum[:, r - half : r - half + w]
        if dy >= 0:
            out[: h - dy] |= run[dy:]
        else:
            out[-dy:] |= run[: h + dy]
    return out


def _closing(mask: np.ndarray, r: int) -> np.ndarray:
    """Morphological closing with a disk of radius `r` px (x^2 + y^2 <= r^2); the border is padded so
    regions touching it are kept (the erosion is the complement's dilation)."""
    if r <= 0:
        return mask.copy()
    padded = np.pad(mask, r + 1)
    if not padded.any():
        return mask.copy()
    closed = ~_disk_dilation(~_disk_dilation(padded, r * r), r * r)
    return closed[r + 1 : -(r + 1), r + 1 : -(r + 1)] | mask


def _min_sq_distance_px(distance_m: float) -> int:
    """The least integer d^2 (px^2) whose Euclidean distance, computed as `sqrt(d^2) * BEV_PIXEL_M` in
    float64 (a distance transform's arithmetic), is >= distance_m: pixels nearer than that are the
    dilation by the disk x^2 + y^2 <= d^2 - 1."""
    if distance_m <= 0:
        return 0
    s = math.ceil((distance_m / BEV_PIXEL_M) ** 2)
    while s > 0 and np.sqrt(float(s - 1)) * BEV_PIXEL_M >= distance_m:
        s -= 1
    while np.sqrt(float(s)) * BEV_PIXEL_M < distance_m:
        s += 1
    return s


def _rasterize(points_xyz: np.ndarray) -> np.ndarray:
    return rasterize(np.asarray(points_xyz).reshape(-1, 3))


def fit_plane_lstsq(points_xyz: np.ndarray) -> Plane:
    """Least-squares plane z = a x + b y + c through (N >= 3, 3) points; flat z = median if degenerate."""
    if len(points_xyz) < 3:
        return Plane(0.0, 0.0, float(np.median(points_xyz[:, 2])) if len(points_xyz) else -1.73)
    A = np.column_stack([points_xyz[:, 0], points_xyz[:, 1], np.ones(len(points_xyz))])
    coef, *_ = np.linalg.lstsq(A, points_xyz[:, 2], rcond=None)
    return Plane(float(coef[0]), float(coef[1]), float(coef[2]))


def _lowest_per_column(points_xyz: np.ndarray) -> np.ndarray:
    """(N, 3) -> (C, 3): the lowest point of every occupied 1 m column, columns in ascending (x, y) cell
    order, ties in z to the first in scan order: a lexsort's answer without its sort (10.5 -> 1.3 ms on
    KITTI scans)."""
    # per axis, contiguous: a min over axis 0 of an (N, 2) array is strided and 8x slower
    cx = np.floor(points_xyz[:, 0]).astype(np.int64)
    cy = np.floor(points_xyz[:, 1]).astype(np.int64)
    cx -= cx.min()
    cy -= cy.min()
    nx, ny = int(cx.max()) + 1, int(cy.max()) + 1
    if nx * ny > max(4 * len(cx), 1 << 16):  # far-flung points: sort instead
        key = (cx << 32) + cy
        order = np.lexsort((points_xyz[:, 2], key))
        first_in_column = np.ones(len(order), dtype=bool)
        first_in_column[1:] = key[order][1:] != key[order][:-1]
        return points_xyz[order[first_in_column]]
    column = cx * ny + cy  # ascending in (x cell, y cell), as the sort's key
    z = points_xyz[:, 2]
    z_min = np.full(nx * ny, np.inf)
    np.minimum.at(z_min, column, z)
    lowest = np.flatnonzero(z == z_min[column])
    first = np.full(z_min.shape, len(z))
    np.minimum.at(first, column[lowest], lowest)
    return points_xyz[first[first < len(z)]]


def fit_ground_plane(points_xyz: np.ndarray, cfg: BaselineConfig) -> Plane:
    """RANSAC ground plane from the lowest point of every 1 m column (ground dominates those)."""
    if len(points_xyz) == 0:
        return Plane(0.0, 0.0, -1.73)  # KITTI's sensor height above the road
    low = _lowest_per_column(points_xyz)  # (C, 3)
    if len(low) < 3:
        return fit_plane_lstsq(low)
    rng = np.random.default_rng(cfg.seed)
    # All candidate planes at once; the draws, the arithmetic and the choice (the first with the most
    # inliers) are the loop's, so the plane is the same to the bit (15.8 -> 12.0 ms on KITTI scans).
    p = low[np.stack([rng.choice(len(low), 3, replace=False) for _ in range(cfg.ransac_iters)])]  # (I, 3, 3)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # (I, 3) normals
    norm = np.array([np.linalg.norm(v) for v in n])
    ok = ~((np.abs(n[:, 2]) < 0.9 * norm) | (n[:, 2] == 0))  # reject planes tilted > ~25 deg
    if not ok.any():
        return fit_plane_lstsq(low)
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = -n[:, 0] / n[:, 2], -n[:, 1] / n[:, 2]
        c = np.array([float(pi[0] @ ni / ni[2]) if k else 0.0 for pi, ni, k in zip(p, n, ok, strict=True)])
    with np.errstate(invalid="ignore"):  # the rejected (vertical) candidates' NaN rows are never chosen
        z = a[:, None] * low[None, :, 0] + b[:, None] * low[None, :, 1] + c[:, None]  # (I, C), as Plane.z
        inliers = np.where(ok, np.sum(np.abs(low[None, :, 2] - z) < cfg.ground_band_m, axis=1), -1)
    i = int(np.argmax(inliers))
    best = Plane(float(a[i]), float(b[i]), float(c[i]))
    keep = np.abs(low[:, 2] - best.z(low[:, 0], low[:, 1])) < cfg.ground_band_m
    return fit_plane_lstsq(low[keep])


class _Pixels:
    """The BEV pixels of a scan's (N, 3) points, computed once: the rasters of any subset of them
    (a mask over the points) are the same images as `rasterize` of that subset."""

    def __init__(self, pts: np.ndarray) -> None:
        self.i, self.j, self.inside = bev_pixels(pts)

    def image(self, mask: np.ndarray | None = None) -> np.ndarray:
        return pixels_image(self.i, self.j, self.inside if mask is None else self.inside & mask)


def segment_road(scan_xyz: np.ndarray, cfg: BaselineConfig) -> tuple[np.ndarray, np.ndarray, Plane]:
    """Label-free visible road: ((N_road, 3) road-like points, (256, 256) observed-non-road, plane)."""
    pts = GeometricBaseline._points_in_volume(scan_xyz)
    road, observed_nonroad, plane, _ = _segment_in_volume(pts, _Pixels(pts), cfg)
    return pts[road], observed_nonroad, plane


def _segment_in_volume(
    pts: np.ndarray, px: _Pixels, cfg: BaselineConfig
) -> tuple[np.ndarray, np.ndarray, Plane, np.ndarray | None]:
    """(N, 3) float64 points inside the volume and their pixels -> ((N,) bool road-like, (256, 256)
    observed non-road, ground plane, (N,) heights above it in metres or None where it was refused)."""
    plane = fit_ground_plane(pts, cfg)
    if not cfg.sensor_height_m[0] <= -plane.c <= cfg.sensor_height_m[1]:  # no ground under the vehicle
        return np.zeros(len(pts), dtype=bool), px.image(), plane, None
    h = pts[:, 2] - plane.z(pts[:, 0], pts[:, 1])
    ground = np.abs(h) < cfg.ground_band_m
    obstacle = px.image((h >= cfg.obstacle_min_m) & (h <= cfg.obstacle_max_m))
    road_px = px.image(ground) & ~obstacle
    # The region the vehicle stands on: components of the closed road-like mask near the sensor.
    labels, n = ndimage.label(_closing(road_px, cfg.closing_radius_px), structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return np.zeros(len(pts), dtype=bool), obstacle, plane, h
    near = labels[: int(8.0 / BEV_PIXEL_M), int(-3.0 / BEV_PIXEL_M) + 128 : int(3.0 / BEV_PIXEL_M) + 128]
    ids = np.unique(near[near > 0])
    if ids.size == 0:
        ids = np.array([1 + int(np.argmax(np.bincount(labels.ravel())[1:]))])
    region = np.isin(labels, ids)
    keep = ground & px.inside
    keep[keep] = region[px.i[keep], px.j[keep]] & ~obstacle[px.i[keep], px.j[keep]]
    observed_nonroad = (px.image() & ~region) | obstacle
    return keep, observed_nonroad, plane, h


def _local_centroid(road: np.ndarray, window_px: int) -> np.ndarray:
    """(H, W, 2) px: centroid of the road pixels in a `window_px` box around every pixel."""
    f = road.astype(np.float64)
    ii, jj = np.mgrid[0 : road.shape[0], 0 : road.shape[1]].astype(np.float64)
    s0 = np.maximum(ndimage.uniform_filter(f, size=window_px, mode="constant"), 1e-12)
    mi = ndimage.uniform_filter(f * ii, size=window_px, mode="constant") / s0
    mj = ndimage.uniform_filter(f * jj, size=window_px, mode="constant") / s0
    return np.stack([mi, mj], axis=-1)


def dominant_directions(road: np.ndarray, observed_nonroad: np.ndarray, cfg: BaselineConfig) -> np.ndarray:
    """(D, 2) unit vectors in (i, j) pixel axes: the road's dominant directions, D <= cfg.max_directions.

    A Hough-style orientation histogram of the road's edges against observed non-road (curbs, walls,
    parked cars: the edges that run along a road), weighted by gradient strength. The edges to
    unobserved space are left out, since they are where the view ends, not where the road does. With
    too few such edges, every boundary pixel of the road votes.
    """
    smooth = ndimage.gaussian_filter(road.astype(np.float64), 1.5)
    gi, gj = ndimage.sobel(smooth, 0), ndimage.sobel(smooth, 1)
    edge = road & ndimage.binary_dilation(observed_nonroad, iterations=2)
    if edge.sum() < 20:
        edge = road & ~ndimage.binary_erosion(road)
    if not edge.any():
        return np.empty((0, 2))
    # road direction = perpendicular to the mask gradient, as an axis (mod 180 deg)
    ang = np.mod(np.arctan2(gj[edge], gi[edge]) + np.pi / 2, np.pi)
    n_bins = int(round(180 / cfg.direction_bin_deg))
    bins = np.minimum((ang / np.pi * n_bins).astype(np.int64), n_bins - 1)
    hist = np.bincount(bins, weights=np.hypot(gi[edge], gj[edge]), minlength=n_bins)
    hist = 0.25 * np.roll(hist, 1) + 0.5 * hist + 0.25 * np.roll(hist, -1)  # circular smoothing
    if hist.max() <= 0:
        return np.empty((0, 2))
    is_peak = (hist >= np.roll(hist, 1)) & (hist > np.roll(hist, -1)) & (hist >= cfg.min_direction_share * hist.max())
    peaks = np.nonzero(is_peak)[0]
    peaks = peaks[np.argsort(-hist[peaks])][: cfg.max_directions]
    # refine each peak to the weighted axial mean of the edge angles within +-1.5 bins of it
    w = np.hypot(gi[edge], gj[edge])
    theta = []
    for peak in peaks:
        centre = (peak + 0.5) * np.pi / n_bins
        delta = np.mod(ang - centre + np.pi / 2, np.pi) - np.pi / 2  # axial difference in [-90, 90) deg
        near = np.abs(delta) <= 1.5 * np.pi / n_bins
        theta.append(centre + float(np.average(delta[near], weights=w[near])) if w[near].sum() > 0 else centre)
    return np.column_stack([np.cos(theta), np.sin(theta)])


def local_directions(
    road: np.ndarray, observed_nonroad: np.ndarray, unknown: np.ndarray, cfg: BaselineConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the road direction of the nearby road edges: ((H, W, 2) unit vectors in (i, j) px,
    (H, W) bool where the edges agree on one direction).

    Structure tensor of the road mask's gradient at its edges, Gaussian-averaged over
    `cfg.local_sigma_px`; the road runs perpendicular to the dominant gradient, and coherence
    (lambda1 - lambda2) / (lambda1 + lambda2) >= `cfg.min_coherence` says the edges are parallel.
    Follows curves and side-road stubs that one global direction misses.
    """
    smooth = ndimage.gaussian_filter(road.astype(np.float64), 1.5)
    gi, gj = ndimage.sobel(smooth, 0), ndimage.sobel(smooth, 1)
    edge = road & ndimage.binary_dilation(observed_nonroad, iterations=2)
    if edge.sum() < 20:
        edge = road & ~ndimage.binary_erosion(road)  # no kerbs or walls seen: every boundary votes
    else:
        # Keep an edge pixel only where stepping outward across the edge (against the gradient)
        # lands on observed non-road: at the corners of a road's end the gradient points into
        # unobserved space, and those pixels would bend the direction.
        ei, ej = np.nonzero(edge)
        gn = np.maximum(np.hypot(gi[ei, ej], gj[ei, ej]), 1e-12)
        oi = np.clip(np.round(ei - 2.0 * gi[ei, ej] / gn).astype(np.int64), 0, road.shape[0] - 1)
        oj = np.clip(np.round(ej - 2.0 * gj[ei, ej] / gn).astype(np.int64), 0, road.shape[1] - 1)
        edge[ei, ej] = observed_nonroad[oi, oj]
    w = edge.astype(np.float64)
    jii = ndimage.gaussian_filter(w * gi * gi, cfg.local_sigma_px)
    jjj = ndimage.gaussian_filter(w * gj * gj, cfg.local_sigma_px)
    jij = ndimage.gaussian_filter(w * gi * gj, cfg.local_sigma_px)
    trace = jii + jjj
    coherence = np.sqrt((jii - jjj) ** 2 + 4.0 * jij**2) / np.maximum(trace, 1e-12)
    theta = 0.5 * np.arctan2(2.0 * jij, jii - jjj) + np.pi / 2  # gradient orientation + 90 deg
    strong = trace > 1e-3 * max(float(trace.max()), 1e-12)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1), strong & (coherence >= cfg.min_coherence)


def extend_road(road: np.ndarray, observed_nonroad: np.ndarray, unknown: np.ndarray, cfg: BaselineConfig) -> np.ndarray:
    """(256, 256) bool: pixels reached by rays cast from the road's frontier along dominant directions.

    A frontier pixel (road next to unobserved space) casts a ray along a dominant direction (either
    sense) when the direction points away from the local road centroid (cos >= cfg.end_cos: the
    pixel is at a road's end, not its side) and its first step leaves the road into unobserved space.
    """
    frontier = road & ndimage.binary_dilation(unknown & ~road)
    fi, fj = np.nonzero(frontier)
    out = np.zeros_like(road)
    if fi.size == 0:
        return out
    cands = []  # (K, C, 2) candidate directions per frontier pixel, both senses
    if cfg.directions in ("global", "both"):
        dirs = dominant_directions(road, observed_nonroad, cfg)
        if dirs.size:
            cands.append(np.broadcast_to(np.concatenate([dirs, -dirs])[None], (fi.size, 2 * len(dirs), 2)))
    if cfg.directions in ("local", "both"):
        local, coherent = local_directions(road, observed_nonroad, unknown, cfg)
        u = np.where(coherent[fi, fj][:, None], local[fi, fj], np.nan)  # (K, 2); NaN = no local direction
        cands.append(np.stack([u, -u], axis=1))
    if not cands:
        return out
    signed = np.concatenate(cands, axis=1)  # (K, C, 2)
    off = np.column_stack([fi, fj]) - _local_centroid(road, cfg.window_px)[fi, fj]  # (K, 2) px, outward
    off_n = np.maximum(np.linalg.norm(off, axis=1), 1e-9)
    cos = np.einsum("kd,kcd->kc", off, signed) / off_n[:, None]  # (K, C)
    # the first step along the direction must leave the road into unobserved space
    nxt = np.floor(np.column_stack([fi, fj])[:, None, :] + 0.5 + 2.0 * np.nan_to_num(signed)).astype(np.int64)
    nxt_in = (nxt[..., 0] >= 0) & (nxt[..., 0] < road.shape[0]) & (nxt[..., 1] >= 0) & (nxt[..., 1] < road.shape[1])
    ni, nj = np.clip(nxt[..., 0], 0, road.shape[0] - 1), np.clip(nxt[..., 1], 0, road.shape[1] - 1)
    ok = (np.nan_to_num(cos, nan=-1.0) >= cfg.end_cos) & (off_n[:, None] > 1.0)
    ok &= nxt_in & unknown[ni, nj] & ~road[ni, nj]  # (K, C)
    k_idx, c_idx = np.nonzero(ok)
    if k_idx.size == 0:
        return out
    d = signed[k_idx, c_idx]  # (K', 2) unit, pointing outward
    fi, fj = fi[k_idx], fj[k_idx]
    start = np.column_stack([fi, fj]).astype(np.float64) + 0.5  # pixel centres, in px
    reach_px = np.hypot(*road.shape) if cfg.max_extension_m is None else cfg.max_extension_m / BEV_PIXEL_M
    steps = np.arange(1, int(reach_px / 0.7) + 2) * 0.7  # 0.7 px steps to the grid's edge (or the cap)
    pos = start[:, None, :] + steps[None, :, None] * d[:, None, :]  # (K', S, 2)
    pi, pj = np.floor(pos[..., 0]).astype(np.int64), np.floor(pos[..., 1]).astype(np.int64)
    inside = (pi >= 0) & (pi < road.shape[0]) & (pj >= 0) & (pj < road.shape[1])
    ci, cj = np.clip(pi, 0, road.shape[0] - 1), np.clip(pj, 0, road.shape[1] - 1)
    alive = np.cumprod(inside & ~observed_nonroad[ci, cj], axis=1).astype(bool)  # stop at the first block
    out[ci[alive], cj[alive]] = True
    # Close the gaps between diverging rays, then open: a lone ray (a strip < ~1 m wide) is noise.
    strips = ndimage.binary_opening(_closing(out, 2), structure=_disk(cfg.min_strip_radius_px))
    return strips & ~observed_nonroad


def _cells_to_points(cells: np.ndarray, plane: Plane, n_points: int) -> np.ndarray:
    ci, cj = np.nonzero(cells)
    x = BEV_ORIGIN_XY_M[0] + BEV_PIXEL_M * (ci + 0.5)
    y = BEV_ORIGIN_XY_M[1] + BEV_PIXEL_M * (cj + 0.5)
    pts = np.column_stack([x, y, plane.z(x, y)]).astype(np.float32)
    if len(pts) > n_points:
        import fpsample

        flat = np.ascontiguousarray(np.column_stack([x, y, np.zeros_like(x)]), dtype=np.float32)
        height = min(7, len(pts).bit_length() - 1)  # fpsample needs 2^h <= the cells (a small n_points, few cells)
        pts = pts[np.asarray(fpsample.bucket_fps_kdline_sampling(flat, n_points, height, start_idx=0), dtype=np.int64)]
    return pts


class GeometricBaseline:
    """Scan (N, 3+) -> predicted road points (K, 3) float32, K <= cfg.n_points; deterministic."""

    name = "baseline-geometric"

    def __init__(self, config: BaselineConfig | None = None) -> None:
        self.config = config or BaselineConfig()

    def __call__(self, scan: np.ndarray) -> np.ndarray:
        return self.predict(scan)

    def predict(self, scan: np.ndarray) -> np.ndarray:
        """Label-free: the visible road comes from ground segmentation of the scan itself."""
        return self._predict(scan, with_nonroad=False)[0]

    def predict_with_nonroad(self, scan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`predict`'s points and the (256, 256) bool pixels where the scan sees something that is not
        road: a return off the road region, or one above the ground band (`ground_band_m` up to
        `obstacle_max_m` above the ground plane: a curb's top, a bush, a car). No road can be there (a
        fusion's veto, terrain_spec/fusion.py); returns higher up (a tree's crown) and below the plane
        say nothing. Where the scan shows no road at all (no ground plane at the sensor's height, say), it
        cannot tell road from anything else, and no pixel is named."""
        points, nonroad = self._predict(scan, with_nonroad=True)
        assert nonroad is not None
        return points, nonroad

    def _predict(self, scan: np.ndarray, with_nonroad: bool) -> tuple[np.ndarray, np.ndarray | None]:
        cfg = self.config
        pts = self._points_in_volume(scan)
        px = _Pixels(pts)
        road, observed_nonroad, plane, h = _segment_in_volume(pts, px, cfg)
        points = self._extend(px, px.image(road), observed_nonroad, plane)
        if not with_nonroad:
            return points, None
        if h is None or not road.any():
            return points, np.zeros(BEV_SHAPE, dtype=bool)
        return points, observed_nonroad | px.image((h >= cfg.ground_band_m) & (h < cfg.obstacle_max_m))

    def predict_from_road(self, scan: np.ndarray, road_xyz: np.ndarray) -> np.ndarray:
        """Privileged: the visible road is given, e.g. the labelled road points X of a cache sample."""
        px = _Pixels(self._points_in_volume(scan))
        road = np.asarray(road_xyz, dtype=np.float64).reshape(-1, 3)
        road_px = _rasterize(road)
        observed_nonroad = px.image() & ~_closing(road_px, self.config.closing_radius_px)
        return self._extend(px, road_px, observed_nonroad, fit_plane_lstsq(road))

    def _extend(self, px: _Pixels, road_px: np.ndarray, observed_nonroad: np.ndarray, plane: Plane) -> np.ndarray:
        """`px`: the pixels of the scan's points inside the volume; `road_px`: the visible road's."""
        cfg = self.config
        if not road_px.any():
            return np.empty((0, 3), dtype=np.float32)
        road = _closing(road_px, cfg.closing_radius_px) & ~observed_nonroad
        cells = road
        if cfg.directions != "none":  # "none": the closed visible road only, no rays to cast
            cells = road | extend_road(road, observed_nonroad, ~_closing(px.image(), 2), cfg)
        # the d_y buffer: no cell nearer than d_y_m to a visible road pixel
        s = _min_sq_distance_px(cfg.d_y_m)
        if s > 0:
            cells &= ~_disk_dilation(road_px, s - 1)
        return _cells_to_points(cells, plane, cfg.n_points)

    @staticmethod
    def _points_in_volume(scan: np.ndarray) -> np.ndarray:
        """(N, 3+) scan -> its (K, 3) float64 points inside the volume, in scan order. Cropped before the
        float64 copy (half of a KITTI scan lies outside), column by column against float64 bounds: the
        same rows as `inside_volume` of the float64 points; NaN and inf rows are never inside."""
        arr = np.asarray(scan)
        if arr.ndim != 2 or arr.shape[1] < 3:
            raise ValueError(f"expected an (N, 3) or (N, 4) scan, got shape {arr.shape}")
        inside = np.ones(arr.shape[0], dtype=bool)
        for axis, (lo, hi) in enumerate(zip(VOLUME_MIN_M, VOLUME_MAX_M, strict=True)):
            col = arr[:, axis]
            inside &= col >= np.float64(lo)
            inside &= col < np.float64(hi)
        return np.asarray(arr[inside, :3], dtype=np.float64)
