"""Target-shape detection: an example assembly on the table -> its cells (paper §4.2).

"This discretized target array can be directly used for target shape": the top view's
heightmap of the assembly, read into a column-height array in the assembly's rotated
bounding box, gives every column's top cell. What lies under a top cell is not seen
from above: tilted views around the assembly look into arches and overhangs, and a
cell is empty when some view sees through it, occupied when a view sees one of its
faces; a cell no view settles is assumed filled and listed as unobservable, so the
caller knows the shape rests on an assumption.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the config field types.
import logging
import math
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from soma_drake.core.pieces import DEFAULT_UNIT, SOMA, PieceSet
from soma_drake.core.shapes import Shape
from soma_drake.errors import PerceptionError, ShapeError
from soma_drake.perception.camera import View, project
from soma_drake.perception.carving import cell_free_votes
from soma_drake.perception.heightmap import HeightmapConfig, build_heightmap, depth_geometry
from soma_drake.perception.results import PerceptionIssue, TargetObservation

log = logging.getLogger(__name__)

QUARTER = math.pi / 2


@dataclass
class TargetDetectorConfig:
    """Parameters of the target-shape detector."""

    heightmap: HeightmapConfig = field(default_factory=HeightmapConfig)
    unit: float = DEFAULT_UNIT
    cell_margin: float = 0.2       # part of a cell (units) ignored at its borders
    min_cell_points: int = 3
    free_votes: int = 3            # (sample, view) see-throughs that make a cell empty
    max_extent: int = 12           # cells; a larger footprint is not a target assembly


def detect_target_shape(views: View | Sequence[View], pieces: PieceSet = SOMA,
                        config: TargetDetectorConfig | None = None, name: str = "observed") -> TargetObservation:
    """The cells of the assembly seen in `views`; the first view must look from above.

    Raises PerceptionError when no assembly is in the first view.
    """
    cfg = config or TargetDetectorConfig()
    u = cfg.unit
    views = [views] if isinstance(views, View) else list(views)
    if not views:
        raise PerceptionError("target detector: no views given")
    geoms = [depth_geometry(v, cfg.heightmap) for v in views]
    top = geoms[0]
    hm = build_heightmap(top, cfg.heightmap)
    if not hm.segments:
        raise PerceptionError(f"view {views[0].name!r}: nothing stands on the table (no target assembly)")
    issues = []
    seg = max(hm.segments, key=lambda s: len(s.points))
    for other in hm.segments:
        if other is not seg and len(other.points) > 0.2 * len(seg.points):
            c = other.points[:, :2].mean(axis=0)
            issues.append(PerceptionIssue("unknown_object", f"view {views[0].name!r}: a second object at "
                                          f"({c[0]:.3f}, {c[1]:.3f}) is not part of the target", *c))
    if seg.truncated:
        issues.append(PerceptionIssue("truncated", f"view {views[0].name!r}: the assembly is partly out of view"))
    # Every view adds the points it has of the assembly: a tilted view sees a low
    # ledge the tall part hides from the top view.
    c0 = seg.points[:, :2].mean(axis=0)
    reach = np.max(np.linalg.norm(seg.points[:, :2] - c0, axis=1)) + 2 * u
    all_pts = [seg.points]
    for g in geoms[1:]:
        for other in build_heightmap(g, cfg.heightmap).segments:
            if other.truncated:
                continue
            if np.linalg.norm(other.points[:, :2].mean(axis=0) - c0) < reach:
                all_pts.append(other.points)
    pts = np.concatenate(all_pts)
    yaw = outline_yaw(seg.points[:, :2])
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    origin = pts[:, :2].mean(axis=0)
    local = (pts[:, :2] - origin) @ R
    k = max(int(0.003 * len(local)), 0)
    srt = np.sort(local, axis=0)
    lo, hi = srt[k], srt[len(local) - 1 - k]
    size = (hi - lo) / u
    n = np.rint(size).astype(int)
    if np.any(n < 1) or np.any(n > cfg.max_extent) or np.any(np.abs(size - n) > 0.35):
        raise PerceptionError(f"view {views[0].name!r}: the object's footprint {size[0]:.2f} x {size[1]:.2f} "
                              f"units is not made of whole cells")
    centre = origin + R @ ((lo + hi) / 2)
    def read(points: np.ndarray, min_points: int) -> np.ndarray:
        q = (points[:, :2] - origin) @ R - lo
        ij = np.floor(q / u).astype(int)
        frac = q / u - ij
        central = np.all((frac > cfg.cell_margin) & (frac < 1 - cfg.cell_margin) & (ij >= 0) & (ij < n), axis=1)
        out = np.full(tuple(n), -1, dtype=np.int64)
        flat = ij[central, 0] * n[1] + ij[central, 1]
        zc = points[central, 2]
        order = np.lexsort((zc, flat))
        bounds = np.searchsorted(flat[order], np.arange(n[0] * n[1] + 1))
        for kk in range(n[0] * n[1]):
            a, b = bounds[kk], bounds[kk + 1]
            if b - a >= min_points:
                out.flat[kk] = max(int(np.rint(zc[order[a + int(0.8 * (b - a - 1))]] / u)), 1)
        return out

    # Heights from the top view; the tilted views only fill the columns it cannot see
    # (they see flying pixels strung out over empty columns, so they need many points).
    heights = read(seg.points, cfg.min_cell_points)
    missing = np.argwhere(heights == -1)
    if len(missing):
        # An empty column shows the table at its centre (to the top view, or to a
        # tilted one when a tall neighbour hides it from above).
        xy = origin + ((missing + 0.5) * u + lo) @ R.T
        p0 = np.column_stack([xy, np.zeros(len(xy))])
        for g in geoms:
            uu, vv, _ = project(g.view.intrinsics, g.view.X_TC, p0)
            W, H = g.view.intrinsics.width, g.view.intrinsics.height
            for (i, j), a, b in zip(missing, np.rint(uu), np.rint(vv)):
                if 0 <= a < W and 0 <= b < H:
                    h = g.height[int(b), int(a)]
                    if np.isfinite(h) and h < cfg.heightmap.min_height:
                        heights[i, j] = 0
    if len(all_pts) > 1:
        side = read(np.concatenate(all_pts[1:]), 8 * cfg.min_cell_points)
        fill = heights == -1
        heights[fill] = side[fill]
    nz = max(int(heights.max()), 1)

    def to_T(qc: np.ndarray) -> np.ndarray:
        xy = centre + ((qc[:, :2] - n / 2.0) * u) @ R.T
        return np.column_stack([xy, qc[:, 2] * u])

    # Columns without a reading from above: empty if the table shows at the centre.
    grid = np.array([(i, j, z) for i in range(n[0]) for j in range(n[1]) for z in range(nz)])
    votes = cell_free_votes(grid, to_T, geoms, u, noise_per_m2=cfg.heightmap.noise_per_m2)
    votes = votes.reshape(n[0], n[1], nz)
    hits = _surface_hits(geoms, origin, R, lo, u, (n[0], n[1], nz))
    cells, unobservable = [], []
    for i in range(n[0]):
        for j in range(n[1]):
            h = heights[i, j]
            if h == -1:
                # Not seen from above (occluded or empty): trust only what the views carve.
                col_free = votes[i, j] >= cfg.free_votes
                if col_free.all():
                    continue
                for z in range(nz):
                    if not col_free[z]:
                        cells.append((i, j, z))
                        if hits[i, j, z] < cfg.min_cell_points:
                            unobservable.append((i, j, z))
                continue
            if h == 0:
                continue                            # the table shows: an empty column
            cells.append((i, j, h - 1))            # the top face was seen
            for z in range(h - 1):
                if votes[i, j, z] >= cfg.free_votes:
                    continue                        # a view saw through it: empty
                cells.append((i, j, z))
                if hits[i, j, z] < cfg.min_cell_points:
                    unobservable.append((i, j, z))     # assumed: no view saw its faces
    cells_sorted = tuple(sorted(cells))
    unobs = tuple(sorted(unobservable))
    shape, message = None, ""
    try:
        shape = Shape(name, cells_sorted, pieces)
    except ShapeError as exc:
        message = str(exc)
    if unobs:
        note = f"{len(unobs)} cell(s) could not be seen and were assumed filled: {list(unobs)}"
        message = f"{message}; {note}" if message else note
        log.info("target %s: %s", name, note)
    return TargetObservation(cells_sorted, unobs, float(centre[0]), float(centre[1]), yaw, shape,
                             message, tuple(issues))


def outline_yaw(xy: np.ndarray, grid: float = 0.001, min_edge: float = 0.008) -> float:
    """Yaw in [0, pi/2) of a cell-aligned footprint, from its outline's straight edges.

    A minimum-area rectangle is not enough for a general shape (a diamond's is turned by
    45 deg); every outline edge of a polycube assembly is parallel to a cell axis, so the
    length-weighted circular mean of 4 x edge angle gives the yaw modulo a quarter turn.
    """
    lo = xy.min(axis=0) - 5 * grid
    ij = np.floor((xy - lo) / grid).astype(np.int64)
    img = np.zeros((ij[:, 1].max() + 6, ij[:, 0].max() + 6), dtype=np.uint8)
    img[ij[:, 1], ij[:, 0]] = 255
    img = cv2.morphologyEx(img, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7)))
    contours, _ = cv2.findContours(img, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    sx = sy = 0.0
    for cnt in contours:
        poly = cv2.approxPolyDP(cnt, 2.0, True)[:, 0, :].astype(float)
        d = np.roll(poly, -1, axis=0) - poly
        length = np.hypot(d[:, 0], d[:, 1]) * grid
        a = 4 * np.arctan2(d[:, 1], d[:, 0])
        w = np.where(length >= min_edge, length ** 2, 0.0)
        sx += float(np.sum(w * np.cos(a)))
        sy += float(np.sum(w * np.sin(a)))
    if sx == 0 and sy == 0:
        rect = cv2.minAreaRect(xy.astype(np.float32))
        e = cv2.boxPoints(rect)[1] - cv2.boxPoints(rect)[0]
        return math.atan2(float(e[1]), float(e[0])) % QUARTER
    return (math.atan2(sy, sx) / 4) % QUARTER


def _surface_hits(geoms, origin, R, lo, u, shape) -> np.ndarray:
    """Per cell of the assembly's grid, how many measured points lie on its faces.

    A measured point stepped a quarter cell further along its camera ray lands inside
    the cube whose face it is on: that cube is seen, not assumed.
    """
    hits = np.zeros(shape, dtype=np.int64)
    for g in geoms:
        if len(g.above_u) == 0:
            continue
        p = g.points(g.above_u, g.above_v)
        r = g.rays(g.above_u.astype(float), g.above_v.astype(float))
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        p = p + 0.25 * u * r
        q = np.column_stack([((p[:, :2] - origin) @ R - lo) / u, p[:, 2] / u])
        ijk = np.floor(q).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.array(shape)), axis=1)
        np.add.at(hits, tuple(ijk[ok].T), 1)
    return hits
