"""The scenario: one YAML-typed dataclass that says what a station is made of.

As in Drake's `examples/hardware_sim` and the manipulation course's `station.py`:
Drake's own config structs (`ModelDirective`, `MultibodyPlantConfig`,
`SimulatorConfig`, `CameraConfig`, `VisualizationConfig`) sit inside one
`Scenario`, and per-model drivers are chosen by YAML tag (`!Ur5eSimDriver {}`,
`!GripperSimDriver {}`; the hardware drivers join the `DriverConfig` union later).
Named scenarios live in `diagrams/*.yaml` files, one top-level key per scenario;
`--scenario_text` overrides any field.

Frames: the world W coincides with the table frame T (table top at z = 0); block
layouts are (piece, label, x, y, yaw) in T as `soma_drake.core.poses.block_pose`
defines them.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the real field types.

import dataclasses as dc
import math
import typing
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.parsing import ModelDirective
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.sensors import CameraConfig
from pydrake.visualization import VisualizationConfig

from soma_drake.core.grippers import GripperConfig, gripper_config
from soma_drake.core.layout import (DEFAULT_REACH, DEFAULT_TARGET, BlockPose, Layout, random_layout,
                                    validate_scene)
from soma_drake.core.pieces import DEFAULT_UNIT, SOMA, Piece, PieceSet
from soma_drake.core.shapes import Shape
from soma_drake.errors import ConfigError, LayoutError, SomaError
from soma_drake.perception.sensor_noise import ColorNoiseConfig, DepthNoiseConfig
from soma_drake.station.faults import FaultConfig, check_faults
from soma_drake.station.hardware.configs import (DynamixelGripperDriver, GPhoto2Camera, RealSenseCamera,
                                                 ReplayCamera, Robotiq2f85Driver, UrRtdeDriver)
from soma_drake.models.paths import data_dir
from soma_drake.motion.limits import ArmLimits

#: Directory of the named scenario files (repo root / diagrams).
DIAGRAMS_DIR = data_dir("diagrams")
#: The default scenario file and name.
DEFAULT_FILE = DIAGRAMS_DIR / "sim.yaml"
DEFAULT_NAME = "default"


@dc.dataclass
class Ur5eSimDriver:
    """Simulated UR joint servo: inverse dynamics + PD on a controller plant.

    Drives any 6-joint UR arm (the UR5e and the UR10e of diagrams/sim.yaml; the name is
    the first arm's): the controller plant is the arm's own model file. Stands in for the
    UR controller's `servoJ` at 500 Hz (paper §3.3): the command is a joint position; its
    velocity is taken by a discrete derivative. Keyed in `model_drivers` by the
    scenario's `arm`.
    """

    kp: list[float] = dc.field(default_factory=lambda: [900.0] * 6)  # 1/s^2
    kd: list[float] = dc.field(default_factory=lambda: [60.0] * 6)  # 1/s
    ki: list[float] = dc.field(default_factory=lambda: [0.0] * 6)
    control_period: float = 0.002  # s, the UR's 500 Hz external control rate


@dc.dataclass
class GripperSimDriver:
    """Simulated gripper: position control of the finger (and tilt) joints.

    The command is the opening between the pads (m) and, for the 2-DOF gripper, the
    fingertip tilt (rad); the grip force saturates at the gripper's `max_force`.
    """

    control_period: float = 0.002


#: Driver configs selectable by YAML tag: the sim ones, then the hardware ones
#: (soma_drake.station.hardware.configs; make_station builds the hardware station for them).
DriverConfig = typing.Union[Ur5eSimDriver, GripperSimDriver, UrRtdeDriver, Robotiq2f85Driver,
                            DynamixelGripperDriver, RealSenseCamera, GPhoto2Camera, ReplayCamera]


@dc.dataclass
class BlockSpec:
    """A loose block on the table: piece name, orientation label 1..24, bounding-box
    centre (x, y) in the table frame (m), yaw about z (rad)."""

    piece: str = "V"
    label: int = 1
    x: float = 0.45
    y: float = 0.0
    yaw: float = 0.0


@dc.dataclass
class RandomLayout:
    """Blocks at random stable poses (soma_drake.core.layout.random_layout), one per piece.

    The seed is the scenario's `random_seed`, the target keep-out is the build area;
    `pieces` empty means the whole set; `region` [x_min, x_max, y_min, y_max] (table
    frame, m) bounds the blocks together with the arm's reach annulus.
    """

    pieces: list[str] = dc.field(default_factory=list)
    region: list[float] = dc.field(default_factory=lambda: [
        DEFAULT_REACH.x_min, DEFAULT_REACH.x_max, DEFAULT_REACH.y_min, DEFAULT_REACH.y_max])
    upright: bool = True  # allow resting orientations taller than two cells
    gap: typing.Optional[float] = None  # m between blocks; None: just over one unit


def _default_directives() -> list[ModelDirective]:
    return []


@dc.dataclass
class CameraNoise:
    """Sensor noise on one simulated camera's images (soma_drake.station.camera_noise):
    `depth` on its depth image, `color` on its colour image; null = that image ideal."""

    depth: typing.Optional[DepthNoiseConfig] = None
    color: typing.Optional[ColorNoiseConfig] = None


@dc.dataclass
class Scenario:
    """Everything a station (simulated or real) is built from."""

    random_seed: int = 0
    simulation_duration: float = math.inf
    directives: list[ModelDirective] = dc.field(default_factory=_default_directives)
    plant_config: MultibodyPlantConfig = dc.field(default_factory=lambda: MultibodyPlantConfig(
        time_step=0.001, discrete_contact_approximation="lagged",
        contact_model="hydroelastic_with_fallback"))
    simulator_config: SimulatorConfig = dc.field(default_factory=lambda: SimulatorConfig(
        max_step_size=0.01, target_realtime_rate=0.0, publish_every_time_step=False))
    #: Model instance name of the arm: the name of its `add_model` directive, the key of
    #: its driver in `model_drivers`, and the prefix of its station ports
    #: ("{arm}.position", "{arm}.state_estimated", ...).
    arm: str = "ur5e"
    #: Name of the GripperConfig (soma_drake.core.grippers); welded to `{arm}::tool0`.
    gripper: str = "2dof"
    #: The piece set: "soma" or a JSON pieces file.
    pieces: str = "soma"
    #: Edge of a unit cube of the blocks, m.
    unit: float = DEFAULT_UNIT
    blocks: list[BlockSpec] = dc.field(default_factory=list)
    random_blocks: typing.Optional[RandomLayout] = None
    #: Library name or file of the target shape.
    target_shape: str = "cube"
    #: Centre (x, y, m) and yaw (rad) of the build area in the table frame: the
    #: target shape's footprint centre, as `soma_drake.core.layout.Layout` defines it.
    build_area: list[float] = dc.field(default_factory=lambda: list(DEFAULT_TARGET))
    #: Also place a static mock-up of the assembled target beside the build area
    #: (for target perception), at this (x, y, yaw); empty = none.
    target_model: list[float] = dc.field(default_factory=list)
    model_drivers: dict[str, DriverConfig] = dc.field(default_factory=dict)
    #: Joint and grasp-frame speed limits the trajectories are timed under (UR5e datasheet).
    arm_limits: ArmLimits = dc.field(default_factory=ArmLimits)
    cameras: dict[str, CameraConfig] = dc.field(default_factory=dict)
    #: Sensor noise per camera name, e.g. `{cam_wrist: {depth: {}, color: {}}}` (the
    #: D405-like defaults of soma_drake.perception.sensor_noise); a camera not named here
    #: renders ideal images. Hardware cameras ignore it.
    camera_noise: dict[str, CameraNoise] = dc.field(default_factory=dict)
    visualization: VisualizationConfig = dc.field(default_factory=VisualizationConfig)
    #: Faults injected into the simulated station (soma_drake.station.faults), by YAML tag:
    #: `[!Nudge {after_release: 2, dx: 0.01}, !Slip {grasp: 1}, !NoiseBurst {camera: cam_wrist}]`.
    faults: list[FaultConfig] = dc.field(default_factory=list)

    # ---- derived values, resolved once, validated ----------------------------------
    # The piece set, target shape and layout are resolved on first use and kept on the
    # instance (a random layout is drawn once). The cache is keyed on the fields they
    # come from, so a changed field re-resolves; dataclasses.replace makes a new object
    # with no cache.
    def _resolved(self) -> dict:
        key = (self.pieces, self.target_shape, self.unit, self.random_seed, tuple(self.build_area),
               tuple(dc.astuple(b) for b in self.blocks),
               None if self.random_blocks is None else repr(self.random_blocks))
        cache = self.__dict__.get("_cache")
        if cache is None or cache["key"] != key:
            cache = {"key": key}
            self.__dict__["_cache"] = cache
        return cache
    def arm_initial_q(self, arm: typing.Optional[str] = None) -> list[float]:
        """The arm's initial joint angles, rad, in its joint order: the
        `default_joint_positions` of the arm's `add_model` directive (Drake applies
        them to the plant itself; a joint the directive omits starts at 0, as in Drake).
        `arm` defaults to the scenario's `arm`."""
        return [float(j.default_positions()[0]) for j in self._arm_joints(arm or self.arm)]

    def _arm_joint_names(self, arm: str) -> list[str]:
        return [j.name() for j in self._arm_joints(arm)]

    def _arm_joints(self, arm: str) -> list:
        """The one-dof joints of the arm's add_model directive, parsed alone, in q order."""
        from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
        from pydrake.multibody.plant import MultibodyPlant

        from soma_drake.models.paths import add_package

        directive = next((d for d in self.directives if d.add_model is not None and d.add_model.name == arm), None)
        if directive is None:
            raise ConfigError(f"scenario directives: no add_model named {arm!r}")
        plant = MultibodyPlant(time_step=0.0)
        parser = Parser(plant)
        add_package(parser)
        try:
            ProcessModelDirectives(ModelDirectives(directives=[directive]), plant, parser)
            plant.Finalize()
        except RuntimeError as e:
            raise ConfigError(f"scenario directives, add_model {arm!r}: {' '.join(str(e).split())}") from None
        joints = [plant.get_joint(j) for j in plant.GetJointIndices(plant.GetModelInstanceByName(arm))]
        return sorted((j for j in joints if j.num_positions() == 1), key=lambda j: j.position_start())

    def with_arm_initial_q(self, q, arm: typing.Optional[str] = None) -> "Scenario":
        """A copy of the scenario whose arm (default: the scenario's `arm`) starts at joint
        angles `q` (rad, joint order): the arm's `add_model` directive gets them as its
        `default_joint_positions`."""
        import copy

        arm = arm or self.arm
        names = self._arm_joint_names(arm)
        q = [float(v) for v in q]
        if len(q) != len(names) or not _all_finite(q):
            raise ConfigError(f"initial joint angles for {arm!r}: need {len(names)} finite values, got {q}")
        directives = copy.deepcopy(self.directives)
        for d in directives:
            if d.add_model is not None and d.add_model.name == arm:
                d.add_model.default_joint_positions = {n: [v] for n, v in zip(names, q)}
        return dc.replace(self, directives=directives)

    def gripper_config(self) -> GripperConfig:
        return gripper_config(self.gripper)

    def piece_set(self) -> PieceSet:
        cache = self._resolved()
        if "pieces" not in cache:
            cache["pieces"] = SOMA if self.pieces == "soma" else PieceSet.load(self.pieces)
        return cache["pieces"]

    def shape(self) -> Shape:
        cache = self._resolved()
        if "shape" not in cache:
            cache["shape"] = Shape.load(self.target_shape, pieces=self.piece_set())
        return cache["shape"]

    def block_layout(self) -> list[tuple[Piece, int, float, float, float]]:
        """(piece, label, x, y, yaw) of every loose block: the listed `blocks`, or the
        random layout drawn with `random_seed`."""
        pieces = self.piece_set()
        return [(pieces[b.piece], b.label, b.x, b.y, b.yaw) for b in self.layout().blocks]

    def layout(self) -> Layout:
        """The scene's ground truth as the planner's `Layout` (blocks and build area),
        resolved once (a random layout is drawn on the first call only)."""
        cache = self._resolved()
        if "layout" not in cache:
            cache["layout"] = self._make_layout()
        return cache["layout"]

    def _make_layout(self) -> Layout:
        pieces = self.piece_set()
        if len(self.build_area) != 3 or not _all_finite(self.build_area):
            raise ConfigError(f"scenario build_area must be 3 finite numbers [x, y, yaw], got {self.build_area}")
        tx, ty, tyaw = (float(v) for v in self.build_area)
        if self.blocks and self.random_blocks is not None:
            raise ConfigError("scenario: give either blocks or random_blocks, not both")
        if self.random_blocks is None:
            out = []
            for i, b in enumerate(self.blocks):
                if b.piece not in pieces:
                    raise ConfigError(f"scenario blocks[{i}]: unknown piece {b.piece!r}; "
                                      f"known: {', '.join(pieces.names)}")
                if not 1 <= b.label <= 24:
                    raise ConfigError(f"scenario blocks[{i}]: label must be 1..24, got {b.label}")
                for f in ("x", "y", "yaw"):
                    if not math.isfinite(getattr(b, f)):
                        raise ConfigError(f"scenario blocks[{i}] ({b.piece}): {f} must be finite, got {getattr(b, f)}")
                out.append(BlockPose(b.piece, int(b.label), float(b.x), float(b.y), float(b.yaw)))
            layout = Layout(tuple(out), tx, ty, tyaw, self.unit)
            try:
                validate_scene(layout, pieces)
            except LayoutError as e:
                raise ConfigError(f"scenario blocks: {e}") from None
            return layout
        r = self.random_blocks
        names = r.pieces or list(pieces.names)
        for n in names:
            if n not in pieces:
                raise ConfigError(f"scenario random_blocks: unknown piece {n!r}; known: {', '.join(pieces.names)}")
        if len(set(names)) != len(names):
            raise ConfigError(f"scenario random_blocks.pieces: a piece is listed twice in {names}")
        if len(r.region) != 4 or not _all_finite(r.region):
            raise ConfigError("scenario random_blocks.region must be 4 finite numbers [x_min, x_max, y_min, y_max]")
        if r.gap is not None and not (math.isfinite(r.gap) and r.gap >= 0):
            raise ConfigError(f"scenario random_blocks.gap must be a finite number >= 0 (m) or null, got {r.gap}")
        if self.random_seed < 0:
            raise ConfigError(f"scenario random_seed must be >= 0, got {self.random_seed}")
        try:
            area = dc.replace(DEFAULT_REACH, x_min=r.region[0], x_max=r.region[1],
                              y_min=r.region[2], y_max=r.region[3])
            return random_layout([pieces[n] for n in names], self.random_seed, area=area,
                                 target=(tx, ty, tyaw), target_extent=self.shape().extent[:2],
                                 gap=r.gap, upright=r.upright, unit=self.unit)
        except LayoutError as e:
            raise ConfigError(f"scenario random_blocks: {e}") from None

    def validate(self) -> "Scenario":
        """Checks every field a station is built from, before anything is built;
        raises ConfigError naming the bad field (make_station then meets no bad value)."""
        try:
            self.gripper_config()
            self.piece_set()
            self.shape()
        except ConfigError:
            raise
        except SomaError as e:
            raise ConfigError(f"scenario: {e}") from None
        if self.random_seed < 0:
            raise ConfigError(f"scenario random_seed must be >= 0, got {self.random_seed}")
        if not self.simulation_duration > 0:
            raise ConfigError(f"scenario simulation_duration must be positive (or .inf), got {self.simulation_duration}")
        if not (math.isfinite(self.unit) and self.unit > 0):
            raise ConfigError(f"scenario unit must be a positive finite length (m), got {self.unit}")
        if len(self.build_area) != 3 or not _all_finite(self.build_area):
            raise ConfigError("scenario build_area must be [x, y, yaw]: 3 finite numbers")
        if self.target_model and (len(self.target_model) != 3 or not _all_finite(self.target_model)):
            raise ConfigError("scenario target_model must be [x, y, yaw] (3 finite numbers) or empty")
        if self.target_model:
            _check_target_model(self)
        _check_plant_config(self.plant_config)
        _check_camera_noise(self)
        _check_arm_limits(self.arm_limits)
        _check_simulator_config(self.simulator_config)
        _check_directives(self.directives)
        _check_positive("scenario visualization.publish_period", self.visualization.publish_period)
        _check_arm(self)
        for name, driver in self.model_drivers.items():
            where = f"scenario model_drivers.{name}"
            _check_positive(f"{where}.control_period", driver.control_period)
            if isinstance(driver, Ur5eSimDriver):
                for f in ("kp", "kd", "ki"):
                    gains = getattr(driver, f)
                    if len(gains) != 6:
                        raise ConfigError(f"{where}.{f} must have 6 values")
                    if not all(math.isfinite(g) and g >= 0 for g in gains):
                        raise ConfigError(f"{where}.{f} must be finite numbers >= 0, got {gains}")
        for name, camera in self.cameras.items():
            if camera.name != name:
                raise ConfigError(f"scenario cameras.{name}: its name field is {camera.name!r}; "
                                  "they must match")
            _check_camera(f"scenario cameras.{name}", camera)
            for field in ("X_BC", "X_BD"):
                X = getattr(camera, field)
                if X.base_frame or not X.GetDeterministicValue().IsExactlyIdentity():
                    raise ConfigError(f"scenario cameras.{name}.{field}: must be identity (the station "
                                      f"reports the camera pose as {name}.X_WC = X_WB); pose the camera with X_PB")
        self.layout()
        if self.faults:
            from soma_drake.station.hardware import is_hardware_scenario

            if is_hardware_scenario(self):
                raise ConfigError("scenario faults: faults are injected into the simulated station only; "
                                  "this scenario drives hardware")
            check_faults(self.faults, cameras=self.cameras, pieces=[p.name for p, *_ in self.block_layout()])
        return self


