"""Collision-checked verification of timed motions (soma_drake.motion.collision).

The motions are built here from the scenario arm's IK (`station.execution.arm_ik`) at dense Cartesian waypoints, joined
by joint-space linear interpolation; the scenes come from the station's own models.
"""

import dataclasses as dc
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.trajectories import PiecewisePolynomial

from soma_drake.models.blocks import SIDE_CLEARANCE, collision_boxes
from soma_drake.core.poses import block_pose
from soma_drake.motion.collision import CollisionError, MotionChecker
from soma_drake.motion.timed_motion import Attachment, Phase, TimedMotion
from soma_drake.station.execution import arm_ik, station_arm
from soma_drake.station.pick_demo import grasp_pose
from soma_drake.station.scenario import BlockSpec, load_scenario
from soma_drake.station.sim_station import add_station_models

UNIT = 0.025
#: Orientation label of the T block with its stub (cell (1, 1, 0)) pointing up.
T_STUB_UP = 5


def pick_scenario(extra_blocks=()):
    """The 'pick' scene (one T block in front of the robot, 2-DOF gripper), no cameras."""
    scenario = load_scenario(None, "pick")
    return dc.replace(scenario, cameras={}, blocks=list(scenario.blocks) + list(extra_blocks))


@functools.lru_cache(maxsize=None)
def _tools(extra: tuple = ()):
    scenario = pick_scenario([BlockSpec(*b) for b in extra])
    checker = MotionChecker(functools.partial(add_station_models, scenario=scenario))
    return scenario, checker, arm_ik(station_arm(scenario))


def shifted(X: RigidTransform, d) -> RigidTransform:
    return RigidTransform(X.rotation(), X.translation() + np.asarray(d, dtype=float))


class MotionBuilder:
    """Builds a TimedMotion segment by segment: straight Cartesian lines of the grasp frame
    (IK every `spacing` m) or waits, with the pad opening and tilt given per segment."""

    def __init__(self, ik, X_WG: RigidTransform, q_seed, opening: float, spacing: float = 0.005):
        self.ik, self.spacing = ik, spacing
        self.X = X_WG
        q = ik.solve(X_WG, q_seed)
        self.t, self.Q, self.O, self.Tl = [0.0], [q], [opening], [0.0]
        self.phases = []

    def line(self, name, duration, d=(0, 0, 0), opening=None, tilt=None):
        """Moves G by d (m) in `duration` s, the opening and tilt ramping to the given values."""
        d = np.asarray(d, dtype=float)
        n = max(1, int(math.ceil(np.linalg.norm(d) / self.spacing)))
        t0, o0, a0 = self.t[-1], self.O[-1], self.Tl[-1]
        o1 = o0 if opening is None else opening
        a1 = a0 if tilt is None else tilt
        n = max(n, 8 if (a1 != a0) else 1)
        for k in range(1, n + 1):
            s = k / n
            X = shifted(self.X, s * d)
            self.Q.append(self.ik.solve(X, self.Q[-1]) if np.any(d) else self.Q[-1])
            self.t.append(t0 + s * duration)
            self.O.append(o0 + s * (o1 - o0))
            self.Tl.append(a0 + s * (a1 - a0))
        self.X = shifted(self.X, d)
        self.phases.append(Phase(name, t0, self.t[-1]))
        return self

    def build(self, label="test motion", attachments=()):
        t = np.array(self.t)
        return TimedMotion(
            label=label, kind="place", move_index=0,
            q=PiecewisePolynomial.FirstOrderHold(t, np.array(self.Q).T),
            opening=PiecewisePolynomial.FirstOrderHold(t, np.array([self.O])),
            tilt=PiecewisePolynomial.FirstOrderHold(t, np.array([self.Tl])),
            phases=tuple(self.phases), attachments=tuple(attachments))

    def time_of(self, name):
        return next(p for p in self.phases if p.name == name)


def grasp_attachment(checker, X_WG, t0, t1, block="block_T"):
    X_WB = checker.initial_scene[block]
    return Attachment(block, block.split("_")[1], t0, t1, X_WG.inverse().GetAsMatrix4() @ X_WB)


