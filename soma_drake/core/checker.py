"""An independent checker of assembly plans: replays the moves on a voxel grid.

It shares only definitions with the planner (pieces, shapes, the frame conventions of
`poses`, the gripper's boxes), never its feasibility code: grasps are re-derived from
the poses in the plan, gripper volumes are sampled as point clouds instead of being
voxelised, neighbours are tested cube by cube, and stability uses an angular-gap test
rather than a convex hull. A move fails when

  * the block it picks is not where the plan says, or the gripper does not hold it
    rigidly (pickup and release poses disagree through the pad frame);
  * the pickup is not vertical, a tilt exceeds the gripper's range, the pads are not on
    a contiguous row of cube centres, or the width is wrong;
  * the gripper, swept down from above, hits a block on the table at pickup or a placed
    block or the table at release, or the block's lowering path is blocked;
  * a table release leaves the block overlapping another block or unstable;
  * the build after a placement is not statically stable;
and the plan fails when the final cells differ from the target shape.
"""

from __future__ import annotations

import math

import numpy as np

from soma_drake.core.grippers import GripperConfig, gripper_config
from soma_drake.core.pieces import Piece
from soma_drake.core.poses import cell_centres, make_transform
from soma_drake.errors import PlanningError

#: Tolerances: pose agreement (metres), and how far a gripper may press into a face.
POSE_TOL = 1e-6
TOUCH = 1.5e-3
SAMPLE_STEP = 0.002


class PlanCheckError(PlanningError):
    """A plan that does not replay: names the move (1-based) and the reason."""

    def __init__(self, move: int | None, piece: str | None, reason: str):
        self.move = move
        self.piece = piece
        self.reason = reason
        where = f"move {move} ({piece})" if move is not None else "plan"
        super().__init__(f"plan check failed at {where}: {reason}")