def _check_arm(scenario: Scenario) -> None:
    """The arm is a model instance name (it prefixes port names), its driver is keyed by
    it, and a driven arm has an add_model directive whose default_joint_positions name its
    joints."""
    import re

    arm = scenario.arm
    if not isinstance(arm, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", arm):
        raise ConfigError(f"scenario arm must be a model instance name (letters, digits, '_'), got {arm!r}")
    models = [d.add_model.name for d in scenario.directives if d.add_model is not None]
    drivers = [name for name, d in scenario.model_drivers.items() if isinstance(d, Ur5eSimDriver)]
    for name in drivers:
        if name != arm:
            raise ConfigError(f"scenario model_drivers.{name}: an arm driver for {name!r}, but the scenario's "
                              f"arm is {arm!r} (set `arm: {name}` or key the driver by {arm!r})")
    if drivers and arm not in models:
        raise ConfigError(f"scenario arm {arm!r}: no add_model directive of that name "
                          f"(models: {', '.join(models) or 'none'})")
    if arm in models:
        scenario.arm_initial_q()  # the arm's default_joint_positions name its joints


#: Clearance (m) kept between the example assembly (`target_model`) and the loose blocks'
#: region, the listed blocks and the build area: a close-up of a block (0.25 m up, the wrist
#: camera's 58 deg across) sees 0.14 m to its side, so no block view sees the example.
EXAMPLE_CLEARANCE = 0.16
#: The least gap (m) `validate` allows between the example and the blocks' region, a listed
#: block or the build area: two units, the room a gripper's fingers need beside a block.
EXAMPLE_MIN_GAP = 0.05


def _footprint_box(x: float, y: float, yaw: float, extent, unit: float) -> tuple[float, float, float, float]:
    """[x_min, x_max, y_min, y_max] (m) of a footprint of `extent` cells centred at (x, y), turned by yaw."""
    hx, hy = extent[0] * unit / 2, extent[1] * unit / 2
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ax, ay = c * hx + s * hy, s * hx + c * hy
    return x - ax, x + ax, y - ay, y + ay


def _boxes_apart(a, b, gap: float) -> bool:
    return a[1] + gap <= b[0] or b[1] + gap <= a[0] or a[3] + gap <= b[2] or b[3] + gap <= a[2]


def _check_target_model(scenario: "Scenario") -> None:
    """The example assembly's footprint keeps EXAMPLE_MIN_GAP from the loose blocks'
    random region, the listed blocks and the build area (ConfigError naming which)."""
    x, y, yaw = (float(v) for v in scenario.target_model)
    shape = scenario.shape()
    box = _footprint_box(x, y, yaw, shape.extent, scenario.unit)
    where = f"scenario target_model [{x:.3f}, {y:.3f}, {yaw:.3f}] (the example {shape.name!r}, " \
            f"x {box[0]:.3f}..{box[1]:.3f}, y {box[2]:.3f}..{box[3]:.3f} m)"
    gap = EXAMPLE_MIN_GAP
    if scenario.random_blocks is not None and len(scenario.random_blocks.region) == 4:
        r = [float(v) for v in scenario.random_blocks.region]
        if not _boxes_apart(box, r, gap):
            raise ConfigError(f"{where} is within {gap:.2f} m of the loose blocks' region "
                              f"random_blocks.region {r}")
    for i, b in enumerate(scenario.blocks):
        half = 1.5 * scenario.unit  # a block's footprint is at most 3 cells across
        if not _boxes_apart(box, (b.x - half, b.x + half, b.y - half, b.y + half), gap):
            raise ConfigError(f"{where} is within {gap:.2f} m of blocks[{i}] ({b.piece} at {b.x:.3f}, {b.y:.3f})")
    bx, by, byaw = (float(v) for v in scenario.build_area)
    area = _footprint_box(bx, by, byaw, shape.extent, scenario.unit)
    if not _boxes_apart(box, area, gap):
        raise ConfigError(f"{where} is within {gap:.2f} m of the build area {list(scenario.build_area)}")


def example_spot(scenario: "Scenario") -> list[float]:
    """[x, y, yaw] for the example assembly: at the build area's yaw, EXAMPLE_CLEARANCE
    beyond the +y side of the loose blocks' region (or of the listed blocks), where the
    overview (0.62 m up, 0.46 m to each side) does not see it and the wrist camera's
    target views reach it (most of `views.target_poses`; tests/test_target_observe.py)."""
    shape = scenario.shape()
    yaw = float(scenario.build_area[2])
    edges = [float(scenario.random_blocks.region[3])] if scenario.random_blocks is not None else []
    edges += [b.y + 1.5 * scenario.unit for b in scenario.blocks]
    box = _footprint_box(0.0, 0.0, yaw, shape.extent, scenario.unit)
    y = max(edges, default=float(scenario.build_area[1])) + EXAMPLE_CLEARANCE + box[3]
    return [0.38, round(y, 4), yaw]


def _all_finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _check_positive(what: str, value: float, *, allow_zero: bool = False) -> None:
    if not (math.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
        raise ConfigError(f"{what} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {value}")


def _check_camera_noise_names(scenario: "Scenario") -> None:
    """At load time: every camera_noise entry names one of the scenario's cameras (a
    scenario later stripped of its cameras, e.g. for a run without perception, keeps
    the entries, and they apply to nothing)."""
    for name in scenario.camera_noise:
        if name not in scenario.cameras:
            raise ConfigError(f"scenario camera_noise.{name}: no such camera; the scenario has "
                              f"{', '.join(sorted(scenario.cameras)) or 'none'}")


def _check_camera_noise(scenario: "Scenario") -> None:
    for name, noise in scenario.camera_noise.items():
        where = f"scenario camera_noise.{name}"
        camera = scenario.cameras.get(name)
        if camera is None:
            continue
        if noise.depth is not None:
            if not camera.depth:
                raise ConfigError(f"{where}.depth: camera {name!r} renders no depth image")
            d = noise.depth
            for f in ("baseline", "disparity_noise", "edge_threshold", "depth_quantum"):
                v = getattr(d, f)
                if not (math.isfinite(v) and v >= 0):
                    raise ConfigError(f"{where}.depth.{f} must be a finite number >= 0, got {v}")
            for f in ("flying_pixel_probability", "edge_dropout_probability", "dropout_probability"):
                v = getattr(d, f)
                if not 0.0 <= v <= 1.0:
                    raise ConfigError(f"{where}.depth.{f} must be a probability in [0, 1], got {v}")
        if noise.color is not None:
            if not camera.rgb:
                raise ConfigError(f"{where}.color: camera {name!r} renders no colour image")
            c = noise.color
            for f in ("exposure_range", "offset_range"):
                v = getattr(c, f)
                if len(v) != 2 or not _all_finite(v) or v[0] > v[1]:
                    raise ConfigError(f"{where}.color.{f} must be [low, high] with low <= high, got {v}")
            for f in ("white_balance_jitter", "vignetting", "pixel_noise"):
                v = getattr(c, f)
                if not (math.isfinite(v) and v >= 0):
                    raise ConfigError(f"{where}.color.{f} must be a finite number >= 0, got {v}")


def _check_plant_config(config: MultibodyPlantConfig) -> None:
    """Numbers first (a negative time_step aborts the process inside Drake), then
    Drake's own check of the names (contact model, approximation, surfaces)."""
    from pydrake.multibody.plant import AddMultibodyPlant
    from pydrake.systems.framework import DiagramBuilder

    _check_positive("scenario plant_config.time_step", config.time_step, allow_zero=True)
    _check_positive("scenario plant_config.penetration_allowance", config.penetration_allowance)
    _check_positive("scenario plant_config.stiction_tolerance", config.stiction_tolerance)
    _check_positive("scenario plant_config.sap_near_rigid_threshold", config.sap_near_rigid_threshold,
                    allow_zero=True)
    try:
        AddMultibodyPlant(config, DiagramBuilder())
    except Exception as e:  # Drake reports a bad name as RuntimeError
        raise ConfigError(f"scenario plant_config: {_one_line(str(e))}") from None


def _check_simulator_config(config: SimulatorConfig) -> None:
    from pydrake.systems.analysis import GetIntegrationSchemes

    schemes = GetIntegrationSchemes()
    if config.integration_scheme not in schemes:
        raise ConfigError(f"scenario simulator_config.integration_scheme: unknown {config.integration_scheme!r}; "
                          f"known: {', '.join(schemes)}")
    _check_positive("scenario simulator_config.max_step_size", config.max_step_size)
    _check_positive("scenario simulator_config.accuracy", config.accuracy)
    _check_positive("scenario simulator_config.target_realtime_rate", config.target_realtime_rate, allow_zero=True)
    _check_positive("scenario simulator_config.start_time", config.start_time, allow_zero=True)


def _check_camera(where: str, camera: CameraConfig) -> None:
    if camera.width < 1 or camera.height < 1:
        raise ConfigError(f"{where}: width and height must be >= 1, got {camera.width} x {camera.height}")
    _check_positive(f"{where}.fps", camera.fps)
    _check_positive(f"{where}.clipping_near", camera.clipping_near)
    _check_positive(f"{where}.z_near", camera.z_near)
    for near, far in (("clipping_near", "clipping_far"), ("z_near", "z_far")):
        lo, hi = getattr(camera, near), getattr(camera, far)
        if not (math.isfinite(hi) and hi > lo):
            raise ConfigError(f"{where}: {far} must be finite and greater than {near} ({lo}), got {hi}")


def _check_directives(directives: list[ModelDirective]) -> None:
    """Every model (and directives) file a directive names must exist, found as the
    station's parser finds it (package://soma_drake/... or file:///abs/path)."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from soma_drake.models.paths import add_package

    package_map = None
    for i, directive in enumerate(directives):
        for kind in ("add_model", "add_directives"):
            item = getattr(directive, kind)
            if item is None:
                continue
            if package_map is None:
                package_map = add_package(Parser(MultibodyPlant(0.0))).package_map()
            where = f"scenario directives[{i}].{kind}.file {item.file!r}"
            package = item.file.partition("package://")[2].partition("/")[0] if item.file.startswith(
                "package://") else None
            # Resolving a remote package (drake_models) would download it: refuse first.
            if package is not None and (package == "drake_models" or not package_map.Contains(package)):
                why = "is not available offline" if package == "drake_models" else "is unknown"
                raise ConfigError(f"{where}: package {package!r} {why}; the models live under package://soma_drake/")
            try:
                package_map.ResolveUrl(item.file)
            except Exception as e:  # RuntimeError: unknown package, missing file, not a URL
                raise ConfigError(f"{where}: {_one_line(str(e)).removeprefix('error: ')}") from None


#: A scenario file is a few kB; anything much larger is the wrong file.
MAX_SCENARIO_BYTES = 4 * 2**20


def _check_arm_limits(limits: ArmLimits) -> None:
    for name in ("joint_velocity", "joint_acceleration"):
        values = getattr(limits, name)
        if len(values) != 6 or not _all_finite(values) or min(values) <= 0:
            raise ConfigError(f"scenario arm_limits.{name} must be 6 positive finite numbers, got {values}")
    for name in ("tool_speed", "contact_speed"):
        value = getattr(limits, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"scenario arm_limits.{name} must be a positive finite speed (m/s), got {value}")


def scenario_names(filename: typing.Union[str, Path] = DEFAULT_FILE) -> list[str]:
    """The scenario names (top-level keys not starting with '.') in a scenario file."""
    return [k for k in _read_scenario_file(Path(filename)) if not k.startswith(".")]


def load_scenario(filename: typing.Union[str, Path, None] = None, scenario_name: typing.Optional[str] = None,
                  scenario_text: str = "{}") -> Scenario:
    """Reads a named scenario from a file, applies `scenario_text` overrides, validates.

    With no filename, the named scenario comes from `diagrams/sim.yaml` (default
    name "default"). `scenario_text` is YAML for the Scenario fields (e.g.
    "{gripper: 1dof}") merged over the file's values. Every problem (a missing,
    binary, empty or malformed file, a field of the wrong kind, a bad value) is a
    ConfigError naming the file or field.
    """
    result = Scenario()
    if filename is not None or scenario_name is not None:
        path = Path(filename) if filename is not None else DEFAULT_FILE
        name = scenario_name or DEFAULT_NAME
        tree = _read_scenario_file(path)
        names = [k for k in tree if not k.startswith(".")]
        if name not in tree:
            raise ConfigError(f"{path}: no scenario named {name!r}; it has {', '.join(names) or 'none'}")
        _check_tree(tree[name], Scenario, f"{path}:{name}")
        result = _load(path=path, child_name=name, defaults=result, what=f"{path}:{name}")
    if not isinstance(scenario_text, str):
        raise ConfigError(f"scenario_text must be YAML text, got {type(scenario_text).__name__}")
    tree = _parse_yaml(scenario_text, "scenario_text")
    if tree is not None:
        if not isinstance(tree, dict):
            raise ConfigError(f"scenario_text: expected a mapping of Scenario fields, got {_kind(tree)}")
        if tree:
            _check_tree(tree, Scenario, "scenario_text")
            result = _load(data=scenario_text, defaults=result, what="scenario_text")
    _check_camera_noise_names(result)
    return result.validate()


def _read_scenario_file(path: Path) -> dict:
    """The YAML tree of a scenario file: a non-empty mapping of scenario names to
    mappings, read as text (ConfigError for a missing, binary, empty or malformed file)."""
    try:
        if not path.is_file():
            raise ConfigError(f"{path}: {'not a regular file' if path.exists() else 'no such scenario file'}")
        if path.stat().st_size > MAX_SCENARIO_BYTES:
            raise ConfigError(f"{path}: larger than {MAX_SCENARIO_BYTES // 2**20} MiB, not a scenario file")
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the scenario file ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a YAML text file (not UTF-8)") from None
    if "\0" in text:
        raise ConfigError(f"{path}: not a YAML text file (holds NUL bytes)")
    tree = _parse_yaml(text, str(path))
    if tree is None or tree == {}:
        raise ConfigError(f"{path}: the scenario file is empty")
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: expected a mapping of scenario names to scenarios, got {_kind(tree)}")
    for key, value in tree.items():
        if not isinstance(key, str):
            raise ConfigError(f"{path}: scenario name {key!r} is not a string")
        if not key.startswith(".") and not isinstance(value, dict):
            raise ConfigError(f"{path}: scenario {key!r} must be a mapping of Scenario fields, got {_kind(value)}")
    return tree


def _parse_yaml(text: str, what: str):
    """The YAML tree of `text` (tags kept as `.tag` on mappings); ConfigError on any
    syntax problem, in one line."""
    import yaml

    try:
        return yaml.load(text, Loader=_TagIgnoringLoader)
    except RecursionError:
        raise ConfigError(f"{what}: YAML nested too deeply") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{what}: malformed YAML ({_one_line(str(e))})") from None
    except Exception as e:  # e.g. a date out of range in an implicit timestamp
        raise ConfigError(f"{what}: malformed YAML ({_one_line(str(e))})") from None


def _kind(node) -> str:
    if node is None:
        return "nothing (null)"
    if isinstance(node, dict):
        return "a mapping"
    if isinstance(node, list):
        return "a list"
    text = repr(node)
    return f"{type(node).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def _check_tree(node, schema, where: str, seen: typing.Optional[set] = None) -> None:
    """Checks that a YAML tree has the shape of `schema` (mappings where the schema
    has a dataclass or dict, lists where it has a list, known keys in our own
    dataclasses, the tag of a driver) so that Drake's typed loader only sees trees
    of the right kind; scalars are left to Drake, which names them well."""
    seen = set() if seen is None else seen
    if isinstance(node, (dict, list)):
        if (id(node), id(schema)) in seen:  # YAML aliases share nodes: check each once
            return
        seen.add((id(node), id(schema)))
    origin = typing.get_origin(schema)
    if origin is typing.Union:
        options = [a for a in typing.get_args(schema) if a is not type(None)]
        if node is None and len(options) < len(typing.get_args(schema)):
            return
        if len(options) == 1:
            return _check_tree(node, options[0], where, seen)
        tag = getattr(node, "tag", None)
        # Drake writes (and reads) the first type of a union untagged.
        chosen = [options[0]] if tag is None else [c for c in options if tag == f"!{c.__name__}"]
        if not isinstance(node, dict) or not chosen:
            raise ConfigError(f"{where}: expected one of {', '.join('!' + c.__name__ + ' {...}' for c in options)}, "
                              f"got {_kind(node) if tag is None else tag}")
        return _check_tree(node, chosen[0], where, seen)
    if origin is list:
        if not isinstance(node, list):
            raise ConfigError(f"{where}: expected a list, got {_kind(node)}")
        (item,) = typing.get_args(schema)
        for i, value in enumerate(node):
            _check_tree(value, item, f"{where}[{i}]", seen)
        return
    if origin is dict:
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: expected a mapping, got {_kind(node)}")
        _, item = typing.get_args(schema)
        for key, value in node.items():
            if not isinstance(key, str):
                raise ConfigError(f"{where}: key {key!r} must be a string")
            _check_tree(value, item, f"{where}.{key}", seen)
        return
    if dc.is_dataclass(schema):
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: expected a mapping of {schema.__name__} fields, got {_kind(node)}")
        hints = typing.get_type_hints(schema)
        for key, value in node.items():
            if key not in hints:
                raise ConfigError(f"{where}: unknown field {key!r} of {schema.__name__}")
            _check_tree(value, hints[key], f"{where}.{key}", seen)
        return
    if hasattr(schema, "__fields__"):  # a Drake config struct: a mapping; Drake reads inside
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: expected a mapping of {schema.__name__} fields, got {_kind(node)}")
        fields = {f.name: f.type for f in schema.__fields__}
        for key, value in node.items():
            kind = fields.get(key)
            if kind in (int, float) and isinstance(value, int) and not isinstance(value, bool) \
                    and not -2**31 <= value < 2**31:
                raise ConfigError(f"{where}.{key}: {value.bit_length()}-bit integer is out of range")
        return


def _load(*, what: str, path=None, data=None, child_name=None, defaults=None) -> Scenario:
    try:
        kwargs = dict(schema=Scenario, defaults=defaults, retain_map_defaults=True)
        if path is not None:
            kwargs.update(filename=str(path), child_name=child_name)
        else:
            kwargs.update(data=data)
        return yaml_load_typed(**kwargs)
    except RuntimeError as e:  # Drake reports YAML schema errors as RuntimeError
        raise ConfigError(f"{what}: {_one_line(str(e))}") from None
    except RecursionError:
        raise ConfigError(f"{what}: YAML nested too deeply") from None
    except Exception as e:  # yaml syntax errors and the like
        raise ConfigError(f"{what}: {_one_line(str(e))}") from None


def _one_line(message: str) -> str:
    return " ".join(message.split())


def _make_loader():
    """A yaml SafeLoader that reads Drake's type tags (!Ur5eSimDriver ...) as plain
    nodes; a tagged mapping keeps its tag as `.tag`."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    class TaggedMapping(dict):
        tag = None

    def any_tag(loader, tag_suffix, node):
        if isinstance(node, yaml.MappingNode):
            mapping = TaggedMapping(loader.construct_mapping(node))
            mapping.tag = node.tag
            return mapping
        if isinstance(node, yaml.SequenceNode):
            return loader.construct_sequence(node)
        return loader.construct_scalar(node)

    Loader.add_multi_constructor("!", any_tag)
    return Loader


_TagIgnoringLoader = _make_loader()


def scenario_to_yaml(scenario: Scenario) -> str:
    """The scenario as YAML text (Drake's typed dumper), loadable again: the camera noise of
    cameras the scenario no longer has (stripped for a run without perception) is left out."""
    from pydrake.common.yaml import yaml_dump_typed

    noise = {c: n for c, n in scenario.camera_noise.items() if c in scenario.cameras}
    return yaml_dump_typed(dc.replace(scenario, camera_noise=noise))


__all__ = [
    "BlockSpec", "CameraNoise", "DriverConfig", "GripperSimDriver", "RandomLayout", "Scenario",
    "Ur5eSimDriver", "load_scenario", "scenario_names", "scenario_to_yaml",
]