def box_distance(c1, s1, c2, s2) -> float:
    """Distance of two axis-aligned boxes (centres, sizes); negative: minus the smallest
    separating overlap (penetration depth), as for Drake's signed distance."""
    gap = np.abs(np.asarray(c1) - np.asarray(c2)) - (np.asarray(s1) + np.asarray(s2)) / 2
    if np.all(gap < 0):
        return float(gap.max())
    return float(np.linalg.norm(np.maximum(gap, 0.0)))


# --------------------------------------------------------------------------------------
def test_clean_pick_passes_with_the_pad_contact_allowed():
    scenario, checker, ik = _tools()
    X_grasp, width = grasp_pose(scenario)
    g = scenario.gripper_config()
    b = MotionBuilder(ik, shifted(X_grasp, [0, 0, 0.06]), scenario.arm_initial_q(), g.opening_for(width))
    b.line("descend", 0.6, [0, 0, -0.06]).line("close", 0.4, opening=width - 0.006).line("lift", 0.6, [0, 0, 0.06])
    close = b.time_of("close")
    motion = b.build("move 1 (place T)", [grasp_attachment(checker, X_grasp, close.t1, b.t[-1])])
    report = checker.check([motion])
    assert report.ok, report.summary()
    c = report.min_clearance
    assert c.distance >= checker.config.clearance
    assert "pad" not in c.body_A + c.body_B or "block_T" not in c.body_A + c.body_B
    # The pads do press into the block (3 mm each side): the grasp is an allowed contact.
    closed = checker.distances(motion.q.value(close.t1).ravel(), width - 0.006, 0.0)
    pads = [d for a, bb, d in closed if "pad" in a + bb and "block_T" in a + bb]
    # the command squeezes 3 mm per side into the 25 mm cell; the collision cube is SIDE_CLEARANCE narrower
    assert pads and min(pads) == pytest.approx(-0.003 + SIDE_CLEARANCE, abs=2e-4)
    # The block rose with the gripper by 6 cm.
    lift = report.final_scene["block_T"][:3, 3] - checker.initial_scene["block_T"][:3, 3]
    np.testing.assert_allclose(lift, [0, 0, 0.06], atol=2e-5)
    assert report.duration == pytest.approx(1.6)


def test_palm_sweeping_through_a_placed_block_fails_naming_both_and_the_time():
    scenario, checker, ik = _tools()
    piece = scenario.piece_set()["T"]
    x_b, y_b = 0.42, -0.22  # the build area: a T stands there, stub up (50 mm tall)
    X_WB = block_pose(piece, T_STUB_UP, x_b, y_b, 0.0, UNIT)
    g = scenario.gripper_config()
    # G at the height of the lower cubes, centred on the block in y, fingers wide open:
    # the fingers pass beside the block, the palm (from z_G = 30 mm) through its stub.
    x0, x1, T = x_b - 0.12, x_b + 0.12, 1.2
    X0 = RigidTransform([x0, y_b, 0.0125])
    b = MotionBuilder(ik, X0, scenario.arm_initial_q(), g.max_opening)
    b.line("transit", T, [x1 - x0, 0, 0])
    report = checker.check([b.build("move 4 (place A)")], scene={"block_T": X_WB})
    assert not report.ok
    (f,) = report.failures
    assert f.kind == "collision"
    # the stub's collision box (a block collides as a few boxes of whole cells, models.blocks.collision_boxes)
    stub = next(i for i, (lo, hi) in enumerate(collision_boxes(piece.cells)) if tuple(lo) == (1, 1, 0))
    assert {f.body_A, f.body_B} == {"gripper::body (palm)", f"block_T::block (box_{stub})"}
    # palm bottom at z = 12.5 + 30 mm; the upright stub cube reaches up to 50 mm - SIDE_CLEARANCE (its side faces)
    assert f.distance == pytest.approx(-(0.049975 - 0.0425 - SIDE_CLEARANCE), abs=1e-4)
    # first contact: the palm's front face (x_G + 30 mm) meets the stub cube's back face
    stub_x_min = x_b - 0.5 * UNIT * 0.998
    t_contact = (stub_x_min - 0.03 - x0) / (x1 - x0) * T
    assert f.t_first == pytest.approx(t_contact, abs=0.01)
    assert "move 4 (place A) at t = " in f.message and "palm" in f.message and "penetrate by 6.80 mm" in f.message
    with pytest.raises(CollisionError, match=r"move 4 \(place A\) at t = .*block_T.*penetrate by"):
        checker.verify([b.build("move 4 (place A)")], scene={"block_T": X_WB})


