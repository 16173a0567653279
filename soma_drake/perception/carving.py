"""Free-space evidence: which cells of a voxel grid some view has seen through.

A point that projects onto a pixel which measured a surface clearly behind it is in
empty space (the ray passed through it); a cell with such sample points is empty. This settles what a heightmap cannot:
cubes hidden under an overhang (an ambiguous block orientation, a target shape's
cells under an arch), when some view looks in from the side.
"""

from __future__ import annotations

import numpy as np

from soma_drake.perception.camera import project


#: Sample points per cell, in cell units: a 3 x 3 x 3 grid, so that a cell opening on
#: one side is seen into from a moderately tilted view (its centre may stay hidden).
CELL_SAMPLES = np.array([(a, b, c) for a in (0.2, 0.5, 0.8) for b in (0.2, 0.5, 0.8)
                         for c in (0.2, 0.5, 0.8)])


def seen_through(points_T: np.ndarray, geoms, margin: float | None = None,
                 noise_per_m2: float = 0.0064) -> np.ndarray:
    """(n,) count of views whose measured surface lies clearly behind each point (n, 3).

    "Clearly" is `margin` m, or by default 3 sigma of the depth noise plus 2 mm.
    """
    counts = np.zeros(len(points_T), dtype=np.int64)
    for g in geoms:
        intr = g.view.intrinsics
        u, v, z = project(intr, g.view.X_TC, points_T)
        ui, vi = np.rint(u), np.rint(v)
        inside = (z > 0) & (ui >= 0) & (ui < intr.width) & (vi >= 0) & (vi < intr.height)
        if not inside.any():
            continue
        idx = np.flatnonzero(inside)
        d = g.depth[vi[idx].astype(int), ui[idx].astype(int)]
        m = (0.002 + 3 * noise_per_m2 * z[idx] ** 2) if margin is None else margin
        counts[idx] += (d > 0) & (d > z[idx] + m)
    return counts


def cell_free_votes(cells: np.ndarray, to_T, geoms, unit: float, **kw) -> np.ndarray:
    """(k,) how many (sample point, view) pairs see through each cell.

    `cells` (k, 3) are integer cells of a local grid; `to_T(q) -> (n, 3)` maps local
    coordinates in cells to table points.
    """
    q = (cells[:, None, :] + CELL_SAMPLES[None]).reshape(-1, 3)
    votes = seen_through(to_T(q), geoms, **kw)
    return votes.reshape(len(cells), len(CELL_SAMPLES)).sum(axis=1)