def check_plan(plan, gripper: GripperConfig | str | None = None) -> None:
    """Raises PlanCheckError unless every move of `plan` is feasible and the final build
    is the target shape (see module doc). Returns None on success."""
    g = gripper_config(plan.gripper) if gripper is None else (
        gripper_config(gripper) if isinstance(gripper, str) else gripper)
    shape = plan.shape
    layout = plan.layout
    unit = layout.unit
    pieces = shape.pieces
    X_TS = layout.X_TS(shape.extent)
    X_ST = np.linalg.inv(X_TS)
    table: dict[str, np.ndarray] = {}  # piece -> X_TB of blocks on the table
    for b in layout.blocks:
        table[b.piece] = b.X_TB(pieces[b.piece], unit)
    placed: dict[tuple, str] = {}  # shape cell -> piece
    pieces_placed: dict[str, list[tuple]] = {}
    target = set(shape.cells)
    for k, m in enumerate(plan.moves, start=1):
        def fail(reason: str):
            raise PlanCheckError(k, m.piece, reason)

        if m.piece not in pieces:
            fail(f"unknown piece {m.piece!r}")
        piece = pieces[m.piece]
        if m.piece not in table:
            fail("the block is not on the table (already placed)")
        X_cur = table[m.piece]
        if not _same_cells(piece, X_cur, m.pickup_pose.X_TB(piece, unit), unit):
            fail("the block is not at the pickup pose the plan gives")
        # Tilt range and the rigid grasp.
        for name, tilt in (("pickup", m.pickup_tilt), ("release", m.release_tilt)):
            if g.dof == 1 and abs(tilt) > 1e-9:
                fail(f"{name} tilt {math.degrees(tilt):.0f} deg on a gripper that cannot tilt")
            if abs(tilt) > g.tilt_limit + 1e-9 and g.dof == 2:
                fail(f"{name} tilt {math.degrees(tilt):.0f} deg beyond the limit")
        X_GP_pick = _pad(g, m.pickup_tilt)
        X_GP_rel = _pad(g, m.release_tilt)
        held_pick = m.pickup_X_TG @ X_GP_pick @ m.X_PB
        if not _same_cells(piece, held_pick, X_cur, unit):
            fail("the gripper's pickup pose does not hold the block where it lies")
        held_rel = m.release_X_TG @ X_GP_rel @ m.X_PB
        if not np.allclose(held_rel, m.release_X_TB, atol=POSE_TOL):
            fail("the release pose of the gripper and the block's release pose disagree")
        if m.pickup_X_TG[2, 2] < 1 - 1e-9:
            fail("pickup is not vertical (z_G not along the table's z)")
        z_rel = m.release_X_TG[:3, 2]
        if g.dof == 2 and z_rel[2] < 1 - 1e-9:
            fail("the 2-DOF gripper must release with its body vertical")
        if g.dof == 1 and not (z_rel[2] > 1 - 1e-9 or abs(z_rel[2]) < 1e-9):
            fail("release is neither vertical nor lateral")
        _check_pads(piece, held_pick, m.pickup_X_TG @ X_GP_pick, m.width, unit, fail)
        if not g.can_grasp(m.width) or m.opening + 1e-9 < m.width or m.opening > g.max_opening + 1e-9:
            fail(f"width {m.width * 1e3:.1f} mm / opening {m.opening * 1e3:.1f} mm outside the gripper's range")
        boxes = g.collision_boxes(m.opening)
        # Pickup: gripper swept down must miss the other blocks on the table.
        pts = _sample_swept(boxes, m.pickup_X_TG)
        for other, X in table.items():
            if other != m.piece and _swept_hits_cubes(pts, cell_centres(pieces[other], X, unit), X, unit):
                fail(f"at pickup the gripper hits block {other}")
        if _swept_hits_cubes(pts, cell_centres(piece, X_cur, unit), X_cur, unit):
            fail("at pickup the gripper cuts through the block it grasps")
        del table[m.piece]
        # Release.
        pts = _sample_swept(boxes, m.release_X_TG)
        if pts[:, 2].min() < -TOUCH:
            fail("at release the gripper reaches below the table top")
        centres_T = cell_centres(piece, m.release_X_TB, unit)
        if m.kind == "place":
            cells_S = centres_T @ X_ST[:3, :3].T + X_ST[:3, 3]
            q = cells_S / unit - 0.5
            if np.abs(q - np.rint(q)).max() > 1e-6:
                fail("the block's release pose is not on the target's cell grid")
            cells = [tuple(int(v) for v in c) for c in np.rint(q)]
            for c in cells:
                if c not in target:
                    fail(f"the block would fill cell {c}, outside the target shape")
                if c in placed:
                    fail(f"cell {c} is already filled by {placed[c]}")
            for x, y, z in cells:
                for other_cell, who in placed.items():
                    if other_cell[0] == x and other_cell[1] == y and other_cell[2] > z:
                        fail(f"lowering path blocked: {who} sits above cell {(x, y, z)}")
            if placed:
                centres_placed = (np.array(list(placed), dtype=float) + 0.5) * unit
                cp_T = centres_placed @ X_TS[:3, :3].T + X_TS[:3, 3]
                if _swept_hits_cubes(pts, cp_T, X_TS, unit):
                    fail("at release the gripper hits an already placed block")
            for other, X in table.items():
                if _swept_hits_cubes(pts, cell_centres(pieces[other], X, unit), X, unit):
                    fail(f"at release the gripper hits block {other} on the table")
            if m.cells and set(map(tuple, m.cells)) != set(cells):
                fail("the move's cell list does not match its release pose")
            for c in cells:
                placed[c] = m.piece
            pieces_placed[m.piece] = cells
            bad = _unstable_piece(pieces_placed)
            if bad is not None:
                fail(f"the build is not stable: {bad} with what rests on it is not over its support")
        else:
            if abs(centres_T[:, 2].min() - unit / 2) > 1e-6:
                fail("a table release must leave the block resting on the table")
            if m.release_pose is None:
                fail("a table release must give the block's new pose")
            if not _same_cells(piece, m.release_pose.X_TB(piece, unit), m.release_X_TB, unit):
                fail("the block's new table pose disagrees with the release pose")
            if not piece.is_stable(m.release_pose.label):
                fail(f"orientation {m.release_pose.label} does not rest stably on the table")
            for other, X in table.items():
                oc = cell_centres(pieces[other], X, unit)
                if _swept_hits_cubes(pts, oc, X, unit):
                    fail(f"at the table release the gripper hits block {other}")
                if _cubes_overlap(centres_T, m.release_X_TB, oc, X, unit):
                    fail(f"the block would overlap block {other} on the table")
            table[m.piece] = m.release_X_TB
    if table:
        raise PlanCheckError(None, None, f"blocks {sorted(table)} were never placed")
    if set(placed) != target:
        raise PlanCheckError(None, None, "the final build differs from the target shape")