def test_held_block_swept_through_another_block_fails():
    scenario, checker, ik = _tools((("V", 1, 0.30, -0.25, 0.0),))
    X_grasp, width = grasp_pose(scenario)  # the T's end cube; its bar reaches 62.5 mm along +x
    b = MotionBuilder(ik, X_grasp, scenario.arm_initial_q(), width - 0.006)
    b.line("lift", 0.5, [0, 0, 0.04]).line("transit", 0.8, [0.08, 0, 0])
    motion = b.build("move 2 (place T)", [grasp_attachment(checker, X_grasp, 0.0, b.t[-1])])
    # The V waits in the path, level with the lifted T, 70 mm beyond its leading face:
    # the T ends 10 mm inside it while the fingers stay 40 mm away.
    p = X_grasp.translation() + [0.0625 + 0.07, -0.0125, 0.04 - 0.0125]
    X_V = RigidTransform(p).GetAsMatrix4()
    report = checker.check([motion], scene={"block_V": X_V})
    assert not report.ok
    (f,) = report.failures
    names = f.body_A + " " + f.body_B
    assert "block_T::block" in names and "block_V::block" in names
    assert f.distance == pytest.approx(-0.010 + 0.00005 + 2 * SIDE_CLEARANCE, abs=2e-4)
    assert f.t == pytest.approx(b.t[-1], abs=1e-9)
    # Moved 20 mm less far, the T keeps 9 mm from the V: clean.
    b2 = MotionBuilder(ik, X_grasp, scenario.arm_initial_q(), width - 0.006)
    b2.line("lift", 0.5, [0, 0, 0.04]).line("transit", 0.6, [0.06, 0, 0])
    ok = checker.check([b2.build("move 2", [grasp_attachment(checker, X_grasp, 0.0, b2.t[-1])])],
                       scene={"block_V": X_V})
    assert ok.ok, ok.summary()
    # the nearest pairs are then a finger's 2.5 mm: above the table at the start, or
    # beside the T's stub (as grasped)
    c = ok.min_clearance
    assert "gripper::" in c.body_A + c.body_B and ("finger" in c.body_A + c.body_B or "(pad)" in c.body_A + c.body_B)
    assert c.distance == pytest.approx(0.0025, abs=1e-4)


def test_descending_too_low_hits_the_table():
    scenario, checker, ik = _tools()
    g = scenario.gripper_config()
    X = RigidTransform([0.55, -0.10, 0.06])  # over empty table
    b = MotionBuilder(ik, X, scenario.arm_initial_q(), 0.035)
    b.line("descend", 0.6, [0, 0, -0.06])  # G on the table: pads 10 mm into it
    report = checker.check([b.build("move 5 (place Z)")])
    (f,) = report.failures
    assert "table::table_body (top)" in (f.body_A, f.body_B)
    assert "gripper::" in f.body_A + f.body_B
    assert f.distance == pytest.approx(-g.pad_height / 2, abs=1e-4)
    # first violation where the pads' lower faces come within 1 mm of the table top
    assert f.t_first == pytest.approx((0.06 - g.pad_height / 2 - 0.001) / 0.06 * 0.6, abs=0.01)


