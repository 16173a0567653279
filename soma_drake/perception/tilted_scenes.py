"""Scenes with a tilted block: leaning on another block, or knocked over against one.

The poses are built from contact geometry, not guessed, so that the rendered scenes
are ones a table could hold: the tilted block touches the table along one edge and the
support block along a line, and no two solids overlap (`overlap_depth` checks it).
Used by the tests and the benchmark of `perception.tilted_pose`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from soma_drake.core.pieces import DEFAULT_UNIT, Piece
from soma_drake.core.poses import make_transform, placement_pose, rot_z
from soma_drake.perception.render_scene import SceneBlock


def _ry(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class TiltedScene:
    """A tilted block and the block it rests against (poses in the table frame T)."""

    tilted: SceneBlock
    support: SceneBlock
    angle: float          # rad, of the tilted block's tilted axis from the table plane
    kind: str             # "lean" (on the support's top edge) or "knocked" (against its side)

    @property
    def blocks(self) -> tuple[SceneBlock, SceneBlock]:
        return self.tilted, self.support


def _oriented(piece: Piece, label: int, unit: float) -> tuple[np.ndarray, np.ndarray]:
    """(X_OB, oriented cells): the block's pose in the frame O of its oriented cells
    (`Piece.oriented_cells(label)`, bounding box from O's origin)."""
    return placement_pose(piece, label, (0, 0, 0), unit), piece.oriented_cells(label)


def _support_pose(support: Piece, label: int, unit: float, x_face: float, y_mid: float,
                  side: str) -> tuple[np.ndarray, float]:
    """X_LS of the flat support in the local frame L, with its min-x (side "min") or max-x
    (side "max") face at x_face and its cells of that face centred on y_mid; its height."""
    X_OB, cells = _oriented(support, label, unit)
    xs = cells[:, 0]
    edge = cells[xs == (xs.min() if side == "min" else xs.max())]
    top = edge[edge[:, 2] == edge[:, 2].max()]
    y_c = (top[:, 1].min() + top[:, 1].max() + 1) / 2 * unit
    x0 = x_face - (0.0 if side == "min" else (xs.max() + 1) * unit)
    height = (cells[:, 2].max() + 1) * unit
    return make_transform(np.eye(3), np.array([x0, y_mid - y_c, 0.0])) @ X_OB, float(height)


def leaning_scene(piece: Piece, label: int, support: Piece, support_label: int, angle: float, *,
                  x: float = 0.45, y: float = 0.0, yaw: float = 0.0,
                  unit: float = DEFAULT_UNIT) -> TiltedScene:
    """`piece` (orientation `label`, bottom layer down) lifted at its +x end until its
    bottom face rests on the near top edge of the flat `support`, at `angle` from the
    table (rad); the support's height h fixes where: the edge is h / tan(angle) from the
    pivot edge. The pair stands at (x, y) of the table, turned by `yaw`.

    Raises ValueError when the bottom face does not reach the edge (too short a piece
    for so flat an angle), or no bottom cube lies over the contact."""
    X_OB, cells = _oriented(piece, label, unit)
    h = _support_height(support, support_label, unit)
    xb = h / math.sin(angle)                      # along the bottom face, from the pivot
    under = cells[(cells[:, 2] == 0) & (cells[:, 0] == math.floor(xb / unit))]
    if xb >= (cells[:, 0].max() + 1) * unit - 0.002 or len(under) == 0:
        raise ValueError(f"{piece.name} (label {label}) cannot lean at {math.degrees(angle):.1f} deg "
                         f"on a support {h * 1000:.0f} mm high")
    y_mid = (under[:, 1].min() + under[:, 1].max() + 1) / 2 * unit
    X_LO = make_transform(_ry(-angle), np.zeros(3))
    X_LS, _ = _support_pose(support, support_label, unit, h / math.tan(angle), y_mid, "min")
    X_TL = make_transform(rot_z(yaw), np.array([x, y, 0.0]))
    return TiltedScene(SceneBlock(piece, X_TL @ X_LO @ X_OB), SceneBlock(support, X_TL @ X_LS),
                       angle, "lean")


def knocked_scene(piece: Piece, label: int, support: Piece, support_label: int, angle: float, *,
                  x: float = 0.45, y: float = 0.0, yaw: float = 0.0,
                  unit: float = DEFAULT_UNIT) -> TiltedScene:
    """`piece` (orientation `label`) tipped over by `angle` (rad) towards -x, resting on its
    +x bottom edge on the table with its -x bottom edge against the side face of `support`
    (which stands on the -x side). Raises ValueError when that edge is above the support."""
    X_OB, cells = _oriented(piece, label, unit)
    R = _ry(angle)
    corners = np.array([(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    pts = ((cells[:, None, :] + corners[None]) * unit).reshape(-1, 3) @ R.T
    t = -np.array([pts[:, 0].min(), 0.0, pts[:, 2].min()])
    pts = pts + t
    contact = pts[np.abs(pts[:, 0]) < 1e-9]
    h = _support_height(support, support_label, unit)
    if contact[:, 2].min() >= h - 0.002:
        raise ValueError(f"{piece.name} tipped by {math.degrees(angle):.1f} deg touches nothing "
                         f"of a support {h * 1000:.0f} mm high")
    y_mid = (contact[:, 1].min() + contact[:, 1].max()) / 2
    X_LO = make_transform(R, t)
    X_LS, _ = _support_pose(support, support_label, unit, 0.0, y_mid, "max")
    X_TL = make_transform(rot_z(yaw), np.array([x, y, 0.0]))
    return TiltedScene(SceneBlock(piece, X_TL @ X_LO @ X_OB), SceneBlock(support, X_TL @ X_LS),
                       angle, "knocked")


def _support_height(support: Piece, label: int, unit: float) -> float:
    return float((support.oriented_cells(label)[:, 2].max() + 1) * unit)


def leaning_pair_scene(first: tuple[Piece, int], second: tuple[Piece, int], support: Piece,
                       support_label: int, angle: float, *, x: float = 0.45, y: float = 0.0,
                       yaw: float = 0.0, unit: float = DEFAULT_UNIT) -> tuple[SceneBlock, ...]:
    """Two blocks leaning side by side, touching, at the same `angle` on one support (whose
    near top edge runs under both): one region in a heightmap, more than one piece."""
    h = _support_height(support, support_label, unit)
    X_TL = make_transform(rot_z(yaw), np.array([x, y, 0.0]))
    X_LO = make_transform(_ry(-angle), np.zeros(3))
    out, y0 = [], 0.0
    for piece, label in (first, second):
        X_OB, cells = _oriented(piece, label, unit)
        out.append(SceneBlock(piece, X_TL @ X_LO @ make_transform(np.eye(3), np.array([0.0, y0, 0.0])) @ X_OB))
        y0 += (cells[:, 1].max() + 1) * unit
    X_LS, _ = _support_pose(support, support_label, unit, h / math.tan(angle), y0 / 2, "min")
    return (*out, SceneBlock(support, X_TL @ X_LS))


def overlap_depth(a: SceneBlock, b: SceneBlock, unit: float = DEFAULT_UNIT, step: float = 0.001) -> float:
    """How deep (m) block `a` reaches into block `b` or below the table (0 when they only
    touch): sampled on a `step` grid of a's cubes, measured in b's cube frame."""
    n = int(round(unit / step))
    g = (np.arange(n) + 0.5) / n
    local = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    p_B = (a.piece.cells_array[:, None, :] + local[None]).reshape(-1, 3) * unit
    p_T = p_B @ a.X_TB[:3, :3].T + a.X_TB[:3, 3]
    depth = max(0.0, float(-p_T[:, 2].min()))
    X = np.linalg.inv(b.X_TB)
    q = (p_T @ X[:3, :3].T + X[:3, 3]) / unit
    for c in b.piece.cells_array:
        d = np.minimum(q - c, c + 1 - q).min(axis=1)   # > 0 inside the cube, in units
        if d.max() > 0:
            depth = max(depth, float(d.max() * unit))
    return depth
