"""Tip moves in the physics simulation: the real gripper model (fingers closed, pads level)
carried along a plow move's grasp-frame path (`core.righting.push_over` / `press_over`) by a
stiff Cartesian stage, against a block a knock-over left standing on the real table model,
with the scenarios' plant config. Judged from the plant: the block ends lying flat. The
cases are the campaign's: a P standing as a tripod on its three arms (1-DOF tower, seed 2,
which no recovery laid flat) and a T standing on two edges (1-DOF stair, seed 2)."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.multibody.tree import PdControllerGains, PrismaticJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from soma_drake.core.grippers import gripper_config
from soma_drake.core.partial_build import tilt_from_flat
from soma_drake.core.pieces import DEFAULT_UNIT, SOMA
from soma_drake.core.righting import press_over, push_over
from soma_drake.models.blocks import BODY_NAME, add_block
from soma_drake.models.grippers import X_FG, add_gripper
from soma_drake.models.paths import TABLE_URL, add_package
from soma_drake.station.scenario import load_scenario

SPEED = 0.25  # m/s along the push or press, the arm limits' contact speed
RISE = 0.06  # m the stage comes down from and goes back up to


def _lowered(name: str, R_TB: np.ndarray, xy) -> np.ndarray:
    """X_TB with rotation R_TB at `xy`, lowered until the block's lowest corner touches the table."""
    pts = np.array([(np.asarray(c, float) + [i, j, k]) * DEFAULT_UNIT for c in SOMA[name].cells
                    for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    X = np.eye(4)
    X[:3, :3] = R_TB
    X[:3, 3] = [xy[0], xy[1], -float((pts @ R_TB.T)[:, 2].min())]
    return X


def _tripod(xy=(0.45, 0.15)) -> np.ndarray:
    """X_TB of the P standing on its three arms, corner cube on top (every body axis 35 deg
    below horizontal), as the knock-over left it in the 1-DOF tower trial at seed 2."""
    u = -np.ones(3) / math.sqrt(3.0)  # world z in B: the body's (1, 1, 1) diagonal points down
    a = np.cross(u, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    return _lowered("P", np.array([a, np.cross(u, a), u]), xy)  # rows: the table's x, y, z in B


def _on_two_edges(name: str = "T", turn_deg: float = 135.0, xy=(0.45, 0.15)) -> np.ndarray:
    """X_TB of a flat piece stood on its side (its plane the table's x-z) and turned
    `turn_deg` in that plane, resting on its lowest edges: the T the knock-over left in the
    1-DOF stair trial at seed 2."""
    a = math.radians(turn_deg)
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    return _lowered(name, Ry @ Rx, xy)


def _play_tip(gripper: str, tip: str, name: str, X_TB: np.ndarray) -> tuple[float, float]:
    """(tilt from flat before, after) of block `name` lying at X_TB, in degrees, read from
    the plant after the tip move and 1 s of settling."""
    g = gripper_config(gripper)
    piece = SOMA[name]
    move = (push_over if tip == "push" else press_over)(piece, X_TB, DEFAULT_UNIT, g)
    X0, X1 = np.asarray(move.pickup_X_TG, float), np.asarray(move.release_X_TG, float)

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(load_scenario(None, "default").plant_config, builder)
    parser = add_package(Parser(plant))
    (table,) = parser.AddModels(url=TABLE_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("top", table))
    stage = plant.AddModelInstance("stage")
    inertia = SpatialInertia.SolidBoxWithMass(0.5, 0.05, 0.05, 0.05)
    bodies = [plant.AddRigidBody(f"stage_{k}", stage, inertia) for k in "xyz"]
    parent = plant.world_frame()
    joints = []
    for k, body in enumerate(bodies):
        axis = np.eye(3)[k]
        joint = plant.AddJoint(PrismaticJoint(f"stage_{'xyz'[k]}", parent, body.body_frame(), axis))
        plant.AddJointActuator(f"stage_{'xyz'[k]}", joint).set_controller_gains(PdControllerGains(p=4.0e4, d=6.0e2))
        joints.append(joint)
        parent = body.body_frame()
    # The last stage body is G's position; G's yaw is the move's (z_G up: vertical).
    X_SG = RigidTransform(RotationMatrix(X0[:3, :3]), [0.0, 0.0, 0.0])
    hand = add_gripper(plant, g, parent_frame=bodies[-1].body_frame(), X_PF=X_SG @ X_FG(g).inverse())
    block = add_block(plant, piece, unit=DEFAULT_UNIT, model_name=f"block_{name}")
    plant.Finalize()

    p0, p1 = X0[:3, 3], X1[:3, 3]
    above0, above1 = p0 + [0, 0, RISE], p1 + [0, 0, RISE]
    legs = [(above0, 0.0), (p0, RISE / SPEED), (p0, 0.1), (p1, np.linalg.norm(p1 - p0) / SPEED), (p1, 0.1),
            (above1, RISE / SPEED), (above1, 1.0)]
    times, points = [0.0], [above0]
    for p, dt in legs[1:]:
        times.append(times[-1] + dt)
        points.append(p)
    q = PiecewisePolynomial.FirstOrderHold(times, np.array(points).T)
    v = q.derivative()
    state = PiecewisePolynomial.FirstOrderHold(
        np.linspace(0.0, times[-1], 2000), np.vstack([q.vector_values(np.linspace(0.0, times[-1], 2000)),
                                                      v.vector_values(np.linspace(0.0, times[-1], 2000))]))
    src = builder.AddSystem(TrajectorySource(state))
    builder.Connect(src.get_output_port(), plant.get_desired_state_input_port(stage))
    n_hand = plant.num_positions(hand)
    closed = np.zeros(2 * n_hand)
    closed[:n_hand] = g.min_opening / 2
    hold = builder.AddSystem(TrajectorySource(PiecewisePolynomial(closed.reshape(-1, 1))))
    builder.Connect(hold.get_output_port(), plant.get_desired_state_input_port(hand))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    for joint, value in zip(joints, above0):
        joint.set_translation(ctx, float(value))
    body = plant.GetBodyByName(BODY_NAME, block)
    plant.SetFreeBodyPose(ctx, body, RigidTransform(X_TB) @ RigidTransform([0.0, 0.0, 2e-4]))
    before = math.degrees(tilt_from_flat(body.EvalPoseInWorld(ctx).GetAsMatrix4()))
    sim.AdvanceTo(times[-1])
    after = math.degrees(tilt_from_flat(body.EvalPoseInWorld(ctx).GetAsMatrix4()))
    return before, after


@pytest.mark.parametrize("gripper", ["1dof", "2dof"])
def test_a_p_standing_on_its_three_arms_is_pressed_flat(gripper):
    """The press comes down where an arm overhangs the support. On the 1-DOF gripper the
    fingers sit 35 mm off the wrist axis, and the same press planned for the wrist axis
    (before the fix) left this P standing.

    Not a general cure for a tripod: turned about the vertical in 15 deg steps (0-105 deg,
    its 3-fold symmetry), the press lays it flat at this yaw only, with either gripper (the
    block turns about the support's edge and falls back); a push slides it on its three feet
    at any height the fingers reach (their lower edge rides its upward-facing faces and
    presses it down harder than it tips it). See the README's Not done."""
    before, after = _play_tip(gripper, "press", "P", _tripod())
    assert before == pytest.approx(54.7, abs=0.5)
    assert after < 2.0, f"{gripper}: the P still {after:.1f} deg from flat after the press"


@pytest.mark.parametrize("gripper", ["1dof", "2dof"])
def test_a_t_standing_on_two_edges_is_pushed_flat(gripper):
    before, after = _play_tip(gripper, "push", "T", _on_two_edges())
    assert before > 30.0
    assert after < 2.0, f"{gripper}: the T still {after:.1f} deg from flat after the push"