def test_tilt_swinging_the_held_block_through_the_palm_fails_the_other_way_passes():
    scenario, checker, ik = _tools((("L", 1, 0.30, -0.25, 0.0),))
    # The L held across its end cube (2, 0, 0), G's axes along the block's, 15 cm up:
    # its bar reaches two units along -x_G, its (0, 1, 0) cube at the far end.
    X_high = RigidTransform([0.50, -0.05, 0.20])
    X_GB = RigidTransform([-2.5 * UNIT, -0.5 * UNIT, -0.5 * UNIT]).GetAsMatrix4()
    scene = {"block_L": X_high.GetAsMatrix4() @ X_GB}
    for tilt, fails in ((math.pi / 2, True), (-math.pi / 2, False)):
        b = MotionBuilder(ik, X_high, scenario.arm_initial_q(), UNIT - 0.006)
        b.line("tilt", 1.0, tilt=tilt)
        motion = b.build("move 3 (place L)", [Attachment("block_L", "L", 0.0, 1.0, X_GB)])
        report = checker.check([motion], scene=scene)
        assert report.ok != fails, report.summary()
        if fails:
            f = report.failures[0]
            assert "block_L" in f.body_A + f.body_B and "palm" in f.body_A + f.body_B
            # +90 deg turns the bar up: its far cubes (centres 2 units out, half-size 0.499
            # units) swing into the palm (from 30 mm above the pad axis); a far corner rises
            # highest at tan(angle) = 2.499 / 0.499, to hypot(2.499, 0.499) units
            assert f.distance == pytest.approx(-(math.hypot(2.5 - SIDE_CLEARANCE / UNIT, 0.499) * UNIT - 0.030), abs=2e-4)
        else:
            # turned down, the bar ends 2.5 units below the axis: 15 cm above the table
            final = report.final_scene["block_L"]
            assert final[2, 3] == pytest.approx(0.20 - 2.5 * UNIT, abs=1e-4)  # B's origin corner


def test_clearances_agree_with_box_distances_and_drakes_collision_checker():
    scenario, checker, ik = _tools()
    g = scenario.gripper_config()
    X_grasp, width = grasp_pose(scenario)
    h0 = g.finger_length - g.pad_height / 2
    for lift in (0.010, 0.030):
        X = shifted(X_grasp, [0, 0, lift])
        q = ik.solve(X, scenario.arm_initial_q())
        pairs = checker.distances(q, g.max_opening)
        palm = {(a, b): d for a, b, d in pairs if "palm" in a + b and "block_T" in a + b}
        # independent: the palm box and each (shrunk) cube box, all axis-aligned here
        p_G = X.translation()
        c_palm = p_G + [0, 0, h0 + g.palm_size[2] / 2]
        X_WB = checker.initial_scene["block_T"]
        piece = scenario.piece_set()["T"]
        expected = {}
        for i, (lo, hi) in enumerate(collision_boxes(piece.cells)):
            c = X_WB[:3, :3] @ ((lo + hi) / 2 * UNIT) + X_WB[:3, 3]
            size_B = np.append((hi - lo)[:2] * UNIT - 2 * SIDE_CLEARANCE, (hi - lo)[2] * UNIT - 0.002 * UNIT)
            d = box_distance(c_palm, g.palm_size, c, np.abs(X_WB[:3, :3]) @ size_B)
            if d < checker.config.influence_distance:
                expected[f"block_T::block (box_{i})"] = d
        got = {(a if "block_T" in a else b): d for (a, b), d in palm.items()}
        assert got and set(got) == set(expected)
        for k in expected:
            assert got[k] == pytest.approx(expected[k], abs=2e-5)
        # Drake's own robot clearance (body level) sees the same nearest distances.
        clearance = checker.checker.CalcRobotClearance(checker.positions(), checker.config.influence_distance)
        names = [checker.plant.get_body(i).name() for i in clearance.robot_indices()]
        others = [checker.plant.get_body(i).name() for i in clearance.other_indices()]
        palm_block = [d for r, o, d in zip(names, others, clearance.distances()) if (r, o) == ("body", "block")]
        assert min(palm_block) == pytest.approx(min(got.values()), abs=1e-9)
        assert min(palm_block) == pytest.approx(min(expected.values()), abs=2e-5)


