"""The hardware station: driver systems in place of the simulated plant, same port names.

`make_hardware_station(scenario, meshcat=None)` (reached through
`soma_drake.station.sim_station.make_station` when the scenario's drivers are hardware
ones) exports:

inputs   ur5e.position (6,), gripper.position (1,), gripper.tilt (1,) (2-DOF gripper)
outputs  ur5e.position_measured, ur5e.velocity_estimated, ur5e.state_estimated,
         ur5e.position_commanded, ur5e.torque_commanded (the robot's target torques),
         ur5e.status (UrStatus)
         gripper.state_measured (2,), gripper.tilt_state_measured (2,) (2-DOF),
         gripper.force_measured (1,) (an estimate, see the gripper drivers), gripper.status
         {camera}.rgb_image / .depth_image / .depth_time / .status for each camera driver,
         {camera}.X_WC when `scenario.cameras` poses that camera, and
         {camera}.label_image when that CameraConfig sets `label: true`: the robot's own
         pixels, rendered (VTK) from the display plant at the measured joints -- the label
         image the simulated camera renders, so perception masks the robot the same way
         (the labels are display-plant body indices; the display plant has no blocks)
         query_object: the display plant's SceneGraph

The display plant (a MultibodyPlant + SceneGraph with no dynamics: the scenario's
directives and the gripper, no blocks) takes its joint positions from the measured
joints, so Meshcat shows the real robot; `display_plant(station)` returns it. A replay
camera with `play: pose` gets the camera's X_WC on its input. The sim-only outputs (body_poses,
contact_results, plant_state) do not exist here.

Driver dispatch is plain Python on the config type, as in the sim station; a scenario
may not mix sim and hardware drivers.
"""

from __future__ import annotations

import logging

from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from soma_drake.errors import ConfigError
from soma_drake.models.grippers import add_gripper, finger_joint_names, tilt_joint_names
from soma_drake.models.paths import PACKAGE_NAME, add_package
from soma_drake.station.hardware.configs import (CAMERA_DRIVERS, HARDWARE_DRIVERS, DynamixelGripperDriver,
                                                 Robotiq2f85Driver, UrRtdeDriver)

log = logging.getLogger(__name__)

ARM = "ur5e"
GRIPPER = "gripper"


# ---------------------------------------------------------------------------------
# The display plant
# ---------------------------------------------------------------------------------
def add_display_plant(builder: DiagramBuilder, scenario) -> tuple[MultibodyPlant, SceneGraph]:
    """A plant for display only (never simulated): directives, gripper, build-area marker,
    registered with a SceneGraph in `builder`; its poses come from positions."""
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(time_step=0.0)
    plant.set_name("display_plant")
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    add_package(parser)
    try:
        ProcessModelDirectives(ModelDirectives(directives=scenario.directives), plant, parser)
    except RuntimeError as e:
        raise ConfigError(f"scenario directives: {' '.join(str(e).split())}") from None
    if not plant.HasModelInstanceNamed(ARM):
        raise ConfigError(f"scenario directives: the hardware station needs a model named {ARM!r}")
    arm = plant.GetModelInstanceByName(ARM)
    add_gripper(plant, scenario.gripper_config(), model_name=GRIPPER, parent_frame=plant.GetFrameByName("tool0", arm))
    (area,) = parser.AddModels(url=f"package://{PACKAGE_NAME}/table/build_area.sdf")
    x, y, yaw = scenario.build_area
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("centre", area),
                     RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0]))
    plant.Finalize()
    return plant, scene_graph


class DisplayPositions(LeafSystem):
    """Measured arm joints + gripper opening (+ tilt) -> every position of the display plant."""

    def __init__(self, plant: MultibodyPlant, gripper_config):
        super().__init__()
        self._plant = plant  # keeps the display plant alive with the diagram
        self._default = plant.GetPositions(plant.CreateDefaultContext())
        arm = plant.GetModelInstanceByName(ARM)
        gripper = plant.GetModelInstanceByName(GRIPPER)
        joints = [plant.get_joint(j) for j in plant.GetJointIndices(arm)]
        self._arm = [j.position_start() for j in sorted((j for j in joints if j.num_positions() == 1),
                                                        key=lambda j: j.position_start())]
        self._fingers = [plant.GetJointByName(n, gripper).position_start() for n in finger_joint_names(gripper_config)]
        self._tilts = [plant.GetJointByName(n, gripper).position_start() for n in tilt_joint_names(gripper_config)]
        self.DeclareVectorInputPort("arm_position", 6)
        self.DeclareVectorInputPort("gripper_state", 2)
        self.DeclareVectorInputPort("tilt_state", 2)
        self.DeclareVectorOutputPort("positions", plant.num_positions(), self._calc)

    @property
    def plant(self) -> MultibodyPlant:
        return self._plant

    def _calc(self, context, output):
        q = self._default.copy()
        q[self._arm] = self.get_input_port(0).Eval(context)
        if self.get_input_port(1).HasValue(context):
            q[self._fingers] = self.get_input_port(1).Eval(context)[0] / 2
        if self._tilts and self.get_input_port(2).HasValue(context):
            q[self._tilts] = self.get_input_port(2).Eval(context)[0]
        output.SetFromVector(q)


