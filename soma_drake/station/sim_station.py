"""The simulated station: MultibodyPlant + SceneGraph + cameras + sim drivers, one Diagram.

`make_station(scenario, meshcat=None)` builds the Diagram. Its exported ports use the
names the hardware station shares ("{model}.{signal}"), so everything above the
station runs unchanged on the robot. The arm's ports carry the scenario's `arm` name
(`ur5e` below; `ur10e.position` ... for the UR10e scenario):

inputs
  ur5e.position              (6,) joint position command, rad (UR servoJ target)
  gripper.position           (1,) opening between the pads, m
  gripper.tilt               (1,) fingertip tilt about y_G, rad (2-DOF gripper only)
outputs
  ur5e.position_measured     (6,) rad
  ur5e.velocity_estimated    (6,) rad/s
  ur5e.state_estimated       (12,) [q, v]
  ur5e.position_commanded    (6,) the command as the driver received it
  ur5e.torque_commanded      (6,) N m, the joint servo's output
  gripper.state_measured     (2,) [opening m, opening rate m/s]
  gripper.tilt_state_measured (2,) [tilt rad, tilt rate rad/s] (2-DOF only)
  gripper.force_measured     (1,) grip force, N (positive when squeezing)
  {camera}.rgb_image / .depth_image / .label_image   for each camera that renders it
  {camera}.X_WC              RigidTransform, pose of the camera frame C in W
                             (C: +z along the optical axis, +x right, +y down)
  body_poses, query_object, contact_results, plant_state (the last is sim only)

The arm starts at its `add_model` directive's `default_joint_positions`
(`Scenario.arm_initial_q()`); cameras and visualization are added by Drake's config
functions on the `memq://null` LCM, which adds no LCM publishers; `make_simulator`
builds a Simulator with the scenario's `simulator_config` (`ApplySimulatorConfig`).

Sim drivers (plain-Python dispatch on the driver config type, §STYLE): the UR arm runs
inverse dynamics + PD on a controller plant (the arm's own model + gripper as one rigid load),
the commanded velocity and acceleration taken from the position command by discrete
derivatives (the acceleration fed forward, so that the arm does not lag by a / kp); the
gripper joints are position-controlled by the plant's implicit PD actuators, the
setpoint slewing at the gripper's rated speed and the force limited to max_force.
"""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
from pydrake.geometry import Meshcat, SceneGraph
from pydrake.lcm import DrakeLcm
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, SpatialInertia
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, MatrixGain, PassThrough, StateInterpolatorWithDiscreteDerivative
from pydrake.systems.sensors import ApplyCameraConfig
from pydrake.visualization import ApplyVisualizationConfig

from soma_drake.core.grippers import GripperConfig
from soma_drake.core.layout import Layout
from soma_drake.core.poses import block_pose, placement_pose
from soma_drake.errors import ConfigError
from soma_drake.models.blocks import add_blocks
from soma_drake.models.grippers import TILT_SPEED, add_gripper, finger_joint_names, tilt_joint_names
from soma_drake.models.paths import MODELS_DIR, PACKAGE_NAME, add_package
from soma_drake.perception.camera_models import rendered_intrinsics
from soma_drake.station.camera_noise import ColorNoiseSystem, DepthNoiseSystem
from soma_drake.station.faults import FAULTS_CAPTURE_PORT, add_fault_injector, wrap_depth
from soma_drake.station.scenario import GripperSimDriver, Scenario, Ur5eSimDriver

log = logging.getLogger(__name__)

GRIPPER = "gripper"
BUILD_AREA = "build_area"


# ---------------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------------
def build_area_pose(scenario: Scenario) -> RigidTransform:
    """X_TA: the build-area marker's centre frame A in the table frame."""
    x, y, yaw = scenario.build_area
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])


def _add_target_model(plant: MultibodyPlant, scenario: Scenario) -> None:
    """A static mock-up of the assembled target (first solution); target_model is its
    footprint centre and yaw, as for `Layout`'s target."""
    from soma_drake.core.solver import solve

    shape = scenario.shape()
    result = solve(shape, first=True)
    if not result.solutions:
        raise ConfigError(f"scenario target_model: shape {shape.name!r} has no solution")
    x, y, yaw = scenario.target_model
    X_TS = Layout((), x, y, yaw, scenario.unit).X_TS(shape.extent)
    blocks = []
    for placement in result.solutions[0].placements:
        piece = shape.pieces[placement.piece]
        blocks.append((piece, X_TS @ placement_pose(piece, placement.label, placement.offset, scenario.unit)))
    add_blocks(plant, blocks, unit=scenario.unit, fixed=True, name_prefix="target")


