"""Depth image -> filtered points above the table -> heightmap -> block segments (§4.2).

The steps of the paper's depth pipeline that do not depend on the piece models:
  1. height of every pixel's point above the table plane (one multiply-add per pixel,
     using the camera pose from forward kinematics);
  2. spike and flying-pixel removal in image space: a pixel is dropped when its depth
     is not supported by its 8 neighbours (nearer than all of them, farther than all,
     or strictly between a nearer and a farther one by more than the noise allows) --
     the "k-nearest-neighbour filter in depth space", done with OpenCV min/max filters
     so that it costs a few milliseconds for a 640 x 480 view;
  3. a 2D occupancy heightmap on the table plane, opened (specks) and closed (the holes
     and occlusion shadows that split one block into several);
  4. connected components -> the points of each segment.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the config field types.
from dataclasses import dataclass

import cv2
import numpy as np

from soma_drake.perception.camera import View, normalized_grid

_NEIGHBOURS = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.uint8)
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=np.uint8)


@dataclass
class HeightmapConfig:
    """Parameters of the view-level steps (metres unless said otherwise)."""

    min_height: float = 0.010         # points below this belong to the table
    noise_per_m2: float = 0.0064      # depth 1-sigma / z^2 of the camera (D405: ~0.0064)
    spike_tolerance: float = 0.003    # m, added to 3 sigma for the neighbour test
    grid: float = 0.002               # heightmap cell, m
    close_gap: float = 0.012          # gaps narrower than this inside one block are closed
    open_size: float = 0.004          # specks smaller than this are removed
    min_area: float = 0.00025         # m^2; smaller segments are noise (a unit face is 0.000625)


@dataclass
class ViewGeometry:
    """A view's depth image turned into heights, filtered validity and ray geometry."""

    view: View
    depth: np.ndarray          # filtered z-depth (0 = none)
    height: np.ndarray         # height above the table, NaN where no depth
    dz: np.ndarray             # per-pixel T-frame z component of the ray (per unit depth)
    crop: tuple[int, int, int, int]  # (v0, v1, u0, u1) region holding above-table pixels
    above_v: np.ndarray        # rows of the (filtered) pixels above the table
    above_u: np.ndarray        # their columns

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(n, 3) T-frame ray directions (C-frame z = 1) through sub-pixel (u, v)."""
        intr = self.view.intrinsics
        xn = (np.asarray(u, float) - intr.cx) / intr.fx
        yn = (np.asarray(v, float) - intr.cy) / intr.fy
        R = self.view.X_TC[:3, :3]
        out = np.empty((len(xn), 3))
        for i in range(3):      # R @ (xn, yn, 1) column by column: no (n, 3) temporaries
            out[:, i] = R[i, 0] * xn + R[i, 1] * yn + R[i, 2]
        return out

    def points(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(n, 3) T-frame points of integer pixels (u, v) from the filtered depth."""
        d = np.ravel(self.depth).take(v * self.depth.shape[1] + u).astype(float)
        p = self.rays(u, v)
        p *= d[:, None]
        p += self.view.X_TC[:3, 3]
        return p

    def on_plane(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(n, 2) table xy where the rays through (u, v) cross the planes at heights z."""
        r = self.rays(u, v)
        p = self.view.X_TC[:3, 3]
        t = (z - p[2]) / r[:, 2]
        return p[:2] + t[:, None] * r[:, :2]


def depth_geometry(view: View, config: HeightmapConfig) -> ViewGeometry:
    """Heights above the table and spike-filtered depth of one view."""
    intr = view.intrinsics
    depth = view.depth
    H, W = depth.shape
    xn, yn = normalized_grid(intr)
    R = view.X_TC[:3, :3].astype(np.float32)
    pz = np.float32(view.X_TC[2, 3])
    # An outer sum, not a broadcast expression: 10x faster for a 640 x 480 image.
    dz = np.add.outer(R[2, 1] * yn + R[2, 2], R[2, 0] * xn)
    height = depth * dz
    height += pz
    height[depth <= 0] = np.nan
    v, u = _nonzero(height > config.min_height)
    if len(v) == 0:
        return ViewGeometry(view, depth, height, dz, (0, 0, 0, 0), v, u)
    v0, v1 = max(int(v.min()) - 3, 0), min(int(v.max()) + 4, H)
    u0, u1 = max(int(u.min()) - 3, 0), min(int(u.max()) + 4, W)
    # Spikes and flying pixels matter only where they rise above the table.
    nmin, nmax = neighbour_range(depth[v0:v1, u0:u1])
    fc = (v - v0) * (u1 - u0) + (u - u0)    # flat indices: take is faster than [v, u]
    bad = unsupported(np.ravel(depth).take(v * W + u), nmin.reshape(-1).take(fc),
                      nmax.reshape(-1).take(fc), config)
    if bad.any():
        depth = depth.copy()
        depth[v[bad], u[bad]] = 0.0
        height[v[bad], u[bad]] = np.nan
        v, u = v[~bad], u[~bad]
    return ViewGeometry(view, depth, height, dz, (v0, v1, u0, u1), v, u)


def _nonzero(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the true pixels of a 2D mask, in row-major order (as np.nonzero)."""
    pts = cv2.findNonZero(mask.view(np.uint8))     # several times faster than np.nonzero
    if pts is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pts = pts.reshape(-1, 2).astype(np.int64)
    return pts[:, 1], pts[:, 0]


def neighbour_range(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the smallest and largest valid depth among its 8 neighbours."""
    # far = depth where valid, 100 m elsewhere (OpenCV: several times faster than np.where).
    _, missing = cv2.threshold(depth, 0.0, 100.0, cv2.THRESH_BINARY_INV)
    far = cv2.add(depth, missing)
    nmin = cv2.erode(far, _NEIGHBOURS, borderType=cv2.BORDER_REPLICATE)
    nmax = cv2.dilate(depth, _NEIGHBOURS, borderType=cv2.BORDER_REPLICATE)
    return nmin, nmax


def unsupported(d: np.ndarray, nmin: np.ndarray, nmax: np.ndarray, config: HeightmapConfig) -> np.ndarray:
    """True where depth d is nearer than all its neighbours, farther than all, or strictly
    between a nearer and a farther one, by more than the noise allows."""
    tau = np.float32(config.spike_tolerance) + np.float32(3.0 * config.noise_per_m2) * d * d
    spike = (d < nmin - tau) | ((d > nmax + tau) & (nmax > 0))
    flying = (d - nmin > tau) & (nmax - d > tau)
    return (d > 0) & (spike | flying)


def remove_spikes(depth: np.ndarray, config: HeightmapConfig) -> np.ndarray:
    """Mask of pixels whose depth its 8 neighbours do not support (spikes, flying pixels)."""
    nmin, nmax = neighbour_range(depth)
    return unsupported(depth, nmin, nmax, config)


@dataclass
class Segment:
    """The pixels and points of one connected region above the table in one view."""

    index: int
    u: np.ndarray
    v: np.ndarray
    points: np.ndarray         # (n, 3) in T
    truncated: bool            # touches the image border
    occluded: bool = False     # borders, in the image, a nearer object of another segment


@dataclass
class Heightmap:
    """Occupancy grid of the points above the table and its segments."""

    origin: np.ndarray         # xy of grid cell (0, 0)'s corner
    grid: float
    labels: np.ndarray         # (rows, cols) int32, 0 = free, k = segment k
    segments: list[Segment]

    def segment_at(self, xy: np.ndarray) -> np.ndarray:
        """Segment index (0 = none) of table points xy (n, 2)."""
        ij = np.floor((xy - self.origin) / self.grid).astype(np.int64)
        rows, cols = self.labels.shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < cols) & (ij[:, 1] >= 0) & (ij[:, 1] < rows)
        out = np.zeros(len(xy), dtype=np.int32)
        out[ok] = self.labels[ij[ok, 1], ij[ok, 0]]
        return out


def build_heightmap(geom: ViewGeometry, config: HeightmapConfig) -> Heightmap:
    """Segments the points above the table into connected regions on the table plane."""
    v, u = geom.above_v, geom.above_u
    if len(u) == 0:
        return Heightmap(np.zeros(2), config.grid, np.zeros((1, 1), np.int32), [])
    pts = geom.points(u, v)
    margin = config.close_gap * 2
    # Column by column: NumPy's axis-0 reductions of (n, 2) arrays are ~30x slower.
    origin = np.array([pts[:, 0].min(), pts[:, 1].min()]) - margin
    ix = np.floor((pts[:, 0] - origin[0]) / config.grid).astype(np.int64)
    iy = np.floor((pts[:, 1] - origin[1]) / config.grid).astype(np.int64)
    pad = int(np.ceil(margin / config.grid)) + 1
    cols, rows = int(ix.max()) + pad, int(iy.max()) + pad
    occ = np.zeros((rows, cols), dtype=np.uint8)
    occ[iy, ix] = 1
    # Odd kernels: an even one shifts the region by a cell between erosion and dilation.
    k_open = 2 * int(round(config.open_size / config.grid / 2)) + 1
    k_close = 2 * int(round(config.close_gap / config.grid / 2)) + 1
    occ = cv2.morphologyEx(occ, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_close, k_close)))
    occ = cv2.morphologyEx(occ, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_open, k_open)))
    # Areas by a histogram of the labels: the bounding boxes and centroids that
    # connectedComponentsWithStats also computes cost twice as much as all of this.
    n, labels = cv2.connectedComponents(occ, connectivity=8)
    min_cells = config.min_area / config.grid ** 2
    big = np.bincount(labels.ravel(), minlength=n) >= min_cells
    big[0] = False                          # the background
    k = int(big.sum())
    if k < n - 1:                           # (a full-grid look-up: only when needed)
        keep = np.where(big, np.cumsum(big), 0).astype(np.int32)   # renumbered 1..k
        labels = keep[labels]
    seg_of_point = labels[iy, ix]
    H, W = geom.depth.shape
    occluded = _occluded_segments(geom, u, v, seg_of_point, k)
    # Few segments: a 16-bit key makes NumPy's stable sort a radix sort.
    order = np.argsort(seg_of_point.astype(np.uint16) if k < 2 ** 16 else seg_of_point, kind="stable")
    bounds = np.searchsorted(seg_of_point[order], np.arange(k + 2))
    segments = []
    for s in range(1, k + 1):
        idx = order[bounds[s]:bounds[s + 1]]
        if len(idx) == 0:
            continue
        us, vs = u[idx], v[idx]
        truncated = bool((us.min() <= 0) or (vs.min() <= 0) or (us.max() >= W - 1) or (vs.max() >= H - 1))
        # take: several times faster than fancy indexing for rows of an (n, 3) array.
        segments.append(Segment(s, us, vs, pts.take(idx, axis=0), truncated, bool(occluded[s])))
    return Heightmap(origin, config.grid, labels, segments)


def _occluded_segments(geom: ViewGeometry, u: np.ndarray, v: np.ndarray, seg: np.ndarray, k: int,
                       step: float = 0.005) -> np.ndarray:
    """(k + 1,) flags: segment s has an image neighbour of another segment that is
    nearer to the camera by more than `step` (part of s may be hidden behind it)."""
    v0, v1, u0, u1 = geom.crop
    hc, wc = v1 - v0, u1 - u0
    vc, uc = v - v0, u - u0
    fc = vc * wc + uc                       # flat index in the crop
    ids = np.zeros(hc * wc, dtype=np.int32)
    ids[fc] = seg
    depth = np.ravel(geom.depth)
    W = geom.depth.shape[1]
    f = v * W + u                           # flat index in the image
    za = depth.take(f)
    flags = np.zeros(k + 1, dtype=bool)
    # Each pair of 4-neighbours of two segments, from its left (upper) pixel: only the
    # segments' pixels are visited, not the whole crop (flat indices: several times
    # faster than 2D fancy indexing).
    for step_c, step_f, inside in ((1, 1, uc + 1 < wc), (wc, W, vc + 1 < hc)):
        ia, qc, qf, zq = seg, fc, f, za
        if not inside.all():                # (only at a crop clipped by the image)
            ia, qc, qf, zq = ia[inside], qc[inside], qf[inside], zq[inside]
        ib = ids.take(qc + step_c)
        diff = (ia != ib) & (ia > 0) & (ib > 0)
        if not diff.any():
            continue
        ia, ib, zq = ia[diff], ib[diff], zq[diff]
        zb = depth.take(qf[diff] + step_f)
        flags[ia[zb < zq - step]] = True
        flags[ib[zq < zb - step]] = True
    flags[0] = False
    return flags


@dataclass
class EdgePoints:
    """Sub-pixel outline points of the top faces of a view, in T (see `top_face_edges`)."""

    xy: np.ndarray        # (n, 2)
    level: np.ndarray     # (n,) top-face height level in cells
    normal: np.ndarray    # (n, 2) outward direction (from the face towards the drop)
    segment: np.ndarray   # (n,) heightmap segment index


def top_face_edges(geom: ViewGeometry, hm: Heightmap, unit: float, config: HeightmapConfig,
                   drop: float = 0.3, max_side_px: float = 0.3) -> EdgePoints:
    """Where a top face at level k ends above something lower (a drop edge).

    For a top-face pixel p (height within the noise of k * unit) whose 4-neighbour q is
    lower by more than `drop` * unit (or missing, with the next pixel lower), the edge
    lies between the two rays; its point is where the ray through the sub-pixel
    midpoint of p and q crosses the plane z = k * unit. The depth noise only enters
    through the classification, so the outline is as sharp as the pixel grid.
    """
    v0, v1, u0, u1 = geom.crop
    empty = EdgePoints(np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int32))
    if v1 - v0 < 5 or u1 - u0 < 5:
        return empty
    h = geom.height[v0:v1, u0:u1]
    d = geom.depth[v0:v1, u0:u1]
    av, au = geom.above_v - v0, geom.above_u - u0
    f_above = geom.above_v * geom.depth.shape[1] + geom.above_u    # flat: take is faster
    ha, da = np.ravel(geom.height).take(f_above), np.ravel(geom.depth).take(f_above)
    la = np.rint(ha / unit)
    tol = np.float32(0.002) + np.float32(3.0 * config.noise_per_m2) * da * da
    is_top = (la >= 1) & (np.abs(ha - la * unit) < np.minimum(tol, np.float32(0.3 * unit)))
    fc = av * (u1 - u0) + au                # flat indices in the crop
    top8 = np.zeros(h.shape, dtype=np.uint8)
    top8.reshape(-1)[fc[is_top]] = 1
    level = np.zeros(h.shape, dtype=np.float32)
    level.reshape(-1)[fc] = la
    # Only pixels on the border of the top faces can start an edge.
    border = cv2.subtract(top8, cv2.erode(top8, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0))
    py, px = _nonzero(border[2:-2, 2:-2].view(bool))
    py += 2
    px += 2
    if len(py) == 0:
        return empty
    hh = h
    valid = d > 0
    lv = level[py, px]
    lim = (lv - drop) * unit
    out_uv, out_mid, out_lvl = [], [], []
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        qy, qx = py + dv, px + du
        q2y, q2x = py + 2 * dv, px + 2 * du
        q_valid = valid[qy, qx]
        q_low = q_valid & (hh[qy, qx] < lim)
        q_miss = ~q_valid & valid[q2y, q2x] & (hh[q2y, q2x] < lim)
        for cond, frac in ((q_low, 0.5), (q_miss, 1.0)):
            k = np.flatnonzero(cond)
            if len(k) == 0:
                continue
            pu = px[k] + u0
            pv = py[k] + v0
            out_uv.append(np.stack([pu, pv], axis=1))
            out_mid.append(np.stack([pu + frac * du, pv + frac * dv], axis=1).astype(float))
            out_lvl.append(lv[k])
    if not out_uv:
        return empty
    uv = np.concatenate(out_uv)
    mid = np.concatenate(out_mid)
    lvl = np.concatenate(out_lvl).astype(np.int64)
    z = lvl * unit
    xy = geom.on_plane(mid[:, 0], mid[:, 1], z)
    p_xy = geom.on_plane(uv[:, 0].astype(float), uv[:, 1].astype(float), z)
    n = xy - p_xy
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    # Keep sharp edges only: where the side face below the edge is hidden from the
    # camera (or seen so edge-on that it covers under `max_side_px` pixels). Where the
    # side face is visible, its upper pixels pass for the top face within the noise
    # and would pull the outline outwards.
    cam = geom.view.X_TC[:3, 3]
    facing = -np.einsum("nk,nk->n", n, xy - cam[:2])
    z_cam = np.maximum(cam[2] - z, 1e-3)
    side_px = geom.view.intrinsics.fx * unit * np.maximum(facing, 0.0) / z_cam ** 2
    sharp = side_px < max_side_px
    seg = hm.segment_at(p_xy)
    return EdgePoints(xy[sharp], lvl[sharp], n[sharp], seg[sharp])