class FramePose(LeafSystem):
    """X_WC of a camera posed on a display-plant frame (X_PB of its CameraConfig)."""

    def __init__(self, plant: MultibodyPlant, frame_name: str, X_PB: RigidTransform):
        super().__init__()
        self._plant = plant
        self._frame = plant.world_frame() if frame_name in ("", "world") else _frame(plant, frame_name)
        self._X_PB = X_PB
        self._scratch = plant.CreateDefaultContext()
        self.DeclareVectorInputPort("positions", plant.num_positions())
        self.DeclareAbstractOutputPort("X_WC", lambda: AbstractValue.Make(RigidTransform()), self._calc)

    def _calc(self, context, output):
        self._plant.SetPositions(self._scratch, self.get_input_port(0).Eval(context))
        output.set_value(self._frame.CalcPoseInWorld(self._scratch) @ self._X_PB)


def _add_label_camera(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph: SceneGraph, name: str,
                      camera) -> None:
    """`{name}.label_image`: an RgbdSensor on the display scene graph at the camera's mount
    (its CameraConfig's intrinsics), rendering labels with a VTK render engine."""
    from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams
    from pydrake.systems.sensors import RgbdSensor

    renderer = camera.renderer_name
    if not scene_graph.HasRenderer(renderer):
        scene_graph.AddRenderer(renderer, MakeRenderEngineVtk(RenderEngineVtkParams()))
    base = camera.X_PB.base_frame or "world"
    frame = plant.world_frame() if base == "world" else _frame(plant, base)
    X_BC = frame.GetFixedPoseInBodyFrame() @ camera.X_PB.GetDeterministicValue()
    color, depth = camera.MakeCameras()
    sensor = builder.AddNamedSystem(f"{name}.robot_labels", RgbdSensor(
        plant.GetBodyFrameIdOrThrow(frame.body().index()), X_BC, color, depth))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    builder.ExportOutput(sensor.label_image_output_port(), f"{name}.label_image")


def robot_body_labels(plant: MultibodyPlant) -> list[int]:
    """The render labels of the robot's bodies on the display plant (arm + gripper):
    MultibodyPlant labels a body's perception geometry with its body index."""
    return sorted(int(b) for m in (ARM, GRIPPER) for b in plant.GetBodyIndices(plant.GetModelInstanceByName(m)))


def _frame(plant: MultibodyPlant, scoped: str):
    model, _, name = scoped.rpartition("::")
    if not model or not plant.HasModelInstanceNamed(model) or not plant.HasFrameNamed(
            name, plant.GetModelInstanceByName(model)):
        raise ConfigError(f"scenario cameras: no frame {scoped!r} on the display plant")
    return plant.GetFrameByName(name, plant.GetModelInstanceByName(model))


# ---------------------------------------------------------------------------------
# Drivers
# ---------------------------------------------------------------------------------
def _apply_ur(config: UrRtdeDriver, name: str, builder: DiagramBuilder, scenario) -> LeafSystem:
    from soma_drake.station.hardware.ur_rtde_driver import UrRtdeSystem

    if name != ARM:
        raise ConfigError(f"scenario model_drivers.{name}: !UrRtdeDriver drives the model {ARM!r} only")
    driver = builder.AddNamedSystem(f"{name}.driver", UrRtdeSystem(config, scenario.arm_initial_q(name), name=name))
    builder.ExportInput(driver.GetInputPort("position"), f"{name}.position")
    for port in ("position_measured", "velocity_estimated", "state_estimated", "position_commanded",
                 "torque_commanded", "status"):
        builder.ExportOutput(driver.GetOutputPort(port), f"{name}.{port}")
    return driver


def _apply_gripper(config, name: str, builder: DiagramBuilder, scenario) -> LeafSystem:
    gcfg = scenario.gripper_config()
    if name != GRIPPER:
        raise ConfigError(f"scenario model_drivers.{name}: a gripper driver drives the model {GRIPPER!r} only")
    if isinstance(config, Robotiq2f85Driver):
        from soma_drake.station.hardware.robotiq_driver import RobotiqSystem

        if gcfg.can_tilt:
            raise ConfigError(f"scenario model_drivers.{name}: !Robotiq2f85Driver is a 1-DOF gripper but the "
                              f"scenario's gripper {scenario.gripper!r} tilts; use gripper: 1dof")
        driver = RobotiqSystem(config, gcfg, name=name)
    else:
        from soma_drake.station.hardware.dynamixel_driver import DynamixelGripperSystem

        if not gcfg.can_tilt:
            raise ConfigError(f"scenario model_drivers.{name}: !DynamixelGripperDriver drives the 2-DOF "
                              f"gripper but the scenario's gripper {scenario.gripper!r} does not tilt")
        driver = DynamixelGripperSystem(config, gcfg, name=name)
    builder.AddNamedSystem(f"{name}.driver", driver)
    for port in range(driver.num_input_ports()):
        p = driver.get_input_port(port)
        builder.ExportInput(p, f"{name}.{p.get_name()}")
    for port in range(driver.num_output_ports()):
        p = driver.get_output_port(port)
        builder.ExportOutput(p, f"{name}.{p.get_name()}")
    return driver


