"""The hardware station end to end against the emulators: same port names as the sim
station, the MotionController streaming through the real ur_rtde client to the fake UR,
the Robotiq URCap emulator closing on an object, and recorded wrist-camera frames
(rendered by RenderScene) replayed into the depth detector."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rtde_control")

from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.trajectories import PiecewisePolynomial  # noqa: E402

from emulators import fresh_host  # noqa: E402
from emulators.fake_robotiq import FakeRobotiq  # noqa: E402
from emulators.fake_ur import FakeUr  # noqa: E402
from soma_drake.core.pieces import SOMA  # noqa: E402
from soma_drake.core.poses import block_pose  # noqa: E402
from soma_drake.errors import ConfigError, PerceptionError  # noqa: E402
from soma_drake.motion.timed_motion import Phase, TimedMotion  # noqa: E402
from soma_drake.perception.camera import View  # noqa: E402
from soma_drake.perception.depth_detector import DepthBlockDetector  # noqa: E402
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config  # noqa: E402
from soma_drake.perception.views import look_at_pose  # noqa: E402
from soma_drake.station.hardware.cameras import require_fresh_frame, write_replay_folder  # noqa: E402
from soma_drake.station.hardware.hardware_station import close_station, station_drivers  # noqa: E402
from soma_drake.station.scenario import load_scenario  # noqa: E402
from soma_drake.station.sim_station import make_station  # noqa: E402
from soma_drake.systems.controller import connect_to_station, go_home_motion, make_motion_controller  # noqa: E402

HARDWARE = "diagrams/hardware.yaml"
BLOCK = ("T", 1, 0.45, 0.05, 0.3)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Wrist-camera frames of one T block, rendered, written as a replay folder: frames at
    0.0 and 0.1 s, then a gap (late frames) until 2.0 s."""
    piece, label, x, y, yaw = BLOCK
    scene = RenderScene([SceneBlock(SOMA[piece], block_pose(SOMA[piece], label, x, y, yaw))])
    config = wrist_camera_config()
    frames, intrinsics = [], None
    for t, dx in ((0.0, 0.0), (0.1, 0.01), (2.0, -0.01)):
        view = scene.render(config, look_at_pose((x + dx, y), 0.25))
        intrinsics = view.intrinsics
        frames.append({"t": t, "rgb": view.rgb, "depth": view.depth, "X_TC": view.X_TC})
    return write_replay_folder(tmp_path_factory.mktemp("cam_wrist"), frames, width=config.width,
                               height=config.height, intrinsics=intrinsics)


def hardware_scenario(ur_host, robotiq_host, folder, name="replay"):
    text = (f"{{model_drivers: {{ur5e: !UrRtdeDriver {{host: {ur_host}, frequency: 125.0}}, "
            f"gripper: !Robotiq2f85Driver {{host: {robotiq_host}, port: 63352, timeout: 0.5}}, "
            f"cam_wrist: !ReplayCamera {{folder: '{folder}', fps: 10.0}}}}}}")
    return load_scenario(HARDWARE, name, scenario_text=text)


def test_the_hardware_station_exports_the_sim_station_port_names(recording):
    scenario = hardware_scenario("127.0.0.2", "127.0.0.3", recording)
    hardware = make_station(scenario)  # builds without touching the network
    sim = make_station(load_scenario("diagrams/sim.yaml", "one_dof"))

    def names(system, kind):
        count = getattr(system, f"num_{kind}_ports")()
        return {getattr(system, f"get_{kind}_port")(i).get_name() for i in range(count)}

    sim_only = {"cam_wrist.label_image", "body_poses", "contact_results", "plant_state"}
    missing = (names(sim, "output") - sim_only - {"cam_ceiling.rgb_image", "cam_ceiling.X_WC"}) - names(
        hardware, "output")
    assert not missing
    assert names(hardware, "input") == names(sim, "input") == {"ur5e.position", "gripper.position"}
    assert {"ur5e.status", "gripper.status", "cam_wrist.status"} <= names(hardware, "output")
    assert set(station_drivers(hardware)) == {"ur5e", "gripper", "cam_wrist"}


def test_a_mixed_or_incomplete_scenario_is_one_clear_error(recording):
    scenario = hardware_scenario("127.0.0.2", "127.0.0.3", recording)
    mixed = load_scenario(HARDWARE, "replay", scenario_text="{model_drivers: {gripper: !GripperSimDriver {}}}")
    with pytest.raises(ConfigError, match="gripper are simulated drivers in a hardware scenario"):
        make_station(mixed)
    with pytest.raises(ConfigError, match="!Robotiq2f85Driver is a 1-DOF gripper but the scenario's gripper '2dof'"):
        make_station(load_scenario(HARDWARE, "replay", scenario_text="{gripper: 2dof}"))
    station = make_station(load_scenario(HARDWARE, "replay", scenario_text=(
        "{model_drivers: {cam_wrist: !ReplayCamera {folder: /nonexistent}}}")))  # builds: reads nothing
    with pytest.raises(ConfigError, match=r"model_drivers.cam_wrist.folder '/nonexistent': no such folder"):
        station_drivers(station)["cam_wrist"].connect()
    del scenario


