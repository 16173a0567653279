"""An independent checker of assembly plans: replays the moves on a voxel grid.

It shares only definitions with the planner (pieces, shapes, the frame conventions of
`poses`, the gripper's boxes), never its feasibility code: grasps are re-derived from
the poses in the plan, each gripper box swept up from its pose is tested against every
unit cube as a pair of oriented boxes (3D separating axes, exact) instead of being
voxelised, the in-hand turn is replayed at fine angle steps, and stability uses an
angular-gap test rather than a convex hull. A move fails when

  * the block it picks is not where the plan says, or the gripper does not hold it
    rigidly (pickup and release poses disagree through the pad frame);
  * the pickup is not vertical, a tilt exceeds the gripper's range, the pads are not on
    a contiguous row of cube centres, or the width is wrong;
  * the gripper (fingers, palm and the arm's wrist links), swept down from above at
    pickup or at release, comes closer than the gripper's `clearance` to the table, a
    block on the table, a cube of the partial build or a cube of the moved block
    itself (its pads aside);
  * a 2-DOF in-hand turn swings the held block closer than the clearance to the
    gripper's palm, finger bodies or wrist;
  * a 1-DOF lateral release turns the wrist outside the heading window the arm holds or
    beyond its reach (`grippers.ArmWrist`);
  * the block's lowering path is blocked, or a table release leaves it overlapping
    another block or unstable;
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

#: Tolerances: pose agreement (metres), how far a block may press into a face of
#: another (block-block overlap tests), and the slack of the clearance tests (a gap
#: of clearance - CLEARANCE_TOL still passes: the planner's own rounding).
POSE_TOL = 1e-6
TOUCH = 1.5e-3
CLEARANCE_TOL = 1e-7
#: Angle step (radians) of the replayed in-hand turn.
TURN_STEP = math.radians(0.5)
#: Height (metres) up to which the gripper's boxes are swept (it comes from above).
SWEEP_TOP = 1.0


class PlanCheckError(PlanningError):
    """A plan that does not replay: names the move (1-based) and the reason."""

    def __init__(self, move: int | None, piece: str | None, reason: str):
        self.move = move
        self.piece = piece
        self.reason = reason
        where = f"move {move} ({piece})" if move is not None else "plan"
        super().__init__(f"plan check failed at {where}: {reason}")


def check_plan(plan, gripper: GripperConfig | str | None = None, base_xy=(0.0, 0.0)) -> None:
    """Raises PlanCheckError unless every move of `plan` is feasible and the final build
    is the target shape (see module doc); the arm's base axis is at `base_xy` in the
    table frame. Returns None on success."""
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
        if g.dof == 1 and abs(z_rel[2]) < 1e-9:
            # The arm holds a lateral wrist only in its heading window and reach (ArmWrist).
            p = m.release_X_TG[:2, 3] - np.asarray(base_xy, dtype=float)
            heading = math.atan2(p[0] * z_rel[1] - p[1] * z_rel[0], p[0] * z_rel[0] + p[1] * z_rel[1])
            w = g.wrist
            if not w.lateral_heading_min - 1e-9 <= heading <= w.lateral_heading_max + 1e-9:
                fail(f"lateral release with z_G {math.degrees(heading):.0f} deg from the direction away from the "
                     f"arm's base: outside the {math.degrees(w.lateral_heading_min):.0f}.."
                     f"{math.degrees(w.lateral_heading_max):.0f} deg the arm holds")
            reach = float(np.hypot(*(p + (g.flange_height + w.d6) * z_rel[:2])))
            if reach > w.lateral_wrist_reach + 1e-9:
                fail(f"lateral release with the arm's wrist {reach:.3f} m from its base, beyond its "
                     f"{w.lateral_wrist_reach:.2f} m reach")
        _check_pads(piece, held_pick, m.pickup_X_TG @ X_GP_pick, m.width, unit, fail)
        if not g.can_grasp(m.width) or m.opening + 1e-9 < m.width or m.opening > g.max_opening + 1e-9:
            fail(f"width {m.width * 1e3:.1f} mm / opening {m.opening * 1e3:.1f} mm outside the gripper's range")
        margin = g.clearance - CLEARANCE_TOL
        placed_T = _placed_cubes(placed, X_TS, unit)
        # Pickup: the gripper, swept down to the block and up again, keeps its
        # clearance from the table, the other blocks, the build and the block itself.
        prisms = _swept_prisms(g, m.opening, m.pickup_X_TG, margin)
        if min(p[3] for p in prisms) < 0.0:
            fail(f"at pickup the gripper comes closer than {g.clearance * 1e3:.1f} mm to the table")
        for other, X in table.items():
            if other != m.piece and _prisms_hit_cubes(prisms, cell_centres(pieces[other], X, unit), X, unit):
                fail(f"at pickup the gripper comes closer than {g.clearance * 1e3:.1f} mm to block {other}")
        if _prisms_hit_cubes(prisms, cell_centres(piece, X_cur, unit), X_cur, unit):
            fail(f"at pickup the gripper comes closer than {g.clearance * 1e3:.1f} mm to the block it grasps "
                 f"(away from the pads)")
        if _prisms_hit_cubes(prisms, placed_T, X_TS, unit):
            fail(f"at pickup the gripper comes closer than {g.clearance * 1e3:.1f} mm to the partial build")
        if g.can_tilt and abs(m.pickup_tilt - m.release_tilt) > 1e-9:
            why = _turn_collision(g, piece, X_GP_pick @ m.X_PB, m.pickup_tilt, m.release_tilt, m.width, unit)
            if why:
                fail(f"turning the block in hand from {math.degrees(m.pickup_tilt):+.0f} to "
                     f"{math.degrees(m.release_tilt):+.0f} deg swings it into the gripper ({why})")
        del table[m.piece]
        # Release: the same at the release pose, and the block's own cubes.
        prisms = _swept_prisms(g, m.opening, m.release_X_TG, margin)
        if min(p[3] for p in prisms) < 0.0:
            fail(f"at release the gripper comes closer than {g.clearance * 1e3:.1f} mm to the table")
        if _prisms_hit_cubes(prisms, placed_T, X_TS, unit):
            fail(f"at release the gripper comes closer than {g.clearance * 1e3:.1f} mm to the partial build")
        for other, X in table.items():
            if _prisms_hit_cubes(prisms, cell_centres(pieces[other], X, unit), X, unit):
                fail(f"at release the gripper comes closer than {g.clearance * 1e3:.1f} mm to block {other} "
                     f"on the table")
        if _prisms_hit_cubes(prisms, cell_centres(piece, m.release_X_TB, unit), m.release_X_TB, unit):
            fail(f"at release the gripper comes closer than {g.clearance * 1e3:.1f} mm to the block it releases "
                 f"(away from the pads)")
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
                if _cubes_overlap(centres_T, m.release_X_TB, cell_centres(pieces[other], X, unit), X, unit):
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


def _placed_cubes(placed: dict, X_TS: np.ndarray, unit: float) -> np.ndarray:
    """(n, 3) centres in T of the cubes placed so far (shape cells in S)."""
    if not placed:
        return np.zeros((0, 3))
    c_S = (np.array(list(placed), dtype=float) + 0.5) * unit
    return c_S @ X_TS[:3, :3].T + X_TS[:3, 3]


def _swept_prisms(g: GripperConfig, opening: float, X_TG: np.ndarray, margin: float) -> list:
    """The gripper's boxes at X_TG, each grown by `margin` and swept up to SWEEP_TOP
    (the gripper comes down from above and leaves upwards), as oriented boxes
    (centre, axes as columns, half sizes, bottom z) in T. Needs an axis of G vertical
    (every pickup and release the checker lets through has one)."""
    R, t = X_TG[:3, :3], X_TG[:3, 3]
    out = []
    for lo, hi in g.collision_boxes(opening, up=tuple(np.round(R[2], 9).tolist())):
        lo, hi = np.array(lo) - margin, np.array(hi) + margin
        v = int(np.argmax(np.abs(R[2])))  # the box axis that is vertical in T
        c, h = (lo + hi) / 2, (hi - lo) / 2
        z_lo = float(R[2] @ c + t[2]) - h[v]
        # Stretch along the vertical axis from z_lo up to SWEEP_TOP.
        new_h = h.copy()
        new_h[v] = (SWEEP_TOP - z_lo) / 2
        centre = R @ c + t
        centre[2] = (SWEEP_TOP + z_lo) / 2
        out.append((centre, R, new_h, z_lo))
    return out


def _obb_overlap(ca: np.ndarray, Ra: np.ndarray, ha: np.ndarray, cb: np.ndarray, Rb: np.ndarray,
                 hb: np.ndarray) -> np.ndarray:
    """(n, m) True where oriented box A[i] overlaps box B[j] (centres (., 3), axes as
    columns (., 3, 3), half sizes (., 3)): the 15 separating axes of two boxes (their
    face normals and the cross products of their edges; parallel edges give no axis)."""
    n, m = len(ca), len(cb)
    A = np.broadcast_to(np.swapaxes(Ra, 1, 2)[:, None], (n, m, 3, 3))  # rows: A's axes
    B = np.broadcast_to(np.swapaxes(Rb, 1, 2)[None], (n, m, 3, 3))
    X = np.cross(A[:, :, :, None, :], B[:, :, None, :, :]).reshape(n, m, 9, 3)
    norm = np.linalg.norm(X, axis=3, keepdims=True)
    valid = np.concatenate([np.ones((n, m, 6), dtype=bool), norm[..., 0] > 1e-9], axis=2)
    L = np.concatenate([A, B, X / np.where(norm > 1e-9, norm, 1.0)], axis=2)  # (n, m, 15, 3)
    d = cb[None] - ca[:, None]  # (n, m, 3)
    ra = np.einsum("nmki,ni->nmk", np.abs(np.einsum("nmkd,ndi->nmki", L, Ra)), ha)
    rb = np.einsum("nmki,mi->nmk", np.abs(np.einsum("nmkd,mdi->nmki", L, Rb)), hb)
    sep = valid & (np.abs(np.einsum("nmkd,nmd->nmk", L, d)) >= ra + rb)
    return ~sep.any(axis=2)


def _prisms_hit_cubes(prisms: list, centres: np.ndarray, X_frame: np.ndarray, unit: float) -> bool:
    """True when a swept gripper box overlaps one of the unit cubes at `centres` (axes
    those of `X_frame`)."""
    if not len(centres):
        return False
    m = len(centres)
    ca = np.array([p[0] for p in prisms])
    Ra = np.array([p[1] for p in prisms])
    ha = np.array([p[2] for p in prisms])
    Rb = np.broadcast_to(X_frame[:3, :3], (m, 3, 3))
    return bool(_obb_overlap(ca, Ra, ha, np.asarray(centres), Rb, np.full((m, 3), unit / 2)).any())


def _turn_collision(g: GripperConfig, piece: Piece, X_GB: np.ndarray, tilt0: float, tilt1: float,
                    width: float, unit: float) -> str:
    """Replays a 2-DOF in-hand turn: the block, held at X_GB (in G, pads at tilt0),
    turns with the pads about their axis to tilt1. Returns what it comes closer than
    the clearance to (the palm, a finger body, the wrist) and at which tilt, or ''.
    Cubes on the pad axis (the grasped row) are held between the pads and only
    tested against the palm and wrist."""
    margin = g.clearance - CLEARANCE_TOL
    fingers = g.finger_body_boxes(width)
    boxes = list(fingers) + list(g.collision_boxes(width)[2:])
    names = ["a finger body"] * len(fingers) + ["the palm"] + ["the wrist"] * (len(boxes) - len(fingers) - 1)
    lo = np.array([b[0] for b in boxes]) - margin
    hi = np.array([b[1] for b in boxes]) + margin
    p_axis = np.array([g.finger_offset, 0.0, 0.0])
    rel = cell_centres(piece, X_GB, unit) - p_axis
    on_axis = (np.abs(rel[:, 0]) < 1e-6) & (np.abs(rel[:, 2]) < 1e-6)
    n = max(2, int(math.ceil(abs(tilt1 - tilt0) / TURN_STEP)) + 1)
    th = np.linspace(0.0, tilt1 - tilt0, n)
    c, s = np.cos(th), np.sin(th)
    Ry = np.zeros((n, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = c, s, 1.0, -s, c
    k = len(rel)
    cen = (np.einsum("nij,kj->nki", Ry, rel) + p_axis).reshape(-1, 3)  # (n * k, 3)
    Rb = np.einsum("nij,jl->nil", Ry, X_GB[:3, :3])
    Rb = np.repeat(Rb, k, axis=0)
    hit = _obb_overlap((lo + hi) / 2, np.broadcast_to(np.eye(3), (len(boxes), 3, 3)), (hi - lo) / 2,
                       cen, Rb, np.full((n * k, 3), unit / 2))  # (boxes, n * k)
    hit[:len(fingers)] &= ~np.tile(on_axis, n)[None]
    if not hit.any():
        return ""
    j, q = np.argwhere(hit)[0]
    return f"{names[j]}, {math.degrees(tilt0 + th[q // k]):+.1f} deg"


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
