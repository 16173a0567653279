"""Structure and behaviour of the simulated station Diagram (ports, subsystems,
cameras, drivers), in the style of the manipulation course's station tests."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I, ImageRgba8U

from soma_drake.diagrams import write_diagrams
from soma_drake.station.scenario import DIAGRAMS_DIR, load_scenario
from soma_drake.station.sim_station import GRIPPER, make_station, station_plant

COMMON_INPUTS = {"ur5e.position", "gripper.position"}
COMMON_OUTPUTS = {
    "ur5e.position_measured", "ur5e.velocity_estimated", "ur5e.state_estimated",
    "ur5e.position_commanded", "ur5e.torque_commanded",
    "gripper.state_measured", "gripper.force_measured",
    "cam_ceiling.rgb_image", "cam_ceiling.X_WC",
    "cam_wrist.rgb_image", "cam_wrist.depth_image", "cam_wrist.label_image", "cam_wrist.X_WC",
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
    station.GetInputPort("ur5e.position").FixValue(context, scenario.ur5e_initial_q if q is None else q)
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
    assert not kinds & {"LcmPublisherSystem", "DrakeVisualizer", "ImageToLcmImageArrayT", "IiwaDriver"}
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
    X_WF = plant.GetFrameByName("body", plant.GetModelInstanceByName(GRIPPER)).CalcPoseInWorld(pc)
    X_FC = scenario.cameras["cam_wrist"].X_PB.GetDeterministicValue()
    assert X_WC.IsNearlyEqualTo(X_WF @ X_FC, 1e-9)
    # Looking straight down at the table at home: the centre pixel's depth is the
    # camera's height above the table (W = T, top at z = 0) over cos(tilt).
    assert X_WC.rotation().matrix()[2, 2] == pytest.approx(-1.0, abs=1e-3)
    depth = station.GetOutputPort("cam_wrist.depth_image").Eval(context).data[:, :, 0]
    assert depth[240, 320] == pytest.approx(X_WC.translation()[2], abs=2e-3)
    X_WC_ceiling = station.GetOutputPort("cam_ceiling.X_WC").Eval(context)
    np.testing.assert_allclose(X_WC_ceiling.translation(), [0.45, 0.0, 1.10], atol=1e-12)
    assert X_WC_ceiling.rotation().matrix()[2, 2] == pytest.approx(-1.0)  # straight down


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
    q_cmd = np.asarray(scenario.ur5e_initial_q) + np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.2])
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
