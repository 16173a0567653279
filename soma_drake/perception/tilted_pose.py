"""6-DoF pose of a block that does not lie flat: point-to-plane ICP against its model.

A block leaning on another or knocked over has tilted faces; the heightmap pipeline
flags it `not_flat`. Here its segment's depth pixels, back-projected into the table
frame, are registered to the model of every piece with Open3D's point-to-plane ICP:

  1. normals of the observed points; points on horizontal faces at a cube level (the
     top of a flat block it rests on) are left out, the rest are the source cloud;
  2. the block's axes from the observed normals: the dominant tilted face normal, and
     a second face normal at right angles to it (or the in-plane direction of the
     face's outline); the 24 cube rotations of that frame, per piece one per
     orientation class, are the initial orientations, each moved so that its visible
     tilted faces' centroid lands on the observed one;
  3. a coarse ICP (8 mm correspondence gate, observed points on 4 mm voxels) of the
     observed points to the model's faces visible from the camera (exact normals, self-
     occlusion ray-cast), ranked both ways (observed points explained x visible model
     seen); the best two distinct fits of every piece within half the best score are
     refined with a 3 mm gate, visibility re-computed; points on faces seen at more than
     75 degrees incidence are left out;
  4. each refined fit is checked against the observed depth: the model ray-cast
     through the view must not stand in front of the measured surface anywhere
     (`see_through`), must explain the observed tilted-face points (`coverage`), must
     not reach into the table, and, if it floats above the table, must have something
     seen under its lowest corner. Where the faces seen leave a translation free (a
     face seen edge-on), the fit slides along it to the middle of the positions the
     depth image agrees with.

The fit is "ok" only when one pose (modulo the piece's symmetry) passes; several
distinct ones passing is "ambiguous", none is "poor_fit" with the pose withheld.

Open3D is imported on the first fit only (its import takes ~1 s), so the flat-block
pipeline never pays for it.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the config field types.
import logging
import math
import time
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np

from soma_drake.core.pieces import Piece, PieceSet
from soma_drake.core.poses import placement_pose
from soma_drake.core.rotations import rotation
from soma_drake.perception.camera import invert, project
from soma_drake.perception.results import TiltedBlockPose

log = logging.getLogger(__name__)

_CORNERS = np.array([(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=float)


@dataclass
class TiltedPoseConfig:
    """Parameters of the tilted-block fit (metres and degrees)."""

    enabled: bool = True
    voxel: float = 0.002               # observed cloud downsampling
    coarse_voxel: float = 0.004        # and for the coarse stage
    model_spacing: float = 0.0015      # model surface sample spacing
    coarse_spacing: float = 0.003      # and for the coarse stage
    normal_radius: float = 0.004       # neighbourhood of the observed normals
    flat_angle_deg: float = 10.0       # normals this close to vertical/horizontal
    edge_angle_deg: float = 8.0        # normals at two scales differing more: an edge point
    max_incidence_deg: float = 75.0    # points on faces seen more obliquely are not fitted
    coarse_distance: float = 0.008     # ICP correspondence gate, first stage
    fine_distance: float = 0.003       # and refinement
    coarse_iterations: int = 12
    fine_iterations: int = 60
    refine_top: int = 6                # candidates refined after the coarse stage, at least
    refine_fraction: float = 0.5       # and the best of every piece this close to the best
    refine_per_piece: int = 2
    min_area_ratio: float = 0.6        # a model showing less tilted area than this is skipped
    min_tilted_points: int = 40
    min_coverage: float = 0.9          # of the observed tilted-face points explained
    max_see_through: float = 0.03      # of the model's visible pixels
    max_rmse: float = 0.0015
    max_below_table: float = 0.003
    max_float: float = 0.004           # a block higher above the table must rest on something seen
    support_radius: float = 0.006
    surface_tolerance: float = 0.0025  # a point this close to the model is explained
    weak_ratio: float = 0.05           # a translation constrained this much less is free
    slide_range: float = 0.006         # searched along a free direction, both ways
    slide_step: float = 0.0005
    ambiguity_margin: float = 0.04     # cost difference (coverage units) that separates fits
    same_position: float = 0.003       # fits closer than this (and same_angle) are one
    same_angle_deg: float = 3.0


_o3d = None


def _open3d():
    """Open3D, imported on first use (its import costs ~1 s)."""
    global _o3d
    if _o3d is None:
        import open3d
        open3d.utility.set_verbosity_level(open3d.utility.VerbosityLevel.Error)
        _o3d = open3d
    return _o3d


# -- models ---------------------------------------------------------------------------

@lru_cache(maxsize=64)
def surface_samples(piece: Piece, unit: float, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals, cube index) on the outer faces of the piece's unit cubes, in B."""
    n = max(int(round(unit / spacing)), 2)
    g = (np.arange(n) + 0.5) / n
    a, b = (m.ravel() for m in np.meshgrid(g, g, indexing="ij"))
    cells = {tuple(c) for c in piece.cells_array.tolist()}
    pts, nrm, idx = [], [], []
    for k, c in enumerate(piece.cells_array):
        for axis in range(3):
            for sign in (-1, 1):
                nb = list(c)
                nb[axis] += sign
                if tuple(nb) in cells:
                    continue                     # shared face: inside the piece
                p = np.empty((len(a), 3))
                o1, o2 = [i for i in range(3) if i != axis]
                p[:, axis] = c[axis] + (1.0 if sign > 0 else 0.0)
                p[:, o1] = c[o1] + a
                p[:, o2] = c[o2] + b
                normal = np.zeros(3)
                normal[axis] = sign
                pts.append(p * unit)
                nrm.append(np.tile(normal, (len(a), 1)))
                idx.append(np.full(len(a), k))
    out = np.concatenate(pts), np.concatenate(nrm), np.concatenate(idx)
    for arr in out:
        arr.setflags(write=False)
    return out