def add_station_models(plant: MultibodyPlant, scenario: Scenario, block_up_axes: dict | None = None) -> dict:
    """Adds directives, gripper, build-area marker and blocks to `plant` (not finalized).

    `block_up_axes` {block model name: block-frame axis} sets the axis each block's
    collision cubes keep their full height along (`models.blocks.SIDE_CLEARANCE`; default
    z_B): the station that executes a plan gives each block the axis vertical in its
    planned place (`plan_up_axes`), so that no block sits SIDE_CLEARANCE low there.

    Returns a dict of the model instances: "arm" (the scenario's `arm`, when its
    directives add it), "gripper" (welded to the arm's tool0), "blocks" (list).
    """
    parser = Parser(plant)
    add_package(parser)
    ProcessModelDirectives(ModelDirectives(directives=scenario.directives), plant, parser)
    out: dict = {"blocks": []}
    if plant.HasModelInstanceNamed(scenario.arm):
        arm = plant.GetModelInstanceByName(scenario.arm)
        out["arm"] = arm
        out[GRIPPER] = add_gripper(plant, scenario.gripper_config(), model_name=GRIPPER,
                                   parent_frame=plant.GetFrameByName("tool0", arm))
    (area,) = parser.AddModels(url=f"package://{PACKAGE_NAME}/table/build_area.sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("centre", area), build_area_pose(scenario))
    layout = scenario.block_layout()
    out["blocks"] = add_blocks(
        plant, [(p, block_pose(p, l, x, y, yaw, scenario.unit)) for p, l, x, y, yaw in layout],
        unit=scenario.unit, up_axes=block_up_axes)
    if scenario.target_model:
        _add_target_model(plant, scenario)
    return out


# ---------------------------------------------------------------------------------
# Drivers
# ---------------------------------------------------------------------------------
class GripperSetpoint(LeafSystem):
    """Slews the gripper command (opening [, tilt]) at rated speed and maps it to the
    desired state [q_d, v_d] of the gripper's PD actuators (in actuator order)."""

    def __init__(self, config: GripperConfig, actuator_roles: list[str], period: float,
                 initial: np.ndarray):
        super().__init__()
        self._n_cmd = 2 if config.can_tilt else 1
        self._rates = np.array([config.max_speed, TILT_SPEED][: self._n_cmd])
        self._lo = np.array([config.min_opening, -config.tilt_limit][: self._n_cmd])
        self._hi = np.array([config.max_opening, config.tilt_limit][: self._n_cmd])
        self._period = period
        self._roles = actuator_roles  # "finger" or "tilt" per actuator
        self.DeclareVectorInputPort("position", 1)
        if config.can_tilt:
            self.DeclareVectorInputPort("tilt", 1)
        # state: [setpoint (n_cmd), setpoint rate (n_cmd)]
        self._state = self.DeclareDiscreteState(np.concatenate([initial[: self._n_cmd], np.zeros(self._n_cmd)]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("setpoint", self._state)
        self.DeclareVectorOutputPort("desired_state", 2 * len(actuator_roles), self._calc_desired,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _command(self, context) -> np.ndarray:
        cmd = [self.get_input_port(0).Eval(context)[0]]
        if self._n_cmd == 2:
            cmd.append(self.get_input_port(1).Eval(context)[0])
        return np.clip(np.array(cmd), self._lo, self._hi)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        s = x[: self._n_cmd]
        step = np.clip(self._command(context) - s, -self._rates * self._period, self._rates * self._period)
        discrete_state.set_value(self._state, np.concatenate([s + step, step / self._period]))

    def _calc_desired(self, context, output):
        x = context.get_discrete_state(self._state).get_value()
        s, sd = x[: self._n_cmd], x[self._n_cmd:]
        q, v = [], []
        for role in self._roles:
            if role == "finger":
                q.append(s[0] / 2)
                v.append(sd[0] / 2)
            else:
                q.append(s[1])
                v.append(sd[1])
        output.SetFromVector(np.array(q + v))


def _joint_state_gains(plant: MultibodyPlant, names: tuple[str, ...], instance, weights) -> np.ndarray:
    """The (2, nq + nv) matrix W with W @ x_instance = [sum w_i q_i, sum w_i v_i] over
    the named joints (x_instance = the model instance's state [q, v])."""
    nq = plant.num_positions(instance)
    nv = plant.num_velocities(instance)
    W = np.zeros((2, nq + nv))
    q_start = min(plant.get_joint(j).position_start() for j in plant.GetJointIndices(instance)
                  if plant.get_joint(j).num_positions() > 0)
    v_start = min(plant.get_joint(j).velocity_start() for j in plant.GetJointIndices(instance)
                  if plant.get_joint(j).num_velocities() > 0)
    for name, w in zip(names, weights):
        joint = plant.GetJointByName(name, instance)
        W[0, joint.position_start() - q_start] = w
        W[1, nq + joint.velocity_start() - v_start] = w
    return W


def _apply_ur5e_sim(config: Ur5eSimDriver, name: str, builder: DiagramBuilder,
                    plant: MultibodyPlant, instances: dict, scenario: Scenario) -> None:
    arm = plant.GetModelInstanceByName(name)
    n = plant.num_positions(arm)
    if n != 6:
        raise ConfigError(f"model_drivers.{name}: Ur5eSimDriver needs a 6-joint arm, {name!r} has {n}")
    controller_plant = make_arm_controller_plant(plant, name, instances.get(GRIPPER),
                                                 model_url=arm_model_url(scenario, name))
    controller = builder.AddNamedSystem(f"{name}.controller", InverseDynamicsController(
        controller_plant, kp=np.asarray(config.kp), ki=np.asarray(config.ki), kd=np.asarray(config.kd),
        has_reference_acceleration=True))
    builder.Connect(plant.get_state_output_port(arm), controller.get_input_port_estimated_state())
    builder.Connect(controller.get_output_port_control(), plant.get_actuation_input_port(arm))
    command = builder.AddNamedSystem(f"{name}.position_command", PassThrough(n))
    interpolator = builder.AddNamedSystem(f"{name}.interpolator", StateInterpolatorWithDiscreteDerivative(
        n, config.control_period, suppress_initial_transient=True))
    builder.Connect(command.get_output_port(), interpolator.get_input_port())
    builder.Connect(interpolator.get_output_port(), controller.get_input_port_desired_state())
    # Acceleration feedforward, the discrete derivative of the commanded velocity: without it
    # the PD lags by a / kp while the arm brakes (5 m/s^2 / 900 s^-2 ~ 5 mm of overshoot at the
    # end of a descent), pressing a held block into its support and springing back as the
    # fingers open (measured: 1-2 mm below plan at the release, report placement_errors).
    velocity = builder.AddNamedSystem(f"{name}.velocity_command", Demultiplexer([n, n]))
    builder.Connect(interpolator.get_output_port(), velocity.get_input_port())
    accelerator = builder.AddNamedSystem(f"{name}.accelerator", StateInterpolatorWithDiscreteDerivative(
        n, config.control_period, suppress_initial_transient=True))
    builder.Connect(velocity.get_output_port(1), accelerator.get_input_port())
    acceleration = builder.AddNamedSystem(f"{name}.acceleration_command", Demultiplexer([n, n]))
    builder.Connect(accelerator.get_output_port(), acceleration.get_input_port())
    builder.Connect(acceleration.get_output_port(1), controller.get_input_port_desired_acceleration())
    builder.ExportInput(command.get_input_port(), f"{name}.position")
    builder.ExportOutput(command.get_output_port(), f"{name}.position_commanded")
    builder.ExportOutput(controller.get_output_port_control(), f"{name}.torque_commanded")
    demux = builder.AddNamedSystem(f"{name}.state_demux", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(arm), demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), f"{name}.position_measured")
    builder.ExportOutput(demux.get_output_port(1), f"{name}.velocity_estimated")
    builder.ExportOutput(plant.get_state_output_port(arm), f"{name}.state_estimated")


def _apply_gripper_sim(config: GripperSimDriver, name: str, builder: DiagramBuilder,
                       plant: MultibodyPlant, instances: dict, scenario: Scenario) -> None:
    gripper = plant.GetModelInstanceByName(name)
    gcfg = scenario.gripper_config()
    fingers, tilts = finger_joint_names(gcfg), tilt_joint_names(gcfg)
    roles = []
    for index in plant.GetJointActuatorIndices(gripper):
        joint_name = plant.get_joint_actuator(index).joint().name()
        roles.append("tilt" if joint_name in tilts else "finger")
    initial = np.array([gcfg.max_opening, 0.0])
    setpoint = builder.AddNamedSystem(f"{name}.setpoint", GripperSetpoint(
        gcfg, roles, config.control_period, initial))
    builder.Connect(setpoint.GetOutputPort("desired_state"), plant.get_desired_state_input_port(gripper))
    builder.ExportInput(setpoint.GetInputPort("position"), f"{name}.position")
    if gcfg.can_tilt:
        builder.ExportInput(setpoint.GetInputPort("tilt"), f"{name}.tilt")
    W = _joint_state_gains(plant, fingers, gripper, [1.0, 1.0])
    width = builder.AddNamedSystem(f"{name}.opening", MatrixGain(W))
    builder.Connect(plant.get_state_output_port(gripper), width.get_input_port())
    builder.ExportOutput(width.get_output_port(), f"{name}.state_measured")
    if gcfg.can_tilt:
        T = _joint_state_gains(plant, tilts, gripper, [0.5, 0.5])
        tilt = builder.AddNamedSystem(f"{name}.tilt_mean", MatrixGain(T))
        builder.Connect(plant.get_state_output_port(gripper), tilt.get_input_port())
        builder.ExportOutput(tilt.get_output_port(), f"{name}.tilt_state_measured")
    # Grip force: the mean closing force of the finger actuators (net actuation is in
    # the instance's actuator order, PD forces included).
    F = np.array([[-0.5 if role == "finger" else 0.0 for role in roles]])
    force = builder.AddNamedSystem(f"{name}.force", MatrixGain(F))
    builder.Connect(plant.get_net_actuation_output_port(gripper), force.get_input_port())
    builder.ExportOutput(force.get_output_port(), f"{name}.force_measured")


#: Driver config type -> function wiring its simulated implementation.
_SIM_DRIVERS = {
    Ur5eSimDriver: _apply_ur5e_sim,
    GripperSimDriver: _apply_gripper_sim,
}


def arm_model_url(scenario: Scenario, arm_name: str) -> str:
    """The model file (URL) of the `add_model` directive named `arm_name`."""
    for d in scenario.directives:
        if d.add_model is not None and d.add_model.name == arm_name:
            return d.add_model.file
    raise ConfigError(f"scenario directives: no add_model named {arm_name!r}")


def make_arm_controller_plant(plant: MultibodyPlant, arm_name: str,
                              gripper: ModelInstanceIndex | None = None, *,
                              model_url: str) -> MultibodyPlant:
    """A continuous plant of the arm alone (its model file `model_url`, as the station
    loaded it) with the gripper as one rigid load on tool0, for inverse dynamics (the
    finger motions are negligible at arm scale)."""
    controller_plant = MultibodyPlant(time_step=0.0)
    parser = Parser(controller_plant)
    add_package(parser)
    (arm,) = parser.AddModels(url=model_url)
    controller_plant.WeldFrames(controller_plant.world_frame(), controller_plant.GetFrameByName("base", arm),
                                _arm_base_pose(plant, arm_name))
    if gripper is not None:
        context = plant.CreateDefaultContext()
        tool0 = plant.GetFrameByName("tool0", plant.GetModelInstanceByName(arm_name))
        M = plant.CalcSpatialInertia(context, tool0, plant.GetBodyIndices(gripper))
        load = controller_plant.AddRigidBody("gripper_load", arm, SpatialInertia(M.get_mass(), M.get_com(),
                                                                                   M.get_unit_inertia()))
        controller_plant.WeldFrames(controller_plant.GetFrameByName("tool0", arm), load.body_frame())
    controller_plant.Finalize()
    return controller_plant


def _arm_base_pose(plant: MultibodyPlant, arm_name: str) -> RigidTransform:
    context = plant.CreateDefaultContext()
    return plant.GetFrameByName("base", plant.GetModelInstanceByName(arm_name)).CalcPoseInWorld(context)


# ---------------------------------------------------------------------------------
# Cameras and visualization
# ---------------------------------------------------------------------------------
#: The LCM URL that makes Drake's config functions add no LCM systems at all: the
#: station serves images on ports, and an offline simulation publishes nothing.
NULL_LCM_URL = "memq://null"


def _apply_cameras(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph: SceneGraph,
                   scenario: Scenario, lcm: DrakeLcm, faults=None) -> None:
    for name, camera in scenario.cameras.items():
        try:
            ApplyCameraConfig(config=camera, builder=builder, plant=plant, scene_graph=scene_graph, lcm=lcm)
        except RuntimeError as e:
            raise ConfigError(f"scenario cameras.{name}: {' '.join(str(e).split())}") from None
        sensor = builder.GetSubsystemByName(f"rgbd_sensor_{name}")
        noise = scenario.camera_noise.get(name)
        if camera.rgb:
            rgb = sensor.color_image_output_port()
            if noise is not None and noise.color is not None:
                system = builder.AddNamedSystem(f"color_noise_{name}", ColorNoiseSystem(
                    camera.width, camera.height, noise.color, fps=camera.fps, scenario_seed=scenario.random_seed))
                builder.Connect(rgb, system.get_input_port())
                rgb = system.get_output_port()
            builder.ExportOutput(rgb, f"{name}.rgb_image")
        if camera.depth:
            depth = sensor.depth_image_32F_output_port()
            if noise is not None and noise.depth is not None:
                system = builder.AddNamedSystem(f"depth_noise_{name}", DepthNoiseSystem(
                    rendered_intrinsics(camera), noise.depth, fps=camera.fps, scenario_seed=scenario.random_seed))
                builder.Connect(depth, system.get_input_port())
                depth = system.get_output_port()
            depth, frame_time = wrap_depth(builder, faults, name, depth, sensor.image_time_output_port())
            builder.ExportOutput(depth, f"{name}.depth_image")
            builder.ExportOutput(frame_time, f"{name}.depth_time")  # when the frame was taken
        if camera.label:
            builder.ExportOutput(sensor.label_image_output_port(), f"{name}.label_image")
        builder.ExportOutput(sensor.body_pose_in_world_output_port(), f"{name}.X_WC")


# ---------------------------------------------------------------------------------
# The station
# ---------------------------------------------------------------------------------
def plan_up_axes(planned: dict) -> dict[str, int]:
    """{block model name: the block-frame axis vertical in its planned pose} of
    {model name: planned X_WB} (e.g. `report.planned_poses_from_moves(plan.moves)`)."""
    from soma_drake.models.blocks import vertical_axis

    return {name: vertical_axis(X) for name, X in planned.items()}


def scenario_up_axes(scenario: Scenario, strategy: str = "first", *, as_seen: bool = False) -> dict[str, int] | None:
    """`plan_up_axes` of the plan of the scenario's true layout: the closed loop's simulated
    blocks get their manufacturing clearance on the faces that stand vertical in the build,
    as the open loop's do (the planner, which plans from what it perceives, sees none of
    this: it is the simulated blocks' geometry). None when the layout has no plan, or for
    a hardware scenario (real blocks).

    `as_seen`: plan from the layout as the cameras name it, each block by the canonical
    label of its orientation class (`Piece.canonical_label`, what the detectors report).
    A symmetric piece (the Soma P turns onto itself about its diagonal) then has another
    body frame in the plan than in the plant, and the axis vertical in the build is mapped
    back into the plant's frame; without this the P's clearance sat on its top and bottom
    in a fifth of the depth trials (0.8-1.0 mm low, and once a Z on it tilted 3 deg)."""
    from soma_drake.core.layout import Layout
    from soma_drake.core.planner import plan_assembly
    from soma_drake.errors import PlanningError
    from soma_drake.report import planned_poses_from_moves
    from soma_drake.station.hardware import is_hardware_scenario

    if is_hardware_scenario(scenario):
        return None
    layout, pieces = scenario.layout(), scenario.piece_set()
    R_BF = {}  # piece -> the plan's body frame F in the plant's B
    if as_seen:
        seen = []
        for b in layout.blocks:
            c = dc.replace(b, label=pieces[b.piece].canonical_label(b.label))
            R_BF[b.piece] = (b.X_TB(pieces[b.piece], layout.unit)[:3, :3].T
                             @ c.X_TB(pieces[b.piece], layout.unit)[:3, :3])
            seen.append(c)
        layout = Layout(tuple(seen), layout.target_x, layout.target_y, layout.target_yaw, layout.unit)
    try:
        plan = plan_assembly(scenario.shape(), layout, scenario.gripper_config(), strategy=strategy)
    except PlanningError:
        return None
    axes = plan_up_axes(planned_poses_from_moves(plan.moves))
    for name, a in axes.items():
        R = R_BF.get(name.removeprefix("block_"))
        if R is not None:
            axes[name] = int(np.argmax(np.abs(R[:, a])))
    return axes


def make_station(scenario: Scenario, meshcat: Meshcat | None = None, *,
                 block_up_axes: dict | None = None) -> Diagram:
    """Builds the simulated station Diagram for `scenario` (see the module docstring), or
    the hardware station when its drivers are hardware ones (soma_drake.station.hardware).
    `block_up_axes`: see add_station_models."""
    from soma_drake.station.hardware import is_hardware_scenario, make_hardware_station

    if is_hardware_scenario(scenario):
        return make_hardware_station(scenario, meshcat)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    instances = add_station_models(plant, scenario, block_up_axes)
    plant.Finalize()  # the arm's initial joint angles come with its add_model directive
    if GRIPPER in instances:
        _set_default_gripper(plant, instances[GRIPPER], scenario.gripper_config())

    for name, driver in scenario.model_drivers.items():
        if not plant.HasModelInstanceNamed(name):
            raise ConfigError(f"scenario model_drivers.{name}: no model named {name!r} in the station")
        apply = _SIM_DRIVERS.get(type(driver))
        if apply is None:
            raise ConfigError(f"scenario model_drivers.{name}: {type(driver).__name__} has no simulation")
        apply(driver, name, builder, plant, instances, scenario)

    faults = add_fault_injector(builder, plant, scenario, instances)  # None without scenario.faults
    lcm = DrakeLcm(NULL_LCM_URL)
    _apply_cameras(builder, plant, scene_graph, scenario, lcm, faults)
    if meshcat is not None:
        ApplyVisualizationConfig(scenario.visualization, builder, plant=plant, scene_graph=scene_graph,
                                 meshcat=meshcat, lcm=lcm)

    if faults is not None and faults.HasInputPort("capture"):  # camera faults aim at the loop's captures
        builder.ExportInput(faults.GetInputPort("capture"), FAULTS_CAPTURE_PORT)
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    diagram = builder.Build()
    diagram.set_name("soma_station")
    log.info("station built: %d blocks, gripper %s, cameras %s", len(instances["blocks"]),
             scenario.gripper, ", ".join(scenario.cameras) or "none")
    return diagram


def _set_default_gripper(plant: MultibodyPlant, gripper, config: GripperConfig) -> None:
    for name in finger_joint_names(config):
        plant.GetJointByName(name, gripper).set_default_translation(config.max_opening / 2)


def station_plant(station: Diagram) -> MultibodyPlant:
    """The MultibodyPlant inside a station Diagram."""
    return station.GetSubsystemByName("plant")


def make_simulator(diagram: Diagram, scenario: Scenario, context: Context | None = None) -> Simulator:
    """A Simulator of `diagram` (the station, or a diagram around it) configured by the
    scenario's `simulator_config` (integrator, step sizes, target real-time rate,
    publishing) through Drake's `ApplySimulatorConfig`: every entry point that simulates
    a scenario makes its Simulator here."""
    simulator = Simulator(diagram) if context is None else Simulator(diagram, context)
    try:
        ApplySimulatorConfig(scenario.simulator_config, simulator)
    except RuntimeError as e:
        raise ConfigError(f"scenario simulator_config: {' '.join(str(e).split())}") from None
    return simulator


__all__ = ["make_station", "make_simulator", "make_arm_controller_plant", "arm_model_url", "station_plant", "build_area_pose",
           "add_station_models", "plan_up_axes", "scenario_up_axes", "GripperSetpoint", "MODELS_DIR"]