def test_closed_loop_through_the_emulators(recording):
    ur_host, robotiq_host = fresh_host(), fresh_host()
    scenario = hardware_scenario(ur_host, robotiq_host, recording)
    q0 = np.array(scenario.arm_initial_q())
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    with FakeUr(ur_host, q0=q0) as ur, FakeRobotiq(robotiq_host, object_width=0.05) as gripper:
        station = make_station(scenario, meshcat)
        builder = DiagramBuilder()
        builder.AddNamedSystem("station", station)
        controller = builder.AddNamedSystem("controller", make_motion_controller(scenario))
        connect_to_station(builder, controller, station)
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.set_target_realtime_rate(1.0)
        try:
            q_measured = station_drivers(station)["ur5e"].read_joints()  # connects
            assert np.abs(q_measured - q0).max() < 1e-9
            root = simulator.get_context()
            ctx = station.GetMyContextFromRoot(root)
            q1 = q0 + np.array([0.15, 0.1, -0.1, 0.05, 0.0, 0.2])
            move = go_home_motion(q_measured, q1, controller.limits, opening=0.085, label="test move")
            T = move.duration
            close = TimedMotion("close", "place", None, PiecewisePolynomial.ZeroOrderHold([0, 1.5], np.c_[q1, q1]),
                                PiecewisePolynomial.FirstOrderHold([0, 0.5, 1.5], np.array([[0.085, 0.0, 0.0]])),
                                PiecewisePolynomial.ZeroOrderHold([0, 1.5], np.zeros((1, 2))),
                                phases=(Phase("close", 0.0, 1.5),))
            controller.enqueue(root, [move, close])
            simulator.Initialize()

            # the replayed camera: fresh frames at first, then late, then fresh again
            simulator.AdvanceTo(0.25)
            camera = station_drivers(station)["cam_wrist"]
            status = station.GetOutputPort("cam_wrist.status").Eval(ctx)
            require_fresh_frame(status, "cam_wrist")
            depth = station.GetOutputPort("cam_wrist.depth_image").Eval(ctx)
            view = View(camera.intrinsics(), camera.X_TC(status.frame_index), depth=np.array(depth.data)[:, :, 0])
            found = DepthBlockDetector().detect(view, expected=["T"]).by_piece()["T"]
            print(f"replayed frame {status.frame_index}: T at ({found.x:.4f}, {found.y:.4f}), "
                  f"truth ({BLOCK[2]}, {BLOCK[3]})")
            assert math.hypot(found.x - BLOCK[2], found.y - BLOCK[3]) < 1e-3

            simulator.AdvanceTo(1.5)
            status = station.GetOutputPort("cam_wrist.status").Eval(ctx)
            assert status.late and status.frame_index == 1
            with pytest.raises(PerceptionError, match="late"):
                require_fresh_frame(status, "cam_wrist")

            simulator.AdvanceTo(max(T + 1.6, 2.2))
            status = station.GetOutputPort("cam_wrist.status").Eval(ctx)
            assert not status.late and status.frame_index == 2 and status.frames == 3  # recovered

            robot = ur.call("state")
            arm_error = np.abs(np.array(robot["q"]) - q1).max()
            opening = station.GetOutputPort("gripper.state_measured").Eval(ctx)[0]
            print(f"move of {T:.2f} s: final joint error {arm_error:.2e} rad; gripper stopped at "
                  f"{opening * 1e3:.1f} mm on the 50 mm object")
            assert arm_error < 1e-3
            assert np.abs(station.GetOutputPort("ur5e.position_measured").Eval(ctx) - q1).max() < 1e-3
            assert abs(opening - 0.05) < 5e-4 and station.GetOutputPort("gripper.status").Eval(ctx).object_detected
            assert gripper.call("state")["OBJ"] == 2
            # the display plant follows the measured joints: the wrist camera's pose from it
            # equals the DH forward kinematics of the fake robot's joints (base turned 180 deg)
            from pydrake.math import RigidTransform, RotationMatrix

            from soma_drake.models.grippers import X_FG, X_GM
            from soma_drake.motion.ur_ik import UR5E, fk_tool0

            R, p = fk_tool0(UR5E, robot["q"])
            X_WT0 = RigidTransform(RotationMatrix.MakeZRotation(math.pi), [0, 0, 0]) @ RigidTransform(
                RotationMatrix(np.array(R)), p)
            gcfg = scenario.gripper_config()
            X_WC = station.GetOutputPort("cam_wrist.X_WC").Eval(ctx)
            X_expected = X_WT0 @ X_FG(gcfg) @ X_GM(gcfg)
            assert np.abs(X_WC.GetAsMatrix4() - X_expected.GetAsMatrix4()).max() < 1e-5
            assert meshcat.HasPath("/drake/visualizer/ur5e")  # Meshcat shows the measured robot
        finally:
            close_station(station)
        assert ur.call("state")["events"][-1] == "program stopped: stopScript"


