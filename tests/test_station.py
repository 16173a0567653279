"""Structure and behaviour of the simulated station Diagram (ports, subsystems,
cameras, drivers), in the style of the manipulation course's station tests."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import ExtractSimulatorConfig, Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I, ImageRgba8U

from soma_drake.diagrams import write_diagrams
from soma_drake.station.scenario import DIAGRAMS_DIR, load_scenario
from soma_drake.models.grippers import X_GM
from soma_drake.station.sim_station import GRIPPER, make_simulator, make_station, station_plant

UR5E_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint")

COMMON_INPUTS = {"ur5e.position", "gripper.position"}
COMMON_OUTPUTS = {
    "ur5e.position_measured", "ur5e.velocity_estimated", "ur5e.state_estimated",
    "ur5e.position_commanded", "ur5e.torque_commanded",
    "gripper.state_measured", "gripper.force_measured",
    "cam_ceiling.rgb_image", "cam_ceiling.X_WC",
    "cam_wrist.rgb_image", "cam_wrist.depth_image", "cam_wrist.depth_time", "cam_wrist.label_image", "cam_wrist.X_WC",
    "body_poses", "query_object", "contact_results", "plant_state",
}


def _ports(station):
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    return inputs, outputs


@pytest.fixture(scope="module")
def default_station():
    scenario = load_scenario(None, "default")
    return scenario, make_station(scenario)


def _fix_inputs(station, context, scenario, opening=0.08, tilt=0.0, q=None):
    station.GetInputPort("ur5e.position").FixValue(context, scenario.arm_initial_q() if q is None else q)
    station.GetInputPort("gripper.position").FixValue(context, [opening])
    if station.HasInputPort("gripper.tilt"):
        station.GetInputPort("gripper.tilt").FixValue(context, [tilt])


def test_two_dof_station_ports(default_station):
    _, station = default_station
    inputs, outputs = _ports(station)
    assert inputs == COMMON_INPUTS | {"gripper.tilt"}
    assert outputs == COMMON_OUTPUTS | {"gripper.tilt_state_measured"}


def test_one_dof_station_ports():
    station = make_station(load_scenario(None, "one_dof"))
    inputs, outputs = _ports(station)
    assert inputs == COMMON_INPUTS
    assert outputs == COMMON_OUTPUTS


def test_station_subsystems(default_station):
    _, station = default_station
    names = {s.get_name() for s in station.GetSystems()}
    assert {"plant", "scene_graph", "ur5e.controller", "ur5e.interpolator", "gripper.setpoint",
            "rgbd_sensor_cam_ceiling", "rgbd_sensor_cam_wrist"} <= names
    kinds = {type(s).__name__ for s in station.GetSystems()}
    assert not kinds & {"LcmPublisherSystem", "DrakeVisualizer", "ImageToLcmImageArrayT", "IiwaDriver",
                        "ContactResultsToLcmSystem"}
    assert type(station.GetSubsystemByName("ur5e.controller")).__name__ == "InverseDynamicsController"
    plant = station_plant(station)
    for model in ("ur5e", "gripper", "table", "build_area", "block_V", "block_P"):
        assert plant.HasModelInstanceNamed(model), model
    assert plant.num_actuated_dofs(plant.GetModelInstanceByName("ur5e")) == 6


def test_port_sizes(default_station):
    _, station = default_station
    sizes = {"ur5e.position_measured": 6, "ur5e.state_estimated": 12, "ur5e.torque_commanded": 6,
             "gripper.state_measured": 2, "gripper.tilt_state_measured": 2, "gripper.force_measured": 1}
    for name, size in sizes.items():
        assert station.GetOutputPort(name).size() == size, name
    assert station.GetInputPort("ur5e.position").size() == 6
    assert station.GetInputPort("gripper.position").size() == 1


def test_cameras_render_at_their_configured_resolution(default_station):
    scenario, station = default_station
    context = station.CreateDefaultContext()
    _fix_inputs(station, context, scenario)
    rgb = station.GetOutputPort("cam_ceiling.rgb_image").Eval(context)
    assert isinstance(rgb, ImageRgba8U) and (rgb.width(), rgb.height()) == (1920, 1440)
    depth = station.GetOutputPort("cam_wrist.depth_image").Eval(context)
    label = station.GetOutputPort("cam_wrist.label_image").Eval(context)
    assert isinstance(depth, ImageDepth32F) and (depth.width(), depth.height()) == (640, 480)
    assert isinstance(label, ImageLabel16I) and (label.width(), label.height()) == (640, 480)
    # The ceiling image shows the coloured blocks: a good share of strongly saturated pixels.
    pixels = rgb.data[:, :, :3].astype(int)
    saturated = (pixels.max(axis=2) - pixels.min(axis=2)) > 120
    assert 0.002 < saturated.mean() < 0.2


def test_wrist_depth_is_metric_and_follows_the_arm(default_station):
    scenario, station = default_station
    context = station.CreateDefaultContext()
    _fix_inputs(station, context, scenario)
    X_WC = station.GetOutputPort("cam_wrist.X_WC").Eval(context)
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(context)
    gripper = plant.GetModelInstanceByName(GRIPPER)
    X_WM = plant.GetFrameByName("camera_mount", gripper).CalcPoseInWorld(pc)
    assert scenario.cameras["cam_wrist"].X_PB.base_frame == "gripper::camera_mount"
    assert X_WC.IsNearlyEqualTo(X_WM, 1e-9)
    X_WG = plant.GetFrameByName("grasp", gripper).CalcPoseInWorld(pc)
    assert X_WC.IsNearlyEqualTo(X_WG @ X_GM(scenario.gripper_config()), 1e-9)
    # At home the gripper points straight down and the camera looks down and towards
    # the pads: the centre pixel's depth is the camera's height over cos(tilt).
    cos_tilt = -X_WC.rotation().matrix()[2, 2]
    assert 0.5 < cos_tilt < 0.99
    depth = station.GetOutputPort("cam_wrist.depth_image").Eval(context).data[:, :, 0]
    assert depth[240, 320] == pytest.approx(X_WC.translation()[2] / cos_tilt, abs=2e-3)
    X_WC_ceiling = station.GetOutputPort("cam_ceiling.X_WC").Eval(context)
    np.testing.assert_allclose(X_WC_ceiling.translation(), [0.45, 0.0, 1.10], atol=1e-12)
    assert X_WC_ceiling.rotation().matrix()[2, 2] == pytest.approx(-1.0)  # straight down


def test_arm_starts_at_its_directive_default_joint_positions(default_station):
    scenario, station = default_station
    plant = station_plant(station)
    q_directive = [d.add_model.default_joint_positions for d in scenario.directives
                   if d.add_model is not None and d.add_model.name == "ur5e"][0]
    assert scenario.arm_initial_q() == [q_directive[n][0] for n in UR5E_JOINTS]
    context = station.CreateDefaultContext()
    np.testing.assert_array_equal(
        plant.GetPositions(plant.GetMyContextFromRoot(context), plant.GetModelInstanceByName("ur5e")),
        scenario.arm_initial_q())


def test_scenario_text_overrides_the_arm_start_and_other_fields():
    default = load_scenario(None, "default")
    q = [0.1, -1.9, 1.8, -1.5, -1.5708, 0.2]
    positions = ", ".join(f"{n}: [{v}]" for n, v in zip(UR5E_JOINTS, q))
    text = ("{gripper: 1dof, directives: [{add_model: {name: table, file: package://soma_drake/table/table.sdf}}, "
            "{add_weld: {parent: world, child: table::top}}, "
            "{add_model: {name: ur5e, file: package://soma_drake/ur5e/ur5e.urdf, "
            f"default_joint_positions: {{{positions}}}}}}}, "
            "{add_weld: {parent: world, child: ur5e::base, X_PC: {rotation: !Rpy {deg: [0, 0, 180]}}}}]}")
    scenario = load_scenario(None, "default", text)
    assert scenario.gripper == "1dof" and scenario.arm_initial_q() == q
    assert load_scenario(None, "default", "{gripper: 1dof}").arm_initial_q() == default.arm_initial_q()
    station = make_station(dc.replace(scenario, cameras={}))
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(station.CreateDefaultContext())
    np.testing.assert_array_equal(plant.GetPositions(pc, plant.GetModelInstanceByName("ur5e")), q)
    # The arm base weld came along: the base is turned half a turn about z.
    X_WBase = plant.GetFrameByName("base", plant.GetModelInstanceByName("ur5e")).CalcPoseInWorld(pc)
    assert X_WBase.rotation().matrix()[0, 0] == pytest.approx(-1.0)


def test_make_simulator_applies_the_scenarios_simulator_config():
    scenario = load_scenario(None, "pick", "{simulator_config: {integration_scheme: runge_kutta2, "
                                           "max_step_size: 0.004, target_realtime_rate: 0.0, "
                                           "publish_every_time_step: true}}")
    station = make_station(dc.replace(scenario, cameras={}))
    simulator = make_simulator(station, scenario)
    config = ExtractSimulatorConfig(simulator)
    assert config.integration_scheme == "runge_kutta2" and config.max_step_size == 0.004
    assert config.publish_every_time_step and simulator.get_target_realtime_rate() == 0.0
    assert type(simulator.get_integrator()).__name__ == "RungeKutta2Integrator"


def test_no_lcm_systems_even_with_visualization():
    scenario = dc.replace(load_scenario(None, "pick"), cameras={})
    station = make_station(scenario, meshcat=Meshcat())
    kinds = {type(s).__name__ for s in station.GetSystems()}
    assert "MeshcatVisualizer" in kinds
    assert not kinds & {"LcmPublisherSystem", "DrakeVisualizer", "ContactResultsToLcmSystem",
                        "ImageToLcmImageArrayT", "LcmInterfaceSystem"}


@pytest.fixture(scope="module")
def small_station():
    # Map fields merge in YAML overrides, so cameras are dropped in Python.
    scenario = dc.replace(load_scenario(None, "pick"), cameras={})
    station = make_station(scenario)
    assert not station.HasOutputPort("cam_wrist.depth_image")
    return scenario, station


def test_arm_tracks_a_joint_command(small_station):
    scenario, station = small_station
    context = station.CreateDefaultContext()
    q_cmd = np.asarray(scenario.arm_initial_q()) + np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.2])
    _fix_inputs(station, context, scenario, q=q_cmd)
    simulator = Simulator(station, context)
    simulator.AdvanceTo(1.0)
    q = station.GetOutputPort("ur5e.position_measured").Eval(context)
    np.testing.assert_allclose(q, q_cmd, atol=2e-4)
    np.testing.assert_allclose(station.GetOutputPort("ur5e.velocity_estimated").Eval(context), 0, atol=5e-3)
    np.testing.assert_allclose(station.GetOutputPort("ur5e.position_commanded").Eval(context), q_cmd)


def test_gripper_follows_opening_and_tilt_at_rated_speed(small_station):
    scenario, station = small_station
    config = scenario.gripper_config()
    context = station.CreateDefaultContext()
    _fix_inputs(station, context, scenario, opening=0.04, tilt=0.5)
    simulator = Simulator(station, context)
    w0 = station.GetOutputPort("gripper.state_measured").Eval(context)[0]
    assert w0 == pytest.approx(config.max_opening)
    simulator.AdvanceTo(0.1)
    w = station.GetOutputPort("gripper.state_measured").Eval(context)[0]
    assert config.max_opening - w <= config.max_speed * 0.1 + 1e-3  # slews, no jump
    simulator.AdvanceTo(1.0)
    np.testing.assert_allclose(station.GetOutputPort("gripper.state_measured").Eval(context), [0.04, 0], atol=2e-4)
    np.testing.assert_allclose(station.GetOutputPort("gripper.tilt_state_measured").Eval(context), [0.5, 0],
                               atol=2e-3)
    # No block between the fingers: nothing to squeeze.
    assert abs(station.GetOutputPort("gripper.force_measured").Eval(context)[0]) < 0.5


def test_blocks_rest_on_the_table_in_contact(small_station):
    scenario, station = small_station
    context = station.CreateDefaultContext()
    _fix_inputs(station, context, scenario)
    Simulator(station, context).AdvanceTo(0.2)
    contacts = station.GetOutputPort("contact_results").Eval(context)
    assert contacts.num_hydroelastic_contacts() + contacts.num_point_pair_contacts() > 0
    poses = station.GetOutputPort("body_poses").Eval(context)
    plant = station_plant(station)
    block = plant.GetBodyByName("block", plant.GetModelInstanceByName("block_T"))
    X_WB = poses[int(block.index())]
    assert isinstance(X_WB, RigidTransform) and X_WB.translation()[2] == pytest.approx(0.0, abs=1e-3)


def test_diagrams_command_writes_an_svg_per_scenario(tmp_path):
    written = write_diagrams(DIAGRAMS_DIR, tmp_path)
    svgs = sorted(p.name for p in written if p.suffix == ".svg")
    assert "sim_default.svg" in svgs and "sim_one_dof.svg" in svgs
    text = (tmp_path / "sim_default.svg").read_text()
    assert text.lstrip().startswith("<?xml") and "ur5e.position" in text and "cam_wrist.depth_image" in text



def test_arm_follows_a_fast_move_with_acceleration_feedforward(small_station):
    """The UR servo with the commanded acceleration fed forward: along a minimum-jerk move of
    0.3 rad on every joint in 0.5 s (peak 1.1 rad/s, 6.9 rad/s^2) the arm stays within
    1 mrad of the command (measured 0.67), where a PD alone lags by a / kp: 1.9 mrad at the
    scenario's kp 3600, 7.7 mrad at the UR5e driver's default kp 900. The discrete plant's
    state after its update at t_n is the state at t_n + h (h: the plant's time step): sampled between
    updates, at t_n + h/2, it is compared with the command at t + h/2."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    scenario, _ = small_station
    q0 = np.asarray(scenario.arm_initial_q())
    d = np.array([0.3, -0.3, 0.3, 0.3, 0.3, 0.3])
    u = np.linspace(0.0, 1.0, 6)
    samples = np.array([q0 + d * s for s in u ** 3 * (10.0 + u * (-15.0 + 6.0 * u))]).T
    q_ref = PiecewisePolynomial.LagrangeInterpolatingPolynomial(list(u * 0.5), samples)
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(scenario))
    source = builder.AddSystem(TrajectorySource(q_ref))
    builder.Connect(source.get_output_port(), station.GetInputPort("ur5e.position"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sc = station.GetMyMutableContextFromRoot(context)
    station.GetInputPort("gripper.position").FixValue(sc, [0.08])
    station.GetInputPort("gripper.tilt").FixValue(sc, [0.0])
    simulator = Simulator(diagram, context)
    errors = []
    h = scenario.plant_config.time_step
    for t in np.arange(0.01 + h / 2, 0.7, 0.01):
        simulator.AdvanceTo(t)
        q = station.GetOutputPort("ur5e.position_measured").Eval(sc)
        errors.append(np.abs(q - q_ref.value(min(t + h / 2, 0.5)).ravel()).max())
    assert max(errors) < 1e-3, max(errors)
    assert errors[-1] < 1e-4  # and at rest on the goal


def test_clearance_axes_as_seen_follow_the_body_frame_the_cameras_name():
    """Tower, 2-DOF, seed 1 (a campaign trial that failed on this): the P lies in a label the
    detectors name by another of its class (the P turns onto itself about its diagonal), so
    the plan made from what is seen holds the P by another body frame than the plant's. The
    axis vertical in the build, in the plant's frame, is where the clearance-free height
    must go: checked here by the P's cells, which the planned pose and the plant frame give
    alike, and by the plant frame's axis that the planned pose stands upright."""
    from soma_drake.core.layout import Layout
    from soma_drake.core.planner import plan_assembly
    from soma_drake.station.sim_station import scenario_up_axes

    scenario = dc.replace(load_scenario(None, "default", ""), target_shape="tower", gripper="2dof",
                          random_seed=1).validate()
    exact, seen = scenario_up_axes(scenario), scenario_up_axes(scenario, as_seen=True)
    layout, pieces, u = scenario.layout(), scenario.piece_set(), scenario.layout().unit
    P = pieces["P"]
    b = layout.block("P")
    assert P.canonical_label(b.label) != b.label  # the case this is about
    assert exact["block_P"] != seen["block_P"]
    canon = [dc.replace(x, label=pieces[x.piece].canonical_label(x.label)) for x in layout.blocks]
    plan = plan_assembly(scenario.shape(), Layout(tuple(canon), layout.target_x, layout.target_y,
                                                  layout.target_yaw, u), scenario.gripper_config())
    X_TF = next(m.release_X_TB for m in plan.moves if m.kind == "place" and m.piece == "P")
    R_BF = b.X_TB(P, u)[:3, :3].T @ dc.replace(b, label=P.canonical_label(b.label)).X_TB(P, u)[:3, :3]
    R_TB = X_TF[:3, :3] @ R_BF.T  # the plant's block where the plan puts its frame F
    cells = np.asarray(P.cells, float) + 0.5
    in_F = np.round((X_TF[:3, :3] @ cells.T).T / 1.0, 6)
    in_B = np.round((R_TB @ cells.T).T + (X_TF[:3, :3] @ cells.T).T.mean(0) - (R_TB @ cells.T).T.mean(0), 6)
    assert sorted(map(tuple, in_F)) == sorted(map(tuple, in_B))  # the same cubes: a symmetry of the P
    assert abs(R_TB[2, seen["block_P"]]) > 0.999 and abs(R_TB[2, exact["block_P"]]) < 1e-6
    assert {k: v for k, v in seen.items() if k != "block_P"} == {k: v for k, v in exact.items() if k != "block_P"}
