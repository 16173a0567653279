"""Fault injection in the simulated station: seeded, named faults from the scenario's `faults:` list.

The faults the closed loop must survive without a reset (issue 10 item 5), each a config
dataclass selected by YAML tag in `Scenario.faults`
(`faults: [!Nudge {after_release: 2, dx: 0.01}, !Slip {}]`):

* `Nudge`: a placed or loose block is pushed by (dx, dy, dyaw) while the arm is away;
* `KnockOver`: a block is tipped by 90 deg onto a side;
* `Slip`: the grasp's friction drops for a moment and the held block slides in the fingers;
* `NoiseBurst`: the depth camera's noise is scaled up for a while;
* `DroppedDepth`: depth frames are missing (all pixels 0, "no measurement");
* `LateFrame`: the depth frame is delayed (the camera serves a stale image for `lag` s).

`FaultInjector` is one LeafSystem inside the station. A periodic update watches the plant
(which block the gripper holds; counts grasps and releases; how far the arm is from a block)
and fires each fault at its trigger: the `after_release`-th block release (+ `delay` s), or,
for a slip, the `grasp`-th grasp once the block is lifted. Nothing outside the Diagram
reaches into the plant: a nudge or knock-over is a wrench on the block through the plant's
`applied_spatial_force` input (a stiff servo of the block along a short path to its new
pose, gravity compensated, then let go); a slip lets down the squeeze of the finger
actuators (their desired positions are moved to where the pads are, so the normal force and
with it the friction capacity mu N drop to `friction_scale` of the grip); the camera faults
sit between the rendered depth image and the station's `{camera}.depth_image` port. What
happened (name, kind, time, block, the displacement the plant shows) is kept in the
system's state and read by `injected_faults`.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the config field types.
import copy
import dataclasses as dc
import logging
import math
import typing

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from soma_drake.errors import ConfigError
from soma_drake.models.blocks import block_body
from soma_drake.models.grippers import FINGER_GAINS, X_FG, finger_joint_names, tilt_joint_names
from soma_drake.perception.camera import CameraIntrinsics
from soma_drake.perception.sensor_noise import DepthNoiseConfig, apply_depth_noise

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------
# Configs (YAML-typed; one per kind, selected by tag)
# ---------------------------------------------------------------------------------
@dc.dataclass
class Nudge:
    """A block displaced by (dx, dy) m and dyaw rad in the table plane while the arm is away.

    Fires `delay` s after the `after_release`-th block release (1 = after the first move),
    once the grasp frame is `arm_clearance` m from the block. `block`: a piece name, or ""
    for the block of that release (a just-placed block)."""

    name: str = ""
    after_release: int = 1
    delay: float = 0.0
    block: str = ""
    dx: float = 0.01
    dy: float = 0.0
    dyaw: float = 0.0
    arm_clearance: float = 0.10
    duration: float = 0.4  # s the push takes


@dc.dataclass
class KnockOver:
    """A block tipped by 90 deg about a horizontal axis (at `axis_yaw` rad from x) onto a
    side: lifted, turned and let fall. `block`: a piece name, or "" for a block not grasped
    yet (seeded choice). Trigger as for `Nudge`."""

    name: str = ""
    after_release: int = 1
    delay: float = 0.0
    block: str = ""
    axis_yaw: float = 0.0
    arm_clearance: float = 0.10
    duration: float = 0.5


@dc.dataclass
class Slip:
    """The grasp's friction drops to `friction_scale` of its value for `duration` s during
    the `grasp`-th grasp, once the block is `lift` m above where it was picked: it slides."""

    name: str = ""
    grasp: int = 1
    lift: float = 0.02
    friction_scale: float = 0.0
    duration: float = 0.04


@dc.dataclass
class NoiseBurst:
    """The depth noise of `camera` scaled by `scale` for `duration` s (the D405-like model of
    soma_drake.perception.sensor_noise, disparity noise and dropouts scaled), from `delay` s
    after the `after_release`-th release (0: from the start)."""

    name: str = ""
    camera: str = "cam_wrist"
    after_release: int = 0
    delay: float = 0.0
    duration: float = 0.5
    scale: float = 10.0


@dc.dataclass
class DroppedDepth:
    """`frames` depth frames of `camera` missing (every pixel 0 = no measurement)."""

    name: str = ""
    camera: str = "cam_wrist"
    after_release: int = 0
    delay: float = 0.0
    frames: int = 1


@dc.dataclass
class LateFrame:
    """The depth frame of `camera` arrives `lag` s late: for `lag` s the port serves the
    frame of the trigger time."""

    name: str = ""
    camera: str = "cam_wrist"
    after_release: int = 0
    delay: float = 0.0
    lag: float = 0.1


FaultConfig = typing.Union[Nudge, KnockOver, Slip, NoiseBurst, DroppedDepth, LateFrame]

#: Command-line fault names -> config types.
KINDS = {"nudge": Nudge, "knock_over": KnockOver, "slip": Slip, "noise_burst": NoiseBurst,
         "dropped_depth": DroppedDepth, "late_frame": LateFrame}
_KIND_OF = {cls: name for name, cls in KINDS.items()}
PLANT_FAULTS = ("nudge", "knock_over", "slip")
CAMERA_FAULTS = ("noise_burst", "dropped_depth", "late_frame")


def fault_kind(fault) -> str:
    return _KIND_OF[type(fault)]


def fault_name(fault) -> str:
    return fault.name or fault_kind(fault)


def check_faults(faults: list, *, cameras: dict, pieces: list[str]) -> None:
    """One-line ConfigErrors naming `scenario faults[i]` and the field: numbers finite and in
    range, the camera a depth camera of the scenario, the block a piece of the layout."""
    for i, f in enumerate(faults):
        where = f"scenario faults[{i}] ({fault_kind(f)})"
        for field in dc.fields(f):
            value = getattr(f, field.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"{where}.{field.name} must be finite, got {value}")
        for field in ("after_release", "grasp", "frames"):
            if hasattr(f, field) and getattr(f, field) < (1 if field in ("grasp", "frames") else 0):
                raise ConfigError(f"{where}.{field} must be >= {1 if field in ('grasp', 'frames') else 0}, "
                                  f"got {getattr(f, field)}")
        for field in ("delay",):
            if getattr(f, field, 0.0) < 0:
                raise ConfigError(f"{where}.{field} must be >= 0 s, got {getattr(f, field)}")
        for field in ("duration", "lag", "arm_clearance", "lift"):
            if hasattr(f, field) and not getattr(f, field) > 0:
                raise ConfigError(f"{where}.{field} must be > 0, got {getattr(f, field)}")
        if isinstance(f, Slip) and not 0.0 <= f.friction_scale < 1.0:
            raise ConfigError(f"{where}.friction_scale must be in [0, 1), got {f.friction_scale}")
        if isinstance(f, NoiseBurst) and not f.scale >= 1.0:
            raise ConfigError(f"{where}.scale must be >= 1, got {f.scale}")
        if isinstance(f, Nudge) and f.dx == f.dy == f.dyaw == 0.0:
            raise ConfigError(f"{where}: dx, dy and dyaw are all 0; a nudge must move the block")
        if isinstance(f, Nudge) and not f.block and f.after_release < 1:
            raise ConfigError(f"{where}.block: empty means the block of the after_release-th release, "
                              "so after_release must be >= 1")
        if hasattr(f, "block") and f.block and f.block not in pieces:
            raise ConfigError(f"{where}.block: no block {f.block!r} in the layout; it has {', '.join(pieces)}")
        if hasattr(f, "camera"):
            camera = cameras.get(f.camera)
            if camera is None or not camera.depth:
                depth = [n for n, c in cameras.items() if c.depth]
                raise ConfigError(f"{where}.camera: no depth camera {f.camera!r} in the scenario's cameras; "
                                  f"it has {', '.join(depth) or 'none'}")


def faults_from_names(text: str, *, seed: int, n_blocks: int, cameras: typing.Iterable[str] = (),
                      what: str = "--faults") -> list:
    """The faults of a command line: "none", "random" (one seeded fault, a camera fault only
    when `cameras` has a depth camera), or comma-separated kinds with their default
    parameters (nudge, knock_over, slip, noise_burst, dropped_depth, late_frame)."""
    text = text.strip()
    if text in ("", "none"):
        return []
    if text == "random":
        return [random_fault(seed, n_blocks=n_blocks, cameras=list(cameras))]
    names = [n.strip() for n in text.split(",")]
    bad = [n for n in names if n not in KINDS]
    if bad:
        raise ConfigError(f"{what}: unknown fault(s) {', '.join(map(repr, bad))}; known: none, random, "
                          f"{', '.join(KINDS)}")
    return [KINDS[n]() for n in names]


def random_fault(seed: int, *, n_blocks: int, cameras: list[str]):
    """One fault of a seeded kind, trigger and size: a nudge of a placed block (1-2 cm, up to
    0.3 rad), a knock-over of a loose block, a slip of a grasp, or (with a depth camera) one of
    the camera faults. Triggers fall after a release 1..n_blocks-1 (the build is under way)."""
    rng = np.random.default_rng([seed, 0x50a1])
    kinds = list(PLANT_FAULTS) + (list(CAMERA_FAULTS) if cameras else [])
    kind = kinds[int(rng.integers(len(kinds)))]
    release = int(rng.integers(1, max(2, n_blocks)))
    if kind == "nudge":
        r, a = float(rng.uniform(0.01, 0.02)), float(rng.uniform(0, 2 * math.pi))
        return Nudge(after_release=release, dx=round(r * math.cos(a), 4), dy=round(r * math.sin(a), 4),
                     dyaw=round(float(rng.uniform(-0.3, 0.3)), 3))
    if kind == "knock_over":
        return KnockOver(after_release=release, axis_yaw=round(float(rng.uniform(0, 2 * math.pi)), 3))
    if kind == "slip":
        return Slip(grasp=release)
    camera = cameras[int(rng.integers(len(cameras)))]
    delay = round(float(rng.uniform(0.0, 1.0)), 3)
    return KINDS[kind](camera=camera, after_release=release, delay=delay)


# ---------------------------------------------------------------------------------
# The system
# ---------------------------------------------------------------------------------
#: Period of the trigger checks, s.
CHECK_PERIOD = 0.01
#: Servo natural frequency (rad/s) of a pushed block; critically damped.
SERVO_OMEGA = 40.0
#: Extra lift of a nudged block over its path (m), so that it does not rub on the table.
NUDGE_LIFT = 0.003
#: How far (m) each finger backs off from where it holds the block at a slip: more than the
#: rubber pads' compression under the full grip force.
PAD_RELIEF = 0.001
#: Time (s) a knocked-over block is given to fall and settle before its record is made.
KNOCK_SETTLE = 0.5
#: Fraction of the push duration spent holding the block at its new pose before letting go.
NUDGE_HOLD = 0.25


@dc.dataclass
class _Active:
    """A fault that has fired: what it acts on, from when, and the poses it works between."""

    index: int
    t0: float
    t1: float
    body: int = -1          # block index (into the injector's block list)
    X0: typing.Any = None   # 4x4 block pose at the start
    X1: typing.Any = None   # 4x4 goal pose
    lift: float = 0.0
    q_hold: typing.Any = None  # finger positions at a slip
    frame: typing.Any = None   # the stale depth image of a late frame
    record: int = -1           # index of its record
    serial0: typing.Any = None  # camera faults aimed at captures: the capture serial when armed
    t_first: typing.Any = None  # ... the time the first capture after it was seen
    frames: tuple = ()          # ... a late frame: (time, depth image) since armed


@dc.dataclass
class _State:
    held: int = -1
    grasps: int = 0
    pick_z: float = 0.0
    releases: list = dc.field(default_factory=list)  # (time, block index) per release
    grasped: set = dc.field(default_factory=set)
    status: list = dc.field(default_factory=list)    # per fault: "waiting" | "active" | "done" | "skipped"
    active: dict = dc.field(default_factory=dict)    # fault index -> _Active
    records: list = dc.field(default_factory=list)   # per fired fault: a JSON-ready dict


def _smooth(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _Rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    return AngleAxis(angle, axis / np.linalg.norm(axis)).rotation()


def _rotvec(R: np.ndarray) -> np.ndarray:
    aa = RotationMatrix(R).ToAngleAxis()
    return aa.axis() * aa.angle()


class FaultInjector(LeafSystem):
    """Fires the scenario's faults at their triggers (see the module docstring). Inputs:
    body_poses, body_spatial_velocities, gripper.state, gripper.desired_state_in,
    {camera}.depth_image_in; outputs: applied_spatial_force, gripper.desired_state,
    {camera}.depth_image."""

    def __init__(self, plant, faults: list, *, blocks: list, pieces: list, unit: float, gripper=None,
                 gripper_config=None, actuator_roles=(), cameras: typing.Optional[dict] = None, seed: int = 0):
        """For `faults` in a finalized `plant`: `blocks` the block model instances (their
        `pieces`), `gripper` its model instance and config, `actuator_roles` the gripper
        actuators' roles ("finger"/"tilt", in actuator order), `cameras` the depth cameras'
        CameraConfigs by name (those some fault names)."""
        super().__init__()
        self.faults = list(faults)
        self._seed = seed
        self._unit = unit
        self._bodies = [block_body(plant, b) for b in blocks]
        self._body_index = [int(b.index()) for b in self._bodies]
        self._names = [plant.GetModelInstanceName(b) for b in blocks]
        self._pieces = list(pieces)
        p_B = [(np.asarray(p.cells_array, float) + 0.5) * unit for p in self._pieces]
        self._cells_B = p_B
        self._extent = [float(np.ptp(c, axis=0).max() + unit) for c in p_B]
        self._mass, self._com, self._I = [], [], []
        for b in self._bodies:
            M = b.default_spatial_inertia()
            com = M.get_com()
            self._mass.append(M.get_mass())
            self._com.append(np.array(com))
            self._I.append(M.Shift(com).CalcRotationalInertia().CopyToFullMatrix3())
        self._g = np.array(plant.gravity_field().gravity_vector())
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort("body_spatial_velocities",
                                      plant.get_body_spatial_velocities_output_port().Allocate())
        self._has_gripper = gripper is not None
        if self._has_gripper:
            self._palm = int(plant.GetBodyByName("body", gripper).index())
            self._X_FG = X_FG(gripper_config).GetAsMatrix4()
            self._finger_offset = float(gripper_config.finger_offset)  # pads' centre on x_G
            self._max_opening = gripper_config.max_opening
            self._max_force = gripper_config.max_force
            names = finger_joint_names(gripper_config)
            q0 = min(plant.get_joint(j).position_start() for j in plant.GetJointIndices(gripper)
                     if plant.get_joint(j).num_positions() > 0)
            self._finger_q = [plant.GetJointByName(n, gripper).position_start() - q0 for n in names]
            self._roles = list(actuator_roles)
            nx = plant.num_multibody_states(gripper)
            self.DeclareVectorInputPort("gripper.state", nx)
            self.DeclareVectorInputPort("gripper.desired_state_in", 2 * len(self._roles))
            self.DeclareVectorOutputPort(
                "gripper.desired_state", 2 * len(self._roles), self._calc_gripper,
                prerequisites_of_calc={self.time_ticket(), self.xa_ticket(),
                                       self.input_port_ticket(self.GetInputPort("gripper.desired_state_in")
                                                              .get_index())})
        self._cameras = {}
        for name, camera in (cameras or {}).items():
            _, depth_camera = camera.MakeCameras()
            intrinsics = CameraIntrinsics.from_camera_info(depth_camera.core().intrinsics(), renderer="vtk")
            port = self.DeclareAbstractInputPort(f"{name}.depth_image_in",
                                                 AbstractValue.Make(ImageDepth32F(camera.width, camera.height)))
            self._cameras[name] = (intrinsics, port, camera.fps)
        # With cameras, input `capture`: the closed loop's capture requests, so that a camera
        # fault hits the next capture after its trigger (unconnected: a window of time).
        self._capture = None
        if self._cameras:
            from soma_drake.systems.triggered_perception import CaptureRequest

            self._capture = self.DeclareAbstractInputPort("capture", AbstractValue.Make(CaptureRequest()))
        for name, camera in (cameras or {}).items():
            port = self._cameras[name][1]
            self.DeclareAbstractOutputPort(
                f"{name}.depth_image", lambda c=camera: AbstractValue.Make(ImageDepth32F(c.width, c.height)),
                lambda context, output, n=name: self._calc_depth(context, output, n),
                prerequisites_of_calc={self.time_ticket(), self.xa_ticket(), self.input_port_ticket(port.get_index()),
                                       self.input_port_ticket(self._capture.get_index())})
            self.DeclareVectorOutputPort(
                f"{name}.depth_time", 1, lambda context, output, n=name: output.SetAtIndex(
                    0, self._frame_time(context, n)),
                prerequisites_of_calc={self.time_ticket(), self.xa_ticket(),
                                       self.input_port_ticket(self._capture.get_index())})
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            _State(status=["waiting"] * len(self.faults))))
        self.DeclareAbstractOutputPort(
            "applied_spatial_force", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces,
            prerequisites_of_calc={self.time_ticket(), self.xa_ticket(),
                                   self.input_port_ticket(self.GetInputPort("body_poses").get_index()),
                                   self.input_port_ticket(
                                       self.GetInputPort("body_spatial_velocities").get_index())})
        self.DeclarePeriodicUnrestrictedUpdateEvent(CHECK_PERIOD, 0.0, self._update)
        self._noise = DepthNoiseConfig()

    # ---- reading the plant ----------------------------------------------------
    def _poses(self, context) -> list:
        X = self.get_input_port(0).Eval(context)
        return [X[i].GetAsMatrix4() for i in self._body_index]

    def _X_WG(self, context) -> np.ndarray:
        return self.get_input_port(0).Eval(context)[self._palm].GetAsMatrix4() @ self._X_FG

    def _p_WG(self, context) -> typing.Optional[np.ndarray]:
        return self._X_WG(context)[:3, 3] if self._has_gripper else None

    def _opening(self, context) -> float:
        x = self.GetInputPort("gripper.state").Eval(context)
        return float(sum(x[i] for i in self._finger_q))

    def _held_block(self, context, poses) -> int:
        """The block between the closed pads (a cube centre at the pads' centre, which the
        1-DOF gripper has `finger_offset` along x_G from G), or -1."""
        if not self._has_gripper or self._opening(context) > self._max_opening - 1e-3:
            return -1
        X = self._X_WG(context)
        p = X[:3, 3] + self._finger_offset * X[:3, 0]
        for k, X in enumerate(poses):
            centres = self._cells_B[k] @ X[:3, :3].T + X[:3, 3]
            if np.min(np.linalg.norm(centres - p, axis=1)) < 0.6 * self._unit:
                return k
        return -1

    # ---- triggers -------------------------------------------------------------
    def _update(self, context, state):
        s = copy.copy(context.get_abstract_state(self._state).get_value())
        s.status, s.active, s.records = list(s.status), dict(s.active), [dict(r) for r in s.records]
        s.releases, s.grasped = list(s.releases), set(s.grasped)
        t = context.get_time()
        poses = self._poses(context)
        held = self._held_block(context, poses)
        if held != s.held:
            if s.held >= 0:
                s.releases.append((t, s.held))
            if held >= 0:
                s.grasps += 1
                s.pick_z = float(poses[held][2, 3])
                s.grasped.add(held)
            s.held = held
        for i, f in enumerate(self.faults):
            if s.status[i] == "active" and s.active[i].serial0 is not None:
                self._aimed(context, s, i, s.active[i], t)
            if s.status[i] == "active" and t >= s.active[i].t1:
                self._finish(context, s, i, poses, t)
            elif s.status[i] == "waiting":
                self._maybe_fire(context, s, i, f, poses, t)
        state.get_mutable_abstract_state(self._state).set_value(s)

    def _camera_duration(self, f) -> float:
        """How long (s) a camera fault acts: its frames at the camera's rate, its lag or its duration."""
        return f.frames / self._cameras[f.camera][2] if isinstance(f, DroppedDepth) else \
            f.lag if isinstance(f, LateFrame) else f.duration

    def _capture_serial(self, context) -> typing.Optional[int]:
        """The serial of the closed loop's latest capture request, None when not connected."""
        if self._capture is None or not self._capture.HasValue(context):
            return None
        return int(self._capture.Eval(context).serial)

    def _aimed(self, context, s: _State, i: int, a: _Active, t: float) -> None:
        """A camera fault armed for the next capture (`serial0`): when that capture is asked
        for it starts, and acts `_camera_duration` from then (a dropped frame's retries and
        a burst's later captures within it); a late frame keeps the frames since it was
        armed, to serve the one `lag` s old."""
        f = self.faults[i]
        serial = self._capture_serial(context)
        if a.t_first is None:
            if serial is not None and serial > a.serial0:
                a = dc.replace(a, t_first=t, t1=t + self._camera_duration(f))
                s.records[a.record]["capture_serial"] = serial
                s.records[a.record]["start_time"] = round(t, 4)
                log.info("fault %s: from the capture %d at %.3f s", fault_name(f), serial, t)
            elif isinstance(f, LateFrame):
                frame = np.array(self._cameras[f.camera][1].Eval(context).data, copy=True)
                a = dc.replace(a, frames=tuple(x for x in a.frames if x[0] >= t - f.lag - 2 * CHECK_PERIOD)
                               + ((t, frame),))
        s.active[i] = a

    def _release_time(self, s: _State, n: int) -> typing.Optional[float]:
        if n == 0:
            return 0.0
        return s.releases[n - 1][0] if len(s.releases) >= n else None

    def _maybe_fire(self, context, s: _State, i: int, f, poses, t: float) -> None:
        record = {"name": fault_name(f), "kind": fault_kind(f)}
        if isinstance(f, Slip):
            if s.grasps == f.grasp and s.held >= 0 and poses[s.held][2, 3] > s.pick_z + f.lift:
                x = self.GetInputPort("gripper.state").Eval(context)
                X_GB = np.linalg.inv(self._X_WG(context)) @ poses[s.held]
                s.active[i] = _Active(i, t, t + f.duration, body=s.held, X0=X_GB,
                                      q_hold=np.array([x[j] for j in self._finger_q]))
                record["block"] = self._names[s.held]
                self._fire(s, i, record, t, f"grip let down to {f.friction_scale:g} of its friction "
                           f"for {f.duration:g} s, {self._names[s.held]} held "
                           f"{1e3 * (poses[s.held][2, 3] - s.pick_z):.0f} mm above its pick height")
            return
        t_release = self._release_time(s, f.after_release)
        if t_release is None or t < t_release + f.delay:
            return
        if hasattr(f, "camera"):
            duration = self._camera_duration(f)
            serial = self._capture_serial(context)
            what = {NoiseBurst: f"depth noise x{getattr(f, 'scale', 0):g}", DroppedDepth: "depth missing",
                    LateFrame: f"depth frames {duration:.3f} s late"}[type(f)]
            record["camera"] = f.camera
            if serial is not None:  # armed: it starts at the next capture the loop asks for
                s.active[i] = _Active(i, t, math.inf, serial0=serial)
                self._fire(s, i, record, t, f"{what} on {f.camera} for {duration:.3f} s from the next capture")
                return
            active = _Active(i, t, t + duration)
            if isinstance(f, LateFrame):
                active.frame = np.array(self._cameras[f.camera][1].Eval(context).data, copy=True)
            s.active[i] = active
            self._fire(s, i, record, t, f"{what} on {f.camera} for {duration:.3f} s")
            return
        p_WG = self._p_WG(context)
        k = self._target_block(s, i, f, poses, p_WG)
        if k is None:
            s.status[i] = "skipped"
            s.records.append(dict(record, time=t, what="skipped: no block to act on"))
            return
        if k < 0 or k == s.held or (p_WG is not None and np.linalg.norm(poses[k][:3, 3] - p_WG) < f.arm_clearance):
            return  # wait for the arm to move away
        X0 = poses[k].copy()
        X1 = X0.copy()
        if isinstance(f, Nudge):
            X1[:3, :3] = _Rz(f.dyaw) @ X0[:3, :3]
            X1[:3, 3] += [f.dx, f.dy, 0.0]
            # The body origin is not the centre of mass: turn about the centre of mass.
            c0 = X0[:3, :3] @ self._com[k]
            X1[:3, 3] += c0 - X1[:3, :3] @ self._com[k]
            lift, what = NUDGE_LIFT, (f"pushed {self._names[k]} by ({1e3 * f.dx:.1f}, {1e3 * f.dy:.1f}) mm, "
                                      f"{math.degrees(f.dyaw):.1f} deg")
        else:
            axis = np.array([math.cos(f.axis_yaw), math.sin(f.axis_yaw), 0.0])
            X1[:3, :3] = _rot(axis, math.pi / 2) @ X0[:3, :3]
            lift, what = self._extent[k] + 0.005, f"tipped {self._names[k]} by 90 deg onto a side"
        # A knock-over's record waits for the block to land (KNOCK_SETTLE after the servo lets go).
        t1 = t + f.duration + (KNOCK_SETTLE if isinstance(f, KnockOver) else 0.0)
        s.active[i] = _Active(i, t, t1, body=k, X0=X0, X1=X1, lift=lift)
        record["block"] = self._names[k]
        self._fire(s, i, record, t, what)

    def _target_block(self, s: _State, i: int, f, poses, p_WG) -> typing.Optional[int]:
        """The block fault i acts on; None: none is left (skipped); -1: wait. A knock-over's
        own choice (no `block`) is seeded among the loose blocks away from the arm, so that
        it fires when the arm has left the build even if the loop goes on to pick blocks."""
        if f.block:
            return self._pieces_index(f.block)
        if isinstance(f, Nudge):
            return s.releases[f.after_release - 1][1]
        loose = [k for k in range(len(self._bodies)) if k not in s.grasped and k != s.held]
        if not loose:
            return None
        free = [k for k in loose if p_WG is None or np.linalg.norm(poses[k][:3, 3] - p_WG) >= f.arm_clearance]
        if not free:
            return -1
        rng = np.random.default_rng([self._seed, i, 0xfa])
        return free[int(rng.integers(len(free)))]

    def _pieces_index(self, piece: str) -> int:
        return next(k for k, p in enumerate(self._pieces) if p.name == piece)

    def _fire(self, s: _State, i: int, record: dict, t: float, what: str) -> None:
        s.status[i] = "active"
        record.update(time=round(t, 4), what=what)
        s.active[i].record = len(s.records)
        s.records.append(record)
        log.info("fault %s at %.3f s: %s", record["name"], t, what)

    def _finish(self, context, s: _State, i: int, poses, t: float) -> None:
        s.status[i] = "done"
        a = s.active.pop(i)
        record = s.records[a.record]
        record["end_time"] = round(t, 4)
        if isinstance(self.faults[i], Slip):  # the slide in the grasp frame G (z_G up to the wrist)
            X_GB = np.linalg.inv(self._X_WG(context)) @ poses[a.body]
            record["slid_in_grasp_mm"] = [round(1e3 * v, 2) for v in X_GB[:3, 3] - a.X0[:3, 3]]
        elif a.body >= 0 and a.X0 is not None:
            X, c = poses[a.body], self._com[a.body]
            d = (X[:3, :3] @ c + X[:3, 3]) - (a.X0[:3, :3] @ c + a.X0[:3, 3])  # of the centre of mass
            R = X[:3, :3] @ a.X0[:3, :3].T
            record["block_moved_mm"] = [round(1e3 * v, 2) for v in d]
            record["block_turned_deg"] = round(math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))), 2)

    # ---- outputs --------------------------------------------------------------
    def _calc_forces(self, context, output):
        s = context.get_abstract_state(self._state).get_value()
        forces = []
        t = context.get_time()
        pushes = [a for i, a in s.active.items() if isinstance(self.faults[i], (Nudge, KnockOver))
                  and t < a.t0 + self.faults[i].duration]
        if pushes:
            X_all = self.get_input_port(0).Eval(context)
            V_all = self.get_input_port(1).Eval(context)
            for a in pushes:
                forces.append(self._servo(a, t, X_all, V_all, isinstance(self.faults[a.index], Nudge)))
        output.set_value(forces)

    def _servo(self, a: _Active, t: float, X_all, V_all, nudge: bool):
        """The wrench at the block's centre of mass that makes it follow its fault path:
        a nudge lifts it a few mm, moves and turns it and holds it at its new pose; a
        knock-over lifts it clear, turns it by 90 deg, and the servo lets go at the end."""
        k = a.body
        s = (t - a.t0) / self.faults[a.index].duration
        if nudge:
            u = _smooth(s / (1.0 - NUDGE_HOLD))
            dR = a.X1[:3, :3] @ a.X0[:3, :3].T
            R_ref = _rot_partial(dR, u) @ a.X0[:3, :3]
            p_com0 = a.X0[:3, :3] @ self._com[k] + a.X0[:3, 3]
            p_com1 = a.X1[:3, :3] @ self._com[k] + a.X1[:3, 3]
            p_ref = p_com0 + u * (p_com1 - p_com0) + [0.0, 0.0, a.lift * math.sin(math.pi * u)]
        else:
            up, turn = _smooth(2.0 * s), _smooth(2.0 * s - 1.0)
            dR = a.X1[:3, :3] @ a.X0[:3, :3].T
            R_ref = _rot_partial(dR, turn) @ a.X0[:3, :3]
            p_ref = a.X0[:3, :3] @ self._com[k] + a.X0[:3, 3] + [0.0, 0.0, a.lift * up]
        X = X_all[self._body_index[k]]
        V = V_all[self._body_index[k]]
        R = X.rotation().matrix()
        p_com = R @ self._com[k] + X.translation()
        w = np.array(V.rotational())
        v_com = np.array(V.translational()) + np.cross(w, R @ self._com[k])
        m, I_W = self._mass[k], R @ self._I[k] @ R.T
        om = SERVO_OMEGA
        f = m * (om * om * (p_ref - p_com) - 2 * om * v_com) - m * self._g
        tau = I_W @ (om * om * _rotvec(R_ref @ R.T) - 2 * om * w)
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._bodies[k].index()
        force.p_BoBq_B = self._com[k]
        force.F_Bq_W = SpatialForce(tau, f)
        return force

    def _calc_gripper(self, context, output):
        desired = np.array(self.GetInputPort("gripper.desired_state_in").Eval(context), dtype=float)
        s = context.get_abstract_state(self._state).get_value()
        slips = [a for i, a in s.active.items() if isinstance(self.faults[i], Slip)]
        if slips:
            a = slips[0]
            scale = self.faults[a.index].friction_scale
            n = len(self._roles)
            fingers = [j for j, role in enumerate(self._roles) if role == "finger"]
            # The fingers back off by the pads' compression (PAD_RELIEF > it at full grip), then
            # squeeze with Kp (q - q_d) = scale x the grip: the normal force N, and mu N with
            # it, drop to `friction_scale` of the grasp's.
            for j, q in zip(fingers, a.q_hold):
                desired[j] = q + PAD_RELIEF - scale * self._max_force / FINGER_GAINS[0]
                desired[n + j] = 0.0
        output.SetFromVector(desired)

    def _acting(self, context, a: _Active, t: float) -> bool:
        """A camera fault acts on the image now: within its window, or (aimed at captures)
        once the capture after it was armed is asked for, until its duration from then."""
        if a.serial0 is None:
            return True
        if a.t_first is not None:
            return t < a.t1
        serial = self._capture_serial(context)
        return serial is not None and serial > a.serial0  # the capture's own read, before the update sees it

    def _late_frame(self, context, name: str, t: float):
        """(time, depth image) a late frame fault acting on camera `name` serves now, or None."""
        s = context.get_abstract_state(self._state).get_value()
        for i, a in s.active.items():
            f = self.faults[i]
            if isinstance(f, LateFrame) and f.camera == name and self._acting(context, a, t):
                if a.serial0 is None:
                    return a.t0, a.frame
                if a.frames:  # the frame kept nearest to `lag` before the first capture
                    t_first = t if a.t_first is None else a.t_first
                    return min(a.frames, key=lambda x: abs(x[0] - (t_first - f.lag)))
        return None

    def _frame_time(self, context, name: str) -> float:
        """When the depth frame `{name}.depth_image` serves now was taken: now, or a late frame's time."""
        late = self._late_frame(context, name, context.get_time())
        return context.get_time() if late is None else float(late[0])

    def _calc_depth(self, context, output, name: str):
        intrinsics, port, _ = self._cameras[name]
        s = context.get_abstract_state(self._state).get_value()
        t = context.get_time()
        active = [(i, a) for i, a in s.active.items()
                  if getattr(self.faults[i], "camera", None) == name and self._acting(context, a, t)]
        if not active:
            output.set_value(port.Eval(context))
            return
        i, a = active[0]
        f = self.faults[i]
        image = output.get_mutable_value()
        if isinstance(f, LateFrame):
            late = self._late_frame(context, name, t)
            image.mutable_data[...] = port.Eval(context).data if late is None else late[1]
            return
        image.mutable_data[...] = port.Eval(context).data
        d = image.mutable_data[:, :, 0]
        if isinstance(f, DroppedDepth):
            d[...] = 0.0
        else:
            cfg = dc.replace(self._noise, disparity_noise=self._noise.disparity_noise * f.scale,
                             dropout_probability=min(1.0, self._noise.dropout_probability * f.scale),
                             edge_dropout_probability=min(1.0, self._noise.edge_dropout_probability * f.scale))
            rng = np.random.default_rng([self._seed, i, int(round(context.get_time() * 1e6))])
            finite = np.isfinite(d)
            noisy = apply_depth_noise(np.where(finite, d, 0.0), intrinsics, cfg, rng)
            d[...] = np.where(finite, noisy, d)