def _pad(g: GripperConfig, tilt: float) -> np.ndarray:
    c, s = math.cos(tilt), math.sin(tilt)
    return make_transform(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), np.array([g.finger_offset, 0.0, 0.0]))


def _same_cells(piece: Piece, X_a: np.ndarray, X_b: np.ndarray, unit: float) -> bool:
    a = np.round(cell_centres(piece, X_a, unit) / POSE_TOL).astype(np.int64)
    b = np.round(cell_centres(piece, X_b, unit) / POSE_TOL).astype(np.int64)
    sa = {tuple(r) for r in a}
    sb = {tuple(r) for r in b}
    if sa == sb:
        return True
    # Rounding may split a coordinate across a boundary: compare with a tolerance.
    ca, cb = cell_centres(piece, X_a, unit), cell_centres(piece, X_b, unit)
    d = np.linalg.norm(ca[:, None] - cb[None], axis=2)
    return bool(np.all(d.min(axis=1) < 1e-5) and np.all(d.min(axis=0) < 1e-5))


def _check_pads(piece: Piece, X_TB: np.ndarray, X_TP: np.ndarray, width: float, unit: float, fail) -> None:
    """The pads sit on a contiguous row of cube centres of the block, `width` long."""
    X_BP = np.linalg.inv(X_TB) @ X_TP
    p = X_BP[:3, 3] / unit  # pad centre in body cell units
    axis_vec = X_BP[:3, 1]
    axis = int(np.argmax(np.abs(axis_vec)))
    if abs(abs(axis_vec[axis]) - 1) > 1e-6:
        fail("the closing axis is not along a block axis")
    others = [a for a in range(3) if a != axis]
    for a in others:
        if abs(p[a] - math.floor(p[a]) - 0.5) > 1e-6:
            fail("the pads are not on cube centres")
    u, v = (int(math.floor(p[a])) for a in others)
    row = sorted(c[axis] for c in piece.cells if c[others[0]] == u and c[others[1]] == v)
    if not row:
        fail("the pads grasp no cube of the block")
    if row[-1] - row[0] + 1 != len(row):
        fail("the pads squeeze across a gap in the block")
    if abs(len(row) * unit - width) > 1e-6:
        fail(f"grasp width {width * 1e3:.1f} mm but the row is {len(row) * unit * 1e3:.1f} mm")
    if abs(p[axis] - (row[0] + row[-1] + 1) / 2) > 1e-6:
        fail("the pads are not centred on the grasped row")


def _sample_swept(boxes, X_TG: np.ndarray) -> np.ndarray:
    """Points (in T) whose upward rays make up the gripper's volume swept from above:
    the lowest face of each box (shrunk by TOUCH), at most SAMPLE_STEP apart. Needs an
    axis of G vertical (true for every pickup and release the planner may produce);
    other poses are sampled through the whole volume."""
    R, t = X_TG[:3, :3], X_TG[:3, 3]
    out = []
    for lo, hi in boxes:
        axes = []
        for a in range(3):
            l, h = lo[a] + TOUCH, hi[a] - TOUCH
            n = max(2, int(math.ceil((h - l) / SAMPLE_STEP)) + 1)
            axes.append(np.linspace(l, h, n))
        vertical = [a for a in range(3) if abs(abs(R[2, a]) - 1) < 1e-9]
        if vertical:
            a = vertical[0]
            axes[a] = np.array([lo[a] + TOUCH if R[2, a] > 0 else hi[a] - TOUCH])
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        out.append(grid @ R.T + t)
    return np.concatenate(out)


