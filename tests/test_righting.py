"""Righting a tilted block (core/righting.py): picked as it leans with the fingertips turned,
put down flat on a free spot.

Checked independently of the move's own transform chain: the block's cubes at the tilted pose
are projected on the grasp's closing axis (the span is the grasp width, the pad centre lies on a
cube face at both ends), and the put-down pose rests flat on the table in a stable orientation."""

import math

import numpy as np
import pytest

from soma_drake.core.grasps import DEFAULT_WEIGHTS, MovePlanner, Neighbours
from soma_drake.core.grippers import gripper_config
from soma_drake.core.layout import BlockPose, is_upright
from soma_drake.core.partial_build import check_placement
from soma_drake.core.pieces import SOMA
from soma_drake.core.regrasp import Spot
from soma_drake.core.righting import PRESS_FLOOR, flat_equivalents, press_over, push_over, righting_move
from soma_drake.errors import PlanningError

UNIT = 0.025


def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _tilted(piece, label, axis_index, angle, yaw=0.4):
    """A flat pose turned by `angle` about one of its horizontal body axes, through the body origin."""
    X = BlockPose(piece.name, label, 0.45, 0.10, yaw).X_TB(piece, UNIT)
    a = X[:3, axis_index].copy()
    X[:3, :3] = _rot(a, angle) @ X[:3, :3]
    X[2, 3] += 0.02
    return X


def _corners(piece, X):
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pts = np.concatenate([(np.asarray(cell, float) + c) * UNIT for cell in piece.cells])
    return pts @ X[:3, :3].T + X[:3, 3]


def _horizontal_axes(X):
    return [k for k in range(3) if abs(X[2, k]) < 1e-9]


CASES = [(name, math.radians(deg)) for name in SOMA.names for deg in (30.0, -40.0, 55.0)]


