"""The UR5e through ur_rtde: a LeafSystem that streams servoJ and reads the robot back.

All network I/O happens in one periodic unrestricted update at the controller rate
(`UrRtdeDriver.frequency`): it reads the robot (joints, speeds, target torques, safety
and program state, the controller's timestamp) into abstract state, checks the command
on `position` against the joint, speed, acceleration, tracking and workspace limits, and
only then sends it with `servoJ`. Outputs are functions of that state only.

A protective stop, an emergency stop, a stopped control script (e.g. by the robot's RTDE
watchdog), a lost connection (ur_rtde reports it, or the robot's timestamp stops
advancing for `stale_timeout` s) or a refused command halt the driver: it sends nothing
more (`servoStop` after a refused command; in the other cases the robot has stopped
already, or its RTDE watchdog stops it once the servoJ stream ends), shows the halt on `status`, and raises
`DriverError` with the reason at its next update (one period later), so a simulation
stops within a period instead of hanging. `close()` sends `servoStop` and `stopScript`
and disconnects (also at interpreter exit).

Holding while the diagram is paused: the closed loop plans and perceives inside discrete
updates that block the whole diagram for up to seconds of wall time, so this update is
not called and the servoJ stream stops -- the robot's RTDE watchdog would stop the
script. Two things keep it running. (1) The closed loop pauses while the arm is
commanded at rest: once the commanded speed has been below `REST_SPEED` for `REST_AFTER`
s the driver sets the robot's watchdog to `rest_watchdog_frequency` (a hung process still stops the script,
later), and sets `watchdog_frequency` again before it sends the next command that moves.
This needs no thread, so it also covers the calls that hold Python's GIL (a VTK render
of the label image holds it for ~0.06 s, its first for ~0.16 s). (2) After half a
watchdog period without an update (once streaming has started) a
background thread streams servoJ at the last command sent, at the driver's rate: the
robot stands at the commanded position (in the closed loop the arm is at rest while the
planner works). It checks the robot at every step; a safety stop, a lost connection or a
refused servoJ ends the hold and becomes the driver's halt at its next update. The hold
lasts at most `max_hold` s (a hung process must not keep the robot's script alive); then
the thread stops streaming, the robot's watchdog stops the script and the next update
halts. Every control call is made under one lock (ur_rtde's interfaces are not
thread-safe). `status.holds` / `status.held_s` count the holds and their total time.

ur_rtde is the optional `hardware` extra; it is imported when a driver connects.
"""

from __future__ import annotations

import atexit
import dataclasses as dc
import logging
import math
import threading
import time
import weakref

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from soma_drake.errors import ConfigError, DriverError
from soma_drake.station.hardware.configs import UrRtdeDriver
from soma_drake.station.hardware.extras import import_extra

log = logging.getLogger(__name__)

N = 6
#: RTDE outputs the driver reads (every one is a RobotState variable of ur_rtde).
RECEIVE_VARIABLES = ["timestamp", "actual_q", "actual_qd", "target_moment", "robot_mode", "safety_mode",
                     "safety_status_bits", "runtime_state", "robot_status_bits"]
_PROTECTIVE_BIT, _ESTOP_BITS = 1 << 2, (1 << 5) | (1 << 6) | (1 << 7)
#: The commanded joint speed below which the command is at rest, rad/s, and how long it must
#: stay there before the watchdog is relaxed, s (not at the start of a motion, which begins
#: below that speed: each change of the watchdog is a blocking round trip to the robot). In the
#: closed loop the planner waits for the arm to arrive (station.hardware.arrival), longer than this.
REST_SPEED = 0.01
REST_AFTER = 0.05
_PLAYING = 2


@dc.dataclass(frozen=True)
class UrStatus:
    """What the arm driver knows of the robot (the `status` output)."""

    connected: bool = False
    program_running: bool = False
    protective_stop: bool = False
    emergency_stop: bool = False
    halted: bool = False
    robot_time: float = 0.0  # the controller's timestamp, s
    commands_sent: int = 0
    holds: int = 0  # pauses of the diagram the driver held the arm through
    held_s: float = 0.0  # their total wall time, s
    error: str = ""

    def __deepcopy__(self, memo):
        return self


