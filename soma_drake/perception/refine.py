"""Sub-millimetre planar pose of a known block: fit its outline to observed edge points.

Given the piece, its orientation and a coarse pose (x, y, yaw) from the rotated
bounding box, the drop edges of the model (`templates.drop_edges`) are aligned to the
observed top-face outline points by Gauss-Newton on the point-to-line distances, with
nearest-segment correspondences at the same height level and facing the same way,
shrinking gates and Huber weights. It is an ICP restricted to the three planar degrees
of freedom a resting block has, so a few hundred points give a well-conditioned fit.
"""

from __future__ import annotations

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


def fit_planar_pose(edges: DropEdges, xy: np.ndarray, level: np.ndarray | None, normal: np.ndarray,
                    x: float, y: float, yaw: float, *, gates=(0.004, 0.002, 0.001, 0.001),
                    huber: float = 0.0003, max_levels_diff: int = 0,
                    observed_level=None) -> PlanarFit:
    """Aligns the model outline `edges` (box-centred, metres) to edge points in T.

    Depth: `xy` (n, 2) with the top-face `level` of each point. Colour: `xy` (n, L, 2),
    the point's ray crossing the planes at levels 0..L-1, `level` None, and
    `observed_level(nT, mT) -> (m,)` says at which level each model edge shows in the
    image (its top, or its bottom when the camera sees the side face below it).
    """
    p = np.array([x, y], dtype=float)
    th = float(yaw)
    n_pts = len(xy)
    nan_cov = np.full((3, 3), np.nan)
    if n_pts < 6 or len(edges.mid) == 0:
        return PlanarFit(x, y, yaw, np.nan, 0, nan_cov, 0.0)
    multi = xy.ndim == 3
    if not multi:
        same_level = np.abs(level[:, None] - edges.level[None, :]) <= max_levels_diff
    H = None
    r_in = w_in = None
    sel = None
    rows = np.arange(n_pts)
    for gate in gates:
        R = _rot(th)
        nT = edges.normal @ R.T                 # (m, 2)
        mT = p + edges.mid @ R.T                # (m, 2)
        tT = np.stack([-nT[:, 1], nT[:, 0]], axis=1)
        if multi:
            lev = np.clip(observed_level(nT, mT), 0, xy.shape[1] - 1)
            xe = xy[:, lev, :]                   # (n, m, 2)
            r = np.einsum("nmk,mk->nm", xe - mT[None], nT)
            t = np.einsum("nmk,mk->nm", xe - mT[None], tT)
            ok = np.ones(r.shape, dtype=bool)
        else:
            r = xy @ nT.T - np.einsum("mk,mk->m", mT, nT)[None, :]   # (n, m)
            t = xy @ tT.T - np.einsum("mk,mk->m", mT, tT)[None, :]
            ok = same_level
        facing = normal @ nT.T > 0.6
        ok = ok & facing & (np.abs(t) <= edges.half[None, :] + 0.0005)
        cost = np.where(ok, np.abs(r), np.inf)
        j = np.argmin(cost, axis=1)
        best = cost[rows, j]
        sel = best < gate
        if sel.sum() < 6:
            return PlanarFit(float(p[0]), float(p[1]), th, np.nan, int(sel.sum()), nan_cov, 0.0)
        js = j[sel]
        e = xe[rows[sel], js] if multi else xy[sel]
        n_s = nT[js]
        r_s = r[np.flatnonzero(sel), js]
        J = np.empty((len(js), 3))
        J[:, 0:2] = -n_s
        J[:, 2] = -n_s[:, 1] * (e[:, 0] - p[0]) + n_s[:, 0] * (e[:, 1] - p[1])
        a = np.abs(r_s)
        w = np.where(a <= huber, 1.0, huber / np.maximum(a, 1e-12))
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * r_s)
        try:
            delta = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            return PlanarFit(float(p[0]), float(p[1]), th, np.nan, int(sel.sum()), nan_cov, 0.0)
        p = p + delta[:2]
        th = th + float(delta[2])
        r_in, w_in = r_s + J @ delta, w
    dof = max(len(r_in) - 3, 1)
    sigma2 = float(np.sum(w_in * r_in ** 2) / dof)
    try:
        cov = np.linalg.inv(H) * sigma2
    except np.linalg.LinAlgError:
        cov = nan_cov
    if np.linalg.eigvalsh(H).min() <= 1e-9 * max(np.abs(H).max(), 1e-30):
        cov = nan_cov   # the edges do not fix all three degrees of freedom
    # Coverage: model segments with at least a few inliers, weighted by length.
    hit = np.bincount(j[sel], minlength=len(edges.mid)) >= 3
    coverage = float(np.sum(edges.half[hit]) / np.sum(edges.half))
    return PlanarFit(float(p[0]), float(p[1]), th, float(np.sqrt(sigma2)), int(sel.sum()), cov, coverage)