@pytest.mark.parametrize("name,angle", CASES)
def test_the_grasp_closes_across_the_leaning_block_and_puts_it_down_flat(name, angle):
    piece = SOMA[name]
    g = gripper_config("2dof")
    planner = MovePlanner(g, DEFAULT_WEIGHTS, UNIT)
    label = piece.stable_labels()[0]
    X0 = BlockPose(name, label, 0.45, 0.10, 0.4).X_TB(piece, UNIT)
    axis = _horizontal_axes(X0)[0]
    X = _tilted(piece, label, axis, angle)
    m = righting_move(planner, piece, X, Spot(0.30, -0.20, 0.0), Neighbours([], UNIT), 0, g)
    assert m.kind == "preposition" and abs(m.pickup_tilt) <= g.tilt_limit + 1e-9
    R_G = m.pickup_X_TG[:3, :3]
    assert abs(R_G[2, 2]) > 1 - 1e-9 or abs(R_G[2, 0]) > 1 - 1e-9  # a vertical wrist
    y_G = R_G[:, 1]
    # The closing axis is the block's horizontal axis; the cubes span the grasp width along it.
    assert abs(abs(y_G @ X[:3, axis]) - 1.0) < 1e-6
    # Each pad centre (G at finger offset 0, half the width out along y_G) touches the face of a
    # cube on its inner side, and sits inside none.
    p_G = m.pickup_X_TG[:3, 3]
    centres = [X[:3, :3] @ ((np.asarray(c, float) + 0.5) * UNIT) + X[:3, 3] for c in piece.cells]
    for side in (1.0, -1.0):
        p = p_G + side * m.width / 2 * y_G
        local = [X[:3, :3].T @ (p - c) for c in centres]
        assert not any(np.all(np.abs(v) < UNIT / 2 - 1e-6) for v in local), f"{name}: a pad inside a cube"
        touching = [v for v, c in zip(local, centres)
                    if np.all(np.abs(v) <= UNIT / 2 + 1e-6) and side * ((p - c) @ y_G) > 0]
        assert touching, f"{name}: the pad at side {side:+.0f} touches no cube"
    # Put down flat: lowest cube corner on the table, a stable, not upright orientation.
    rel = _corners(piece, m.release_X_TB)
    assert rel[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert piece.is_stable(m.release_label) and not is_upright(piece, m.release_label)
    assert m.release_pose.x == pytest.approx(0.30) and m.release_pose.y == pytest.approx(-0.20)


def test_a_fitted_lean_is_taken_with_the_wrist_vertical():
    """The V's 6-DoF fit in the closed-loop test (leaning 45 deg on its diagonal, seen by the look
    before its pickup): the fingertips turn whichever way keeps the wrist vertical, and the block
    held that way is where the fit has it (a sign slip here once asked for the block 56 mm and
    90 deg off, and the loop refused the move)."""
    piece, g = SOMA["V"], gripper_config("2dof")
    X = np.array([[-0.0021, -0.0017, -1.0000, 0.6094],
                  [0.7073, -0.7069, -0.0003, 0.0642],
                  [-0.7069, -0.7073, 0.0027, 0.0525],
                  [0.0000, 0.0000, 0.0000, 1.0000]])
    m = righting_move(MovePlanner(g, DEFAULT_WEIGHTS, UNIT), piece, X, Spot(0.3, -0.2, 0.0), Neighbours([], UNIT), 0, g)
    assert abs(m.pickup_X_TG[2, 2] - 1.0) < 1e-9
    c, s = math.cos(m.pickup_tilt), math.sin(m.pickup_tilt)
    X_GP = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    held = m.pickup_X_TG @ X_GP @ m.X_PB
    assert check_placement(piece, held, X, unit=UNIT, position_tolerance=0.002,
                           angle_tolerance=math.radians(2.0)).ok
    assert abs(abs(math.degrees(m.pickup_tilt - m.release_tilt)) - 45.0) < 1.0


def test_the_flat_orientation_is_found_with_its_turn():
    piece = SOMA["L"]
    label = piece.stable_labels()[0]
    X0 = BlockPose("L", label, 0.45, 0.10, 0.4).X_TB(piece, UNIT)
    X = _tilted(piece, label, _horizontal_axes(X0)[0], math.radians(25.0))
    options = flat_equivalents(piece, X, UNIT)
    assert options and abs(options[0][1]) == pytest.approx(math.radians(25.0), abs=1e-9)
    assert options[0][0].label == label


def test_a_gripper_that_cannot_tilt_or_a_block_with_no_horizontal_axis_is_refused():
    piece = SOMA["V"]
    label = piece.stable_labels()[0]
    X0 = BlockPose("V", label, 0.45, 0.10, 0.4).X_TB(piece, UNIT)
    X = _tilted(piece, label, _horizontal_axes(X0)[0], math.radians(30.0))
    g1 = gripper_config("1dof")
    with pytest.raises(PlanningError, match="cannot turn a block in hand"):
        righting_move(MovePlanner(g1, DEFAULT_WEIGHTS, UNIT), piece, X, Spot(0.3, -0.2, 0.0), Neighbours([], UNIT),
                      0, g1)
    X2 = X.copy()
    X2[:3, :3] = _rot([1.0, 1.0, 0.3], 0.7) @ X0[:3, :3]  # no body axis horizontal
    g2 = gripper_config("2dof")
    with pytest.raises(PlanningError, match="no body axis horizontal"):
        righting_move(MovePlanner(g2, DEFAULT_WEIGHTS, UNIT), piece, X2, Spot(0.3, -0.2, 0.0), Neighbours([], UNIT),
                      0, g2)


def _on_corner(piece="P", xy=(0.45, 0.15)):
    """The P as a knock-over left it in a campaign trial (tower, seed 2, read from the plant):
    on a corner facet of its hull, each body axis 35 deg from horizontal."""
    R = np.array([[0.473, 0.339, -0.813], [0.665, -0.743, 0.078], [-0.577, -0.578, -0.577]])
    U, _, Vt = np.linalg.svd(R)
    X = np.eye(4)
    X[:3, :3] = U @ Vt
    X[:3, 3] = [xy[0], xy[1], 0.0]
    X[2, 3] -= _corners(SOMA[piece], X)[:, 2].min()
    return X


def _push_checks(piece, X, m, g):
    """Independent of push_over's own construction: the fingers go down clear of the block,
    push it above its centre of mass past its centre, and the palm passes over its top."""
    P = _corners(piece, X)
    R = m.pickup_X_TG[:3, :3]
    assert abs(R[2, 2] - 1.0) < 1e-9  # vertical
    d = m.release_X_TG[:3, 3] - m.pickup_X_TG[:3, 3]
    assert abs(d[2]) < 1e-12 and np.linalg.norm(d) > 0.02
    d /= np.linalg.norm(d)
    np.testing.assert_allclose(R[:, 1], d, atol=1e-9)  # pushing with a finger's back, along y_G
    lead = g.min_opening / 2 + g.finger_thickness + g.pad_thickness
    face0 = m.pickup_X_TG[:3, 3] @ d + lead
    assert ((P @ d) - face0).min() >= 0.005  # down beside it, not onto it
    centres = np.array([X[:3, :3] @ ((np.asarray(c, float) + 0.5) * UNIT) + X[:3, 3] for c in piece.cells])
    c = centres.mean(axis=0)
    assert m.release_X_TG[:3, 3] @ d > c @ d  # past its centre
    # The fingers (their boxes at x_G = finger_offset: off the wrist axis on the 1-DOF gripper)
    # go through the centre of mass, not the wrist axis.
    F0 = m.pickup_X_TG[:3, 3] + R[:, 0] * g.finger_offset
    n = np.array([-d[1], d[0], 0.0])
    assert abs((c - F0) @ n) < 1e-9
    h = m.pickup_X_TG[2, 3]
    assert c[2] < h < P[:, 2].max()  # above the centre of mass, below the top
    assert h + g.finger_length - g.pad_height / 2 > P[:, 2].max()  # the palm clears the top
    assert h - g.pad_height / 2 > 0.0  # the fingertips above the table


@pytest.mark.parametrize("gripper", ["2dof", "1dof"])
def test_a_block_on_a_corner_is_pushed_over_along_its_lean(gripper):
    piece, g = SOMA["P"], gripper_config(gripper)
    X = _on_corner()
    with pytest.raises(PlanningError, match="no body axis horizontal" if g.can_tilt else "cannot turn a block"):
        righting_move(MovePlanner(g, DEFAULT_WEIGHTS, UNIT), piece, X, Spot(0.3, -0.2, 0.0), Neighbours([], UNIT),
                      0, g)
    m = push_over(piece, X, UNIT, g)
    assert m.kind == "plow" and m.piece == "P"
    _push_checks(piece, X, m, g)
    P = _corners(piece, X)
    top = P[int(np.argmax(P[:, 2]))][:2]
    lean = top - P[:, :2].mean(axis=0)
    d = (m.release_X_TG - m.pickup_X_TG)[:2, 3]
    assert lean @ d > 0  # the way it leans


def _hull2(points):
    from scipy.spatial import ConvexHull

    return points[ConvexHull(points).vertices]


@pytest.mark.parametrize("gripper", ["2dof", "1dof"])
def test_a_block_on_a_corner_is_pressed_down_where_it_overhangs_its_support(gripper):
    """Independent of press_over's own geometry (scipy's hull, the fingers' boxes in G): the
    fingers come down vertically clear of the block onto a point over it, outside its support
    on the table, and press it to just above the table. The point is under the fingers (x_G =
    finger_offset), not under the wrist axis: 35 mm apart on the 1-DOF gripper."""
    piece, g = SOMA["P"], gripper_config(gripper)
    X = _on_corner()
    m = press_over(piece, X, UNIT, g)
    assert m.kind == "plow"
    p0, p1 = m.pickup_X_TG[:3, 3], m.release_X_TG[:3, 3]
    p0, p1 = (p + m.pickup_X_TG[:3, 0] * g.finger_offset for p in (p0, p1))
    np.testing.assert_allclose(p0[:2], p1[:2])  # straight down
    assert abs(m.pickup_X_TG[2, 2] - 1.0) < 1e-12
    P = _corners(piece, X)
    support = _hull2(P[P[:, 2] < P[:, 2].min() + 1e-3][:, :2])
    footprint = _hull2(P[:, :2])

    def outside(poly, q):
        from matplotlib.path import Path
        return not Path(poly).contains_point(q)

    assert outside(support, p0[:2]) and not outside(footprint, p0[:2])
    # At the start the fingertips (their boxes in G) are above every block point under them.
    lo = p0[2] - g.pad_height / 2
    R = m.pickup_X_TG[:3, :3]
    loc = (P - p0) @ R
    under = (np.abs(loc[:, 0]) <= g.finger_width / 2) & (np.abs(loc[:, 1]) <= g.min_opening / 2 + g.finger_thickness)
    assert not under.any() or P[under, 2].max() < lo
    # Pressed to just above the table, well below where it touches the block.
    assert p1[2] - g.pad_height / 2 == pytest.approx(PRESS_FLOOR, abs=1e-3) or p1[2] < p0[2] - 0.015
    assert p1[2] - g.pad_height / 2 >= PRESS_FLOOR - 1e-9
    with pytest.raises(PlanningError, match="no overhanging point"):
        press_over(piece, X, UNIT, g, keep_out=[np.array([[0.0, -1.0], [1.0, -1.0], [1.0, 1.0], [0.0, 1.0]])])


def test_a_push_turns_away_from_a_neighbour_and_the_build_area_and_can_be_refused():
    piece, g = SOMA["P"], gripper_config("2dof")
    X = _on_corner()
    first = push_over(piece, X, UNIT, g)
    d0 = (first.release_X_TG - first.pickup_X_TG)[:2, 3]
    d0 /= np.linalg.norm(d0)
    # A block where the first push would send the P.
    ahead = BlockPose("V", 1, *(X[:2, 3] + 0.11 * d0), 0.0)
    other = (SOMA["V"], ahead.X_TB(SOMA["V"], UNIT))
    m = push_over(piece, X, UNIT, g, others=[other])
    _push_checks(piece, X, m, g)
    d = (m.release_X_TG - m.pickup_X_TG)[:2, 3]
    assert abs(d @ d0 / np.linalg.norm(d)) < 0.99  # another direction
    corners_V = _corners(SOMA["V"], other[1])[:, :2]
    start, end = m.pickup_X_TG[:2, 3], m.release_X_TG[:2, 3]
    u = (corners_V - start) @ (d / np.linalg.norm(d))
    v = (corners_V - start) @ np.array([-d[1], d[0]]) / np.linalg.norm(d)
    assert not np.any((u > 0) & (u < np.linalg.norm(end - start) + 0.08) & (np.abs(v) < 0.03))
    everywhere = np.array([[0.0, -1.0], [1.0, -1.0], [1.0, 1.0], [0.0, 1.0]])
    with pytest.raises(PlanningError, match="no free direction"):
        push_over(piece, X, UNIT, g, keep_out=[everywhere])


@pytest.mark.parametrize("tip", ["push", "press"])
def test_the_push_is_timed_and_checked_over_the_other_blocks(tip):
    """Drake: the plow motion (a push, or a press) from the initial joints, Toppra-timed, its
    push phase at the push frames by the station arm's own forward kinematics, fingers closed
    and pads level;
    Drake's collision checker passes it over the other blocks and refuses it with the pushed
    block in the scene (the push does touch it)."""
    from soma_drake.core.layout import target_footprint
    from soma_drake.motion.verify_report import CollisionError
    from soma_drake.station.scenario import load_scenario
    from soma_drake.systems.move_motions import MoveMotions
    from soma_drake.systems.planner_system import _tip_verb

    scenario = load_scenario(None, "default", "{random_seed: 2}")
    layout = scenario.layout()
    mm = MoveMotions(scenario)
    g = mm.gripper
    scene = {b.piece: b.X_TB(SOMA[b.piece], UNIT) for b in layout.blocks}
    X = _on_corner(xy=scene["P"][:2, 3])
    scene["P"] = X
    others = [(SOMA[p], Xp) for p, Xp in scene.items() if p != "P"]
    make = push_over if tip == "push" else press_over
    m = make(SOMA["P"], X, UNIT, g, others, [target_footprint(layout, scenario.shape().extent, UNIT / 2)])
    assert _tip_verb(m) == tip  # what the planner's timeline and recovery record call it
    if tip == "push":
        _push_checks(SOMA["P"], X, m, g)
    motion = mm.plow(0, m, mm.start(), scene)
    assert motion.kind == "plow" and not motion.attachments
    report = mm.verify([motion], scene, without=("P",))
    assert report.min_clearance is None or report.min_clearance.distance > 0
    push = next(p for p in motion.phases if p.name == "push")
    arm = mm.arm
    pc = arm.plant.CreateDefaultContext()
    for t, X_goal in ((push.t0, m.pickup_X_TG), (push.t1, m.release_X_TG)):
        arm.plant.SetPositions(pc, arm.arm, motion.q.value(t).ravel())
        np.testing.assert_allclose(arm.tool_frame.CalcPoseInWorld(pc).GetAsMatrix4(), X_goal, atol=1e-4)
        assert float(motion.opening.value(t)[0, 0]) == pytest.approx(g.min_opening)
        assert float(motion.tilt.value(t)[0, 0]) == pytest.approx(0.0)
    np.testing.assert_allclose(motion.q.value(0.0).ravel(), scenario.arm_initial_q(), atol=1e-9)
    with pytest.raises(CollisionError):
        mm.verify([motion], scene)


def _standing_on_two_edges(piece, turn_deg):
    """X_TB of `piece` (a flat one) stood on its side (its plane vertical, the world's x-z) and
    turned `turn_deg` in that plane, lowered onto the table: it rests on its lowest edges."""
    from soma_drake.core.poses import make_transform

    a = math.radians(turn_deg)
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])  # body y up: the plane x-z
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    X = make_transform(Ry @ Rx, np.array([0.45, 0.1, 0.0]))
    from soma_drake.core.righting import _corners_T
    X[2, 3] -= _corners_T(piece, X, UNIT)[:, 2].min()
    return X


