"""Is the build as the plan says? A model-based check of one wrist depth view.

The closed loop must confirm each placement with its own camera, not by reading the
simulator (there is no simulator on hardware). Blocks in a build touch: the detector that
segments loose blocks cannot isolate them. Instead the expected scene -- the table and the
blocks believed placed, at their planned poses -- is ray-cast into the view's pixels, and
the measured depth is compared with it pixel by pixel:

  * a pixel *disagrees* when |measured - expected| exceeds the noise (`floor`, or `sigmas`
    times the stereo model's axial sigma at that depth) and the displacement it means
    along the expected face's normal exceeds `tolerance` (2 mm, the placement tolerance:
    a face seen at a grazing angle changes depth a lot for a small move);
  * pixels next to an expected depth edge are left out (flying pixels and edge dropouts
    live there, and a true block edge is uncertain by a pixel), as are pixels with no
    measurement;
  * disagreeing pixels are cleaned by a morphological opening as wide as `tolerance` is
    in the image (a block off by less leaves thinner slivers) and grouped into connected
    regions; a region of at least `min_area` pixels is evidence against the blocks it
    belongs to: the block the expected ray hits there, or the block nearest the measured
    points (something stands where only table or a lower block was expected).

Each believed block gets a verdict: `ok` (seen in at least `min_visible` pixels, no region
against it), `wrong` (a region against it: missing, shifted across a visible outline,
tilted, knocked over) or `unseen` (too few of its pixels visible to say). What depth
cannot see is said, not guessed: a block shifted along a face it shares flush with a
neighbour changes no depth, and the check reports what it saw (`visible_px`), never a
position it did not measure.
"""

from __future__ import annotations

import dataclasses as dc
from typing import Mapping

import numpy as np

from soma_drake.core.pieces import Piece
from soma_drake.perception.camera import View, invert, ray_directions
from soma_drake.perception.sensor_noise import DepthNoiseConfig, depth_sigma

#: Verdicts of one block.
VERDICTS = ("ok", "wrong", "unseen")


@dc.dataclass(frozen=True)
class BuildCheckConfig:
    """Thresholds of the comparison (SI units, pixels)."""

    tolerance: float = 0.002       # m, a surface moved less than this along its normal is in place
    floor: float = 0.0015          # m, least depth disagreement that counts
    sigmas: float = 4.0            # times the stereo model's axial sigma at the pixel's depth
    noise: DepthNoiseConfig = dc.field(default_factory=DepthNoiseConfig)
    edge_step: float = 0.004       # m, an expected depth step this large is an edge
    edge_margin: int = 1           # px left out on each side of an expected edge
    min_area: int = 20             # px, least region of disagreement that is evidence (after
                                   # an opening as wide as `tolerance` is in the image)
    min_visible: int = 60          # px of a block the view must see to judge it
    roi_margin: float = 0.03       # m around the believed blocks that the check covers
    attach_distance: float = 0.006  # m, measured points this near a block's cubes belong to it


@dc.dataclass(frozen=True)
class BlockVerdict:
    piece: str
    verdict: str
    visible_px: int
    against_px: int


@dc.dataclass(frozen=True)
class BuildCheck:
    """The check of one view: a verdict per believed block, the regions of disagreement."""

    blocks: tuple[BlockVerdict, ...] = ()
    regions: tuple[dict, ...] = ()  # {area_px, pieces, mean_error_m, centre_T}
    checked_px: int = 0

    def verdict(self, piece: str) -> str:
        for b in self.blocks:
            if b.piece == piece:
                return b.verdict
        raise KeyError(piece)

    @property
    def ok(self) -> bool:
        """No block seen wrong (an unseen block is not a confirmed one: see `verdict`)."""
        return all(b.verdict != "wrong" for b in self.blocks)

    def describe(self) -> str:
        parts = [f"{b.piece} {b.verdict} ({b.visible_px} px seen, {b.against_px} against)" for b in self.blocks]
        return "; ".join(parts) or "no blocks believed placed"


def _cube_boxes(pieces: Mapping[str, Piece], believed: Mapping[str, np.ndarray], unit: float):
    """(piece, X_TB, lo_B, hi_B) per unit cube of every believed block."""
    out = []
    for name, X in believed.items():
        X = np.asarray(X, float)
        for c in pieces[name].cells_array:
            out.append((name, X, np.asarray(c, float) * unit, (np.asarray(c, float) + 1) * unit))
    return out


def window_rays(view: View, window: tuple[int, int, int, int], stride: int = 1) -> np.ndarray:
    """The rays (in T, scaled to z_C = 1) through every `stride`-th pixel of `window`."""
    u0, u1, v0, v1 = window
    vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
    return ray_directions(view.intrinsics, view.X_TC[:3, :3], uu.ravel(), vv.ravel()).reshape(uu.shape + (3,))


