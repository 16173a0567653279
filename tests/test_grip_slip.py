"""The 1-DOF gripper's in-hand slip during the lateral-release wrist turn, in the physics
simulation: the gripper (welded to a wrist turning about y_G through G) holds an L block by
its first cube and turns it by 90 deg in 0.5 s, as `trajectories.move_items` does at the
clear height. SAP's regularized friction lets a held block creep in the pads by an amount
proportional to the plant's time step and independent of the grip force (here 0.13 mm at
2 ms, 0.07 mm at 1 ms; in the whole-station run of a lateral release 0.6-1.2 mm at 2 ms,
half that at 1 ms), which a lateral release turns into a placement error. This guards the
simulation scenarios' plant config (diagrams/sim.yaml) against a coarser step or a contact
model that creeps more."""

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import FixedOffsetFrame, PdControllerGains, RevoluteJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from soma_drake.core.grippers import ONE_DOF
from soma_drake.core.pieces import DEFAULT_UNIT, SOMA
from soma_drake.models.blocks import BODY_NAME, add_block
from soma_drake.models.grippers import X_FG, add_gripper
from soma_drake.motion.config import KeyframeConfig
from soma_drake.station.scenario import load_scenario

Z_G = 0.3  # height of the turn axis (G's origin), m
T_GRIP, T_TURN, T_HOLD = 0.4, 0.5, 0.2  # s


def _turn_slip(plant_config: MultibodyPlantConfig) -> float:
    """Largest in-hand displacement (m) of the held cube's centre over the turn."""
    g, u = ONE_DOF, DEFAULT_UNIT
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(plant_config, builder)
    wrist_instance = plant.AddModelInstance("wrist")
    wrist = plant.AddRigidBody("wrist", wrist_instance, SpatialInertia.SolidBoxWithMass(2.0, 0.06, 0.06, 0.06))
    # G turns about its own y axis: the joint frame on the world is G at the start.
    X_WJ = RigidTransform(RotationMatrix.MakeXRotation(math.pi), [0.0, 0.0, Z_G])  # z_G down: vertical gripper
    J = plant.AddFrame(FixedOffsetFrame("turn_axis", plant.world_frame(), X_WJ))
    turn = plant.AddJoint(RevoluteJoint("turn", J, wrist.body_frame(), [0.0, 1.0, 0.0]))
    plant.AddJointActuator("turn", turn).set_controller_gains(PdControllerGains(p=2.0e4, d=4.0e2))
    hand = add_gripper(plant, g, parent_frame=wrist.body_frame(), X_PF=X_FG(g).inverse())
    block = add_block(plant, SOMA["L"], unit=u, model_name="block_L")
    plant.Finalize()
    # The L's cell (0,0,0) centred between the pads (x_G = finger_offset), its other
    # cells along +x_G and -z_G (out of the fingers' way): x_B = x_G, y_B = -z_G, z_B = y_G.
    R_GB = RotationMatrix(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]))
    X_GB = RigidTransform(R_GB, [g.finger_offset - u / 2, -u / 2, u / 2])
    command = (u - KeyframeConfig().squeeze) / 2
    times = [0.0, T_GRIP, T_GRIP + T_TURN, T_GRIP + T_TURN + T_HOLD]
    angles = np.array([[0.0, 0.0, math.pi / 2, math.pi / 2]])
    q = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(times, angles, np.zeros((1, 1)), np.zeros((1, 1)))
    src = builder.AddSystem(TrajectorySource(_stack(q)))
    builder.Connect(src.get_output_port(), plant.get_desired_state_input_port(wrist_instance))
    fingers = builder.AddSystem(TrajectorySource(PiecewisePolynomial(np.array([command, command, 0.0, 0.0]))))
    builder.Connect(fingers.get_output_port(), plant.get_desired_state_input_port(hand))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    for name in ("left_finger_joint", "right_finger_joint"):
        plant.GetJointByName(name, hand).set_translation(ctx, u / 2 - 2e-4)
    body = plant.GetBodyByName(BODY_NAME, block)
    grasp = plant.GetFrameByName("grasp", hand)
    plant.SetFreeBodyPose(ctx, body, grasp.CalcPoseInWorld(ctx) @ X_GB)
    centre = np.array([u / 2, u / 2, u / 2])

    def in_hand() -> np.ndarray:
        return grasp.CalcPoseInWorld(ctx).inverse() @ body.EvalPoseInWorld(ctx) @ centre

    sim.AdvanceTo(T_GRIP)
    p0 = in_hand()
    slip = 0.0
    for t in np.linspace(T_GRIP, times[-1], 15)[1:]:
        sim.AdvanceTo(t)
        slip = max(slip, float(np.linalg.norm(in_hand() - p0)))
    assert abs(turn.get_angle(ctx) - math.pi / 2) < 0.02  # the wrist did turn
    return slip


def _stack(q: PiecewisePolynomial) -> PiecewisePolynomial:
    """[q; qdot] as one trajectory (the desired state of a PD-controlled joint)."""
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        q.get_segment_times(), np.vstack([q.vector_values(q.get_segment_times()),
                                          q.derivative().vector_values(q.get_segment_times())]),
        np.zeros((2, 1)), np.zeros((2, 1)))


def test_the_scenarios_time_step_keeps_the_in_hand_slip_of_a_wrist_turn_small():
    slip = _turn_slip(load_scenario(None, "default").plant_config)
    assert slip < 0.1e-3, f"held block slips {slip * 1e3:.2f} mm in the pads over a 90 deg wrist turn"