def _ray_hits(cubes: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Nearest entry parameter t (inf: no hit) of rays o + t d (d: (n, 3)) into the unit
    cubes at `cubes` (m, 3), all in units of the cube edge."""
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    inv = 1.0 / d
    tn = np.full((len(d), len(cubes)), -np.inf)
    tf = np.full((len(d), len(cubes)), np.inf)
    for a in range(3):
        t1 = (cubes[None, :, a] - o[a]) * inv[:, a:a + 1]
        t2 = t1 + inv[:, a:a + 1]
        tn = np.maximum(tn, np.minimum(t1, t2))
        tf = np.minimum(tf, np.maximum(t1, t2))
    tn[(tf <= tn) | (tf <= 0)] = np.inf
    return tn.min(axis=1)


def visible_samples(piece: Piece, X_TB: np.ndarray, cam_T: np.ndarray, unit: float,
                    spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(points, normals) in B of the model's surface samples the camera at cam_T sees:
    facing it and not behind another cube of the same block."""
    p, nrm, _ = surface_samples(piece, unit, spacing)
    X_BT = invert(X_TB)
    o = X_BT[:3, :3] @ cam_T + X_BT[:3, 3]
    facing = np.einsum("ij,ij->i", nrm, o[None] - p) > 0
    p, nrm = p[facing], nrm[facing]
    # The ray from the camera to each sample enters the model first at the sample itself.
    d = (p - o) / unit
    t = _ray_hits(piece.cells_array.astype(float), o / unit, d)
    keep = t > 1.0 - 0.02 / np.linalg.norm(d, axis=1).clip(1e-9)
    return p[keep], nrm[keep]


@lru_cache(maxsize=64)
def symmetries(piece: Piece, unit: float) -> tuple[np.ndarray, ...]:
    """X_BB' of every rotation mapping the piece's cubes onto themselves (identity first)."""
    return tuple(placement_pose(piece, l, (0, 0, 0), unit) for l in piece.equivalent_labels(1))


def pose_error(piece: Piece, X_a: np.ndarray, X_b: np.ndarray, unit: float) -> tuple[float, float]:
    """(position m, rotation rad) between two poses of a block, modulo its symmetry:
    position of the cubes' centroid (the same for every symmetric pose), and the
    smallest rotation angle between X_a and any symmetric copy of X_b."""
    c = (piece.cells_array + 0.5).mean(axis=0) * unit
    dp = float(np.linalg.norm((X_a[:3, :3] @ c + X_a[:3, 3]) - (X_b[:3, :3] @ c + X_b[:3, 3])))
    best = math.pi
    for S in symmetries(piece, unit):
        R = X_a[:3, :3].T @ X_b[:3, :3] @ S[:3, :3]
        best = min(best, math.acos(float(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
    return dp, best


def tilted_area(points: np.ndarray, unit: float, grid: float) -> float:
    """Table-plane area (m^2) of a segment's top surface that is at no cube level: the
    highest point of each `grid` cell off every level by a quarter of a unit, the cells
    eroded once (flat blocks' outlines and side faces make thin bands only). NumPy only."""
    z = points[:, 2]
    o = points[:, :2].min(axis=0)
    ij = np.floor((points[:, :2] - o) / grid).astype(np.int64)
    cols = int(ij[:, 0].max()) + 3
    rows = int(ij[:, 1].max()) + 3
    flat = (ij[:, 1] + 1) * cols + ij[:, 0] + 1
    top = np.full(rows * cols, -np.inf)
    np.maximum.at(top, flat, z)
    top = top.reshape(rows, cols)
    with np.errstate(invalid="ignore"):
        off = np.isfinite(top) & (top > 0.6 * unit) & (np.abs(top - np.rint(top / unit) * unit) > 0.25 * unit)
    off = cv2.erode(off.astype(np.uint8), np.ones((3, 3), np.uint8))
    return float(np.count_nonzero(off)) * grid * grid


_RANK = {"ok": 0, "ambiguous": 1, "poor_fit": 2}


def _candidates(t: TiltedBlockPose) -> list[tuple[str, np.ndarray]]:
    return ([(t.piece, t.X_TB)] if t.X_TB is not None else []) + list(t.alternatives)


def merge_tilted(a: TiltedBlockPose, b: TiltedBlockPose, pieces: PieceSet, unit: float,
                 config: "TiltedPoseConfig | None" = None) -> TiltedBlockPose:
    """One block's fits from two views: the better one (status, then more points), made
    "ambiguous" when the other view's confident pose is a different one."""
    cfg = config or TiltedPoseConfig()
    first, second = sorted((a, b), key=lambda t: (_RANK[t.status], -t.points))
    if first.X_TB is None or second.X_TB is None:
        return first

    def same(x, y):
        if x[0] != y[0]:
            return False
        dp, da = pose_error(pieces[x[0]], x[1], y[1], unit)
        return dp < 2 * cfg.same_position and da < math.radians(2 * cfg.same_angle_deg)

    mine = (first.piece, first.X_TB)
    if any(same(mine, c) for c in _candidates(second)):
        return first
    if second.status == "ok" or first.status == "ambiguous":
        others = [c for c in _candidates(second) if not any(same(c, d) for d in _candidates(first))]
        return replace(first, status="ambiguous", alternatives=first.alternatives + tuple(others),
                       message=f"views {first.view!r} and {second.view!r} fit different poses")
    return first


# -- the fit ----------------------------------------------------------------------------

def _dominant(normals: np.ndarray, cos_tol: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(direction, inlier mask): the normal direction most normals agree with."""
    cand = normals[rng.choice(len(normals), size=min(len(normals), 150), replace=False)]
    votes = (cand @ normals.T > cos_tol).sum(axis=1)
    d = cand[int(np.argmax(votes))]
    for _ in range(2):
        inl = normals @ d > cos_tol
        m = normals[inl].sum(axis=0)
        d = m / np.linalg.norm(m)
    return d, normals @ d > cos_tol


def _block_frame(p: np.ndarray, nrm: np.ndarray, tilted: np.ndarray, sin_tol: float,
                 rng: np.random.Generator) -> np.ndarray | None:
    """3x3 rotation whose columns are the block's axes (up to a cube rotation)."""
    cos_tol = math.cos(math.radians(12))
    n1, on1 = _dominant(nrm[tilted], cos_tol, rng)
    side = np.abs(nrm @ n1) < math.sin(math.radians(12))
    if side.sum() >= 30:
        n2, _ = _dominant(nrm[side], cos_tol, rng)
    else:
        # One face only: the in-plane direction of its outline.
        e1 = np.cross(n1, [0.0, 0.0, 1.0] if abs(n1[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n1, e1)
        face = p[tilted][on1]
        if len(face) < 10:
            return None
        q = np.column_stack([face @ e1, face @ e2]).astype(np.float32)
        (_, _), (_, _), ang = cv2.minAreaRect(q)
        a = math.radians(ang)
        n2 = math.cos(a) * e1 + math.sin(a) * e2
    n2 = n2 - (n2 @ n1) * n1
    n2 /= np.linalg.norm(n2)
    return np.column_stack([n2, np.cross(n1, n2), n1])


@dataclass(eq=False)
class _Fit:
    piece: Piece
    X_TB: np.ndarray
    fitness: float = 0.0       # Open3D's: observed points within the gate
    rmse: float = float("inf")
    coverage: float = 0.0
    see_through: float = 1.0
    below: float = 0.0
    cost: float = float("inf")
    passed: bool = False
    why: str = ""


def _icp(source, piece: Piece, X_TB: np.ndarray, cam_T: np.ndarray, unit: float, spacing: float,
         distance: float, iterations: int):
    """(X_TB, fitness, point-to-plane rmse) after ICP of the observed points `source` to
    the model's faces visible from cam_T; None when the camera would see too little."""
    o3d = _open3d()
    reg = o3d.pipelines.registration
    vp, vn = visible_samples(piece, X_TB, cam_T, unit, spacing)
    if len(vp) < 10:
        return None
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vp))
    target.normals = o3d.utility.Vector3dVector(vn)
    res = reg.registration_icp(source, target, distance, invert(X_TB),
                               reg.TransformationEstimationPointToPlane(),
                               reg.ICPConvergenceCriteria(max_iteration=iterations))
    X_BT = np.asarray(res.transformation)
    pairs = np.asarray(res.correspondence_set)
    if len(pairs) == 0:
        return invert(X_BT), 0.0, float("inf"), (np.zeros(3), 1.0)
    q = np.asarray(source.points)[pairs[:, 0]] @ X_BT[:3, :3].T + X_BT[:3, 3]
    n = vn[pairs[:, 1]]
    r = np.einsum("ij,ij->i", q - vp[pairs[:, 1]], n)
    # The translation the matched faces constrain least (point-to-plane: sum of n n^T).
    w, V = np.linalg.eigh(n.T @ n)
    X_TB = invert(X_BT)
    weak = X_TB[:3, :3] @ V[:, 0], float(w[0] / max(w[-1], 1e-12))
    return X_TB, float(res.fitness), float(np.sqrt(np.mean(r * r))), weak


def _see_through(piece: Piece, X_TB: np.ndarray, geom, unit: float) -> tuple[float, int]:
    """(part of the model's visible pixels, count) where the view measures a surface
    clearly behind the model: the model stands in front of what the camera sees."""
    view = geom.view
    intr = view.intrinsics
    cubes = piece.cells_array.astype(float)
    pts = ((cubes[:, None, :] + _CORNERS[None]) * unit).reshape(-1, 3) @ X_TB[:3, :3].T + X_TB[:3, 3]
    pu, pv, _ = project(intr, view.X_TC, pts)
    u0, u1 = int(max(pu.min() - 2, 0)), int(min(pu.max() + 3, intr.width))
    v0, v1 = int(max(pv.min() - 2, 0)), int(min(pv.max() + 3, intr.height))
    if u1 - u0 < 3 or v1 - v0 < 3:
        return 1.0, 0
    st = max(1, int(math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / 4000.0))))
    vv, uu = np.mgrid[v0:v1:st, u0:u1:st]
    X_BC = invert(X_TB) @ view.X_TC
    o = X_BC[:3, 3] / unit
    xn = (uu.ravel() - intr.cx) / intr.fx
    yn = (vv.ravel() - intr.cy) / intr.fy
    d = np.column_stack([xn, yn, np.ones_like(xn)]) @ X_BC[:3, :3].T / unit
    z_pred = (_ray_hits(cubes, o, d) * 1.0).reshape(vv.shape)      # C-frame z = t (d has z_C = 1)
    model = np.isfinite(z_pred)
    core = cv2.erode(model.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    z_obs = geom.depth[v0:v1:st, u0:u1:st]
    tol = 0.004 + 3.0 * 0.0064 * np.where(model, z_pred, 0.0) ** 2
    through = core & (z_obs > 0) & (z_obs > z_pred + tol)
    n_model = int(np.count_nonzero(core & (z_obs > 0)))
    n = int(np.count_nonzero(through))
    return (n / n_model if n_model else 1.0), n * st * st


def fit_tilted_block(geom, points: np.ndarray, pieces: PieceSet, unit: float,
                     config: TiltedPoseConfig | None = None, seed: int = 0) -> TiltedBlockPose:
    """The 6-DoF pose of the one block whose depth points (T frame, one view: `geom`, a
    `heightmap.ViewGeometry`) are `points`, against every piece of `pieces`."""
    t0 = time.perf_counter()
    cfg = config or TiltedPoseConfig()
    o3d = _open3d()
    view = geom.view
    cam = view.X_TC[:3, 3]
    rng = np.random.default_rng(seed)

    def result(status, fit=None, message="", alternatives=(), best_guess=None, n=0):
        return TiltedBlockPose(
            status=status, piece=None if fit is None or status == "poor_fit" else fit.piece.name,
            X_TB=None if fit is None or status == "poor_fit" else fit.X_TB,
            fit_rmse=float("nan") if fit is None else fit.rmse,
            coverage=0.0 if fit is None else fit.coverage,
            see_through=1.0 if fit is None else fit.see_through, points=n,
            alternatives=alternatives, best_guess=best_guess, message=message, view=view.name,
            time_s=time.perf_counter() - t0)

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    pcd = pcd.voxel_down_sample(cfg.voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius, max_nn=30))
    pcd.orient_normals_towards_camera_location(cam)
    p = np.asarray(pcd.points)
    nrm = np.asarray(pcd.normals).copy()
    # Normals at a smaller scale: where the two disagree the point is on an edge (or a
    # stray pixel), and its normal says nothing about a face.
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.6 * cfg.normal_radius, max_nn=15))
    pcd.orient_normals_towards_camera_location(cam)
    planar = np.einsum("ij,ij->i", nrm, np.asarray(pcd.normals)) > math.cos(math.radians(cfg.edge_angle_deg))
    s_tol = math.sin(math.radians(cfg.flat_angle_deg))
    level = np.rint(p[:, 2] / unit)
    flat_top = (np.abs(nrm[:, 2]) > math.cos(math.radians(cfg.flat_angle_deg))) & \
        (np.abs(p[:, 2] - level * unit) < 0.15 * unit) & (level >= 1)
    vertical = np.abs(nrm[:, 2]) < s_tol
    tilted = ~flat_top & ~vertical & planar
    n_tilted = int(tilted.sum())
    if n_tilted < cfg.min_tilted_points:
        return result("poor_fit", message=f"only {n_tilted} points on tilted faces "
                      f"(at least {cfg.min_tilted_points} needed)", n=len(p))
    F = _block_frame(p, nrm, tilted, s_tol, rng)
    if F is None:
        return result("poor_fit", message="no face direction found in the tilted points", n=len(p))
    # Faces seen at a grazing angle have their depth noise along the face: left out.
    ray = p - cam
    ray /= np.linalg.norm(ray, axis=1)[:, None]
    grazing = np.abs(np.einsum("ij,ij->i", ray, nrm)) < math.cos(math.radians(cfg.max_incidence_deg))
    keep = ~flat_top & ~grazing
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[keep]))
    coarse_source = source.voxel_down_sample(cfg.coarse_voxel)
    log.debug("tilted fit: %d points, %d in the coarse stage", len(source.points), len(coarse_source.points))
    obs_tilted = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[tilted]))
    c_obs = p[tilted].mean(axis=0)
    all_points = p
    # Surface area of the observed tilted faces: a voxel grid holds ~ area (|nx|+|ny|+|nz|) / voxel^2
    # points of a plane with normal n.
    area_obs = float(np.sum(cfg.voxel ** 2 / np.abs(nrm[tilted]).sum(axis=1)))
    cos_flat = math.cos(math.radians(cfg.flat_angle_deg))

    # Coarse stage: every orientation class of every piece.
    coarse: list[_Fit] = []
    for piece in pieces:
        for cls in piece.orientation_classes():
            R = F @ rotation(cls[0])
            X = np.eye(4)
            X[:3, :3] = R
            X[:3, 3] = c_obs - R @ ((piece.cells_array + 0.5).mean(axis=0) * unit)
            vp, vn = visible_samples(piece, X, cam, unit, cfg.model_spacing)
            vn_T = vn @ R.T
            vt = (np.abs(vn_T[:, 2]) < cos_flat) & (np.abs(vn_T[:, 2]) > s_tol)
            if vt.sum() < 10 or vt.sum() * cfg.model_spacing ** 2 < cfg.min_area_ratio * area_obs:
                continue
            X[:3, 3] = c_obs - R @ vp[vt].mean(axis=0)
            out = _icp(coarse_source, piece, X, cam, unit, cfg.coarse_spacing, cfg.coarse_distance,
                       cfg.coarse_iterations)
            if out is None or _below_table(piece, out[0], unit) > 2 * cfg.max_below_table:
                continue
            # Both ways: the observed points the model explains, and the model's visible
            # samples the view has points for (a larger piece explains the points too).
            vp, _ = visible_samples(piece, out[0], cam, unit, cfg.coarse_spacing)
            seen = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vp @ out[0][:3, :3].T + out[0][:3, 3]))
            back = float(np.mean(np.asarray(seen.compute_point_cloud_distance(coarse_source)) < cfg.coarse_distance))
            coarse.append(_Fit(piece, out[0], out[1] * back, out[2]))
    if not coarse:
        return result("poor_fit", message="no piece model could be aligned", n=len(p))
    coarse.sort(key=lambda f: (-f.fitness, f.rmse))

    # Refine the best, then check each against the depth image.
    fits: list[_Fit] = []
    # The best few distinct coarse fits, the best of every piece among them first (a
    # smaller piece can explain the same points when a cube of the larger one is hidden).
    picked: list[_Fit] = []
    for f in coarse:
        if any(g.piece.name == f.piece.name and _same(f, g, unit, cfg, 2.0) for g in picked):
            continue
        picked.append(f)
    per_piece: dict[str, int] = {}
    chosen = []
    for f in picked:
        k = per_piece.get(f.piece.name, 0)
        if k < cfg.refine_per_piece and f.fitness >= cfg.refine_fraction * coarse[0].fitness:
            chosen.append(f)
            per_piece[f.piece.name] = k + 1
    chosen += [f for f in picked if f not in chosen][:max(cfg.refine_top - len(chosen), 0)]
    for f in chosen:
        X = f.X_TB
        for _ in range(2):                     # visibility follows the pose
            out = _icp(source, f.piece, X, cam, unit, cfg.model_spacing, cfg.fine_distance,
                       cfg.fine_iterations)
            if out is None:
                break
            X = out[0]
        if out is None:
            continue
        fit = _Fit(f.piece, X, out[1], out[2])
        sp, _, _ = surface_samples(f.piece, unit, cfg.model_spacing)

        def depth_check(X):
            model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sp @ X[:3, :3].T + X[:3, 3]))
            dist = np.asarray(obs_tilted.compute_point_cloud_distance(model))
            return float(np.mean(dist < cfg.surface_tolerance)), _see_through(f.piece, X, geom, unit)[0]

        fit.coverage, fit.see_through = depth_check(X)
        direction, ratio = out[3]
        if fit.see_through > cfg.max_see_through and ratio < cfg.weak_ratio and fit.coverage >= cfg.min_coverage:
            # The faces seen leave a direction free (a face seen edge-on): slide along it
            # to where the model agrees with the depth image, the middle of the best run.
            steps = np.arange(-cfg.slide_range, cfg.slide_range + 1e-9, cfg.slide_step)
            checks = []
            for d in steps:
                Xd = X.copy()
                Xd[:3, 3] += d * direction
                checks.append(depth_check(Xd))
            cost = np.array([(1 - c) + st for c, st in checks])
            good = cost <= cost.min() + 0.005
            lo = hi = int(np.argmin(cost))
            while lo > 0 and good[lo - 1]:
                lo -= 1
            while hi < len(cost) - 1 and good[hi + 1]:
                hi += 1
            k = (lo + hi) // 2
            X = X.copy()
            X[:3, 3] += steps[k] * direction
            fit.X_TB = X
            fit.coverage, fit.see_through = checks[k]
            log.debug("tilted fit %s: slid %.1f mm along the free direction", f.piece.name, steps[k] * 1e3)
        fit.below = _below_table(f.piece, X, unit)
        fit.cost = (1.0 - fit.coverage) + fit.see_through
        problems = []
        if fit.coverage < cfg.min_coverage:
            problems.append(f"explains {fit.coverage:.0%} of the tilted points")
        if fit.see_through > cfg.max_see_through:
            problems.append(f"stands in front of the measured surface on {fit.see_through:.0%} of its pixels")
        if not fit.rmse <= cfg.max_rmse:
            problems.append(f"rmse {fit.rmse * 1000:.2f} mm")
        if fit.below > cfg.max_below_table:
            problems.append(f"reaches {fit.below * 1000:.1f} mm into the table")
        elif -fit.below > cfg.max_float and not _supported(f.piece, fit.X_TB, all_points, unit, cfg):
            problems.append(f"floats {-fit.below * 1000:.0f} mm above the table with nothing seen under it")
        fit.passed = not problems
        log.debug("tilted fit %s: coverage %.3f, see-through %.3f, rmse %.2f mm, below %.1f mm, "
                  "fitness %.2f", f.piece.name, fit.coverage, fit.see_through, fit.rmse * 1e3,
                  fit.below * 1e3, fit.fitness)
        fit.why = ", ".join(problems)
        fits.append(fit)
    if not fits:
        return result("poor_fit", message="no refined fit", n=len(p))
    fits.sort(key=lambda f: (not f.passed, f.cost, f.rmse))
    # One per distinct pose (the same block reached from several starts).
    distinct: list[_Fit] = []
    for f in fits:
        if not any(g.piece.name == f.piece.name and _same(f, g, unit, cfg) for g in distinct):
            distinct.append(f)
    best = distinct[0]
    if not best.passed:
        return result("poor_fit", best, message=f"best fit ({best.piece.name}) {best.why}",
                      best_guess=(best.piece.name, best.X_TB), n=len(p))
    rivals = [f for f in distinct[1:] if f.passed and f.cost - best.cost < cfg.ambiguity_margin]
    if rivals:
        return result("ambiguous", best, message=f"{len(rivals)} other pose(s) fit as well "
                      f"({', '.join(f.piece.name for f in rivals)})",
                      alternatives=tuple((f.piece.name, f.X_TB) for f in rivals), n=len(p))
    return result("ok", best, n=len(p))