@dc.dataclass(frozen=True)
class _ArmState:
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    q_sent: np.ndarray  # last command sent (measured q before any)
    v_sent: np.ndarray  # its rate
    status: UrStatus

    def __deepcopy__(self, memo):
        return self


def check_limits(config: UrRtdeDriver, where: str) -> None:
    """Raises ConfigError naming the first bad field of an UrRtdeDriver config."""
    if not isinstance(config.host, str) or not config.host.strip():
        raise ConfigError(f"{where}.host: give the robot's address (e.g. 192.168.1.10)")
    if not (math.isfinite(config.frequency) and 1.0 <= config.frequency <= 500.0):
        raise ConfigError(f"{where}.frequency must be in [1, 500] Hz, got {config.frequency}")
    for name in ("joint_velocity", "joint_acceleration", "joint_lower", "joint_upper"):
        values = getattr(config, name)
        if len(values) != N or not all(math.isfinite(v) for v in values):
            raise ConfigError(f"{where}.{name} must be {N} finite numbers, got {values}")
    if any(v <= 0 for v in config.joint_velocity + config.joint_acceleration):
        raise ConfigError(f"{where}: joint_velocity and joint_acceleration must be > 0")
    if any(lo >= hi for lo, hi in zip(config.joint_lower, config.joint_upper)):
        raise ConfigError(f"{where}: every joint_lower must be below its joint_upper")
    w = config.workspace
    if len(w) != 6 or not all(math.isfinite(v) for v in w) or w[0] >= w[1] or w[2] >= w[3] or w[4] >= w[5]:
        raise ConfigError(f"{where}.workspace must be [x_min, x_max, y_min, y_max, z_min, z_max], got {w}")
    if len(config.tcp_offset) != 6 or len(config.payload_cog) != 3:
        raise ConfigError(f"{where}: tcp_offset needs 6 numbers and payload_cog 3")
    if not 0.0 <= config.payload <= 5.0:
        raise ConfigError(f"{where}.payload must be in [0, 5] kg (the UR5e's rating), got {config.payload}")
    if config.rest_watchdog_frequency > config.watchdog_frequency:
        raise ConfigError(f"{where}.rest_watchdog_frequency ({config.rest_watchdog_frequency} Hz) must not be above "
                          f"watchdog_frequency ({config.watchdog_frequency} Hz)")
    if not 0.03 <= config.lookahead_time <= 0.2:
        raise ConfigError(f"{where}.lookahead_time must be in [0.03, 0.2] s, got {config.lookahead_time}")
    if not 100.0 <= config.gain <= 2000.0:
        raise ConfigError(f"{where}.gain must be in [100, 2000], got {config.gain}")
    for name in ("watchdog_frequency", "stale_timeout", "max_tracking_error", "max_start_distance",
                 "connect_timeout", "max_hold", "rest_watchdog_frequency"):
        if not (math.isfinite(getattr(config, name)) and getattr(config, name) > 0):
            raise ConfigError(f"{where}.{name} must be a positive number, got {getattr(config, name)}")