def _apply_camera(config, name: str, builder: DiagramBuilder, scenario) -> LeafSystem:
    from soma_drake.station.hardware.cameras import make_camera_system

    driver = builder.AddNamedSystem(f"{name}.driver", make_camera_system(config, name, scenario.cameras.get(name)))
    for port in range(driver.num_output_ports()):
        p = driver.get_output_port(port)
        builder.ExportOutput(p, f"{name}.{p.get_name()}")
    return driver


def _dispatch(config):
    if isinstance(config, UrRtdeDriver):
        return _apply_ur
    if isinstance(config, (Robotiq2f85Driver, DynamixelGripperDriver)):
        return _apply_gripper
    if isinstance(config, CAMERA_DRIVERS):
        return _apply_camera
    return None


# ---------------------------------------------------------------------------------
# The station
# ---------------------------------------------------------------------------------
def make_hardware_station(scenario, meshcat: Meshcat | None = None) -> Diagram:
    """Builds the hardware station Diagram for `scenario` (see the module docstring).
    Nothing connects here: each driver connects in its initialization event (or when
    its `connect()` is called)."""
    drivers = scenario.model_drivers
    sim = [n for n, d in drivers.items() if not isinstance(d, HARDWARE_DRIVERS)]
    if sim:
        raise ConfigError(f"scenario model_drivers: {', '.join(sim)} are simulated drivers in a hardware "
                          f"scenario; a station is all simulated or all hardware")
    if ARM not in drivers:
        raise ConfigError(f"scenario model_drivers: the hardware station needs an !UrRtdeDriver for {ARM!r}")
    builder = DiagramBuilder()
    plant, scene_graph = add_display_plant(builder, scenario)
    systems = {}
    for name, config in drivers.items():
        systems[name] = _dispatch(config)(config, name, builder, scenario)

    gcfg = scenario.gripper_config()
    display = builder.AddNamedSystem("display_positions", DisplayPositions(plant, gcfg))
    builder.Connect(systems[ARM].GetOutputPort("position_measured"), display.GetInputPort("arm_position"))
    gripper = systems.get(GRIPPER)
    if gripper is not None:
        builder.Connect(gripper.GetOutputPort("state_measured"), display.GetInputPort("gripper_state"))
        if gripper.HasOutputPort("tilt_state_measured"):
            builder.Connect(gripper.GetOutputPort("tilt_state_measured"), display.GetInputPort("tilt_state"))
    to_pose = builder.AddNamedSystem("display_poses", MultibodyPositionToGeometryPose(plant))
    builder.Connect(display.GetOutputPort("positions"), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    for name, camera in scenario.cameras.items():
        if name in systems:
            X_PB = camera.X_PB
            pose = builder.AddNamedSystem(f"{name}.pose", FramePose(plant, X_PB.base_frame or "world",
                                                                     X_PB.GetDeterministicValue()))
            builder.Connect(display.GetOutputPort("positions"), pose.get_input_port(0))
            builder.ExportOutput(pose.get_output_port(0), f"{name}.X_WC")
            if systems[name].HasInputPort("X_WC"):  # a replay camera playing by pose
                builder.Connect(pose.get_output_port(0), systems[name].GetInputPort("X_WC"))
            if camera.label:
                _add_label_camera(builder, plant, scene_graph, name, camera)
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph.get_query_output_port(), meshcat, MeshcatVisualizerParams(
            publish_period=scenario.visualization.publish_period, role=Role.kIllustration))
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    diagram = builder.Build()
    diagram.set_name("soma_hardware_station")
    log.info("hardware station built: drivers %s", ", ".join(f"{n} ({type(d).__name__})" for n, d in drivers.items()))
    return diagram


def display_plant(station: Diagram) -> MultibodyPlant:
    """The display plant of a hardware station (the robot at its measured joints)."""
    for system in station.GetSystems():
        if isinstance(system, DisplayPositions):
            return system.plant
    raise ConfigError("not a hardware station: it has no display plant")


def station_drivers(station: Diagram) -> dict:
    """name -> driver system of a hardware station (each has connect() and close())."""
    out = {}
    for system in station.GetSystems():
        if system.get_name().endswith(".driver"):
            out[system.get_name()[: -len(".driver")]] = system
    return out


def connect_station(station: Diagram) -> None:
    """Connects every driver now (each raises DriverError naming its device)."""
    for driver in station_drivers(station).values():
        driver.connect()


def close_station(station: Diagram) -> None:
    """Stops and disconnects every driver (the arm gets servoStop + stopScript)."""
    for driver in station_drivers(station).values():
        driver.close()


__all__ = ["make_hardware_station", "add_display_plant", "DisplayPositions", "FramePose", "station_drivers",
           "connect_station", "close_station", "display_plant", "robot_body_labels"]
