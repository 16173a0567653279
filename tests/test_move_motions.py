"""MoveMotions (the closed loop's one-move-at-a-time timing): a joint move that sets the
gripper on its way (the look before a pickup), and what that saves the pickup."""

import numpy as np
import pytest

from soma_drake.core.planner import plan_assembly
from soma_drake.models.grippers import TILT_SPEED
from soma_drake.station.scenario import load_scenario
from soma_drake.systems.move_motions import ArmEnd, MoveMotions


@pytest.fixture(scope="module")
def cube():
    scenario = load_scenario(None, "default", "{random_seed: 2}")
    mm = MoveMotions(scenario)
    layout = scenario.layout()
    plan = plan_assembly(scenario.shape(), layout, mm.gripper)
    scene = {b.piece: b.X_TB(scenario.piece_set()[b.piece], scenario.unit) for b in layout.blocks}
    return mm, plan, scene


def _slopes(traj, T, n=400):
    t = np.linspace(0.0, T, n)
    x = np.array([float(traj.value(ti)[0, 0]) for ti in t])
    return x, np.abs(np.diff(x)) / np.diff(t)


def test_a_joint_move_sets_the_gripper_on_its_way_at_its_rated_speeds(cube):
    mm, _, _ = cube
    g = mm.gripper
    q0 = mm.q_home
    q1 = q0 + np.array([0.5, -0.2, 0.3, 0.2, 0.4, 0.6])
    end = ArmEnd(q0.copy(), 0.02, 0.0)
    m = mm.joint_move(q1, end, kind="survey", label="look", gripper=(0.06, 0.3))
    T = m.q.end_time()
    assert T > 0.4 / TILT_SPEED and T > 0.04 / g.max_speed  # long enough for both to get there
    x, v = _slopes(m.opening, T)
    assert x[0] == pytest.approx(0.02) and x[-1] == pytest.approx(0.06)
    assert v.max() <= g.max_speed * 1.001
    x, v = _slopes(m.tilt, T)
    assert x[0] == pytest.approx(0.0) and x[-1] == pytest.approx(0.3)
    assert v.max() <= TILT_SPEED * 1.001
    np.testing.assert_allclose(m.q.value(T).ravel(), q1, atol=1e-9)
    # A move too short for the fingers: they get as far as the rated speed allows.
    short = mm.joint_move(q0 + 0.01, end, kind="survey", label="look", gripper=(0.08, 0.0))
    Ts = short.q.end_time()
    assert float(short.opening.value(Ts)[0, 0]) == pytest.approx(0.02 + g.max_speed * Ts)
    # Without `gripper` the opening and tilt hold.
    held = mm.joint_move(q1, end, kind="survey", label="survey")
    assert float(held.opening.value(T)[0, 0]) == pytest.approx(0.02)


def test_a_pickup_starting_at_its_opening_does_not_wait_for_the_fingers(cube):
    mm, plan, scene = cube
    move = plan.moves[0]
    opening, tilt = mm.pickup_gripper(move, scene)
    # From right above the pickup (where a look leaves the 2-DOF arm): a short approach.
    q = mm.ik.solve(mm._keyframes(move, scene).X_above_pickup, mm.q_home)

    def wait(m):
        return sum(p.t1 - p.t0 for p in m.phases if p.name == "wait")

    far = mm.move(0, move, ArmEnd(q.copy(), mm.gripper.min_opening, tilt), scene)
    ready = mm.move(0, move, ArmEnd(q.copy(), opening, tilt), scene)
    descend = next(p for p in ready.phases if p.name == "descend")
    assert float(ready.opening.value(descend.t0)[0, 0]) == pytest.approx(opening)  # the move's own approach opening
    assert wait(ready) == pytest.approx(0.0, abs=1e-9)
    assert wait(far) > 0.0 and far.duration > ready.duration
