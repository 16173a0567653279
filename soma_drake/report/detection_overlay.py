"""The detections in the Meshcat replay: each detected block as an outline next to the truth.

Every capture the `DetectionLog` kept is drawn as line segments: the outline of each detected
block's cubes (the creases of their union, grown a little about the block's centre so that a
perfect detection shows just outside the true block's faces), in one overlay colour, at the
pose the detection gives. An outline is visible in the recording from the time its capture
was answered until the same block is seen by a later capture or is grasped (the detection
is then stale); Meshcat's animations hold transforms and properties, so the objects are set
once and shown and hidden with the recorded `visible` property. The truth is the station's
own visualizer (the plant's blocks).
"""

from __future__ import annotations

import itertools
import math
import re
from typing import Iterable, Mapping, Sequence

import numpy as np

#: The outline colour (RGBA): black reads against the blocks' colours and the light background.
OVERLAY_RGBA = (0.0, 0.0, 0.0, 1.0)
#: Meshcat path under which the outlines live.
PREFIX = "detections"


def outline_segments(cells: Iterable[Sequence[int]], unit: float, grow: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """(start, end), each 3 x n, in the block frame B: the edges of the union of the unit
    cubes `cells` ((i, j, k) is [i, i+1] x [j, j+1] x [k, k+1] units) where the surface
    bends -- of the four cells around an edge, one or three filled, or two diagonal ones --
    scaled by 1 + grow about the cells' centroid."""
    filled = {tuple(int(v) for v in c) for c in cells}
    if not filled:
        return np.zeros((3, 0)), np.zeros((3, 0))
    starts, ends = [], []
    axes = np.eye(3, dtype=int)
    edges = set()
    for c in filled:  # every edge of every cube: (origin corner, axis)
        for a in range(3):
            b, d = [x for x in range(3) if x != a]
            for db, dd in itertools.product((0, 1), repeat=2):
                corner = np.array(c)
                corner[b] += db
                corner[d] += dd
                edges.add((tuple(corner), a))
    for corner, a in sorted(edges):
        b, d = [x for x in range(3) if x != a]
        around = []
        for db, dd in ((0, 0), (-1, 0), (-1, -1), (0, -1)):  # the four cells around the edge, in turn
            cell = np.array(corner)
            cell[b] += db
            cell[d] += dd
            around.append(tuple(cell) in filled)
        n = sum(around)
        if n in (1, 3) or (n == 2 and around[0] == around[2]):
            p = np.array(corner, dtype=float)
            starts.append(p)
            ends.append(p + axes[a])
    centroid = np.mean([np.array(c) + 0.5 for c in filled], axis=0)
    start = (centroid + (np.array(starts) - centroid) * (1.0 + grow)) * unit
    end = (centroid + (np.array(ends) - centroid) * (1.0 + grow)) * unit
    return np.asfortranarray(start.T), np.asfortranarray(end.T)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "capture"


def draw_detections(meshcat, captures: Sequence, pieces, unit: float, *,
                    grasped: Mapping[str, Sequence[float]] | None = None,
                    rgba: Sequence[float] = OVERLAY_RGBA, prefix: str = PREFIX) -> list[dict]:
    """Draws the captures' detected blocks into `meshcat` (recording, see the module doc).

    `captures`: `DetectionLog` captures; `pieces`: the run's PieceSet; `grasped`: piece ->
    simulation times the gripper took that block. Returns what was drawn: [{"path",
    "capture", "piece", "t_show_s", "t_hide_s" (null: to the end)}]."""
    from pydrake.geometry import Rgba
    from pydrake.math import RigidTransform

    colour = Rgba(*rgba)
    grasped = grasped or {}
    done = [c for c in captures if c.done]
    drawn = []
    for k, c in enumerate(done):
        for b in c.detections.blocks:
            if b.piece not in pieces.names:
                continue
            later = [d.t_done for d in done[k + 1:] if any(x.piece == b.piece for x in d.detections.blocks)]
            taken = [t for t in grasped.get(b.piece, ()) if t > c.t_done]
            t_hide = min(later + taken, default=math.inf)
            piece = pieces[b.piece]
            start, end = outline_segments(piece.cells, unit)
            path = f"{prefix}/{c.serial:02d}_{_safe(c.name)}/{b.piece}"
            meshcat.SetLineSegments(path, start, end, 2.0, colour)
            meshcat.SetTransform(path, RigidTransform(b.X_TB(pieces, unit)))
            meshcat.SetProperty(path, "visible", False, 0.0)
            meshcat.SetProperty(path, "visible", True, float(c.t_done))
            if math.isfinite(t_hide):
                meshcat.SetProperty(path, "visible", False, float(t_hide))
            drawn.append({"path": path, "capture": c.name, "piece": b.piece, "t_show_s": float(c.t_done),
                          "t_hide_s": t_hide if math.isfinite(t_hide) else None})
    return drawn


def grasp_times(schedule) -> dict[str, list[float]]:
    """piece -> simulation times the gripper took it, from the controller's schedule."""
    out: dict[str, list[float]] = {}
    for sm in schedule:
        for a in sm.motion.attachments:
            out.setdefault(a.piece, []).append(sm.t_start + a.t0)
    return out


__all__ = ["OVERLAY_RGBA", "PREFIX", "draw_detections", "grasp_times", "outline_segments"]
