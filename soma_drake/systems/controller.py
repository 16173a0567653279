"""The motion controller: plays timed motions into the station's command ports (paper §5.5).

`MotionPlayer` (a LeafSystem) holds a schedule of `TimedMotion`s in abstract state, each with
the simulation time at which it starts; its outputs evaluate the scheduled trajectory at
`context.get_time()` minus that start (pure functions of state and time), and hold the last
command when the schedule has run out. Motions come in through `enqueue` (open loop) or
through the abstract input port `motions` (a `MotionBatch`, for the planner system of the
closed loop). A motion that arrives while another plays starts exactly when it ends.

`MotionController` (a Diagram) adds Drake's `DifferentialInverseKinematicsIntegrator` for
small Cartesian corrections of the grasp frame G: with a correction X_delta set (input port
`grasp_correction` or `set_correction`), the arm tracks X_delta * X_WG(q_planned(t)) — the
planned grasp pose moved by X_delta, expressed in W — by differential IK instead of the
planned joints. Corrections ramp in and out smoothly; with none, the planned joints go out
unchanged. The closed loop sets one from a fresh detection while the arm is near a grasp,
X_delta = X_WB_detected * X_WB_planned^-1, and clears it once the block is held.

`go_home_motion` makes the joint-space go-home: a minimum-jerk (quintic) move timed so that no
joint exceeds its `ArmLimits` speed or acceleration.
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Iterable, Sequence

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (DifferentialInverseKinematicsIntegrator,
                                                  DifferentialInverseKinematicsParameters)
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, FixedOffsetFrame
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from soma_drake.errors import ConfigError, PlanningError
from soma_drake.motion.limits import ArmLimits
from soma_drake.motion.timed_motion import Phase, TimedMotion

ARM_DOF = 6
#: Name of the grasp frame G the controller's arm plant carries on tool0.
GRASP_FRAME = "grasp"


# ---------------------------------------------------------------------------------
# Values on the ports and in the state
# ---------------------------------------------------------------------------------
def _is_identity(X: np.ndarray) -> bool:
    return bool(np.abs(np.asarray(X) - np.eye(4)).max() <= 1e-12)


class _Immutable:
    """Frozen values shared, not copied, when Drake clones an abstract value (it deep-copies
    Python values: a schedule of trajectories at every update otherwise)."""

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self


@dc.dataclass(frozen=True)
class MotionBatch(_Immutable):
    """Motions handed over on the `motions` input port.

    The controller takes a batch once, when its `serial` differs from the last one taken,
    and appends its motions to the schedule (the first starts when the arm is free).
    The port also takes a plain list (or tuple) of TimedMotions, read as the append-only
    list of every motion released so far: the controller takes the entries it has not
    taken yet."""

    serial: int = 0
    motions: tuple = ()


@dc.dataclass(frozen=True)
class GraspCorrection(_Immutable):
    """A Cartesian correction of the grasp frame on the `grasp_correction` input port.

    X_WG_commanded = X_delta @ X_WG_planned (4x4, in W); identity clears it. Taken once per
    `serial`, reached over `ramp_time` s."""

    serial: int = 0
    X_delta: np.ndarray = dc.field(default_factory=lambda: np.eye(4))
    ramp_time: float = 0.3


@dc.dataclass(frozen=True)
class ScheduledMotion(_Immutable):
    """A motion of the schedule and the simulation time it starts at."""

    index: int
    motion: TimedMotion
    t_start: float

    @property
    def t_end(self) -> float:
        return self.t_start + self.motion.duration


@dc.dataclass(frozen=True)
class ControllerStatus(_Immutable):
    """What the controller is doing at a time (the `status` output)."""

    index: int  # schedule index of the motion playing (or last played); -1 before any
    label: str
    kind: str
    move_index: int | None
    phase: str  # phase of the motion at this time ('' when idle)
    t_motion: float  # time into that motion, s
    pending: int  # scheduled motions not yet started
    done: bool  # nothing playing, nothing pending, no correction moving the arm
    correcting: bool  # the arm follows differential IK (a correction is set or ramping)
    error: str = ""  # why the last batch or correction from a port was refused


@dc.dataclass(frozen=True)
class _Correction(_Immutable):
    """The correction ramp: from X_from to X_to (4x4) over [t0, t1], smooth-stepped."""

    X_from: np.ndarray
    X_to: np.ndarray
    t0: float
    t1: float
    from_identity: bool = dc.field(init=False)
    to_identity: bool = dc.field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "from_identity", _is_identity(self.X_from))
        object.__setattr__(self, "to_identity", _is_identity(self.X_to))

    def at(self, t: float) -> RigidTransform:
        if t >= self.t1:
            return RigidTransform(self.X_to)
        if t <= self.t0:
            return RigidTransform(self.X_from)
        s = (t - self.t0) / (self.t1 - self.t0)
        s = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))  # quintic smooth step
        a, b = RigidTransform(self.X_from), RigidTransform(self.X_to)
        quat = a.rotation().ToQuaternion().slerp(s, b.rotation().ToQuaternion())
        p = (1.0 - s) * a.translation() + s * b.translation()
        return RigidTransform(RotationMatrix(Quaternion(quat.wxyz() / np.linalg.norm(quat.wxyz()))), p)

    def active(self, t: float, settle: float) -> bool:
        """True while the arm follows differential IK: a correction is set, or is still
        ramping out (plus `settle` s for the integrator to meet the planned joints)."""
        return not self.to_identity or (not self.from_identity and t < self.t1 + settle)


_NO_CORRECTION = _Correction(np.eye(4), np.eye(4), 0.0, 0.0)


@dc.dataclass(frozen=True)
class _PlayerState(_Immutable):
    schedule: tuple[ScheduledMotion, ...] = ()
    batch_serial: int = 0
    list_taken: int = 0  # entries taken from a plain list on the motions port
    correction_serial: int = 0
    correction: _Correction = _NO_CORRECTION
    error: str = ""


# ---------------------------------------------------------------------------------
# The player
# ---------------------------------------------------------------------------------
class MotionPlayer(LeafSystem):
    """Plays a schedule of timed motions; see the module docstring.

    inputs   motions (MotionBatch, or a growing list of TimedMotion), grasp_correction (GraspCorrection),
             diffik_position (6,) the differential-IK joints (from the integrator)
    outputs  {arm}.position (6,)  the joints to command: planned, or differential IK while correcting
             gripper.position (1,), gripper.tilt (1,)
             {arm}.position_planned (6,)  the schedule's joints
             X_WG_desired (RigidTransform)  corrected planned pose of G, `lookahead` s ahead
             robot_state (12,), use_robot_state (bool)  keep the integrator on the planned joints
                                                         while no correction is active
             status (ControllerStatus)

    `arm` is the arm's model instance name, the prefix of its ports (the scenario's `arm`,
    as the station names its ports). `arm_plant` is an arm-only plant (6 positions) with
    the grasp frame `frame_E`; the player evaluates forward kinematics on a private context of it (scratch memory: every
    output stays a function of state, inputs and time).
    """

    def __init__(self, arm_plant: MultibodyPlant, frame_E: Frame, q0: Sequence[float], opening0: float,
                 tilt0: float = 0.0, *, update_period: float = 0.01, lookahead: float = 0.002,
                 settle: float = 0.02, continuity_tolerance: float = 1e-3,
                 max_correction: tuple[float, float] = (0.02, math.radians(10.0)), arm: str | None = None):
        super().__init__()
        self.arm = arm or arm_model_name(arm_plant)
        if arm_plant.num_positions() != ARM_DOF:
            raise ConfigError(f"MotionPlayer: arm plant has {arm_plant.num_positions()} positions, needs {ARM_DOF}")
        self._q0 = _vector(q0, ARM_DOF, "MotionPlayer q0")
        self._opening0 = float(opening0)
        self._tilt0 = float(tilt0)
        self._plant = arm_plant
        self._frame_E = frame_E
        self._fk_context = arm_plant.CreateDefaultContext()
        self._lookahead = float(lookahead)
        self._settle = float(settle)
        self._tolerance = float(continuity_tolerance)
        self._max_correction = (float(max_correction[0]), float(max_correction[1]))

        self._state = self.DeclareAbstractState(AbstractValue.Make(_PlayerState()))
        self.DeclareAbstractInputPort("motions", AbstractValue.Make(MotionBatch()))
        self.DeclareAbstractInputPort("grasp_correction", AbstractValue.Make(GraspCorrection()))
        self.DeclareVectorInputPort("diffik_position", ARM_DOF)
        on_state = {self.all_state_ticket(), self.time_ticket()}
        self.DeclareVectorOutputPort(f"{self.arm}.position", ARM_DOF, self._calc_position,
                                     prerequisites_of_calc=on_state | {self.input_port_ticket(
                                         self.GetInputPort("diffik_position").get_index())})
        self.DeclareVectorOutputPort("gripper.position", 1, self._calc_opening, prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort("gripper.tilt", 1, self._calc_tilt, prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort(f"{self.arm}.position_planned", ARM_DOF, self._calc_planned,
                                     prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("X_WG_desired", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_X_WG_desired, prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort("robot_state", 2 * ARM_DOF, self._calc_robot_state,
                                     prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("use_robot_state", lambda: AbstractValue.Make(True),
                                       self._calc_use_robot_state, prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(_idle_status()),
                                       self._calc_status, prerequisites_of_calc=on_state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(update_period, 0.0, self._update)

    # ---- state helpers -----------------------------------------------------------
    def _get(self, context: Context) -> _PlayerState:
        return context.get_abstract_state(self._state).get_value()

    def _put(self, context: Context, value: _PlayerState) -> None:
        context.get_mutable_abstract_state(self._state).set_value(value)

    @staticmethod
    def _active(schedule: tuple[ScheduledMotion, ...], t: float) -> ScheduledMotion | None:
        """The motion playing at t, else the last one that ended before t (None if none)."""
        for sm in reversed(schedule):
            if sm.t_start <= t:
                return sm
        return None

    def _command(self, state: _PlayerState, t: float) -> tuple[np.ndarray, float, float]:
        """Planned (q, opening, tilt) at time t."""
        sm = self._active(state.schedule, t)
        if sm is None:
            return self._q0, self._opening0, self._tilt0
        m = sm.motion
        s = min(max(t - sm.t_start, 0.0), m.duration)
        return (m.q.value(m.q.start_time() + s).ravel(), float(m.opening.value(m.opening.start_time() + s)[0, 0]),
                float(m.tilt.value(m.tilt.start_time() + s)[0, 0]))

    def _end_command(self, state: _PlayerState) -> tuple[np.ndarray, float, float]:
        if not state.schedule:
            return self._q0, self._opening0, self._tilt0
        return self._command(state, state.schedule[-1].t_end)

    def forward_kinematics(self, q: Sequence[float]) -> RigidTransform:
        """X_WG of the arm plant at joints q."""
        self._plant.SetPositions(self._fk_context, np.asarray(q, dtype=float))
        return self._frame_E.CalcPoseInWorld(self._fk_context)

    # ---- outputs -----------------------------------------------------------------
    def _calc_planned(self, context, output):
        output.SetFromVector(self._command(self._get(context), context.get_time())[0])

    def _calc_position(self, context, output):
        state, t = self._get(context), context.get_time()
        if state.correction.active(t, self._settle):
            output.SetFromVector(self.GetInputPort("diffik_position").Eval(context))
        else:
            output.SetFromVector(self._command(state, t)[0])

    def _calc_opening(self, context, output):
        output.SetFromVector([self._command(self._get(context), context.get_time())[1]])

    def _calc_tilt(self, context, output):
        output.SetFromVector([self._command(self._get(context), context.get_time())[2]])

    def _calc_X_WG_desired(self, context, output):
        state = self._get(context)
        t = context.get_time() + self._lookahead
        X_WG = self.forward_kinematics(self._command(state, t)[0])
        output.set_value(state.correction.at(t) @ X_WG)

    def _calc_robot_state(self, context, output):
        q = self._command(self._get(context), context.get_time())[0]
        output.SetFromVector(np.concatenate([q, np.zeros(ARM_DOF)]))

    def _calc_use_robot_state(self, context, output):
        output.set_value(not self._get(context).correction.active(context.get_time(), self._settle))

    def _calc_status(self, context, output):
        output.set_value(self._status(self._get(context), context.get_time()))

    def _status(self, state: _PlayerState, t: float) -> ControllerStatus:
        correcting = state.correction.active(t, self._settle)
        sm = self._active(state.schedule, t)
        pending = sum(1 for s in state.schedule if s.t_start > t)
        if sm is None:
            return dc.replace(_idle_status(), pending=pending, done=pending == 0 and not correcting,
                              correcting=correcting, error=state.error)
        s = min(t - sm.t_start, sm.motion.duration)
        playing = t < sm.t_end
        return ControllerStatus(
            index=sm.index, label=sm.motion.label, kind=sm.motion.kind, move_index=sm.motion.move_index,
            phase=sm.motion.phase_at(s) if playing else "", t_motion=s, pending=pending,
            done=not playing and pending == 0 and not correcting, correcting=correcting, error=state.error)

    # ---- the periodic update: take what arrives on the input ports ------------------
    def _update(self, context, state):
        t = context.get_time()
        value = self._get(context)
        port = self.GetInputPort("motions")
        if port.HasValue(context):
            batch = port.Eval(context)
            if isinstance(batch, (list, tuple)):
                if len(batch) > value.list_taken:
                    try:
                        schedule = self._extend(value, batch[value.list_taken:], t)
                        value = dc.replace(value, schedule=schedule, list_taken=len(batch), error="")
                    except PlanningError as e:
                        value = dc.replace(value, list_taken=len(batch), error=str(e))
            elif batch.serial != value.batch_serial:
                try:
                    schedule = self._extend(value, batch.motions, t)
                    value = dc.replace(value, schedule=schedule, batch_serial=batch.serial, error="")
                except PlanningError as e:
                    value = dc.replace(value, batch_serial=batch.serial, error=str(e))
        port = self.GetInputPort("grasp_correction")
        if port.HasValue(context):
            request = port.Eval(context)
            if request.serial != value.correction_serial:
                try:
                    correction = self._new_correction(value, request.X_delta, request.ramp_time, t)
                    value = dc.replace(value, correction=correction, correction_serial=request.serial, error="")
                except PlanningError as e:
                    value = dc.replace(value, correction_serial=request.serial, error=str(e))
        state.get_mutable_abstract_state(self._state).set_value(value)
        return EventStatus.Succeeded()

    def _extend(self, value: _PlayerState, motions: Iterable[TimedMotion], t: float) -> tuple[ScheduledMotion, ...]:
        """The schedule with `motions` appended (PlanningError if one does not start where
        the previous one ends)."""
        schedule = list(value.schedule)
        q_end = self._end_command(value)[0]
        t_next = max(t, schedule[-1].t_end if schedule else t)
        for motion in motions:
            if not isinstance(motion, TimedMotion):
                raise PlanningError(f"controller: a motion must be a TimedMotion, got {type(motion).__name__}")
            if motion.q.rows() != ARM_DOF or motion.opening.rows() != 1 or motion.tilt.rows() != 1:
                raise PlanningError(f"controller: {motion.label}: q must have {ARM_DOF} rows, opening and tilt 1")
            q_start = motion.q.value(motion.q.start_time()).ravel()
            jump = float(np.abs(q_start - q_end).max())
            if jump > self._tolerance:
                raise PlanningError(
                    f"controller: {motion.label} starts {jump:.4f} rad from where the arm will be "
                    f"(joint {int(np.abs(q_start - q_end).argmax()) + 1}); motions must join up")
            schedule.append(ScheduledMotion(len(schedule), motion, t_next))
            t_next += motion.duration
            q_end = motion.q.value(motion.q.end_time()).ravel()
        return tuple(schedule)

    def _new_correction(self, value: _PlayerState, X_delta, ramp_time: float, t: float) -> _Correction:
        X = np.asarray(X_delta.GetAsMatrix4() if isinstance(X_delta, RigidTransform) else X_delta, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise PlanningError(f"controller: a grasp correction must be a finite 4x4 transform, got shape {X.shape}")
        X = RigidTransform(RotationMatrix.ProjectToRotationMatrix(X[:3, :3]), X[:3, 3]).GetAsMatrix4()
        distance = float(np.linalg.norm(X[:3, 3]))
        angle = float(RotationMatrix(X[:3, :3]).ToAngleAxis().angle())
        max_p, max_a = self._max_correction
        if distance > max_p or angle > max_a:
            raise PlanningError(
                f"controller: grasp correction of {distance * 1e3:.1f} mm / {math.degrees(angle):.1f} deg exceeds "
                f"the {max_p * 1e3:.0f} mm / {math.degrees(max_a):.0f} deg a differential-IK correction may make")
        if not ramp_time > 0.0:
            raise PlanningError(f"controller: grasp correction ramp_time must be > 0, got {ramp_time}")
        X_now = value.correction.at(t).GetAsMatrix4()
        return _Correction(X_now, X, t, t + float(ramp_time))

    # ---- open-loop use: called between simulator steps on the system's context ------
    def enqueue(self, context: Context, motions: TimedMotion | Iterable[TimedMotion]) -> list[ScheduledMotion]:
        """Appends motions to the schedule (the first starts when the arm is free, not
        before the context's time); returns their schedule entries. PlanningError if a
        motion does not start where the previous one ends."""
        if isinstance(motions, TimedMotion):
            motions = [motions]
        value = self._get(context)
        schedule = self._extend(value, list(motions), context.get_time())
        self._put(context, dc.replace(value, schedule=schedule))
        return list(schedule[len(value.schedule):])

    def set_correction(self, context: Context, X_delta, ramp_time: float = 0.3) -> None:
        """Sets the grasp-frame correction X_delta (4x4 or RigidTransform, in W), reached
        over ramp_time s from the context's time; identity clears it."""
        value = self._get(context)
        self._put(context, dc.replace(value, correction=self._new_correction(
            value, X_delta, ramp_time, context.get_time())))

    def schedule(self, context: Context) -> tuple[ScheduledMotion, ...]:
        """Every motion scheduled so far, played or not, with its start time."""
        return self._get(context).schedule

    def final_command(self, context: Context) -> tuple[np.ndarray, float, float]:
        """(q, opening, tilt) the schedule ends at: where the next motion must start."""
        return self._end_command(self._get(context))

    def status(self, context: Context) -> ControllerStatus:
        return self._status(self._get(context), context.get_time())


def _idle_status() -> ControllerStatus:
    return ControllerStatus(index=-1, label="", kind="", move_index=None, phase="", t_motion=0.0,
                            pending=0, done=True, correcting=False)


def _vector(values, n: int, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).ravel()
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ConfigError(f"{what}: needs {n} finite values, got {np.asarray(values).tolist()}")
    return v


# ---------------------------------------------------------------------------------
# The arm plant and the controller Diagram
# ---------------------------------------------------------------------------------
def make_arm_plant(scenario, arm_name: str | None = None) -> MultibodyPlant:
    """An arm-only plant (6 positions, no gripper joints, no blocks) for differential IK:
    the scenario's directives for `arm_name` (default: the scenario's `arm`; its model and
    welds) and a frame `grasp` on tool0 at the gripper's X_FG, so that its grasp frame
    coincides with the station's."""
    from soma_drake.models.grippers import X_FG
    from soma_drake.models.paths import add_package

    arm_name = arm_name or scenario.arm
    directives = [d for d in scenario.directives
                  if (d.add_model is not None and d.add_model.name == arm_name)
                  or (d.add_weld is not None and d.add_weld.child.startswith(f"{arm_name}::"))]
    if not any(d.add_model is not None for d in directives):
        raise ConfigError(f"scenario directives: no model named {arm_name!r} for the controller")
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    add_package(parser)
    ProcessModelDirectives(ModelDirectives(directives=directives), plant, parser)
    arm = plant.GetModelInstanceByName(arm_name)
    tool0 = plant.GetFrameByName("tool0", arm)
    plant.AddFrame(FixedOffsetFrame(GRASP_FRAME, tool0, X_FG(scenario.gripper_config())))
    plant.Finalize()
    if plant.num_positions() != ARM_DOF:
        raise ConfigError(f"scenario model {arm_name!r}: {plant.num_positions()} joint positions, the "
                          f"controller drives {ARM_DOF}")
    return plant


def arm_model_name(plant: MultibodyPlant) -> str:
    """The name of the model instance holding the plant's joints (an arm-only plant's arm)."""
    names = {plant.GetModelInstanceName(plant.get_joint(j).model_instance()) for j in plant.GetJointIndices()
             if plant.get_joint(j).num_positions() > 0}
    if len(names) != 1:
        raise ConfigError(f"arm plant: joints in {len(names)} model instances ({', '.join(sorted(names))}); "
                          "name the arm")
    return names.pop()


def diff_ik_parameters(plant: MultibodyPlant, limits: ArmLimits,
                       time_step: float) -> DifferentialInverseKinematicsParameters:
    """Differential-IK parameters for the 6-joint arm: the plant's joint range, the
    `ArmLimits` speeds, the full 6-D pose of G tracked (no null space to centre)."""
    params = DifferentialInverseKinematicsParameters(plant.num_positions(), plant.num_velocities())
    params.set_time_step(time_step)
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    params.set_joint_position_limits((lower, upper))
    v = _vector(limits.joint_velocity, ARM_DOF, "ArmLimits.joint_velocity")
    params.set_joint_velocity_limits((-v, v))
    params.set_nominal_joint_position(np.clip(np.zeros(ARM_DOF), lower, upper))
    return params


class MotionController(Diagram):
    """MotionPlayer + DifferentialInverseKinematicsIntegrator, wired (see the module docstring).

    inputs   motions (MotionBatch or a growing list of TimedMotion), grasp_correction (GraspCorrection)
    outputs  {arm}.position, gripper.position, gripper.tilt, {arm}.position_planned, status

    `arm` names the arm ports as the station does (the scenario's `arm`). The methods take
    the root context of the simulation the controller is part of.
    """

    def __init__(self, arm_plant: MultibodyPlant, q0: Sequence[float], opening0: float, tilt0: float = 0.0, *,
                 limits: ArmLimits | None = None, time_step: float = 0.002, update_period: float = 0.01,
                 arm: str | None = None):
        super().__init__()
        self.arm = arm = arm or arm_model_name(arm_plant)
        self.limits = limits or ArmLimits()
        self.arm_plant = arm_plant
        frame_E = arm_plant.GetFrameByName(GRASP_FRAME)
        builder = DiagramBuilder()
        self.player = builder.AddNamedSystem("player", MotionPlayer(
            arm_plant, frame_E, q0, opening0, tilt0, update_period=update_period, lookahead=time_step,
            settle=10 * time_step, arm=arm))
        self.diff_ik = builder.AddNamedSystem("diff_ik", DifferentialInverseKinematicsIntegrator(
            arm_plant, frame_E, time_step, diff_ik_parameters(arm_plant, self.limits, time_step)))
        builder.Connect(self.player.GetOutputPort("X_WG_desired"), self.diff_ik.GetInputPort("X_AE_desired"))
        builder.Connect(self.player.GetOutputPort("robot_state"), self.diff_ik.GetInputPort("robot_state"))
        builder.Connect(self.player.GetOutputPort("use_robot_state"), self.diff_ik.GetInputPort("use_robot_state"))
        builder.Connect(self.diff_ik.GetOutputPort("joint_positions"), self.player.GetInputPort("diffik_position"))
        for name in ("motions", "grasp_correction"):
            builder.ExportInput(self.player.GetInputPort(name), name)
        for name in (f"{arm}.position", "gripper.position", "gripper.tilt", f"{arm}.position_planned", "status"):
            builder.ExportOutput(self.player.GetOutputPort(name), name)
        builder.BuildInto(self)
        self.set_name("motion_controller")

    def _player_context(self, root_context: Context) -> Context:
        return self.player.GetMyMutableContextFromRoot(root_context)

    def enqueue(self, root_context: Context, motions) -> list[ScheduledMotion]:
        """See MotionPlayer.enqueue."""
        return self.player.enqueue(self._player_context(root_context), motions)

    def set_correction(self, root_context: Context, X_delta, ramp_time: float = 0.3) -> None:
        """See MotionPlayer.set_correction."""
        self.player.set_correction(self._player_context(root_context), X_delta, ramp_time)

    def clear_correction(self, root_context: Context, ramp_time: float = 0.3) -> None:
        self.player.set_correction(self._player_context(root_context), np.eye(4), ramp_time)

    def schedule(self, root_context: Context) -> tuple[ScheduledMotion, ...]:
        return self.player.schedule(self._player_context(root_context))

    def status(self, root_context: Context) -> ControllerStatus:
        return self.player.status(self._player_context(root_context))

    def go_home(self, root_context: Context, q_home: Sequence[float], label: str = "home") -> ScheduledMotion:
        """Schedules a joint-space go-home from where the schedule ends (see go_home_motion)."""
        q, opening, tilt = self.player.final_command(self._player_context(root_context))
        motion = go_home_motion(q, q_home, self.limits, opening=opening, tilt=tilt, label=label,
                                forward_kinematics=self.player.forward_kinematics)
        return self.enqueue(root_context, motion)[0]


def make_motion_controller(scenario, *, limits: ArmLimits | None = None,
                           update_period: float = 0.01) -> MotionController:
    """A MotionController for the scenario's arm (`scenario.arm`, whose name its ports carry)
    and gripper, starting from its initial joints with the gripper open; differential IK at
    the arm driver's control period."""
    driver = scenario.model_drivers.get(scenario.arm)
    period = getattr(driver, "control_period", 0.002)
    return MotionController(make_arm_plant(scenario), scenario.arm_initial_q(), scenario.gripper_config().max_opening,
                            0.0, limits=limits, time_step=period, update_period=update_period, arm=scenario.arm)


def make_controlled_station(scenario, meshcat=None, *, block_up_axes: dict | None = None):
    """The scenario's station and a MotionController for its arm and gripper, wired in one
    Diagram, and its Simulator (the scenario's simulator_config): (simulator, station,
    controller). Open-loop entry points then enqueue motions on the controller.
    `block_up_axes`: see `station.sim_station.add_station_models`."""
    from soma_drake.station.sim_station import make_simulator, make_station

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(scenario, meshcat=meshcat, block_up_axes=block_up_axes))
    controller = builder.AddNamedSystem("controller", make_motion_controller(scenario, limits=scenario.arm_limits))
    connect_to_station(builder, controller, station)
    return make_simulator(builder.Build(), scenario), station, controller