def test_scene_carries_over_grasp_must_find_the_block_and_motions_must_join():
    scenario, checker, ik = _tools()
    X_grasp, width = grasp_pose(scenario)
    b = MotionBuilder(ik, X_grasp, scenario.arm_initial_q(), width - 0.006)
    b.line("lift", 0.4, [0, 0, 0.05]).line("transit", 0.6, [0, -0.10, 0]).line("lower", 0.4, [0, 0, -0.05])
    b.line("open", 0.3, opening=width + 0.01).line("retreat", 0.3, [0, 0, 0.05])
    a = grasp_attachment(checker, X_grasp, 0.0, b.time_of("lower").t1)
    put = b.build("move 1 (place T)", [a])
    # a second motion that comes straight back down on the old spot, grasping nothing there
    b2 = MotionBuilder(ik, b.X, b.Q[-1], width + 0.01)
    b2.line("transit", 0.6, [0, 0.10, 0]).line("descend", 0.4, [0, 0, -0.05]).line("close", 0.3, opening=width - 0.006)
    again = b2.build("move 2 (place T)", [grasp_attachment(checker, X_grasp, b2.time_of("close").t1, b2.t[-1])])
    alone = checker.check([put])
    assert alone.ok, alone.summary()
    moved = alone.final_scene["block_T"][:3, 3] - checker.initial_scene["block_T"][:3, 3]
    np.testing.assert_allclose(moved, [0, -0.10, 0], atol=5e-5)
    report = checker.check([put, again])
    kinds = [f.kind for f in report.failures]
    assert kinds == ["grasp"] and "takes block_T 100.0 mm" in report.failures[0].message
    # a motion that does not start where the previous one ended is a jump
    late = MotionBuilder(ik, shifted(b.X, [0, 0, 0.05]), b.Q[-1], width + 0.01).line("wait", 0.2).build("home")
    jumps = checker.check([put, late]).failures
    assert [f.kind for f in jumps] == ["jump"] and jumps[0].motion == "home"


@pytest.mark.parametrize("axis", [1, 0])
def test_a_block_off_along_the_grasp_axis_is_centred_by_the_pads_one_off_across_it_is_not_taken(axis):
    """The gripper closes 3 mm from where the block lies: along the grasp axis y_G (the pads
    push it between them, as a re-grasp of a block found off in the build does) that is a
    grasp; across it (x_G) the block is not where the gripper takes it."""
    scenario, checker, ik = _tools()
    X_grasp, width = grasp_pose(scenario)
    g = scenario.gripper_config()
    X_off = shifted(X_grasp, 0.003 * X_grasp.rotation().matrix()[:, axis])
    b = MotionBuilder(ik, shifted(X_off, [0, 0, 0.06]), scenario.arm_initial_q(), g.opening_for(width))
    b.line("descend", 0.6, [0, 0, -0.06]).line("close", 0.4, opening=width - 0.006).line("lift", 0.6, [0, 0, 0.06])
    close = b.time_of("close")
    # the block held as if it had been centred between the pads
    motion = b.build("move 1 (place T)", [grasp_attachment(checker, X_grasp, close.t1, b.t[-1])])
    grasp = [f for f in checker.check([motion]).failures if f.kind == "grasp"]
    if axis == 1:
        assert not grasp, grasp
    else:
        assert len(grasp) == 1 and "3.0 across the grasp axis, 0.0 along it" in grasp[0].message, grasp


def test_adaptive_sampling_finds_the_dense_minimum_of_a_fast_near_miss():
    scenario, checker, ik = _tools()
    X_grasp, width = grasp_pose(scenario)
    g = scenario.gripper_config()
    # 1 m/s straight over the T, the pads' lower faces 3 mm above its top
    z = UNIT + g.pad_height / 2 + 0.003
    X0 = RigidTransform([X_grasp.translation()[0] - 0.10, X_grasp.translation()[1], z])
    b = MotionBuilder(ik, X0, scenario.arm_initial_q(), width + 0.01)
    b.line("transit", 0.2, [0.20, 0, 0])
    motion = b.build("move 6 (place V)")
    report = checker.check([motion])
    assert report.ok, report.summary()
    found = report.min_clearance.distance
    dense = min(checker.distances(motion.q.value(t).ravel(), float(motion.opening.value(t)[0, 0]))[0][2]
                for t in np.arange(0.0, 0.2 + 1e-9, 0.00025))
    assert dense == pytest.approx(0.003 + 0.001 * UNIT / 2, abs=5e-5)
    assert dense - 1e-9 <= found <= dense + checker.config.sweep_tolerance
    assert report.motions[0].samples < 0.2 / 0.00025  # far fewer samples than the dense scan


