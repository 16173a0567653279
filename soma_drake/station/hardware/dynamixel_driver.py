"""The 2-DOF gripper's two Dynamixel X servos through dynamixel_sdk (Protocol 2.0).

The finger servo (`motor_ids[0]`) drives both fingers: its position maps linearly from
`finger_ticks` [open, closed] to the opening [max_opening, min_opening]; the tilt servo
(`motor_ids[1]`) turns the fingertips by (tick - tilt_zero) * 2 pi / 4096. At
initialization the driver pings both ids, checks the operating mode (position control),
sets the profile velocity and enables torque. Each periodic update sync-writes the goal
positions (when the command changed), sync-reads present current, velocity and
position, and reads the hardware error status. No answer (dynamixel_sdk waits about
35 ms per packet), a CRC or comm error, or a hardware error (overload, overheating,
voltage...) halts the driver: `status` shows it, the next update raises DriverError.

`gripper.force_measured` is an estimate: present current times `FORCE_PER_AMP` (an
uncalibrated N per A of the finger servo) while the fingers are closing, else 0.
"""

from __future__ import annotations

import atexit
import dataclasses as dc
import logging
import time
import math
import weakref

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from soma_drake.errors import ConfigError, DriverError
from soma_drake.station.hardware.configs import DynamixelGripperDriver
from soma_drake.station.hardware.device_status import GripperStatus, halted_on, stop_if_halted
from soma_drake.station.hardware.extras import import_extra

log = logging.getLogger(__name__)

ADDR_OPERATING_MODE, ADDR_TORQUE, ADDR_HW_ERROR = 11, 64, 70
ADDR_PROFILE_VELOCITY, ADDR_GOAL, ADDR_PRESENT = 112, 116, 126  # present: current 2, velocity 4, position 4
POSITION_MODE = 3
TICKS_PER_TURN = 4096
CURRENT_UNIT = 2.69e-3  # A per unit (X series)
VELOCITY_UNIT = 0.229 * 2 * math.pi / 60  # rad/s per unit
FORCE_PER_AMP = 20.0  # N per A of the finger servo (uncalibrated)
HW_ERRORS = {0: "input voltage error", 2: "overheating", 3: "motor encoder error", 4: "electrical shock",
             5: "overload"}


@dc.dataclass(frozen=True)
class _State:
    opening: float
    opening_rate: float
    tilt: float
    tilt_rate: float
    force: float
    goal: tuple  # goal ticks sent (finger, tilt), () before any
    status: GripperStatus

    def __deepcopy__(self, memo):
        return self


def check_config(config: DynamixelGripperDriver, where: str) -> None:
    if not isinstance(config.port, str) or not config.port:
        raise ConfigError(f"{where}.port: give the servos' serial port (e.g. /dev/ttyUSB0)")
    if config.baud not in (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000):
        raise ConfigError(f"{where}.baud {config.baud} is not a Dynamixel X baud rate")
    ids = config.motor_ids
    if len(ids) != 2 or len(set(ids)) != 2 or not all(0 <= i <= 252 for i in ids):
        raise ConfigError(f"{where}.motor_ids must be two different ids 0..252 [finger, tilt], got {ids}")
    t = config.finger_ticks
    if len(t) != 2 or t[0] == t[1] or not all(0 <= v < TICKS_PER_TURN for v in t + [config.tilt_zero]):
        raise ConfigError(f"{where}.finger_ticks must be two different ticks 0..4095 [open, closed], got {t}")
    if not 0 < config.tilt_limit <= math.pi:
        raise ConfigError(f"{where}.tilt_limit must be in (0, pi] rad, got {config.tilt_limit}")
    if not (isinstance(config.max_missed_reads, int) and 0 <= config.max_missed_reads <= 50):
        raise ConfigError(f"{where}.max_missed_reads must be a whole number 0..50, got {config.max_missed_reads}")
    for name in ("rate",):
        if not (math.isfinite(getattr(config, name)) and getattr(config, name) > 0):
            raise ConfigError(f"{where}.{name} must be a positive number, got {getattr(config, name)}")


class _BusMiss(DriverError):
    """A status packet that did not come, or came corrupt: a bus drops one now and then."""