def command_fault(config: UrRtdeDriver, q, q_prev, v_prev, q_measured, dt: float) -> str:
    """Why joint command q may not be sent ('' if it may): joint range, speed and
    acceleration from the previous command (q_prev, its rate v_prev, dt s before),
    distance from the measured joints (None: not checked), tool0 workspace."""
    from soma_drake.motion.ur_ik import UR5E, fk_tool0

    q = np.asarray(q, float).ravel()
    lower, upper = np.array(config.joint_lower), np.array(config.joint_upper)
    vmax, amax = np.array(config.joint_velocity), np.array(config.joint_acceleration)
    if q.shape != (N,) or not np.all(np.isfinite(q)):
        return f"command {np.round(q, 4).tolist()} is not {N} finite joint angles"
    bad = np.flatnonzero((q < lower) | (q > upper))
    if bad.size:
        j = int(bad[0])
        return f"command joint {j + 1} = {q[j]:.4f} rad is outside its range [{lower[j]:.4f}, {upper[j]:.4f}]"
    v = (q - q_prev) / dt
    bad = np.flatnonzero(np.abs(v) > vmax * (1 + 1e-6))
    if bad.size:
        j = int(bad[0])
        return f"command joint {j + 1} moves at {abs(v[j]):.3f} rad/s, above its limit {vmax[j]:.3f}"
    a = (v - v_prev) / dt
    bad = np.flatnonzero(np.abs(a) > amax * (1 + 1e-6))
    if bad.size:
        j = int(bad[0])
        return f"command joint {j + 1} accelerates at {abs(a[j]):.1f} rad/s^2, above its limit {amax[j]:.1f}"
    if q_measured is not None:
        err = np.abs(q - q_measured)
        if err.max() > config.max_tracking_error:
            j = int(err.argmax())
            return (f"command joint {j + 1} is {err[j]:.3f} rad from the measured joints, more than "
                    f"max_tracking_error {config.max_tracking_error}")
    _, p = fk_tool0(UR5E, q)
    w = config.workspace
    if not (w[0] <= p[0] <= w[1] and w[2] <= p[1] <= w[3] and w[4] <= p[2] <= w[5]):
        return (f"command puts tool0 at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (base frame), outside the "
                f"workspace {w}")
    return ""


