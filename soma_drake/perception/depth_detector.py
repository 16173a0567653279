"""Depth-based block detection (paper §4.2): type, orientation label and pose per block.

Per view: heights above the table -> spike filter -> heightmap segments -> rotated
bounding box -> the segment's heights read into a small integer array in the box frame
-> matched against every orientation of every piece -> the block outline fitted to
the top-face edges for a sub-millimetre pose. Several views (an overview and close-ups
from the wrist camera) fuse into one estimate per block, and views that look under an
overhang settle orientations a single top view cannot tell apart.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the config field types.
import ctypes
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import cv2
import numpy as np

from soma_drake.core.pieces import DEFAULT_UNIT, SOMA, Piece, PieceSet
from soma_drake.core.poses import block_pose
from soma_drake.core.rotations import compose
from soma_drake.errors import PerceptionError
from soma_drake.perception.camera import View, invert, project
from soma_drake.perception.carving import cell_free_votes
from soma_drake.perception.heightmap import (EdgePoints, Heightmap, HeightmapConfig, Segment,
                                             ViewGeometry, build_heightmap, depth_geometry,
                                             top_face_edges)
from soma_drake.perception.refine import fit_planar_pose
from soma_drake.perception.results import BlockDetection, Detections, PerceptionIssue
from soma_drake.perception.templates import (Template, TemplateLibrary, match_heights,
                                             template_edges, template_library)
from soma_drake.perception.tilted_pose import TiltedPoseConfig, merge_tilted, tilted_area

log = logging.getLogger(__name__)

QUARTER = math.pi / 2
_CUBE_CORNERS = np.array([(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=float)
_CROSS3 = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=np.uint8)


@dataclass
class DepthDetectorConfig:
    """Parameters of the depth block detector (metres unless said otherwise)."""

    heightmap: HeightmapConfig = field(default_factory=HeightmapConfig)
    unit: float = DEFAULT_UNIT
    extent_tolerance: float = 0.3     # box sides within this many units of a whole number
    cell_margin: float = 0.2          # part of a cell (units) ignored at its borders
    min_cell_points: int = 3
    max_mismatch: float = 0.15        # fraction of observed cells allowed to disagree
    not_flat_fraction: float = 0.35   # top points off every level -> the block is tilted
    refine: bool = True
    fuse_distance: float = 0.5        # units: detections closer than this are one block
    max_view_angle: float = math.radians(40)  # blocks seen more obliquely are not typed
    # The whole outline must be explained: at most this many pixels (and this part of
    # the model's pixels) where the view sees the table through the model, or sees the
    # object where the model has nothing (or something lower).
    max_unexplained_px: int = 25
    max_unexplained_fraction: float = 0.03
    min_side_votes: int = 2            # see-throughs that show a cell beside a block empty
    explain_min_angle: float = math.radians(15)   # blocks seen more steeply need no check
    drop_unexplained_px: int = 120     # a candidate among others is dropped above this
    # Process-wide: glibc malloc keeps freed memory for reuse (`retain_freed_memory`).
    retain_freed_memory: bool = True
    # A block that does not lie flat gets a 6-DoF fit (`perception.tilted_pose`; Open3D is
    # imported on the first one). A segment no piece explains is taken for a tilted block
    # (touching another) when its tilted top surface is at least this many unit faces.
    tilted: TiltedPoseConfig = field(default_factory=TiltedPoseConfig)
    min_tilted_faces: float = 0.5


@dataclass
class _ViewBlock:
    """A block found in one view, before fusion."""

    templates: tuple[Template, ...]   # candidate classes (one unless ambiguous)
    x: float
    y: float
    yaw: float
    cov: np.ndarray
    confidence: float
    edge_points: int
    color_piece: str | None
    geom: ViewGeometry


# glibc mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_retained = None


def retain_freed_memory() -> bool:
    """Asks glibc's malloc to keep freed memory for reuse instead of returning it to the
    OS; True if it took effect (glibc only, applied once per process).

    Why: a view's pipeline allocates ~9 MB of short-lived NumPy arrays. By default glibc
    returns them to the OS on free (mmap for large blocks, heap trimming), so every view
    pays ~2,000 page faults again -- measured on this VM: 7 ms of system time of a
    27 ms view, and most of the view-to-view spread. Kept, the same memory is reused:
    7 faults per view. This is process-wide (the heap then stays at its peak size,
    tens of MB), as a real-time process would set it; `DepthDetectorConfig.
    retain_freed_memory = False` leaves malloc alone.
    """
    global _retained
    if _retained is None:
        try:
            libc = ctypes.CDLL("libc.so.6")
            _retained = bool(libc.mallopt(_M_MMAP_THRESHOLD, 32 * 2 ** 20)
                             and libc.mallopt(_M_TRIM_THRESHOLD, 512 * 2 ** 20))
        except (OSError, AttributeError):
            _retained = False
        log.info("depth detector: retain freed memory (glibc mallopt): %s", _retained)
    return _retained


def _to_box(dx: np.ndarray, dy: np.ndarray, c: float, s: float) -> tuple[np.ndarray, np.ndarray]:
    """(dx, dy) @ R for R = [[c, -s], [s, c]], as two arrays: the offsets in the box frame."""
    bx = dx * c
    bx += dy * s
    by = dy * c
    by -= dx * s
    return bx, by


def wrap_pose(piece: Piece, label: int, yaw: float) -> tuple[int, float]:
    """(canonical label, yaw in [0, pi/2)) for the same physical pose R = Rz(yaw) R(label)."""
    k = math.floor(yaw / QUARTER)
    yaw_w = yaw - k * QUARTER
    if yaw_w < 0.0:                     # rounding just below a multiple of pi/2
        yaw_w += QUARTER
        k -= 1
    if yaw_w >= QUARTER - 1e-12:
        yaw_w = max(yaw_w - QUARTER, 0.0)
        k += 1
    lab = compose(1 + (k % 4), label)
    return piece.canonical_label(lab), yaw_w


def align_yaw(piece: Piece, label: int, yaw: float, ref_label: int, ref_yaw: float) -> float | None:
    """Yaw of pose (label, yaw) expressed with `ref_label`, nearest to `ref_yaw`; None if
    the two poses are different orientation classes."""
    best = None
    for k in range(4):
        if piece.canonical_label(compose(1 + k, label)) != piece.canonical_label(ref_label):
            continue
        y = yaw - k * QUARTER
        y = ref_yaw + (y - ref_yaw + math.pi) % (2 * math.pi) - math.pi
        if best is None or abs(y - ref_yaw) < abs(best - ref_yaw):
            best = y
    return best


class DepthBlockDetector:
    """Detects the blocks of a piece set in wrist-camera depth views.

    `color_classifier(view, us, vs) -> piece name | None`, when given and the view has
    colour, types a segment by its colour as a cross-check and a tie-breaker.
    """

    def __init__(self, pieces: PieceSet = SOMA, config: DepthDetectorConfig | None = None,
                 color_classifier: Callable | None = None):
        self.pieces = pieces
        self.config = config or DepthDetectorConfig()
        self.library: TemplateLibrary = template_library(pieces)
        self.color_classifier = color_classifier
        # Built here, not on first use inside a timed detection.
        for t in self.library.templates:
            template_edges(t.piece, t.label, self.config.unit)
        if self.config.retain_freed_memory:
            retain_freed_memory()

    # -- one view -------------------------------------------------------------------

    def _analyse(self, view: View) -> tuple[list[_ViewBlock], list[PerceptionIssue], ViewGeometry]:
        if view.depth is None:
            raise PerceptionError(f"view {view.name!r}: the depth detector needs a depth image")
        cfg = self.config
        geom = depth_geometry(view, cfg.heightmap)
        hm = build_heightmap(geom, cfg.heightmap)
        edges = top_face_edges(geom, hm, cfg.unit, cfg.heightmap) if cfg.refine else None
        blocks, issues = [], []
        for seg in hm.segments:
            result = self._segment(seg, geom, hm, edges)
            if isinstance(result, PerceptionIssue):
                issues.append(result)
            else:
                blocks.append(result)
        return blocks, issues, geom

    def _segment(self, seg: Segment, geom: ViewGeometry, hm: Heightmap, edges: EdgePoints | None):
        cfg = self.config
        u = cfg.unit
        pts = seg.points
        # Column by column: NumPy's axis-0 reductions of (n, 2) arrays are ~30x slower.
        cxy = np.array([pts[:, 0].mean(), pts[:, 1].mean()])
        if seg.truncated or seg.occluded:
            why = "partly out of view" if seg.truncated else "partly hidden behind another object"
            return PerceptionIssue("truncated", f"view {geom.view.name!r}: an object at "
                                   f"({cxy[0]:.3f}, {cxy[1]:.3f}) is {why}", *cxy)
        cam = geom.view.X_TC[:3, 3]
        if math.atan2(math.hypot(*(cxy - cam[:2])), cam[2]) > cfg.max_view_angle:
            # So oblique a view hides parts of the block behind its own columns.
            return PerceptionIssue("truncated", f"view {geom.view.name!r}: the object at "
                                   f"({cxy[0]:.3f}, {cxy[1]:.3f}) is seen too obliquely to be typed", *cxy)
        # The top faces cover the footprint; side faces and leftover flying pixels
        # (strung out along the rays at a tall edge) stay out of the box fit.
        # Column by column from here on too: boolean row selections and (n, 2) @ (2, 2)
        # products of a close-up's ~10,000 points cost ~0.15 ms each, their 1-D forms
        # a tenth of that.
        px, py, z = pts[:, 0], pts[:, 1], pts[:, 2]
        zl = z / u
        lvl = np.rint(zl)
        on_top = (zl > 0.5) & (np.abs(zl - lvl) < 0.2)
        if on_top.sum() >= 30:
            bx, by = px[on_top], py[on_top]
        else:
            bx, by = px, py
        step = max(len(bx) // 1500, 1)          # the box is coarse: a subsample will do
        rect = cv2.minAreaRect(np.column_stack([bx[::step], by[::step]]).astype(np.float32))
        corners = cv2.boxPoints(rect).astype(float)
        e = corners[1] - corners[0]
        yaw = math.atan2(e[1], e[0]) % QUARTER
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s], [s, c]])
        rx, ry = float(rect[0][0]), float(rect[0][1])
        local = _to_box(bx - rx, by - ry, c, s)
        k = max(int(0.003 * len(bx)), 0)
        kth = sorted({k, len(bx) - 1 - k})
        lo, hi = np.empty(2), np.empty(2)
        for a in range(2):                      # two order statistics, no full sort
            part = np.partition(local[a], kth)
            lo[a], hi[a] = part[k], part[len(bx) - 1 - k]
        size = (hi - lo) / u
        n = np.rint(size).astype(int)
        centre = np.asarray(rect[0]) + R @ ((lo + hi) / 2)
        # A tilted block: its top points are off every cell level.
        top = z > 0.6 * u
        if top.sum() > 20:
            off = np.abs(z[top] - lvl[top] * u) > 0.25 * u
            if off.mean() > cfg.not_flat_fraction:
                return self._not_flat(seg, geom, centre, "its top faces are tilted")
        if np.any(np.abs(size - n) > cfg.extent_tolerance) or np.any(n < 1) \
                or np.any(n > self.library.max_extent):
            if self._tilted_surface(seg):
                return self._not_flat(seg, geom, centre, "it has tilted faces and touches another object")
            return self._unmatched(geom, centre, size, None, "its footprint "
                                   f"{size[0]:.2f} x {size[1]:.2f} units is no piece's")
        half = (hi - lo) / 2
        qx, qy = _to_box(px - centre[0], py - centre[1], c, s)
        qx += half[0]
        qy += half[1]
        heights = self._read_heights((qx, qy), z, n, geom, centre, yaw)
        color_piece = None
        if self.color_classifier is not None and geom.view.rgb is not None:
            color_piece = self.color_classifier(geom.view, seg.u, seg.v)
        match = match_heights(heights, self.library)
        if not match.best or match.mismatches > cfg.max_mismatch * max(match.observed, 1):
            if self._tilted_surface(seg):
                return self._not_flat(seg, geom, centre, "it has tilted faces and touches another object")
            return self._unmatched(geom, centre, size, heights, "its heights match no piece")
        best = match.best
        if color_piece is not None and len({t.piece.name for t in best}) > 1:
            narrowed = tuple(t for t in best if t.piece.name == color_piece)
            best = narrowed or best
        x0, y0, th0 = float(centre[0]), float(centre[1]), yaw
        # The first candidate whose model explains the whole outline in this view; the
        # others stay alternatives only if they explain it too.
        explained, why = [], ""
        fits = {}
        # Seen from nearly straight above (every part of the box within
        # `explain_min_angle` of the camera's vertical) a block shows all its sides:
        # behind a column three cubes tall (the tallest a piece stands) 15 degrees
        # hide 0.8 of a cell, so no cube can hide whole, and the heights matched it.
        cam = geom.view.X_TC[:3, 3]
        reach = math.hypot(x0 - cam[0], y0 - cam[1]) + 0.5 * math.hypot(*(n * u))
        steep = math.atan2(reach, cam[2]) < cfg.explain_min_angle
        for t0 in best:
            x, y, th = x0, y0, th0
            cov = np.diag([(0.3 * u) ** 2, (0.3 * u) ** 2, 0.05 ** 2])
            npts = 0
            # Candidates with the same footprint (twins) share the outline fit.
            foot = (t0.heights.shape, (t0.heights > 0).tobytes())
            if foot in fits:
                x, y, th, cov, npts = fits[foot]
            elif cfg.refine and edges is not None:
                mask = edges.segment == seg.index
                fit = fit_planar_pose(template_edges(t0.piece, t0.label, u), edges.xy[mask],
                                      edges.level[mask], edges.normal[mask], x, y, th)
                if fit.ok and math.hypot(fit.x - x, fit.y - y) < 0.3 * u and abs(fit.yaw - th) < 0.2:
                    x, y, th, cov, npts = fit.x, fit.y, fit.yaw, fit.covariance, fit.inliers
                fits[foot] = (x, y, th, cov, npts)
            if steep or int(t0.heights.max()) < 2:
                # (A block one cube high has no column to hide anything behind, and
                # its heights were all seen.)
                bad, limit, why_t = 0, 1, ""
            else:
                bad, limit, why_t = self._outline_explained(t0, x, y, th, seg, geom)
            explained.append((bad, limit, t0, x, y, th, cov, npts))
            if bad > limit and not why:
                why = why_t
        # A candidate is out when this view shows more than it explains; among several,
        # only clear evidence (`drop_unexplained_px`) removes one, so that a pose error
        # on a genuine one never leaves its twin as a confident answer.
        if not any(e[0] <= e[1] for e in explained):
            explained = []
        else:
            explained = [e[2:] for e in explained if e[0] <= max(cfg.drop_unexplained_px, e[1])]
        if not explained:
            return PerceptionIssue("truncated", f"view {geom.view.name!r}: the object at ({x0:.3f}, {y0:.3f}) "
                                   f"is not wholly explained by any candidate piece ({why}); partly hidden "
                                   f"or seen too obliquely?", x0, y0)
        t0, x, y, th, cov, npts = explained[0]
        # Candidates are in one box frame: the yaw of the first serves them all.
        best = tuple(e[0] for e in explained)
        return _ViewBlock(best, x, y, th, cov, match.confidence, npts, color_piece, geom)

    def _tilted_surface(self, seg: Segment) -> bool:
        """True when the segment shows a tilted top surface of at least
        `min_tilted_faces` unit faces (a block leaning on the one it touches)."""
        cfg = self.config
        return tilted_area(seg.points, cfg.unit, cfg.heightmap.grid) >= cfg.min_tilted_faces * cfg.unit ** 2

    def _not_flat(self, seg: Segment, geom: ViewGeometry, centre, why: str) -> PerceptionIssue:
        """The `not_flat` issue of a segment, with its 6-DoF fit when enabled."""
        cfg = self.config
        where = f"view {geom.view.name!r}: the object at ({centre[0]:.3f}, {centre[1]:.3f}) is not lying flat ({why})"
        if not cfg.tilted.enabled:
            return PerceptionIssue("not_flat", where, *centre)
        from soma_drake.perception.tilted_pose import fit_tilted_block   # Open3D on first use
        fit = fit_tilted_block(geom, seg.points, self.pieces, cfg.unit, cfg.tilted)
        x, y = centre
        if fit.X_TB is not None:
            c = self.pieces[fit.piece].cells_array
            p = ((c + 0.5).mean(axis=0) * cfg.unit) @ fit.X_TB[:3, :3].T + fit.X_TB[:3, 3]
            x, y = float(p[0]), float(p[1])
        return PerceptionIssue("not_flat", f"{where}; 6-DoF fit: {fit.summary()}", x, y, pose_3d=fit)

    def _outline_explained(self, t: Template, x: float, y: float, yaw: float, seg: Segment,
                           geom: ViewGeometry) -> tuple[int, float, str]:
        """(unexplained pixels, pixels allowed, why): does the block (t at x, y, yaw) account for everything the view
        shows of the segment, and does the view show it wherever it is not hidden?

        Each pixel of the model's image box is ray-cast against the model's cubes (the
        predicted z-depth) and compared with the measured one: the view seeing the table
        clearly behind a model cube is a cube that is not there; a segment pixel that
        the model misses, or where the object is clearly nearer than the model, is a
        part of the object the model does not explain. One-pixel outline bands do not
        count (mixed pixels). A nearer measurement inside the model is an occluder.
        """
        cfg = self.config
        u = cfg.unit
        view = geom.view
        intr = view.intrinsics
        X_TB = block_pose(t.piece, t.label, x, y, yaw, u)
        cubes = t.piece.cells_array.astype(np.float32)
        corners = ((cubes[:, None, :] + _CUBE_CORNERS[None]) * u).reshape(-1, 3) @ X_TB[:3, :3].T + X_TB[:3, 3]
        pu, pv, _ = project(intr, view.X_TC, corners)
        su, sv = seg.u, seg.v
        u0 = int(max(min(pu.min(), su.min()) - 3, 0))
        u1 = int(min(max(pu.max(), su.max()) + 4, intr.width))
        v0 = int(max(min(pv.min(), sv.min()) - 3, 0))
        v1 = int(min(max(pv.max(), sv.max()) + 4, intr.height))
        if u1 - u0 < 3 or v1 - v0 < 3:
            return 10 ** 9, 0, "outside the image"
        # Every st-th pixel on both axes (counts scaled back by st^2), st >= 2 and
        # about 1,200 rays in all: the check costs a fraction of a millisecond.
        st = max(2, int(math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / 1200.0))))
        vv, uu = np.mgrid[v0:v1:st, u0:u1:st]
        X_BT = invert(X_TB)
        o = (X_BT[:3, :3] @ view.X_TC[:3, 3] + X_BT[:3, 3]) / u
        # Rays in B (C-frame z = 1), straight from the pixel grid.
        R_BC = X_BT[:3, :3] @ view.X_TC[:3, :3] / u
        xn = ((uu.ravel() - intr.cx) / intr.fx).astype(np.float32)
        yn = ((vv.ravel() - intr.cy) / intr.fy).astype(np.float32)
        d = np.empty((len(xn), 3), dtype=np.float32)
        for a in range(3):
            d[:, a] = R_BC[a, 0] * xn + R_BC[a, 1] * yn + R_BC[a, 2]
        d[np.abs(d) < 1e-9] = 1e-9
        # Slab test of every ray (rows) against every cube (columns) at once.
        tn = tf = None
        for a in range(3):
            inv = (1.0 / d[:, a])[:, None]
            t1 = (cubes[None, :, a] - o[a]) * inv
            t2 = t1 + inv
            lo_a, hi_a = np.minimum(t1, t2), np.maximum(t1, t2)
            tn = lo_a if tn is None else np.maximum(tn, lo_a)
            tf = hi_a if tf is None else np.minimum(tf, hi_a)
        tn[(tf <= tn) | (tf <= 0)] = np.inf
        z_pred = tn.min(axis=1).reshape(vv.shape)                              # z-depth, m
        model = np.isfinite(z_pred)
        z_obs = geom.depth[v0:v1:st, u0:u1:st]
        in_seg = np.zeros(vv.shape, dtype=np.uint8)
        on_grid = ((sv - v0) % st == 0) & ((su - u0) % st == 0)
        in_seg[(sv[on_grid] - v0) // st, (su[on_grid] - u0) // st] = 1
        tol = 0.4 * u
        core = cv2.erode(model.astype(np.uint8), _CROSS3) > 0
        through = core & (z_obs > 0) & (z_obs > z_pred + tol)
        seg_core = cv2.erode(in_seg, _CROSS3) > 0
        grown = cv2.dilate(model.astype(np.uint8), _CROSS3) > 0
        extra = seg_core & ~grown
        extra |= seg_core & core & (z_obs > 0) & (z_obs < z_pred - tol)
        n_through, n_extra = st * st * int(np.count_nonzero(through)), st * st * int(np.count_nonzero(extra))
        limit = max(cfg.max_unexplained_px, cfg.max_unexplained_fraction * st * st * int(np.count_nonzero(model)))
        if n_through > limit:
            return n_through, limit, f"{t.piece.name} would show {n_through} px where the view sees through"
        if n_extra > limit:
            return n_extra, limit, f"{n_extra} px of it are no part of a {t.piece.name}"
        # Bounded by evidence: beside every cube (outside the block's columns) the view
        # must see empty space, or a cube of a larger piece could hide there (behind
        # the block's own columns in an oblique view).
        cells = t.cells
        # Only where a column can hide a cube: (h - 1) tan(angle) of a cell behind a
        # column h cubes tall; less than 0.4 of a cell hidden leaves it to be seen.
        cam = view.X_TC[:3, 3]
        reach = math.hypot(x - cam[0], y - cam[1]) + 0.5 * u * math.hypot(*t.heights.shape)
        if (int(t.heights.max()) - 1) * reach / max(cam[2], 1e-6) < 0.4:
            return max(n_through, n_extra), limit, ""
        foot = {(int(a), int(b)) for a, b, _ in cells}
        own = {tuple(c) for c in cells.tolist()}
        side = sorted({(a + da, b + db, c) for a, b, c in own for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1))
                       if (a + da, b + db) not in foot})
        if side:
            n = np.array(t.heights.shape, dtype=float)
            cy, sy = math.cos(yaw), math.sin(yaw)
            R = np.array([[cy, -sy], [sy, cy]])

            def to_T(q):
                return np.column_stack([np.array([x, y]) + ((q[:, :2] - n / 2.0) * u) @ R.T, q[:, 2] * u])

            votes = cell_free_votes(np.array(side, dtype=float), to_T, [geom], u,
                                    noise_per_m2=cfg.heightmap.noise_per_m2)
            hidden = [c for c, k in zip(side, votes) if k < cfg.min_side_votes]
            if hidden:
                return 10 ** 9, limit, (f"{len(hidden)} cell(s) beside the {t.piece.name} are hidden from this view "
                               f"(a larger piece could continue there)")
        return max(n_through, n_extra), limit, ""

    def _read_heights(self, q: tuple[np.ndarray, np.ndarray], z: np.ndarray, n: np.ndarray,
                      geom: ViewGeometry, centre: np.ndarray, yaw: float) -> np.ndarray:
        """(nx, ny) integer column heights in the box frame, -1 where not observed; `q`
        holds the points' box-frame x and y (from the box corner) as two arrays."""
        cfg = self.config
        u = cfg.unit
        m = cfg.cell_margin
        central = np.ones(len(z), dtype=bool)
        ij = []
        for a in range(2):                      # per column: faster than np.all(..., axis=1)
            qa = q[a] / u
            fa = np.floor(qa)
            ia = fa.astype(np.int64)
            qa -= fa                            # the fraction within the cell
            central &= (qa > m) & (qa < 1 - m) & (ia >= 0) & (ia < n[a])
            ij.append(ia)
        cells = int(n[0] * n[1])
        flat = ij[0][central] * n[1] + ij[1][central]
        # The 80th-percentile height of each column, rounded to a level. Rounding is
        # monotonic, so it is the 80th percentile of the points' rounded levels: a
        # histogram of levels per column gives it without sorting the points.
        top = self.library.max_height + 2        # higher columns match nothing anyway
        lvl = np.clip(np.rint(z[central] / u), 0, top).astype(np.int64)
        hist = np.bincount(flat * (top + 1) + lvl, minlength=cells * (top + 1)).reshape(cells, top + 1)
        count = hist.sum(axis=1)
        rank = (0.8 * (count - 1)).astype(np.int64)           # index into the sorted column
        level = np.argmax(np.cumsum(hist, axis=1) > rank[:, None], axis=1)
        seen = count >= cfg.min_cell_points
        heights = np.where(seen, np.maximum(level, 1), -1).reshape(tuple(n)).astype(np.int64)
        missing = [divmod(int(k), int(n[1])) for k in np.flatnonzero(~seen)]
        if missing:
            # Empty columns: is the table visible at the cell centre?
            c, s = math.cos(yaw), math.sin(yaw)
            R = np.array([[c, -s], [s, c]])
            loc = (np.array(missing, dtype=float) + 0.5 - n / 2.0) * u
            xy = centre + loc @ R.T
            p = np.column_stack([xy, np.zeros(len(xy))])
            intr = geom.view.intrinsics
            uu, vv, _ = project(intr, geom.view.X_TC, p)
            for (i, j), a, b in zip(missing, np.rint(uu), np.rint(vv)):
                if 0 <= a < intr.width and 0 <= b < intr.height:
                    h = geom.height[int(b), int(a)]
                    if np.isfinite(h) and h < cfg.heightmap.min_height:
                        heights[i, j] = 0
        return heights

    def _unmatched(self, geom: ViewGeometry, centre, size, heights, why: str) -> PerceptionIssue:
        u = self.config.unit
        biggest = max(p.size for p in self.pieces)
        volume = None if heights is None else int(np.clip(heights, 0, None).sum())
        area = float(size[0] * size[1])
        touching = (volume is not None and volume > biggest) or area > 1.5 * self.library.max_extent * 2
        kind = "touching_blocks" if touching else "unknown_object"
        what = ("blocks that touch (or an unknown object)" if touching else "an unknown object")
        return PerceptionIssue(kind, f"view {geom.view.name!r}: {what} at ({centre[0]:.3f}, "
                               f"{centre[1]:.3f}): {why}", float(centre[0]), float(centre[1]))

    # -- several views ----------------------------------------------------------------

    def detect(self, views: View | Sequence[View], expected: Iterable[str] | None = None,
               carve_views: Sequence[View] = ()) -> Detections:
        """Blocks seen in one or several views, fused, with the issues met.

        `expected` names the pieces that should be in view; the ones not found are
        reported as `missing_piece`. The default (None) reports none: a single view
        need not see the whole table (`survey_blocks` asks for every piece). `carve_views`
        (tilted views) are not searched for blocks; they only say which cubes of an
        ambiguous orientation are empty space.
        """
        t0 = time.perf_counter()
        if isinstance(views, View):
            views = [views]
        if not views:
            raise PerceptionError("depth detector: no views given")
        found: list[_ViewBlock] = []
        issues: list[PerceptionIssue] = []
        geoms = []
        for view in views:
            b, i, g = self._analyse(view)
            found += b
            issues += i
            geoms.append(g)
        for view in carve_views:
            geoms.append(depth_geometry(view, self.config.heightmap))
        blocks = self._fuse(found, geoms)
        blocks, dup = self._check_duplicates(blocks)
        issues = self._drop_explained(issues, blocks) + dup
        names = () if expected is None else tuple(expected)
        have = {b.piece for b in blocks}
        for name in names:
            if name not in have:
                issues.append(PerceptionIssue("missing_piece", f"piece {name!r} was not found on the table"))
        return Detections(tuple(blocks), tuple(issues), time.perf_counter() - t0)

    def _fuse(self, found: list[_ViewBlock], geoms) -> list[BlockDetection]:
        u = self.config.unit
        clusters: list[list[_ViewBlock]] = []
        for b in sorted(found, key=lambda b: -b.edge_points):
            for c in clusters:
                if math.hypot(c[0].x - b.x, c[0].y - b.y) < self.config.fuse_distance * u:
                    c.append(b)
                    break
            else:
                clusters.append([b])
        return [self._fuse_cluster(c, geoms) for c in clusters]

    def _fuse_cluster(self, cluster: list[_ViewBlock], geoms) -> BlockDetection:
        u = self.config.unit
        # Every view's candidate classes, expressed in the reference view's box frame
        # (a view whose box is turned by quarter turns names the same class otherwise);
        # those every view allows, else all of them (ambiguous).
        ref = cluster[0]
        by_key = {(t.piece.name, t.label): t for t in self.library.templates}
        turns, keys = [], []
        for b in cluster:
            k = int(round((b.yaw - ref.yaw) / QUARTER))
            turns.append(k)
            keys.append([(t.piece.name, t.piece.canonical_label(compose(1 + k % 4, t.label)))
                         for t in b.templates])
        common = set(keys[0]).intersection(*map(set, keys[1:]))
        if common:
            cand = [by_key[key] for key in keys[0] if key in common]
        else:
            cand = [by_key[key] for key in dict.fromkeys(k for ks in keys for k in ks) if key in by_key]
        xs, infos = [], []
        for b, k in zip(cluster, turns):
            xs.append(np.array([b.x, b.y, b.yaw - k * QUARTER]))
            try:
                infos.append(np.linalg.inv(b.cov))
            except np.linalg.LinAlgError:
                infos.append(np.eye(3))
        info = sum(infos)
        mean = np.linalg.solve(info, sum(I @ v for I, v in zip(infos, xs)))
        cov = np.linalg.inv(info)
        x, y, yaw = (float(v) for v in mean)
        # Several classes still possible: ask every view whether it saw through a cube.
        if len(cand) > 1:
            cand = self._carve_candidates(cand, x, y, yaw, geoms)
        t = cand[0]
        label, yaw_w = wrap_pose(t.piece, t.label, yaw)
        alternatives = tuple((c.piece.name, wrap_pose(c.piece, c.label, yaw)[0]) for c in cand[1:])
        colors = [b.color_piece for b in cluster if b.color_piece is not None]
        color_piece = max(set(colors), key=colors.count) if colors else None
        return BlockDetection(
            piece=t.piece.name, label=label, x=x, y=y, yaw=yaw_w,
            confidence=float(max(b.confidence for b in cluster)),
            ambiguous=len(cand) > 1, alternatives=alternatives,
            position_sigma=float(math.sqrt(max(cov[0, 0], cov[1, 1]))),
            yaw_sigma=float(math.sqrt(cov[2, 2])),
            edge_points=int(sum(b.edge_points for b in cluster)), views=len(cluster),
            color_piece=color_piece)

    def _carve_candidates(self, cand: list[Template], x: float, y: float, yaw: float, geoms) -> list[Template]:
        """The candidates no view contradicts by seeing through one of their cubes."""
        u = self.config.unit
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s], [s, c]])
        scores = []
        for t in cand:
            n = np.array(t.heights.shape, dtype=float)

            def to_T(q, n=n):
                xy = np.array([x, y]) + ((q[:, :2] - n / 2.0) * u) @ R.T
                return np.column_stack([xy, q[:, 2] * u])

            votes = cell_free_votes(t.cells, to_T, geoms, u,
                                    noise_per_m2=self.config.heightmap.noise_per_m2)
            scores.append(int(votes.sum()))
        order = np.argsort(scores)
        best = scores[order[0]]
        # Decided only when the others are clearly contradicted (a few votes are noise).
        keep = [t for t, sc in zip(cand, scores) if sc - best < 4]
        return keep

    def _check_duplicates(self, blocks: list[BlockDetection]):
        issues = []
        by_piece: dict[str, list[BlockDetection]] = {}
        for b in blocks:
            by_piece.setdefault(b.piece, []).append(b)
        for name, bs in by_piece.items():
            if len(bs) > 1:
                where = ", ".join(f"({b.x:.3f}, {b.y:.3f})" for b in bs)
                issues.append(PerceptionIssue("duplicate_piece", f"piece {name!r} seen {len(bs)} times: {where}",
                                              bs[0].x, bs[0].y))
        return blocks, issues

    def _drop_explained(self, issues: list[PerceptionIssue], blocks: list[BlockDetection]) -> list[PerceptionIssue]:
        """A block truncated (or misread) in one view but seen whole in another is no issue."""
        u = self.config.unit
        out = []
        for i in issues:
            if i.kind == "truncated" and any(math.hypot(b.x - i.x, b.y - i.y) < 2.5 * u for b in blocks):
                continue
            # One view misread a block that other views matched at the same place
            # (a merged pair of touching blocks is centred between them, not on one).
            if i.kind in ("unknown_object", "touching_blocks") and any(
                    math.hypot(b.x - i.x, b.y - i.y) < 0.3 * u for b in blocks):
                continue
            out.append(i)
        # The same problem seen in several views is one issue (a tilted block: the
        # views' fits merged, `tilted_pose.merge_tilted`).
        merged: list[PerceptionIssue] = []
        for i in out:
            for k, j in enumerate(merged):
                if j.kind == i.kind and math.hypot(j.x - i.x, j.y - i.y) < 1.5 * u:
                    if i.kind == "not_flat" and i.pose_3d is not None and j.pose_3d is not None:
                        best = merge_tilted(j.pose_3d, i.pose_3d, self.pieces, u, self.config.tilted)
                        keep = j if best.view == j.pose_3d.view else i
                        merged[k] = PerceptionIssue(keep.kind, keep.message, keep.x, keep.y, pose_3d=best)
                    break
            else:
                merged.append(i)
        return merged