class DynamixelGripperSystem(LeafSystem):
    """The 2-DOF gripper driver (see the module docstring).

    inputs   position (1,) opening, m; tilt (1,) fingertip tilt, rad
    outputs  state_measured (2,) [opening, rate], tilt_state_measured (2,) [tilt, rate],
             force_measured (1,) N, status (GripperStatus)
    """

    def __init__(self, config: DynamixelGripperDriver, gripper_config, *, name: str = "gripper",
                 raise_on_halt: bool = True):
        super().__init__()
        check_config(config, f"model_drivers.{name}")
        self.config, self.name, self.raise_on_halt = config, name, raise_on_halt
        self._open, self._closed = gripper_config.max_opening, gripper_config.min_opening
        self._tilt_limit = min(config.tilt_limit, gripper_config.tilt_limit or config.tilt_limit)
        self._port = self._packet = self._sdk = None
        initial = _State(gripper_config.max_opening, 0.0, 0.0, 0.0, 0.0, (), GripperStatus())
        self._state = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareVectorInputPort("position", 1)
        self.DeclareVectorInputPort("tilt", 1)
        on = {self.abstract_state_ticket(self._state)}
        self.DeclareVectorOutputPort("state_measured", 2, lambda c, o: o.SetFromVector(
            [self._get(c).opening, self._get(c).opening_rate]), prerequisites_of_calc=on)
        self.DeclareVectorOutputPort("tilt_state_measured", 2, lambda c, o: o.SetFromVector(
            [self._get(c).tilt, self._get(c).tilt_rate]), prerequisites_of_calc=on)
        self.DeclareVectorOutputPort("force_measured", 1, lambda c, o: o.SetFromVector([self._get(c).force]),
                                     prerequisites_of_calc=on)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(GripperStatus()),
                                       lambda c, o: o.set_value(self._get(c).status), prerequisites_of_calc=on)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate, 0.0, self._update)
        atexit.register(lambda ref=weakref.ref(self): ref() and ref().close())

    @property
    def where(self) -> str:
        return f"Dynamixel servos on {self.config.port} at {self.config.baud} baud"

    # ---- conversions ---------------------------------------------------------------------
    def finger_tick(self, opening: float) -> int:
        lo, hi = sorted((self._closed, self._open))
        s = (min(max(opening, lo), hi) - self._open) / (self._closed - self._open)
        t0, t1 = self.config.finger_ticks
        return int(round(t0 + s * (t1 - t0)))

    def opening_of(self, tick: float) -> float:
        t0, t1 = self.config.finger_ticks
        return self._open + (tick - t0) / (t1 - t0) * (self._closed - self._open)

    def tilt_tick(self, tilt: float) -> int:
        tilt = min(max(tilt, -self._tilt_limit), self._tilt_limit)
        return int(round(self.config.tilt_zero + tilt * TICKS_PER_TURN / (2 * math.pi)))

    # ---- the bus -----------------------------------------------------------------------------
    def _check(self, result, error, what: str) -> None:
        if result != self._sdk.COMM_SUCCESS:
            raise _BusMiss(f"{what}: {self._packet.getTxRxResult(result)}")
        if error & 0x7F:
            raise DriverError(f"{what}: {self._packet.getRxPacketError(error)}")

    def connect(self) -> None:
        """Opens the port, pings both servos, sets position mode, profile velocity, torque on."""
        if self._port is not None:
            return
        sdk = import_extra("dynamixel_sdk", f"model_drivers.{self.name} (!DynamixelGripperDriver)")
        self._sdk = sdk
        port = sdk.PortHandler(self.config.port)
        try:
            opened = port.openPort()
        except Exception as e:  # serial.SerialException: no such device
            raise DriverError(f"{self.where}: cannot open the port ({' '.join(str(e).split())})") from None
        if not opened or not port.setBaudRate(self.config.baud):
            raise DriverError(f"{self.where}: cannot open the port at that baud rate")
        self._port, self._packet = port, sdk.PacketHandler(2.0)
        packet = self._packet

        def ask(call, *args):
            """One transaction, retried when its answer is lost (up to max_missed_reads times)."""
            for _ in range(self.config.max_missed_reads):
                out = call(port, *args)
                if out[-2] == sdk.COMM_SUCCESS:
                    return out
                self._drain()
            return call(port, *args)

        try:
            for role, dxl in zip(("finger", "tilt"), self.config.motor_ids):
                model, result, error = ask(packet.ping, dxl)
                if result != sdk.COMM_SUCCESS:
                    raise DriverError(f"{self.where}: no {role} servo with id {dxl} answers "
                                      f"({packet.getTxRxResult(result)})")
                mode, result, error = ask(packet.read1ByteTxRx, dxl, ADDR_OPERATING_MODE)
                self._check(result, error, f"{self.where}: id {dxl} operating mode")
                if mode != POSITION_MODE:
                    self._check(*ask(packet.write1ByteTxRx, dxl, ADDR_TORQUE, 0), f"{self.where}: id {dxl}")
                    self._check(*ask(packet.write1ByteTxRx, dxl, ADDR_OPERATING_MODE, POSITION_MODE),
                                f"{self.where}: id {dxl} set position mode")
                self._check(*ask(packet.write4ByteTxRx, dxl, ADDR_PROFILE_VELOCITY, self.config.profile_velocity),
                            f"{self.where}: id {dxl} profile velocity")
                self._check(*ask(packet.write1ByteTxRx, dxl, ADDR_TORQUE, 1), f"{self.where}: id {dxl} torque")
        except DriverError:
            self.close()
            raise
        self._reader = sdk.GroupSyncRead(port, self._packet, ADDR_PRESENT, 10)
        for dxl in self.config.motor_ids:
            self._reader.addParam(dxl)
        log.info("%s: connected (ids %s)", self.where, self.config.motor_ids)

    def _drain(self, wait: float = 0.02) -> None:
        """Drops what is left on the line after a lost answer: a late answer read as the
        next request's would put every later transaction out of step."""
        try:
            time.sleep(wait)
            self._port.clearPort()
        except Exception:  # the port may be gone: the next transaction says so
            pass

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                for dxl in self.config.motor_ids:
                    self._packet.write1ByteTxRx(port, dxl, ADDR_TORQUE, 0)
                port.closePort()
            except Exception:  # the port may be gone already
                pass

    def _read_present(self) -> list[tuple[float, float, float]]:
        """(current A, velocity tick/s, position tick) of each servo."""
        result = self._reader.txRxPacket()
        if result != self._sdk.COMM_SUCCESS:
            raise _BusMiss(f"sync read: {self._packet.getTxRxResult(result)}")
        out = []
        for dxl in self.config.motor_ids:
            if not self._reader.isAvailable(dxl, ADDR_PRESENT, 10):
                raise _BusMiss(f"sync read: no data from id {dxl}")
            raw = [self._reader.getData(dxl, ADDR_PRESENT + k, 1) for k in range(10)]
            data = bytes(raw)
            current = int.from_bytes(data[0:2], "little", signed=True) * CURRENT_UNIT
            velocity = int.from_bytes(data[2:6], "little", signed=True) * VELOCITY_UNIT * TICKS_PER_TURN / (2 * math.pi)
            position = int.from_bytes(data[6:10], "little", signed=True)
            out.append((current, velocity, float(position)))
        return out

    # ---- events ------------------------------------------------------------------------------
    def _get(self, context) -> _State:
        return context.get_abstract_state(self._state).get_value()

    def _initialize(self, context, state):
        self.connect()
        (_, _, pf), (_, _, pt) = self._read_present()
        tilt = (pt - self.config.tilt_zero) * 2 * math.pi / TICKS_PER_TURN
        state.get_mutable_abstract_state(self._state).set_value(
            _State(self.opening_of(pf), 0.0, tilt, 0.0, 0.0, (), GripperStatus(connected=True)))
        return EventStatus.Succeeded()

    def _update(self, context, state):
        s = self._get(context)
        if stop_if_halted(s.status, self.where, self.raise_on_halt):
            return EventStatus.DidNothing()
        fault = ""
        try:
            if self._port is None:
                raise DriverError("not connected")
            goal = (self.finger_tick(self.get_input_port(0).Eval(context)[0]),
                    self.tilt_tick(self.get_input_port(1).Eval(context)[0]))
            sent = s.status.commands_sent
            if goal != s.goal:
                writer = self._sdk.GroupSyncWrite(self._port, self._packet, ADDR_GOAL, 4)
                for dxl, tick in zip(self.config.motor_ids, goal):
                    writer.addParam(dxl, list(int(tick).to_bytes(4, "little", signed=True)))
                result = writer.txPacket()
                if result != self._sdk.COMM_SUCCESS:
                    raise DriverError(f"sync write: {self._packet.getTxRxResult(result)}")
                sent += 1
            (cf, vf, pf), (_, vt, pt) = self._read_present()
            for dxl in self.config.motor_ids:
                code, result, error = self._packet.read1ByteTxRx(self._port, dxl, ADDR_HW_ERROR)
                self._check(result, error, f"id {dxl} hardware error status")
                if code:
                    names = [n for bit, n in HW_ERRORS.items() if code >> bit & 1] or [f"code 0x{code:02X}"]
                    raise DriverError(f"servo id {dxl} hardware error: {', '.join(names)}")
            t0, t1 = self.config.finger_ticks
            per_tick = (self._closed - self._open) / (t1 - t0)
            closing = (goal[0] - pf) * (t1 - t0) > 0
            held = closing and abs(cf) > 0.5  # stalled on something while closing
            s = _State(self.opening_of(pf), vf * per_tick, (pt - self.config.tilt_zero) * 2 * math.pi / TICKS_PER_TURN,
                       vt * 2 * math.pi / TICKS_PER_TURN, abs(cf) * FORCE_PER_AMP if closing else 0.0, goal,
                       dc.replace(s.status, connected=True, object_detected=held, commands_sent=sent, missed_reads=0))
        except _BusMiss as e:
            # Tolerated up to max_missed_reads updates in a row (the outputs keep the last
            # reading); a servo that stays mute halts the driver.
            missed = s.status.missed_reads + 1
            self._drain()
            if missed > self.config.max_missed_reads:
                fault = f"{e} ({missed} updates in a row)"
            else:
                log.warning("%s: %s (missed %d of %d allowed)", self.where, e, missed, self.config.max_missed_reads)
                s = dc.replace(s, status=dc.replace(s.status, missed_reads=missed))
        except DriverError as e:
            fault = str(e)
        except OSError as e:  # the serial device went away
            fault = f"serial port error ({e})"
        state.get_mutable_abstract_state(self._state).set_value(halted_on(s, fault, self.where))
        return EventStatus.Succeeded()


__all__ = ["DynamixelGripperSystem", "check_config", "HW_ERRORS"]