@settings(max_examples=10, deadline=None, derandomize=True)
@given(start=st.tuples(st.floats(-0.08, 0.08), st.floats(-0.05, 0.05), st.floats(0.018, 0.05)),
       move=st.tuples(st.floats(-0.15, 0.15), st.floats(-0.10, 0.10), st.floats(-0.02, 0.02)),
       duration=st.floats(0.05, 0.5), opening=st.floats(0.03, 0.085))
def test_no_minimum_hides_between_samples_of_random_sweeps_near_a_block(start, move, duration, opening):
    """Property: on straight sweeps past the T (no attachment: every pair is judged), a
    motion passes only if a 0.25 ms dense scan finds nothing more than sweep_tolerance
    closer than the sampled minimum, and fails only if the dense scan sees the violation."""
    scenario, checker, ik = _tools()
    X_grasp, _ = grasp_pose(scenario)
    X0 = RigidTransform(X_grasp.translation() + np.asarray(start))
    b = MotionBuilder(ik, X0, scenario.arm_initial_q(), opening, spacing=0.01)
    b.line("transit", duration, move)
    motion = b.build("sweep")
    report = checker.check([motion])
    dense = []
    for t in np.arange(0.0, duration + 1e-12, 0.00025):
        pairs = checker.distances(motion.q.value(t).ravel(), opening)
        if pairs:
            dense.append(pairs[0][2])
    if not dense:
        assert report.min_clearance is None
        return
    found = report.min_clearance.distance
    # found is a sample of the true minimum's function: at most the dense scan's own
    # resolution below it; and no more than sweep_tolerance above it
    resolution = float(np.abs(np.diff(dense)).max()) if len(dense) > 1 else 0.0
    tol, clearance = checker.config.sweep_tolerance, checker.config.clearance
    assert found >= min(dense) - resolution - 1e-9
    if report.ok:  # the guarantee: nothing closer than the samples show, but for tol
        assert min(dense) >= found - tol and found >= clearance
    else:  # a violation is one the dense scan sees too
        assert found < clearance and min(dense) < clearance + resolution


def test_folding_the_arm_onto_itself_is_a_self_collision_adjacent_links_are_not():
    scenario, checker, _ = _tools()
    q0 = np.asarray(scenario.arm_initial_q())
    robot = ("ur5e::", "gripper::")
    # At the initial pose no two robot parts come within the influence distance.
    assert not [p for p in checker.distances(q0, 0.085) if p[0].startswith(robot) and p[1].startswith(robot)]
    q1 = q0.copy()
    q1[1], q1[2] = -1.57, 2.8  # upper arm up, elbow folded back: the wrist comes down on the shoulder
    motion = TimedMotion("home", "home", None, PiecewisePolynomial.FirstOrderHold([0, 2], np.column_stack([q0, q1])),
                         PiecewisePolynomial.ZeroOrderHold([0, 2], [[0.085, 0.085]]),
                         PiecewisePolynomial.ZeroOrderHold([0, 2], [[0.0, 0.0]]))
    (f,) = checker.check([motion]).failures
    assert f.body_A.startswith(robot) and f.body_B.startswith(robot) and f.distance < -0.01
    # the elbow's own neighbours (the URDF's adjacent links) are never reported
    pairs = checker.distances(q1, 0.085)
    assert not [p for p in pairs if {p[0].split(" ")[0], p[1].split(" ")[0]}
                == {"ur5e::upper_arm_link", "ur5e::forearm_link"}]