def _rot_partial(dR: np.ndarray, u: float) -> np.ndarray:
    """The rotation by the fraction u of dR (same axis, u x the angle)."""
    v = _rotvec(dR)
    angle = float(np.linalg.norm(v))
    return np.eye(3) if angle < 1e-12 else _rot(v, u * angle)


def add_fault_injector(builder, plant, scenario, instances: dict):
    """Adds the FaultInjector of `scenario.faults` to a station being built (after the
    drivers, before the cameras; None when there are no faults): wired to the plant's body
    poses and velocities and its applied_spatial_force input, and between the gripper's
    setpoint and the plant's desired-state input. The cameras are wired by `wrap_depth`."""
    if not scenario.faults:
        return None
    gripper = instances.get("gripper")
    roles = []
    if gripper is not None:
        tilts = tilt_joint_names(scenario.gripper_config())
        roles = ["tilt" if plant.get_joint_actuator(a).joint().name() in tilts else "finger"
                 for a in plant.GetJointActuatorIndices(gripper)]
    names = {f.camera for f in scenario.faults if hasattr(f, "camera")}
    injector = builder.AddNamedSystem(INJECTOR_NAME, FaultInjector(
        plant, scenario.faults, blocks=instances["blocks"], pieces=[p for p, *_ in scenario.block_layout()],
        unit=scenario.unit, gripper=gripper, gripper_config=scenario.gripper_config() if gripper else None,
        actuator_roles=roles, cameras={n: scenario.cameras[n] for n in sorted(names)}, seed=scenario.random_seed))
    builder.Connect(plant.get_body_poses_output_port(), injector.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(), injector.GetInputPort("body_spatial_velocities"))
    builder.Connect(injector.GetOutputPort("applied_spatial_force"), plant.get_applied_spatial_force_input_port())
    if gripper is not None:
        desired = plant.get_desired_state_input_port(gripper)
        setpoint = builder.GetSubsystemByName("gripper.setpoint").GetOutputPort("desired_state")
        builder.Disconnect(setpoint, desired)
        builder.Connect(setpoint, injector.GetInputPort("gripper.desired_state_in"))
        builder.Connect(injector.GetOutputPort("gripper.desired_state"), desired)
        builder.Connect(plant.get_state_output_port(gripper), injector.GetInputPort("gripper.state"))
    return injector


