"""Sub-millimetre planar pose of a known block: fit its outline to observed edge points.

Given the piece, its orientation and a coarse pose (x, y, yaw) from the rotated
bounding box, the drop edges of the model (`templates.drop_edges`) are aligned to the
observed top-face outline points by Gauss-Newton on the point-to-line distances, with
nearest-segment correspondences at the same height level and facing the same way,
shrinking gates and Huber weights. It is an ICP restricted to the three planar degrees
of freedom a resting block has, so a few hundred points give a well-conditioned fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from soma_drake.perception.templates import DropEdges


@dataclass(frozen=True)
class PlanarFit:
    """Result of `fit_planar_pose`."""

    x: float
    y: float
    yaw: float
    rms: float            # m, weighted residual
    inliers: int
    covariance: np.ndarray  # 3x3 of (x, y, yaw)
    coverage: float       # fraction of model edge length with observed points

    @property
    def ok(self) -> bool:
        return self.inliers >= 6 and np.all(np.isfinite(self.covariance))


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _solve3(M: np.ndarray) -> tuple[float, float, float]:
    """Solution of H d = g for M = [H | g] (3 x 4), by Cramer's rule; LinAlgError if H
    is singular. Python floats: a tenth of `np.linalg.solve`'s cost for one 3 x 3."""
    (a, b, c, p), (d, e, f, q), (g, h, i, r) = M.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    if not abs(det) > 1e-300 or not math.isfinite(det):
        raise np.linalg.LinAlgError("singular normal matrix")
    x = (p * A + b * (f * r - q * i) + c * (q * h - e * r)) / det
    y = (a * (q * i - f * r) + p * B + c * (d * r - q * g)) / det
    z = (a * (e * r - q * h) + b * (q * g - d * r) + p * C) / det
    return x, y, z


def fit_planar_pose(edges: DropEdges, xy: np.ndarray, level: np.ndarray | None, normal: np.ndarray,
                    x: float, y: float, yaw: float, *, gates=(0.004, 0.002, 0.001, 0.001),
                    huber: float = 0.0003, max_levels_diff: int = 0,
                    observed_level=None) -> PlanarFit:
    """Aligns the model outline `edges` (box-centred, metres) to edge points in T.

    Depth: `xy` (n, 2) with the top-face `level` of each point. Colour: `xy` (n, L, 2),
    the point's ray crossing the planes at levels 0..L-1, `level` None, and
    `observed_level(nT, mT) -> (m,)` says at which level each model edge shows in the
    image (its top, or its bottom when the camera sees the side face below it).

    A block has a few hundred points and about ten segments, so the cost is NumPy's
    per-call overhead, not arithmetic: each step is written with as few array
    operations as it takes (measured: 0.30 ms per fit of the benchmark's blocks, was 0.40).
    """
    p = np.array([x, y], dtype=float)
    th = float(yaw)
    n_pts = len(xy)
    nan_cov = np.full((3, 3), np.nan)
    if n_pts < 6 or len(edges.mid) == 0:
        return PlanarFit(x, y, yaw, np.nan, 0, nan_cov, 0.0)
    multi = xy.ndim == 3
    N = edges.normal                            # (m, 2), model frame
    m = len(N)
    if not multi:
        same_level = np.abs(level[:, None] - edges.level[None, :]) <= max_levels_diff
        # Normals then tangents, and their offsets: r, t = e . (R n) - (p . R n + mid . n).
        NT = np.concatenate([N, np.stack([-N[:, 1], N[:, 0]], axis=1)]).T   # (2, 2m)
        c_NT = np.einsum("km,mk->m", NT, np.concatenate([edges.mid, edges.mid]))
        t_lim = edges.half + 0.0005
    H = None
    r_in = w_in = None
    sel = None
    rows = np.arange(n_pts)
    for gate in gates:
        R = _rot(th)
        if multi:
            nT = N @ R.T                            # (m, 2)
            mT = p + edges.mid @ R.T                # (m, 2)
            tT = np.stack([-nT[:, 1], nT[:, 0]], axis=1)
            lev = np.clip(observed_level(nT, mT), 0, xy.shape[1] - 1)
            xe = xy[:, lev, :]                   # (n, m, 2)
            r = np.einsum("nmk,mk->nm", xe - mT[None], nT)
            t = np.einsum("nmk,mk->nm", xe - mT[None], tT)
            ok = normal @ nT.T > 0.6
            ok &= np.abs(t) <= edges.half[None, :] + 0.0005
            cost = np.where(ok, np.abs(r), np.inf)
        else:
            RNT = R @ NT                         # (2, 2m): world normals, then tangents
            rt = xy @ RNT
            rt -= p @ RNT + c_NT
            r = rt[:, :m]
            art = np.abs(rt)
            ok = normal @ RNT[:, :m] > 0.6       # facing the same way
            ok &= same_level
            ok &= art[:, m:] <= t_lim
            cost = np.where(ok, art[:, :m], np.inf)
        j = np.argmin(cost, axis=1)
        sel = cost[rows, j] < gate
        idx = np.flatnonzero(sel)
        if len(idx) < 6:
            return PlanarFit(float(p[0]), float(p[1]), th, np.nan, len(idx), nan_cov, 0.0)
        js = j[idx]
        if multi:
            e = xe[idx, js]
            n_s = nT[js]
        else:
            e = xy[idx]
            n_s = RNT[:, js].T
        r_s = r[idx, js]
        # Columns: the Jacobian of r in (x, y, yaw), then r itself.
        Jr = np.empty((len(idx), 4))
        np.negative(n_s, out=Jr[:, 0:2])
        d = e - p
        Jr[:, 2] = n_s[:, 0] * d[:, 1] - n_s[:, 1] * d[:, 0]
        Jr[:, 3] = r_s
        a = np.abs(r_s)
        w = huber / np.maximum(a, huber)        # Huber: 1 inside, huber / |r| outside
        M = (Jr[:, :3] * w[:, None]).T @ Jr     # [H | g]
        try:
            delta = _solve3(M)
        except np.linalg.LinAlgError:
            return PlanarFit(float(p[0]), float(p[1]), th, np.nan, len(idx), nan_cov, 0.0)
        p = p - delta[:2]
        th = th - delta[2]
        r_in, w_in, H, step = r_s, w, M[:, :3], delta
    J = Jr[:, :3]
    r_in = r_in - J @ np.asarray(step)
    dof = max(len(r_in) - 3, 1)
    sigma2 = float(np.sum(w_in * r_in ** 2) / dof)
    try:
        cov = np.linalg.inv(H) * sigma2
    except np.linalg.LinAlgError:
        cov = nan_cov
    if np.linalg.eigvalsh(H).min() <= 1e-9 * max(np.abs(H).max(), 1e-30):
        cov = nan_cov   # the edges do not fix all three degrees of freedom
    # Coverage: model segments with at least a few inliers, weighted by length.
    hit = np.bincount(j[sel], minlength=m) >= 3
    coverage = float(np.sum(edges.half[hit]) / np.sum(edges.half))
    return PlanarFit(float(p[0]), float(p[1]), th, float(np.sqrt(sigma2)), int(sel.sum()), cov, coverage)