def test_a_plate_standing_on_two_edges_is_pushed_across_its_thickness():
    """A T knocked onto its side and turned 45 deg in its plane rests on two cube edges (a
    campaign's 1-DOF stair, seed 2: pushed in its plane it slid and stayed tilted, twice). The
    push goes across its thickness, where its centre of mass is nearest the support's edge;
    judged by the support geometry itself: that heading needs the least tipping force."""
    from soma_drake.core.righting import _corners_T, _easiest_tip

    T = SOMA["T"]
    X = _standing_on_two_edges(T, 135.0)  # the crossbar up one way, the stem down the other
    P = _corners_T(T, X, UNIT)
    low = P[P[:, 2] < P[:, 2].min() + 0.002]
    assert len(low) == 4 and np.ptp(low[:, 0]) > UNIT  # two edges, apart along x
    c = (X[:3, :3] @ np.mean([(np.asarray(q, float) + 0.5) * UNIT for q in T.cells], axis=0)) + X[:3, 3]
    a = _easiest_tip(P, c)
    assert abs(math.sin(a)) > 0.99  # across the plane (world y), not along it (x)
    # An independent check: the least distance from the centre of mass to the support's edge,
    # over headings, by brute force on the support rectangle's sides.
    margins = {h: max((q[:2] - c[:2]) @ np.array([math.cos(h), math.sin(h)]) for q in low)
               for h in np.radians(np.arange(0, 360, 5))}
    assert margins[min(margins, key=margins.get)] == pytest.approx(
        max((q[:2] - c[:2]) @ np.array([math.cos(a), math.sin(a)]) for q in low), abs=1e-6)
    move = push_over(T, X, UNIT, gripper_config("1dof"))
    d = np.asarray(move.release_X_TG)[:2, 3] - np.asarray(move.pickup_X_TG)[:2, 3]
    assert abs(d[1]) > 5 * abs(d[0])  # the push itself goes across


def test_a_block_leaning_over_an_edge_is_pushed_the_way_it_leans():
    from soma_drake.core.righting import _corners_T, _easiest_tip

    L = SOMA["L"]
    X = _standing_on_two_edges(L, 0.0)  # the L on its side, flat on the table along x-z
    from soma_drake.core.poses import make_transform
    tilt = make_transform(np.array([[math.cos(0.3), 0, math.sin(0.3)], [0, 1, 0],
                                    [-math.sin(0.3), 0, math.cos(0.3)]]), np.zeros(3))
    X = tilt @ X
    X[2, 3] -= _corners_T(L, X, UNIT)[:, 2].min()
    P = _corners_T(L, X, UNIT)
    c = (X[:3, :3] @ np.mean([(np.asarray(q, float) + 0.5) * UNIT for q in L.cells], axis=0)) + X[:3, 3]
    a = _easiest_tip(P, c)
    top = P[int(np.argmax(P[:, 2]))][:2] - c[:2]
    assert np.array([math.cos(a), math.sin(a)]) @ (top / np.linalg.norm(top)) > 0.7  # the way it leans