def expected_depth(view: View, pieces: Mapping[str, Piece], believed: Mapping[str, np.ndarray], unit: float,
                   window: tuple[int, int, int, int], *, stride: int = 1,
                   rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast z-depth of the table plane (z_T = 0) and the believed blocks' cubes through
    the pixels of `window` (u0, u1, v0, v1); the index into `list(believed)` of the block
    hit there (-1: table); the normal (in T) of the face hit; the rays' directions in T
    (scaled to z_C = 1). Each cube is cast only through the pixels its projected corners
    bound."""
    intr, X_TC = view.intrinsics, view.X_TC
    u0, u1, v0, v1 = window
    d = window_rays(view, window, stride) if rays is None else rays
    o = X_TC[:3, 3]
    nv, nu = d.shape[:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
    hit = np.full((nv, nu), -1, dtype=np.int32)
    normal = np.zeros((nv, nu, 3))
    normal[..., 2] = 1.0
    names = list(believed)
    X_CT = invert(X_TC)
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    for name, X, lo, hi in _cube_boxes(pieces, believed, unit):
        corners = (lo + cube * (hi - lo)) @ X[:3, :3].T + X[:3, 3]
        p_C = corners @ X_CT[:3, :3].T + X_CT[:3, 3]
        if np.any(p_C[:, 2] <= 1e-3):
            a0, a1, b0, b1 = 0, nu, 0, nv  # straddles the camera plane: cast through all
        else:
            u = (intr.fx * p_C[:, 0] / p_C[:, 2] + intr.cx - u0) / stride
            v = (intr.fy * p_C[:, 1] / p_C[:, 2] + intr.cy - v0) / stride
            a0, a1 = max(0, int(np.floor(u.min()))), min(nu, int(np.ceil(u.max())) + 1)
            b0, b1 = max(0, int(np.floor(v.min()))), min(nv, int(np.ceil(v.max())) + 1)
            if a1 <= a0 or b1 <= b0:
                continue
        X_BT = invert(X)
        o_B = X_BT[:3, :3] @ o + X_BT[:3, 3]
        d_B = d[b0:b1, a0:a1] @ X_BT[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d_B
            t1 = (lo - o_B) * inv
            t2 = (hi - o_B) * inv
        entry = np.minimum(t1, t2)
        axis = entry.argmax(axis=-1)
        t_near = np.take_along_axis(entry, axis[..., None], axis=-1)[..., 0]
        t_far = np.maximum(t1, t2).min(axis=-1)
        sub = best[b0:b1, a0:a1]
        inside = (t_near <= t_far) & (t_near > 0) & (t_near < sub)
        sub[inside] = t_near[inside]
        hit[b0:b1, a0:a1][inside] = names.index(name)
        normal[b0:b1, a0:a1][inside] = X[:3, :3][:, axis[inside]].T
    return best, hit, normal, d


def scene_window(view: View, pieces: Mapping[str, Piece], blocks: Mapping[str, np.ndarray], unit: float,
                 margin: float) -> tuple[int, int, int, int] | None:
    """The pixel window (u0, u1, v0, v1) that the blocks' cubes, grown by `margin` sideways
    and down to the table, project into; None when they are behind the camera or out of
    the image."""
    intr = view.intrinsics
    H, W = intr.height, intr.width
    corners = []
    for name, X, lo, hi in _cube_boxes(pieces, blocks, unit):
        for cx in (lo[0] - margin, hi[0] + margin):
            for cy in (lo[1] - margin, hi[1] + margin):
                for cz in (0.0, hi[2]):
                    corners.append(X[:3, :3] @ np.array([cx, cy, cz]) + X[:3, 3])
    if not corners:
        return None
    corners = np.array(corners)
    corners[:, 2] = np.clip(corners[:, 2], 0.0, None)
    X_CT = invert(view.X_TC)
    p_C = corners @ X_CT[:3, :3].T + X_CT[:3, 3]
    front = p_C[:, 2] > 1e-3
    if not np.any(front):
        return None
    u = intr.fx * p_C[front, 0] / p_C[front, 2] + intr.cx
    v = intr.fy * p_C[front, 1] / p_C[front, 2] + intr.cy
    u0, u1 = int(max(0, np.floor(u.min()))), int(min(W, np.ceil(u.max()) + 1))
    v0, v1 = int(max(0, np.floor(v.min()))), int(min(H, np.ceil(v.max()) + 1))
    if u1 - u0 < 3 or v1 - v0 < 3:
        return None
    return u0, u1, v0, v1


def check_build(view: View, pieces: Mapping[str, Piece], believed: Mapping[str, np.ndarray], unit: float,
                config: BuildCheckConfig | None = None, *,
                context: Mapping[str, np.ndarray] | None = None) -> BuildCheck:
    """Compares `view`'s depth with the expected scene of the blocks `believed` placed
    (piece -> X_TB); see the module docstring. `context` (piece -> X_TB): other blocks
    believed on the table (the loose ones), part of the expected scene but not judged, so
    that a loose block near the build is not taken for a placed one out of place."""
    import cv2

    cfg = config or BuildCheckConfig()
    if view.depth is None:
        raise ValueError(f"view {view.name!r} has no depth image")
    judged = list(believed)
    if not judged:
        return BuildCheck()
    scene = {p: X for p, X in (context or {}).items() if p not in believed}
    scene.update(believed)
    names = list(scene)
    intr = view.intrinsics
    H, W = view.depth.shape
    window = scene_window(view, pieces, believed, unit, cfg.roi_margin)
    if window is None:
        return BuildCheck(tuple(BlockVerdict(n, "unseen", 0, 0) for n in judged))
    u0, u1, v0, v1 = window
    E, hit, normal, rays = expected_depth(view, pieces, scene, unit, (u0, u1, v0, v1))
    D = view.depth[v0:v1, u0:u1].astype(np.float64)
    finite = np.isfinite(E)
    # Expected edges: a depth step to a 4-neighbour, or a change of the surface hit.
    edge = np.zeros(E.shape, dtype=bool)
    Ef = np.where(finite, E, 0.0)
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        step = (np.abs(Ef[a] - Ef[b]) > cfg.edge_step) | (hit[a] != hit[b])
        edge[a] |= step
        edge[b] |= step
    if cfg.edge_margin > 0:
        k = 2 * cfg.edge_margin + 1
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    measured = D > 0
    usable = finite & measured & ~edge
    threshold = np.maximum(cfg.floor, cfg.sigmas * depth_sigma(np.where(finite, E, 0.0), intr.fx, cfg.noise))
    err = np.where(usable, D - np.where(finite, E, 0.0), 0.0)
    # A surface moved by delta along its normal n changes the z-depth by delta / (n . d):
    # judge the displacement, so a face seen at a grazing angle is not over-sensitive.
    moved = np.abs(err) * np.abs(np.einsum("ijk,ijk->ij", normal, rays))
    bad = usable & (np.abs(err) > threshold) & (moved > cfg.tolerance)
    # Evidence must be at least `tolerance` wide in the image: a block off by less leaves
    # only thinner slivers along its outline.
    z = float(np.median(E[finite & (hit >= 0)])) if np.any(finite & (hit >= 0)) else float(np.median(E[finite]))
    k = max(2, int(round(cfg.tolerance / (z / intr.fx))))
    bad = cv2.morphologyEx(bad.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(bad, connectivity=8)
    visible = {name: int(np.count_nonzero((hit == i) & usable)) for i, name in enumerate(names)}
    against = {name: 0 for name in judged}
    regions = []
    d_all = rays.reshape(-1, 3)
    for k in range(1, n):
        area = int(stats[k, cv2.CC_STAT_AREA])
        if area < cfg.min_area:
            continue
        mask = labels == k
        idx = np.flatnonzero(mask.ravel())
        p_T = view.X_TC[:3, 3] + D.ravel()[idx, None] * d_all[idx]
        # Material missing (measured beyond the expected surface): against the block the
        # expected rays hit. Material where none was expected (measured in front): against
        # the one block whose cubes the measured points lie nearest (the block that moved
        # there), if any lies within attach_distance.
        behind = err[mask] > 0
        owners = {names[i] for i in np.unique(hit[mask][behind]) if i >= 0 and names[i] in believed}
        if np.count_nonzero(~behind) >= cfg.min_area // 2:
            q_T = p_T[~behind]
            near = {}
            for name, X, lo, hi in _cube_boxes(pieces, scene, unit):
                X_BT = invert(X)
                q = q_T @ X_BT[:3, :3].T + X_BT[:3, 3]
                gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - q, q - hi)), axis=1)
                near[name] = np.minimum(near.get(name, np.inf), gap)
            if near:
                score = {n: float(np.median(g)) for n, g in near.items()}
                nearest = min(score, key=score.get)
                if score[nearest] < cfg.attach_distance and nearest in believed:
                    owners.add(nearest)
        for name in owners:
            against[name] += area
        regions.append({"area_px": area, "pieces": sorted(owners), "mean_error_m": float(np.mean(err[mask])),
                        "centre_T": [float(c) for c in p_T.mean(axis=0)]})
    verdicts = []
    for name in judged:
        if against[name] > 0:
            verdict = "wrong"
        elif visible[name] >= cfg.min_visible:
            verdict = "ok"
        else:
            verdict = "unseen"
        verdicts.append(BlockVerdict(name, verdict, visible[name], against[name]))
    return BuildCheck(tuple(verdicts), tuple(regions), int(np.count_nonzero(usable)))


__all__ = ["BlockVerdict", "BuildCheck", "BuildCheckConfig", "VERDICTS", "check_build", "expected_depth", "scene_window", "window_rays"]