def wrap_depth(builder, injector, camera: str, depth_port, time_port):
    """The (depth image, its time) ports to export for `camera`: through the injector when a
    fault names the camera, else `depth_port` and `time_port` (the sensor's own)."""
    if injector is None or not injector.HasInputPort(f"{camera}.depth_image_in"):
        return depth_port, time_port
    builder.Connect(depth_port, injector.GetInputPort(f"{camera}.depth_image_in"))
    return injector.GetOutputPort(f"{camera}.depth_image"), injector.GetOutputPort(f"{camera}.depth_time")


def injected_faults(station, root_context) -> list[dict]:
    """The faults the station's FaultInjector fired (name, kind, time, block or camera, what
    happened, and for a block the displacement the plant showed when the fault ended)."""
    if not station.HasSubsystemNamed(INJECTOR_NAME):
        return []
    injector = station.GetSubsystemByName(INJECTOR_NAME)
    context = injector.GetMyContextFromRoot(root_context)
    return [dict(r) for r in context.get_abstract_state(0).get_value().records]


#: Name of the FaultInjector subsystem in the station Diagram.
INJECTOR_NAME = "faults"
#: The station's input of the closed loop's capture requests (a CaptureRequest), present when a
#: fault names a camera: the camera faults then hit the next capture after their trigger.
FAULTS_CAPTURE_PORT = "faults.capture"


__all__ = ["add_fault_injector", "wrap_depth", "CAMERA_FAULTS", "DroppedDepth", "FaultConfig", "FAULTS_CAPTURE_PORT", "INJECTOR_NAME", "KINDS", "KnockOver", "LateFrame",
           "NoiseBurst", "Nudge", "PLANT_FAULTS", "Slip", "check_faults", "fault_kind", "fault_name",
           "faults_from_names", "injected_faults", "FaultInjector", "random_fault"]
