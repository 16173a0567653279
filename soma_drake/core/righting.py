"""Righting a tilted block: pick it where it leans and put it down flat on a free spot, or
push it over.

A block knocked over or leaning on another lies tilted; perception gives its 6-DoF pose
(`perception.tilted_pose`). When one of its body axes lies horizontal, the block is a
flat orientation turned by some angle theta about that axis, and a 2-DOF gripper that
closes along the axis (y_G) takes it with its fingertips tilted by theta: the grasp of
the flat orientation (its X_PB) turned in hand. Released with the fingertips back at
the flat grasp's tilt, the block lies flat on the spot, and the planner takes it from
there like any loose block. A block with no body axis horizontal (resting on a corner of
its hull), or any tilted block for a gripper that cannot tilt, is pushed over instead
(`push_over`, the paper's "plow" move): the closed fingers go down beside it and push its
upper part along the way it leans, so that it falls onto a face; where it lies then is
for a fresh look. Plain NumPy (the planning core)."""

from __future__ import annotations

import math

import numpy as np

from soma_drake.core.grasps import MovePlanner, Neighbours
from soma_drake.core.grippers import GripperConfig
from soma_drake.core.layout import DEFAULT_REACH, BlockPose, ReachArea, polygon_distance
from soma_drake.core.partial_build import table_pose
from soma_drake.core.pieces import Piece, convex_hull_2d
from soma_drake.core.plan import Move
from soma_drake.core.poses import placement_pose
from soma_drake.core.regrasp import Spot, put_down_targets
from soma_drake.core.rotations import ROTATIONS
from soma_drake.errors import PlanningError