def _swept_hits_cubes(pts: np.ndarray, centres: np.ndarray, X_frame: np.ndarray, unit: float,
                      static: bool = False) -> bool:
    """True when a point, or the vertical ray above it (the gripper came from above),
    enters one of the unit cubes at `centres` whose axes are those of `X_frame`
    (cubes of a block stay axis-aligned with its frame; z stays vertical)."""
    if not len(centres):
        return False
    R = X_frame[:3, :3]
    half = unit / 2
    for c in centres:
        d = (pts - c) @ R  # in the cube's axes
        # Which of the cube's axes is vertical in T.
        zc = int(np.argmax(np.abs(R[2, :])))
        lat = [a for a in range(3) if a != zc]
        inside_xy = (np.abs(d[:, lat[0]]) < half) & (np.abs(d[:, lat[1]]) < half)
        top = c[2] + half
        bottom = c[2] - half
        if static:
            hit = inside_xy & (pts[:, 2] < top) & (pts[:, 2] > bottom)
        else:
            hit = inside_xy & (pts[:, 2] < top)
        if hit.any():
            return True
    return False


def _cubes_overlap(ca: np.ndarray, Xa: np.ndarray, cb: np.ndarray, Xb: np.ndarray, unit: float) -> bool:
    """True when two blocks' cubes (each a set of centres, with their frames) overlap."""
    # Sample each cube of block a densely enough and test against block b's cubes.
    s = np.linspace(-unit / 2 + TOUCH, unit / 2 - TOUCH, 5)
    local = np.stack(np.meshgrid(s, s, s, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = (local @ Xa[:3, :3].T)[None] + ca[:, None]
    return _swept_hits_cubes(pts.reshape(-1, 3), cb, Xb, unit, static=True)


def _unstable_piece(pieces_placed: dict[str, list[tuple]]) -> str | None:
    """The first piece whose group (it and everything resting on it, transitively)
    has its centre of mass not strictly inside its support; None if all stand."""
    owner = {c: p for p, cells in pieces_placed.items() for c in cells}
    on_top_of: dict[str, set] = {p: set() for p in pieces_placed}
    for (x, y, z), p in owner.items():
        q = owner.get((x, y, z - 1))
        if q is not None and q != p:
            on_top_of[q].add(p)
    for p in pieces_placed:
        group, todo = {p}, [p]
        while todo:
            for r in on_top_of[todo.pop()]:
                if r not in group:
                    group.add(r)
                    todo.append(r)
        cells = [c for q in group for c in pieces_placed[q]]
        com = np.mean([(x + 0.5, y + 0.5) for x, y, _ in cells], axis=0)
        support = []
        for x, y, z in cells:
            below = owner.get((x, y, z - 1))
            if z == 0 or (below is not None and below not in group):
                support.extend([(x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1)])
        if not _strictly_inside(np.array(support, dtype=float), com):
            return p
    return None


def _strictly_inside(points: np.ndarray, q: np.ndarray) -> bool:
    """True when q is strictly inside the convex hull of `points`: seen from q, the
    directions to the points leave no angular gap of pi or more (q on the boundary
    leaves a gap of exactly pi; q outside, more)."""
    if len(points) < 3:
        return False
    d = points - q
    r = np.hypot(d[:, 0], d[:, 1])
    if np.any(r < 1e-12):
        # q coincides with a support corner: it is on the boundary or inside; treat a
        # corner of the hull as not strictly inside by dropping it and testing the rest.
        d = d[r >= 1e-12]
        if len(d) < 2:
            return False
    ang = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * math.pi]))
    return bool(gaps.max() < math.pi - 1e-9)