class UrRtdeSystem(LeafSystem):
    """The UR5e driver system (see the module docstring).

    input    position (6,) joint command, rad
    outputs  position_measured (6,), velocity_estimated (6,), state_estimated (12,),
             position_commanded (6,) the last command sent, torque_commanded (6,) the
             robot's target joint torques (N m), status (UrStatus)

    `q_initial` is what the outputs hold before the first read (the scenario's arm
    start). `raise_on_halt=False` leaves the halt on `status` only.
    """

    def __init__(self, config: UrRtdeDriver, q_initial, *, name: str = "ur5e", raise_on_halt: bool = True):
        super().__init__()
        check_limits(config, f"model_drivers.{name}")
        self.config = config
        self.name = name
        self.raise_on_halt = raise_on_halt
        self._period = 1.0 / config.frequency
        self._amax = np.array(config.joint_acceleration)
        self._control = None
        self._receive = None
        self._last_stamp = (-1.0, 0.0)  # (controller timestamp, monotonic time it changed)
        # The hold (see the module docstring): the lock guards every control call.
        self._lock = threading.RLock()
        self._hold_after = 0.5 / config.watchdog_frequency
        self._hold_thread = None
        self._hold_stop = threading.Event()
        self._last_update = time.monotonic()
        self._q_hold = None  # the last command sent (None: not streaming yet)
        self._hold_fault = ""
        self._holding_since = None
        self._holds = (0, 0.0)  # (holds, total s)
        self._watchdog = 0.0  # the watchdog frequency set on the robot (0: none yet)
        self._still = 0  # updates in a row whose command was at rest
        q0 = np.asarray(q_initial, float).ravel()
        if q0.shape != (N,):
            raise ConfigError(f"model_drivers.{name}: the arm's initial joints must be {N} values")
        initial = _ArmState(q0, np.zeros(N), np.zeros(N), q0, np.zeros(N), UrStatus())
        self._state = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareVectorInputPort("position", N)
        on_state = {self.abstract_state_ticket(self._state)}
        self.DeclareVectorOutputPort("position_measured", N, lambda c, o: o.SetFromVector(self._get(c).q),
                                     prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort("velocity_estimated", N, lambda c, o: o.SetFromVector(self._get(c).qd),
                                     prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort("state_estimated", 2 * N, lambda c, o: o.SetFromVector(
            np.concatenate([self._get(c).q, self._get(c).qd])), prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort("position_commanded", N, lambda c, o: o.SetFromVector(self._get(c).q_sent),
                                     prerequisites_of_calc=on_state)
        self.DeclareVectorOutputPort("torque_commanded", N, lambda c, o: o.SetFromVector(self._get(c).tau),
                                     prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(UrStatus()),
                                       lambda c, o: o.set_value(self._get(c).status), prerequisites_of_calc=on_state)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)
        atexit.register(_close_quietly, weakref.ref(self))

    # ---- connection ------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._control is not None

    def connect(self) -> None:
        """Opens the RTDE receive and control interfaces (uploading the control script),
        sets payload and TCP (the RTDE watchdog is armed by the first update, when the
        servoJ stream starts). DriverError naming the host if it cannot."""
        if self._control is not None:
            return
        rtde_receive = import_extra("rtde_receive", f"model_drivers.{self.name} (!UrRtdeDriver)")
        rtde_control = import_extra("rtde_control", f"model_drivers.{self.name} (!UrRtdeDriver)")
        host, freq = self.config.host, float(self.config.frequency)
        _check_reachable(host, self.config.connect_timeout, f"model_drivers.{self.name}")
        try:
            self._receive = rtde_receive.RTDEReceiveInterface(host, freq, RECEIVE_VARIABLES)
        except RuntimeError as e:
            raise DriverError(f"UR at {host}: RTDE receive interface failed ({_one_line(e)})") from None
        try:
            self._control = rtde_control.RTDEControlInterface(host, freq)
        except RuntimeError as e:
            self._disconnect_receive()
            raise DriverError(f"UR at {host}: RTDE control interface failed ({_one_line(e)})") from None
        c = self.config
        for what, ok in (("setPayload", lambda: self._control.setPayload(c.payload, list(c.payload_cog))),
                         ("setTcp", lambda: self._control.setTcp(list(c.tcp_offset)))):
            if not ok():
                reason = self._robot_fault() or "the control script refused it"
                self.close()
                raise DriverError(f"UR at {host}: {what} failed: {reason}")
        log.info("connected to the UR at %s (%g Hz)", host, freq)
        self._hold_stop.clear()
        self._hold_thread = threading.Thread(target=self._hold_loop, name=f"{self.name}.hold", daemon=True)
        self._hold_thread.start()

    def read_joints(self) -> np.ndarray:
        """The measured joints now (connects first); for checks outside a simulation."""
        self.connect()
        return np.array(self._receive.getActualQ())

    def close(self) -> None:
        """servoStop + stopScript, then disconnects; safe to call twice."""
        self._hold_stop.set()
        thread, self._hold_thread = self._hold_thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)
        with self._lock:
            self._close()

    def _close(self) -> None:
        control, self._control = self._control, None
        if control is not None:
            try:
                if control.isConnected() and control.isProgramRunning():
                    control.servoStop(self.config.joint_acceleration[0] / 4)
                    control.stopScript()
            except RuntimeError as e:
                log.warning("UR at %s: stopping on close failed: %s", self.config.host, _one_line(e))
            try:
                control.disconnect()
            except RuntimeError:
                pass
        self._disconnect_receive()

    def _disconnect_receive(self) -> None:
        receive, self._receive = self._receive, None
        if receive is not None:
            try:
                receive.disconnect()
            except RuntimeError:
                pass

    # ---- the hold ------------------------------------------------------------------------
    def _hold_loop(self) -> None:
        """The background thread: holds the arm while no update comes (module docstring)."""
        logged_expiry = False
        while not self._hold_stop.wait(self._period):
            with self._lock:
                idle = time.monotonic() - self._last_update
                if self._control is None or self._q_hold is None or self._hold_fault or idle < self._hold_after:
                    continue
                if self._holding_since is None:
                    self._holding_since = self._last_update
                    log.info("UR at %s: the diagram paused; holding the arm", self.config.host)
                if idle > self.config.max_hold:
                    if not logged_expiry:
                        log.error("UR at %s: no update for %.1f s (max_hold): the hold ends, the robot's watchdog "
                                  "stops the script", self.config.host, idle)
                        logged_expiry = True
                    continue
                logged_expiry = False
                try:
                    fault = self._robot_fault()
                    if not fault and not self._control.servoJ(self._q_hold, 0.0, 0.0, self._period,
                                                              self.config.lookahead_time, self.config.gain):
                        fault = "servoJ refused while holding: " + self._refusal_reason()
                except RuntimeError as e:
                    fault = f"lost the connection to the robot while holding ({_one_line(e)})"
                if fault:
                    log.error("UR at %s: hold ended: %s", self.config.host, fault)
                    self._hold_fault = fault

    def _end_hold(self, now: float) -> None:
        """At an update: closes the hold in progress (if any) into the counts."""
        if self._holding_since is not None:
            held = now - self._holding_since
            self._holds = (self._holds[0] + 1, self._holds[1] + held)
            log.info("UR at %s: resumed after a %.2f s hold", self.config.host, held)
            self._holding_since = None

    # ---- state helpers -------------------------------------------------------------------
    def _get(self, context) -> _ArmState:
        return context.get_abstract_state(self._state).get_value()

    def status(self, context) -> UrStatus:
        return self._get(context).status

    def _robot_fault(self) -> str:
        """Why the robot will not move now ('' if nothing is wrong), from the last data."""
        r = self._receive
        if r is None or not r.isConnected() or (self._control is not None and not self._control.isConnected()):
            return "lost the connection to the robot"
        bits = int(r.getSafetyStatusBits())
        if bits & _ESTOP_BITS:
            return "emergency stop"
        if bits & _PROTECTIVE_BIT:
            return "protective stop"
        if int(r.getRuntimeState()) != _PLAYING:
            return "the control script is not running (stopped by the robot, e.g. its RTDE watchdog)"
        now = time.monotonic()
        stamp = float(r.getTimestamp())
        if stamp != self._last_stamp[0]:
            self._last_stamp = (stamp, now)
        elif now - self._last_stamp[1] > self.config.stale_timeout:
            return f"no new data from the robot for {now - self._last_stamp[1]:.2f} s (lost connection)"
        return ""

    def _refusal_reason(self) -> str:
        """Why the robot refused a servoJ: the control and receive interfaces are two
        connections, so the receive side may learn of a safety stop a few packages later;
        waits for it at most 0.1 s."""
        deadline = time.monotonic() + 0.1
        while True:
            reason = self._robot_fault()
            if reason or time.monotonic() > deadline:
                return reason or "the control script did not take it"
            time.sleep(self._period / 2)

    def _read(self, s: _ArmState) -> _ArmState:
        r = self._receive
        return dc.replace(s, q=np.array(r.getActualQ()), qd=np.array(r.getActualQd()),
                          tau=np.array(r.getTargetMoment()))

    def check_command(self, q: np.ndarray, q_prev: np.ndarray, v_prev: np.ndarray, q_measured: np.ndarray,
                      dt: float) -> str:
        """See `command_fault`."""
        return command_fault(self.config, q, q_prev, v_prev, q_measured, dt)

    # ---- events ------------------------------------------------------------------------
    def _initialize(self, context, state):
        self.connect()
        s = self._read(self._get(context))
        s = dc.replace(s, q_sent=s.q.copy(), v_sent=np.zeros(N),
                       status=UrStatus(connected=True, program_running=True, robot_time=self._receive.getTimestamp()))
        self._last_stamp = (s.status.robot_time, time.monotonic())
        state.get_mutable_abstract_state(self._state).set_value(s)
        return EventStatus.Succeeded()

    def _update(self, context, state):
        with self._lock:
            try:
                return self._locked_update(context, state)
            finally:
                self._last_update = time.monotonic()

    def _watchdog_for(self, q: np.ndarray, s: _ArmState) -> str:
        """Sets the robot's watchdog for command q: relaxed once the command has been at rest
        (below REST_SPEED from the last one sent) for REST_AFTER s, strict as soon as it is
        not, and before streaming starts. A fault or ''."""
        still = s.status.commands_sent > 0 and float(np.abs(q - s.q_sent).max()) <= REST_SPEED * self._period
        self._still = self._still + 1 if still else 0
        rest = self._still * self._period >= REST_AFTER
        want = self.config.rest_watchdog_frequency if rest else self.config.watchdog_frequency
        if want == self._watchdog:
            return ""
        if not self._control.setWatchdog(want):
            return "setWatchdog refused: " + self._refusal_reason()
        log.info("UR at %s: watchdog %g Hz (%s)", self.config.host, want, "command at rest" if rest else "moving")
        self._watchdog = want
        return ""

    def _locked_update(self, context, state):
        self._end_hold(time.monotonic())
        s = self._get(context)
        if self._holds[0] != s.status.holds:
            s = dc.replace(s, status=dc.replace(s.status, holds=self._holds[0], held_s=self._holds[1]))
        if s.status.halted:
            if self.raise_on_halt:
                raise DriverError(f"UR at {self.config.host}: halted: {s.status.error}")
            return EventStatus.DidNothing()
        if self._control is None:  # closed, or never initialized
            self._put(state, dc.replace(s, status=dc.replace(s.status, connected=False, halted=True,
                                                             error="the driver is not connected")))
            return EventStatus.Succeeded()
        try:
            fault = self._hold_fault or self._robot_fault()
            if not fault:
                s = self._read(s)
                q = np.asarray(self.get_input_port(0).Eval(context), float).ravel()
                fault = self.check_command(q, s.q_sent, s.v_sent, s.q, self._period)
                if fault:
                    fault = "refused: " + fault
                else:
                    fault = self._watchdog_for(q, s)  # armed when streaming starts, strict while moving
                if not fault:
                    if self._control.servoJ(q.tolist(), 0.0, 0.0, self._period, self.config.lookahead_time,
                                            self.config.gain):
                        v = (q - s.q_sent) / self._period
                        self._q_hold = q.tolist()
                        s = dc.replace(s, q_sent=q, v_sent=v, status=dc.replace(
                            s.status, robot_time=float(self._receive.getTimestamp()),
                            commands_sent=s.status.commands_sent + 1))
                    else:
                        fault = "servoJ refused: " + self._refusal_reason()
        except RuntimeError as e:  # ur_rtde raises on a connection it cannot recover
            fault = f"lost the connection to the robot ({_one_line(e)})"
        if fault:
            self._q_hold = None  # nothing more is sent, held or not
            if fault.startswith("refused"):  # the robot is fine: stop it ourselves
                self._halt()
            # otherwise it has stopped already (safety stop, script stopped) or cannot be
            # reached; with no more servoJ its RTDE watchdog stops the script in any case
            log.error("UR at %s: halted: %s", self.config.host, fault)
            s = dc.replace(s, status=dc.replace(
                s.status, halted=True, error=fault, connected=self._receive is not None and self._receive.isConnected(),
                protective_stop="protective stop" in fault, emergency_stop="emergency stop" in fault,
                program_running=False))
        self._put(state, s)
        return EventStatus.Succeeded()

    def _put(self, state, value: _ArmState) -> None:
        state.get_mutable_abstract_state(self._state).set_value(value)

    def _halt(self) -> None:
        """servoStop if the robot can still take it; never raises, never waits long."""
        c = self._control
        if c is None:
            return
        try:
            if c.isConnected() and c.isProgramRunning():
                c.servoStop(float(self._amax[0]))
        except RuntimeError as e:
            log.warning("UR at %s: servoStop failed: %s", self.config.host, _one_line(e))


def _check_reachable(host: str, timeout: float, where: str) -> None:
    """A quick TCP probe of the dashboard port, so an unreachable host is one clear error
    in `timeout` s rather than ur_rtde's own (longer, multi-line) failure."""
    import socket

    try:
        with socket.create_connection((host, 29999), timeout=timeout) as sock:
            sock.settimeout(timeout)
            sock.recv(256)  # the dashboard's greeting
    except OSError as e:
        raise DriverError(f"{where}: cannot reach the UR at {host} (dashboard port 29999: "
                          f"{e.strerror or e})") from None


def _one_line(e) -> str:
    return " ".join(str(e).split())


def _close_quietly(ref) -> None:
    system = ref()
    if system is not None:
        system.close()


__all__ = ["UrRtdeSystem", "UrStatus", "RECEIVE_VARIABLES", "check_limits", "command_fault"]