#: A body axis this close to horizontal (rad) is taken as the axis the block is turned about.
#: The rest of the tilt the grasp cannot take up, so it stays within the collision checker's
#: limit on how far a block may lie turned from where the gripper takes it (2 x
#: `VerifyConfig.rest_angle`, 2.3 deg); at 6 deg a tower trial's righting of the P was refused
#: at verification (5.0 deg) and the run failed. A block leaning more is tipped instead.
MAX_AXIS_TILT = math.radians(2.0)
#: The grasp's closing axis y_G within this angle (rad) of that axis.
MAX_GRASP_MISALIGN = math.radians(6.0)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _ry(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def flat_equivalents(piece: Piece, X_TB: np.ndarray, unit: float,
                     max_axis_tilt: float = MAX_AXIS_TILT) -> list[tuple[BlockPose, float, np.ndarray, np.ndarray]]:
    """The flat orientations a tilted block at X_TB is turned from, smallest turn first:
    (the flat pose (about the same centroid), theta, the horizontal axis a in T, X_TB of
    the flat pose), with R_TB = R_a(theta) * R_flat. Empty when no body axis lies within
    `max_axis_tilt` of horizontal."""
    X = np.asarray(X_TB, float)
    R = X[:3, :3]
    c_B = (piece.cells_array.mean(axis=0) + 0.5) * unit  # the centroid of the cubes, in B
    p_c = X[:3, 3] + R @ c_B
    out = []
    for k in range(3):
        a = R[:, k].copy()
        if abs(a[2]) > math.sin(max_axis_tilt):
            continue
        a[2] = 0.0
        a /= np.linalg.norm(a)
        for j in range(3):
            if j == k:
                continue
            for sign in (1.0, -1.0):
                w = sign * R[:, j]
                theta = math.atan2(float(np.cross([0.0, 0.0, 1.0], w) @ a), float(w[2]))
                R_flat = _rot(a, -theta) @ R
                # Snap to the nearest rotation with a body axis exactly vertical.
                best = max(ROTATIONS, key=lambda R_L: (R_flat @ np.asarray(R_L, float).T)[2, 2])
                Rz = R_flat @ np.asarray(best, float).T
                yaw = math.atan2(Rz[1, 0], Rz[0, 0])
                c, s = math.cos(yaw), math.sin(yaw)
                R_flat = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.asarray(best, float)
                X_flat = np.eye(4)
                X_flat[:3, :3] = R_flat
                X_flat[:3, 3] = p_c - R_flat @ c_B
                pose = table_pose(piece, X_flat, unit)
                X_flat = placement_on_table(piece, pose, unit)
                theta = _signed_angle(R_flat, R, a)
                out.append((pose, theta, a, X_flat))
    out.sort(key=lambda o: abs(o[1]))
    seen, unique = set(), []
    for o in out:
        key = (o[0].label, round(o[1], 3), tuple(np.round(o[2], 3)))
        if key not in seen:
            seen.add(key)
            unique.append(o)
    return unique


def placement_on_table(piece: Piece, pose: BlockPose, unit: float) -> np.ndarray:
    """X_TB of a block resting flat on the table at `pose`."""
    return pose.X_TB(piece, unit)


def _signed_angle(R_flat: np.ndarray, R: np.ndarray, a: np.ndarray) -> float:
    """theta of R ~= R_a(theta) R_flat (least squares over the body axes)."""
    D = R @ R_flat.T
    # The rotation about a: the angle of D projected on the plane normal to a.
    u = np.cross(a, [0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.cross(a, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = D @ u
    return math.atan2(float(np.cross(u, v) @ a), float(u @ v))


def _pickup_frame(X_TB: np.ndarray, X_PB: np.ndarray, tilt: float, gripper: GripperConfig) -> np.ndarray:
    """X_TG holding the block at X_TB with pad tilt `tilt`: X_TB = X_TG * Trans(finger_offset) * Ry(tilt) * X_PB."""
    X_GP = np.eye(4)
    X_GP[:3, :3] = _ry(tilt)
    X_GP[0, 3] = gripper.finger_offset
    return np.asarray(X_TB, float) @ np.linalg.inv(X_GP @ np.asarray(X_PB, float))


def _inside(pts: np.ndarray, box, margin: float) -> bool:
    lo, hi = np.asarray(box[0], float) - margin, np.asarray(box[1], float) + margin
    return bool(np.any(np.all((pts > lo) & (pts < hi), axis=1)))


def _clears_gripper(piece: Piece, X_TB: np.ndarray, X_TG: np.ndarray, gripper: GripperConfig, opening: float,
                    tilt: float, unit: float, step: float = 0.004) -> bool:
    """True when the block at X_TB, held by G at X_TG with the pads tilted by `tilt`, keeps
    `gripper.clearance` from the palm and the fingers' bodies (which do not tilt), and the
    tilted pads stay above the table: points every `step` m through its cubes, in G."""
    g = np.arange(0.0, unit + 1e-9, step)
    grid = np.array([[x, y, z] for x in g for y in g for z in g])
    pts_B = np.concatenate([np.asarray(c, float) * unit + grid for c in piece.cells])
    X_GB = np.linalg.inv(np.asarray(X_TG, float)) @ np.asarray(X_TB, float)
    pts = pts_B @ X_GB[:3, :3].T + X_GB[:3, 3]
    h0 = gripper.finger_length - gripper.pad_height / 2
    px, py, pz = gripper.palm_size
    palm = ((-px / 2, -py / 2, h0), (px / 2, py / 2, h0 + pz))
    cl = gripper.clearance
    if _inside(pts, palm, cl) or any(_inside(pts, b, cl) for b in gripper.finger_body_boxes(opening)):
        return False
    # The pads (finger_width x pad_height, at the pad centre line) turned by the tilt.
    w2, h2 = gripper.finger_width / 2, gripper.pad_height / 2
    corners = np.array([[gripper.finger_offset + sx * w2, 0.0, sz * h2] for sx in (-1, 1) for sz in (-1, 1)])
    R = np.asarray(X_TG, float)[:3, :3] @ _ry(tilt)
    pivot = np.array([gripper.finger_offset, 0.0, 0.0])
    z = (corners - pivot) @ R.T + np.asarray(X_TG, float)[:3, :3] @ pivot
    return bool((z[:, 2] + X_TG[2, 3]).min() >= cl)


def righting_move(planner: MovePlanner, piece: Piece, X_TB: np.ndarray, spot: Spot,
                  neighbours: Neighbours, on_table: int, gripper: GripperConfig) -> Move:
    """A "preposition" move that picks the tilted block at X_TB with its fingertips turned
    about the block's horizontal axis and puts it down flat (stable, not upright) on `spot`.
    PlanningError saying why when there is none: a gripper that cannot tilt, no body axis
    horizontal, or no grasp closing along it within the tilt limit."""
    if not gripper.can_tilt:
        raise PlanningError(f"block {piece.name} lies tilted: the {gripper.name} gripper cannot turn a block in "
                            "hand to pick it as it leans")
    options = flat_equivalents(piece, X_TB, planner.unit)
    if not options:
        raise PlanningError(f"block {piece.name} lies tilted with no body axis horizontal; it cannot be taken "
                            "with its fingertips turned")
    X_TB = np.asarray(X_TB, float)
    best = None
    targets = [t for yaws in put_down_targets(piece, spot, planner.unit) for t in yaws]
    for src, theta, a, _ in options:
        for at, target in targets:
            for c in planner.grasps(piece, src, target, neighbours):
                if not c.free(0, on_table):
                    continue
                gr = c.grasp()
                y_G = np.asarray(gr.pickup_X_TG, float)[:3, 1]
                align = float(a @ y_G)
                if abs(align) < math.cos(MAX_GRASP_MISALIGN):
                    continue
                # The fingertips turned by the lean, whichever way keeps the wrist vertical.
                turns = [float(gr.pickup_tilt) + k * math.copysign(theta, align) for k in (1.0, -1.0)]
                vertical = math.cos(MAX_AXIS_TILT + MAX_GRASP_MISALIGN)
                tilt = next((tt for tt in turns if _pickup_frame(X_TB, gr.X_PB, tt, gripper)[2, 2] > vertical), None)
                if tilt is None or abs(tilt) > gripper.tilt_limit + 1e-9:
                    continue
                if not _clears_gripper(piece, X_TB, _pickup_frame(X_TB, gr.X_PB, tilt, gripper), gripper,
                                       float(gr.opening), tilt, planner.unit):
                    continue
                cost = c.cost + abs(theta)  # the smaller turn in hand first
                if best is None or cost < best[0]:
                    best = (cost, c, gr, tilt, at, src)
                break
    if best is None:
        raise PlanningError(f"block {piece.name} lies tilted: no grasp closes along its horizontal axis within the "
                            f"fingertips' tilt limit ({math.degrees(gripper.tilt_limit):.0f} deg) onto a free spot")
    _, c, gr, tilt, at, src = best
    X_pick = _pickup_frame(X_TB, gr.X_PB, tilt, gripper)
    X_pick[:3, :3] = np.asarray(gr.pickup_X_TG, float)[:3, :3]  # vertical, yawed as the flat grasp
    label = gr.target_label
    X_rel_TB = c.target.X_TF @ placement_pose(piece, label, tuple(c.target.offset), planner.unit)
    pose = at.pose(piece.name, label)
    return Move(piece.name, "preposition", X_pick, tilt, gr.release_X_TG, gr.release_tilt, gr.width, gr.opening,
                gr.cost, gr.X_PB, src, label, X_rel_TB, (), pose)


#: Gap (m) between the fingers and the block when they go down beside it.
PUSH_GAP = 0.008
#: How far (m) past the block's centre the fingers push it.
PUSH_PAST_CENTRE = 0.0125
#: Free corridor (m) on each side of the push path and past its end (where the block falls).
PUSH_CLEARANCE = 0.015
#: How far (m) above the table the fingertips press a block down to.
PRESS_FLOOR = 0.004


def _corners_T(piece: Piece, X_TB: np.ndarray, unit: float) -> np.ndarray:
    d = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pts = np.concatenate([(np.asarray(c, float) + d) * unit for c in piece.cells])
    X = np.asarray(X_TB, float)
    return pts @ X[:3, :3].T + X[:3, 3]


def _plow(piece: Piece, yaw: float, p0, p1, centre, X_TB: np.ndarray, gripper: GripperConfig) -> Move:
    """The "plow" Move: G vertical at `yaw`, fingers closed, their centre line (x_G =
    finger_offset: off the wrist axis on the 1-DOF gripper) going from p0 to p1; its pickup
    pose only records where the block's centre was."""
    R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1.0]])
    X0, X1 = np.eye(4), np.eye(4)
    X0[:3, :3] = X1[:3, :3] = R
    off = R[:, 0] * gripper.finger_offset  # G -> the fingers' centre line
    X0[:3, 3], X1[:3, 3] = np.asarray(p0, float) - off, np.asarray(p1, float) - off
    pose = BlockPose(piece.name, 0, float(centre[0]), float(centre[1]), 0.0)
    return Move(piece.name, "plow", X0, 0.0, X1, 0.0, 0.0, gripper.min_opening, 0.0, np.eye(4), pose, 0,
                np.asarray(X_TB, float), (), None)


def _outside(poly: np.ndarray, p: np.ndarray) -> float:
    """Signed distance of p outside the convex polygon (negative inside)."""
    d = -math.inf
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        n = np.array([e[1], -e[0]]) / np.linalg.norm(e)  # outward for counter-clockwise
        d = max(d, float((p - a) @ n))
    return d


def press_over(piece: Piece, X_TB: np.ndarray, unit: float, gripper: GripperConfig,
               others: list[tuple[Piece, np.ndarray]] = (), keep_out: list[np.ndarray] = (),
               reach: ReachArea = DEFAULT_REACH) -> Move:
    """A "plow" move tipping the tilted block at X_TB over by pressing down on it: the
    closed fingers come down vertically onto a point of its upper surface that overhangs
    its support (the hull of its points on the table) and press it to `PRESS_FLOOR` above
    the table, so that it turns about the support's edge onto a face (a block resting on a
    corner of its hull slides when pushed sideways, it does not tip). The point: of those
    overhanging by 8 mm or more, the one whose press turns the block most, among those
    whose landing (the block's size past the support edge) keeps `PUSH_CLEARANCE` from the
    `others`, the `keep_out` polygons and the reach's edge; the wrist yaw: the one that
    keeps the palm highest over the block. PlanningError when none."""
    X = np.asarray(X_TB, float)
    P = _corners_T(piece, X, unit)
    support = convex_hull_2d(P[P[:, 2] < P[:, 2].min() + 0.002][:, :2])
    if len(support) < 3:
        raise PlanningError(f"press {piece.name} over: it does not rest on a face of its hull")
    # Points of the upper surface: every cube's top-facing face centres and corners.
    g = np.linspace(0.0, 1.0, 5)
    face = np.array([[x, y, 1.0] for x in g for y in g])
    pts = []
    for c in piece.cells:
        for k in range(3):
            for side in (0.0, 1.0):
                f = np.roll(face, k - 2, axis=1)
                f[:, k] = side
                n = np.zeros(3)
                n[k] = 1.0 if side else -1.0
                if (X[:3, :3] @ n)[2] > 0.3:  # faces up
                    pts.append((np.asarray(c, float) + f) * unit)
    surf = np.concatenate(pts) @ X[:3, :3].T + X[:3, 3]
    c2 = support.mean(axis=0)
    size = float(np.ptp(P[:, :2], axis=0).max())
    other_pts = [_corners_T(q, Xq, unit)[:, :2] for q, Xq in others]
    half_fingers = gripper.min_opening / 2 + gripper.finger_thickness
    h0 = gripper.finger_length - gripper.pad_height / 2
    px, py, _ = gripper.palm_size
    # The turn a press down to the floor gives about the nearest support edge: largest first.
    over_all = np.array([_outside(support, q[:2]) for q in surf])
    turn = np.arctan2(surf[:, 2] - PRESS_FLOOR, np.maximum(over_all, 1e-6))
    for i in np.argsort(-turn):
        p, over = surf[i], over_all[i]
        if over < 0.008:
            continue
        d = p[:2] - c2
        d /= np.linalg.norm(d)
        n = np.array([-d[1], d[0]])
        landing = np.array([c2 + d * s0 + n * w0 for s0 in (0.0, size + PUSH_CLEARANCE) for w0 in (-size, size)])
        landing = landing[[0, 1, 3, 2]]
        if any(polygon_distance(landing, np.asarray(k, float)) <= 0.0 for k in keep_out):
            continue
        if any(polygon_distance(landing, convex_hull_2d(q)) <= PUSH_CLEARANCE for q in other_pts):
            continue
        if not all(reach.x_min <= x <= reach.x_max and reach.y_min <= y <= reach.y_max for x, y in landing):
            continue
        best = None
        for yaw in np.radians(np.arange(0.0, 180.0, 15.0)):
            R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
            loc = (P[:, :2] - p[:2]) @ R  # in G's x, y, from the fingers' centre line (on p)
            fingers = (np.abs(loc[:, 0]) <= gripper.finger_width / 2 + 0.002) & \
                (np.abs(loc[:, 1]) <= half_fingers + 0.002)
            palm = (np.abs(loc[:, 0] + gripper.finger_offset) <= px / 2 + 0.003) & (np.abs(loc[:, 1]) <= py / 2 + 0.003)
            z_touch = float(P[fingers, 2].max()) if fingers.any() else float(p[2])
            z_palm = float(P[palm, 2].max()) if palm.any() else 0.0
            if best is None or z_palm < best[0]:
                best = (z_palm, yaw, max(z_touch, float(p[2])))
        z_palm, yaw, z_touch = best
        z_start = z_touch + gripper.pad_height / 2 + 0.005
        z_end = max(PRESS_FLOOR + gripper.pad_height / 2, z_palm - h0 + 0.002 - 0.5 * (z_touch - PRESS_FLOOR))
        if z_end >= z_start - 0.005:
            continue
        return _plow(piece, yaw, [p[0], p[1], z_start], [p[0], p[1], z_end], c2, X, gripper)
    raise PlanningError(f"press {piece.name} over: no overhanging point with a free landing to press it down at")


def _easiest_tip(P: np.ndarray, c: np.ndarray, n: int = 72) -> float:
    """The heading (rad) in which a block with corners P (k, 3) and centre of mass c tips over
    at the least push: the one in which the centre of mass lies nearest the edge of its
    support (the hull of its lowest corners) it would turn about, so the tipping torque
    needs the smallest force against the block's weight. A block leaning over an edge tips
    the way it leans; a plate standing on an edge (a T knocked onto its side and turned
    45 deg in its plane, resting on two cube edges) tips across its thickness, where a push
    in its plane only slides it."""
    low = P[P[:, 2] < P[:, 2].min() + 0.002][:, :2] - c[:2]
    a = np.arange(n) * (2 * math.pi / n)
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    reach = (low @ d.T).max(axis=0)  # how far the support extends past c in each heading
    return float(a[int(np.argmin(reach + 1e-9 * np.arange(n)))])


def push_over(piece: Piece, X_TB: np.ndarray, unit: float, gripper: GripperConfig,
              others: list[tuple[Piece, np.ndarray]] = (), keep_out: list[np.ndarray] = (),
              reach: ReachArea = DEFAULT_REACH) -> Move:
    """A "plow" move pushing the tilted block at X_TB over with the closed fingers: G
    (vertical, y_G along the push) goes down at `pickup_X_TG` with the fingers beside the
    block, moves horizontally to `release_X_TG`, and rises; the fingers' centre line (x_G =
    finger_offset) goes through the block's centre of mass. The push is at 0.6 of the block's height
    (above its centre of mass, so that it tips; higher when the palm would not pass over
    the block), first in the heading it tips over most easily (`_easiest_tip`: for a block
    leaning over an edge, the way it leans), else turned
    by up to 90 deg either way, else against it: the first direction whose path and landing
    (the block's size past the end) keep `PUSH_CLEARANCE` from the `others` (piece, X_TB),
    stay out of the `keep_out` convex polygons ((k, 2) in T: the build area) and inside
    `reach`. PlanningError when none does or the block is too low to push."""
    P = _corners_T(piece, X_TB, unit)
    centres = np.array([np.asarray(X_TB, float)[:3, :3] @ ((np.asarray(c, float) + 0.5) * unit)
                        for c in piece.cells]) + np.asarray(X_TB, float)[:3, 3]
    c = centres.mean(axis=0)
    top = float(P[:, 2].max())
    # Above the centre of mass; the palm (from finger_length - pad_height / 2 above G) over the top.
    palm = gripper.finger_length - gripper.pad_height / 2
    h = max(0.6 * top, top - palm + 0.003, gripper.pad_height / 2 + 0.003)
    if h > top - 0.006:
        raise PlanningError(f"push {piece.name} over: it stands {1e3 * top:.0f} mm high, too low for the fingers")
    a0 = _easiest_tip(P, c)
    size = float(np.ptp(P[:, :2], axis=0).max())
    half_fingers = gripper.min_opening / 2 + gripper.finger_thickness + gripper.pad_thickness
    other_pts = [(_corners_T(q, X, unit)[:, :2]) for q, X in others]
    for turn in (0.0, math.pi / 6, -math.pi / 6, math.pi / 3, -math.pi / 3, math.pi / 2, -math.pi / 2, math.pi):
        a = a0 + turn
        d = np.array([math.cos(a), math.sin(a)])
        n = np.array([-d[1], d[0]])
        back = float(np.max(-(P[:, :2] - c[:2]) @ d))
        start = c[:2] - d * (back + half_fingers + PUSH_GAP)
        end = c[:2] + d * PUSH_PAST_CENTRE
        # The corridor: from behind the fingers to the block's size past the end, the
        # block's width (and the fingers') either side.
        s0, s1 = -(back + 2 * half_fingers + PUSH_GAP), PUSH_PAST_CENTRE + size + PUSH_CLEARANCE
        w = max(float(np.max(np.abs((P[:, :2] - c[:2]) @ n))), gripper.finger_width / 2) + PUSH_CLEARANCE

        def inside(pts: np.ndarray) -> bool:
            u, v = (pts - c[:2]) @ d, (pts - c[:2]) @ n
            return bool(np.any((u > s0) & (u < s1) & (np.abs(v) < w)))

        box = np.array([[s0, -w], [s1, -w], [s1, w], [s0, w]])
        corners = c[:2] + box[:, :1] * d + box[:, 1:] * n
        if any(inside(pts) for pts in other_pts):
            continue
        if any(polygon_distance(corners, np.asarray(k, float)) <= 0.0 for k in keep_out):
            continue
        if not all(reach.x_min <= x <= reach.x_max and reach.y_min <= y <= reach.y_max for x, y in corners):
            continue
        yaw = a - math.pi / 2  # y_G along d
        return _plow(piece, yaw, [start[0], start[1], h], [end[0], end[1], h], c, X_TB, gripper)
    raise PlanningError(f"push {piece.name} over: no free direction to push it in (other blocks, the build area "
                        "or the edge of the reach in every one)")


__all__ = ["MAX_AXIS_TILT", "PUSH_GAP", "flat_equivalents", "press_over", "push_over", "righting_move"]
