"""PlannerSystem on its own: its ports, its first steps with fixed inputs, a clean FAILED.

The inputs are fixed values (the station's own body poses, an idle controller), the rest is
real: the planner, the Toppra timing and Drake's collision checker run inside its update."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from soma_drake.station.scenario import load_scenario
from soma_drake.station.sim_station import make_station, station_plant
from soma_drake.systems.controller import MotionBatch, _idle_status
from soma_drake.systems.planner_system import MoveCommand, PlannerStatus, PlannerSystem, block_body_indices



@pytest.fixture(scope="module")
def vl(vl_files):
    pieces, target = vl_files
    scenario = load_scenario(None, "default", "{pieces: %s, target_shape: %s, random_seed: 3}" % (pieces, target))
    scenario = dc.replace(scenario, cameras={}).validate()
    station = make_station(scenario)
    plant = station_plant(station)
    context = station.CreateDefaultContext()
    poses = list(station.GetOutputPort("body_poses").Eval(context))
    return scenario, block_body_indices(plant, scenario.piece_set()), poses


def _run(system, poses, until):
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    system.GetInputPort("body_poses").FixValue(ctx, poses)
    system.GetInputPort("controller_status").FixValue(ctx, _idle_status())
    sim.AdvanceTo(until)
    return ctx


def test_first_move_is_handed_over_verified(vl):
    scenario, bodies, poses = vl
    system = PlannerSystem(scenario, bodies)
    assert {system.get_input_port(i).get_name() for i in range(system.num_input_ports())} == \
        {"controller_status", "body_poses", "detections", "capture_done", "target", "views"}
    assert {system.get_output_port(i).get_name() for i in range(system.num_output_ports())} == \
        {"motions", "move", "status", "capture"}
    ctx = _run(system, poses, 0.3)
    status: PlannerStatus = system.GetOutputPort("status").Eval(ctx)
    # OBSERVE_TARGET -> SURVEY_BLOCKS -> PLAN -> EXECUTE; the (idle) controller never plays it.
    assert status.state == "EXECUTE" and status.n_moves == 2 and status.move_index == 1 and not status.error
    batch: MotionBatch = system.GetOutputPort("motions").Eval(ctx)
    assert batch.serial == 1 and len(batch.motions) == 1
    motion = batch.motions[0]
    state = system.state(ctx)
    first = state.plan.moves[0]
    assert motion.kind == "place" and first.piece in motion.label
    # The motion starts at the scenario's initial joints (no teleporting) and ends at rest.
    np.testing.assert_allclose(motion.q.value(motion.q.start_time()).ravel(), scenario.arm_initial_q(), atol=1e-9)
    move: MoveCommand = system.GetOutputPort("move").Eval(ctx)
    assert move.index == 0 and move.piece == first.piece and move.kind == "place"
    np.testing.assert_allclose(move.pickup_X_WG, first.pickup_X_TG)
    np.testing.assert_allclose(move.release_X_WG, first.release_X_TG)
    # The grasp frame at the close phase is the move's pickup frame (Drake's forward kinematics
    # of the station's own arm and gripper models, not the closed-form IK that made the motion).
    close = next(p for p in motion.phases if p.name == "close")
    arm = system.mm.arm
    pc = arm.plant.CreateDefaultContext()
    arm.plant.SetPositions(pc, arm.arm, motion.q.value(close.t0).ravel())
    X_WG = arm.tool_frame.CalcPoseInWorld(pc).GetAsMatrix4()
    np.testing.assert_allclose(X_WG, first.pickup_X_TG, atol=1e-4)
    assert [s for _, s, _ in state.timeline] == ["SURVEY_BLOCKS", "PLAN", "EXECUTE"]
    assert state.min_clearance > 0


def test_an_unreachable_block_fails_cleanly(vl):
    scenario, bodies, poses = vl
    system = PlannerSystem(scenario, bodies)
    poses = list(poses)
    i = bodies["L"]
    X = poses[i]
    poses[i] = RigidTransform(X.rotation(), X.translation() + [2.0, 0.0, 0.0])  # 2 m away: out of reach
    ctx = _run(system, poses, 0.3)
    status = system.GetOutputPort("status").Eval(ctx)
    assert status.state == "FAILED" and "L" in status.error
    assert system.GetOutputPort("motions").Eval(ctx).serial == 0  # nothing moved