def connect_to_station(builder: DiagramBuilder, controller: MotionController, station) -> None:
    """Wires the controller's commands into the station's {arm}.position, gripper.position
    and (2-DOF gripper) gripper.tilt inputs (the arm the controller was made for)."""
    port = f"{controller.arm}.position"
    if not station.HasInputPort(port):
        raise ConfigError(f"connect_to_station: the station has no input {port!r}; the controller drives "
                          f"arm {controller.arm!r}")
    builder.Connect(controller.GetOutputPort(port), station.GetInputPort(port))
    builder.Connect(controller.GetOutputPort("gripper.position"), station.GetInputPort("gripper.position"))
    if station.HasInputPort("gripper.tilt"):
        builder.Connect(controller.GetOutputPort("gripper.tilt"), station.GetInputPort("gripper.tilt"))


# ---------------------------------------------------------------------------------
# Go home
# ---------------------------------------------------------------------------------
#: Peak speed and acceleration of the minimum-jerk profile s(u) = 10u^3 - 15u^4 + 6u^5 on
#: u in [0, 1], per unit of distance and time: 15/8 and 10/sqrt(3).
_MJ_PEAK_SPEED = 15.0 / 8.0
_MJ_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def go_home_motion(q_start: Sequence[float], q_home: Sequence[float], limits: ArmLimits | None = None, *,
                   opening: float, tilt: float = 0.0, label: str = "home", min_duration: float = 0.2,
                   forward_kinematics=None) -> TimedMotion:
    """A joint-space go-home from q_start to q_home: a minimum-jerk straight line in joint
    space (rest to rest), as short as the slowest joint allows under `limits`; the
    gripper holds its opening and tilt. A straight joint line between two configurations
    inside the joint box stays inside it; the caller verifies it against collisions like
    every other motion. `forward_kinematics(q) -> RigidTransform` gives path_length."""
    limits = limits or ArmLimits()
    q0 = _vector(q_start, ARM_DOF, "go_home q_start")
    q1 = _vector(q_home, ARM_DOF, "go_home q_home")
    v = _vector(limits.joint_velocity, ARM_DOF, "ArmLimits.joint_velocity")
    a = _vector(limits.joint_acceleration, ARM_DOF, "ArmLimits.joint_acceleration")
    if np.any(v <= 0) or np.any(a <= 0):
        raise ConfigError(f"ArmLimits: joint velocity and acceleration limits must be > 0, got {v}, {a}")
    d = np.abs(q1 - q0)
    T = float(max(min_duration, np.max(_MJ_PEAK_SPEED * d / v), np.max(np.sqrt(_MJ_PEAK_ACCEL * d / a))))
    # q(t) is a quintic in t: the Lagrange polynomial through six samples is exactly it.
    u = np.linspace(0.0, 1.0, 6)
    s = u ** 3 * (10.0 + u * (-15.0 + 6.0 * u))
    samples = np.array([q0 + si * (q1 - q0) for si in s]).T  # one column per sample time
    q = PiecewisePolynomial.LagrangeInterpolatingPolynomial(list(u * T), samples)
    hold = PiecewisePolynomial.ZeroOrderHold([0.0, T], np.array([[opening, opening]]))
    tilt_traj = PiecewisePolynomial.ZeroOrderHold([0.0, T], np.array([[tilt, tilt]]))
    path_length = 0.0
    if forward_kinematics is not None:
        points = np.array([forward_kinematics(q.value(t).ravel()).translation() for t in np.linspace(0.0, T, 51)])
        path_length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    return TimedMotion(label=label, kind="home", move_index=None, q=q, opening=hold, tilt=tilt_traj,
                       phases=(Phase("home", 0.0, T),), path_length=path_length)


__all__ = ["MotionBatch", "GraspCorrection", "ScheduledMotion", "ControllerStatus", "MotionPlayer",
           "MotionController", "make_arm_plant", "make_motion_controller", "connect_to_station",
           "diff_ik_parameters", "go_home_motion"]