def _supported(piece: Piece, X_TB: np.ndarray, points: np.ndarray, unit: float,
               cfg: TiltedPoseConfig) -> bool:
    """A block above the table rests on something: observed points that are not its
    own surface lie within `support_radius` of its lowest corner."""
    c = (piece.cells_array[:, None, :] + _CORNERS[None]).reshape(-1, 3) * unit @ X_TB[:3, :3].T + X_TB[:3, 3]
    low = c[c[:, 2] < c[:, 2].min() + 0.001]
    near = np.linalg.norm(points[:, None, :] - low[None], axis=2).min(axis=1) < cfg.support_radius
    if not near.any():
        return False
    q = points[near] - X_TB[:3, 3]
    q = q @ X_TB[:3, :3] / unit                      # in B, units
    cubes = piece.cells_array.astype(float)
    inside = np.maximum(cubes[None] - q[:, None], q[:, None] - cubes[None] - 1).max(axis=2)  # < 0 inside
    off_surface = np.abs(inside).min(axis=1) * unit > cfg.surface_tolerance
    return bool(np.count_nonzero(off_surface) >= 3)


def _below_table(piece: Piece, X_TB: np.ndarray, unit: float) -> float:
    """How far (m) the block at X_TB reaches below the table top (negative: above)."""
    corners = (piece.cells_array[:, None, :] + _CORNERS[None]).reshape(-1, 3) * unit
    return float(-(corners @ X_TB[:3, :3].T + X_TB[:3, 3])[:, 2].min())


def _same(a: _Fit, b: _Fit, unit: float, cfg: TiltedPoseConfig, scale: float = 1.0) -> bool:
    dp, da = pose_error(a.piece, a.X_TB, b.X_TB, unit)
    return dp < scale * cfg.same_position and da < math.radians(scale * cfg.same_angle_deg)