def test_the_trial_is_verified_and_bad_motions_are_refused_before_anything_moves():
    from soma_drake.errors import PlanningError
    from soma_drake.station.hardware.configs import UrRtdeDriver
    from soma_drake.station.hardware.trial_motion import trial_motions, verify_motions

    scenario = load_scenario(HARDWARE, "replay")
    q0 = np.array(scenario.arm_initial_q())
    config = scenario.model_drivers["ur5e"]
    motions = trial_motions(scenario, q0 + 0.01)
    verify_motions(scenario, motions, UrRtdeDriver(frequency=125.0))
    assert [m.label for m in motions] == ["to the start joints", "trial out", "trial back"]
    anywhere = UrRtdeDriver(frequency=125.0, workspace=[-2, 2, -2, 2, -2, 2])
    down = go_home_motion(q0, q0 + np.array([0, 1.2, 0, 0, 0, 0]), opening=0.085, min_duration=3.0)
    with pytest.raises(PlanningError, match=r"home at t = \d\.\d+ s: the arm collides \(table::top / gripper::"):
        verify_motions(scenario, [down], anywhere)
    high = UrRtdeDriver(frequency=125.0, workspace=[-2, 2, -2, 2, 0.3, 2])
    with pytest.raises(PlanningError, match=r"command puts tool0 at \(.*\) m \(base frame\), outside the workspace"):
        verify_motions(scenario, [down], high)
    fast = go_home_motion(q0, q0 + np.array([0.5, 0, 0, 0, 0, 0]), opening=0.085, min_duration=0.2)
    with pytest.raises(PlanningError, match=r"command joint 1 moves at .* above its limit 1\.000"):
        verify_motions(scenario, [fast], config)


def test_the_label_image_masks_the_robot_as_the_simulated_camera_does(recording):
    """cam_wrist.label_image of the hardware station, rendered from the display plant at the
    measured joints (here the driver's initial ones), shows the robot on the same pixels as the
    simulated station's camera with the arm at the same joints."""
    from soma_drake.perception.camera import robot_pixels
    from soma_drake.station.hardware.hardware_station import display_plant, robot_body_labels
    from soma_drake.station.sim_station import station_plant

    text = ("{gripper: 1dof, model_drivers: {ur5e: !UrRtdeDriver {host: 127.0.0.1}, "
            f"cam_wrist: !ReplayCamera {{folder: '{recording}'}}}}}}")
    scenario = load_scenario(HARDWARE, "replay", scenario_text=text)
    station = make_station(scenario)  # connects nothing
    labels = station.GetOutputPort("cam_wrist.label_image").Eval(station.CreateDefaultContext())
    mask = robot_pixels(np.array(labels.data)[:, :, 0], robot_body_labels(display_plant(station)), 0)
    sim = load_scenario(None, "default", "{gripper: 1dof}")
    sim_station = make_station(sim)
    context = sim_station.CreateDefaultContext()
    plant = station_plant(sim_station)
    arm, gripper = plant.GetModelInstanceByName("ur5e"), plant.GetModelInstanceByName("gripper")
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), arm, scenario.arm_initial_q())
    sim_labels = np.array(sim_station.GetOutputPort("cam_wrist.label_image").Eval(context).data)[:, :, 0]
    sim_mask = robot_pixels(sim_labels, [int(b) for m in (arm, gripper) for b in plant.GetBodyIndices(m)], 0)
    print(f"robot pixels: hardware {mask.mean():.4f}, simulated {sim_mask.mean():.4f}")
    assert 0.01 < mask.mean() < 0.5  # the fingers are in view
    assert (mask & sim_mask).sum() / (mask | sim_mask).sum() > 0.99


def test_the_closed_loop_builds_on_the_hardware_station_with_depth_only(recording):
    """The one closed-loop builder on a hardware scenario (nothing connects while building):
    the same named systems, perception fed by the station's wrist camera and label render,
    no plant poses, real time; ground truth (the plant's block poses) is a clear ConfigError."""
    from soma_drake.closed_loop import first_planned_motions, make_closed_loop

    scenario = hardware_scenario(fresh_host(), fresh_host(), recording)
    loop = make_closed_loop(scenario, "depth")
    assert loop.hardware and loop.simulator.get_target_realtime_rate() == 1.0
    for name in ("station", "controller", "planner", "perception", "arrival_gate", "no_body_poses"):
        assert loop.diagram.GetSubsystemByName(name).get_name() == name
    motions = first_planned_motions(loop.planner)  # the planner's first update, run on its own
    assert motions[0].label == "survey overview"
    q0 = motions[0].q.value(motions[0].q.start_time()).ravel()
    assert np.allclose(q0, scenario.arm_initial_q())
    with pytest.raises(ConfigError, match="closed loop on hardware: perception ground_truth reads the blocks' "
                                          "poses from the simulated plant"):
        make_closed_loop(scenario, "ground_truth")
