"""A fake UR e-Series controller on loopback, spoken to by the real ur_rtde client.

Run as a process of its own (`python fake_ur.py --host 127.0.0.2`; `FakeUr` starts it).
It serves the three ports ur_rtde uses:

- 29999 dashboard server: one text line a command ("PolyscopeVersion", "robotmode",
  "safetystatus", "is in remote control", "get serial number", "power on",
  "brake release", "unlock protective stop", "stop", "play", "programState", ...).
- 30003 script port: RTDEControlInterface uploads its control script (`def rtde_control():`
  ... `end`). URScript cannot run here, so the emulator keeps the script text (to read the
  register offset it was injected with) and emulates what the script's main loop does
  with the RTDE registers: it reads the command in input_int_register_0 (+offset),
  signals 1 (ready) / 2 (done) in output_int_register_0, and executes the commands this
  project uses: servoJ (11: q in input_double 0-5, time 8, lookahead 9, gain 10),
  servoStop (16), speedStop (15), stopJ (34), moveJ (1, blocking until reached),
  setPayload (17), setTcp (29), set watchdog (35; the RTDE watchdog on
  input_int_register_0, action "stop"), triggerProtectiveStop (31), stopScript (255).
  Any other command stops the program with an error, as a script runtime error would:
  nothing un-emulated can pass silently.
- 30004 RTDE: protocol version negotiation (v2), URControl version (5.11.1), output and
  input recipes (types answered per variable, NOT_FOUND for unknown names, IN_USE for an
  input register another connection holds), start/pause, data packages streamed at each
  connection's requested frequency, input data packages written into the registers.

The joints follow servoJ targets (lookahead smoothing + feed-forward) under the UR5e's
joint speed (pi rad/s) and acceleration limits; a target beyond the joint range is a
protective stop, as on the robot. Faults are injected over stdin: protective_stop,
emergency_stop, drop (close every socket and stop listening: a pulled cable),
stall (stop streaming for a while), unlock. Primary/secondary ports (30001/30002) are
not served: ur_rtde does not use them.

The process exits when its stdin closes, after `--idle` s with no client, or after
`--lifetime` s.
"""

from __future__ import annotations

import argparse
import math
import re
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

try:
    from emulators._process import EmulatorProcess, serve_commands
except ImportError:  # run as a script from this folder
    from _process import EmulatorProcess, serve_commands

RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT = 30004, 30003, 29999
CONTROLLER_VERSION = (5, 11, 1, 108318)
POLYSCOPE = "URSoftware 5.11.1.108318 (Mar 22 2021)"
TICK = 0.002  # s, the e-Series controller period

# UR5e: +-2 pi on every joint but the elbow (+-pi); 180 deg/s on every joint.
Q_LIMIT = np.array([2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi])
V_LIMIT = np.full(6, math.pi)
A_LIMIT = np.full(6, 40.0)
# Standard DH of the UR5e (Universal Robots' published parameters).
DH_D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
DH_A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
DH_ALPHA = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]

# RuntimeState, safety mode, robot mode values of the RTDE interface.
STOPPING, STOPPED, PLAYING, PAUSING, PAUSED = 0, 1, 2, 3, 4
SAFETY_NORMAL, SAFETY_PROTECTIVE, SAFETY_ROBOT_ESTOP = 1, 3, 7
ROBOT_POWER_OFF, ROBOT_RUNNING = 3, 7
REALTIME_CMDS = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}

_V6D = ("target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_qdd "
        "actual_current actual_moment joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force "
        "target_TCP_pose target_TCP_speed joint_temperatures actual_joint_voltage ft_raw_wrench "
        "payload_inertia external_force_torque").split()
_V3D = "actual_tool_accelerometer payload_cog elbow_position elbow_velocity".split()
_DOUBLE = ("timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum "
           "actual_main_voltage actual_robot_voltage actual_robot_current standard_analog_input0 "
           "standard_analog_input1 standard_analog_output0 standard_analog_output1 payload "
           "speed_slider_fraction tool_analog_input0 tool_analog_input1").split()
_INT32 = "robot_mode safety_mode tool_mode".split()
_UINT32 = ("runtime_state robot_status_bits safety_status_bits output_bit_registers0_to_31 "
           "output_bit_registers32_to_63 speed_slider_mask").split()
_UINT64 = "actual_digital_input_bits actual_digital_output_bits".split()
_UINT8 = ("standard_digital_output_mask standard_digital_output configurable_digital_output_mask "
          "configurable_digital_output tool_digital_output_mask tool_digital_output "
          "standard_analog_output_mask standard_analog_output_type").split()
TYPES = {**{n: "VECTOR6D" for n in _V6D}, **{n: "VECTOR3D" for n in _V3D}, **{n: "DOUBLE" for n in _DOUBLE},
         **{n: "INT32" for n in _INT32}, **{n: "UINT32" for n in _UINT32}, **{n: "UINT64" for n in _UINT64},
         **{n: "UINT8" for n in _UINT8}, "joint_mode": "VECTOR6INT32"}
FORMATS = {"VECTOR6D": ">6d", "VECTOR3D": ">3d", "DOUBLE": ">d", "INT32": ">i", "UINT32": ">I",
           "UINT64": ">Q", "UINT8": ">B", "VECTOR6INT32": ">6i", "BOOL": ">?"}
_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def type_of(name: str) -> str:
    m = _REGISTER.match(name)
    if m and int(m.group(3)) < (128 if m.group(2) == "bit" else 48):
        return {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}[m.group(2)]
    return TYPES.get(name, "NOT_FOUND")


def fk_tcp(q, tcp) -> list[float]:
    """TCP pose [x, y, z, rx, ry, rz] (rotation vector) in the base frame: the standard
    DH product and the TCP offset (an independent model of the arm)."""
    T = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        T = T @ np.array([[ct, -st * ca, st * sa, DH_A[i] * ct], [st, ct * ca, -ct * sa, DH_A[i] * st],
                          [0, sa, ca, DH_D[i]], [0, 0, 0, 1]])
    T = T @ _pose_matrix(tcp)
    return list(T[:3, 3]) + list(_rotvec(T[:3, :3]))


def _pose_matrix(p) -> np.ndarray:
    r = np.asarray(p[3:], float)
    angle = float(np.linalg.norm(r))
    R = np.eye(3)
    if angle > 1e-12:
        k = r / angle
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p[:3]
    return T


def _rotvec(R) -> np.ndarray:
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
    if angle < 1e-9:
        return np.zeros(3)
    if abs(angle - math.pi) < 1e-6:
        k = np.sqrt(np.maximum((np.diag(R) + 1) / 2, 0))
        return angle * k
    return angle / (2 * math.sin(angle)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


class Controller:
    """The robot: joints, safety, the emulated control script, the RTDE registers."""

    def __init__(self, q0):
        self.lock = threading.RLock()
        self.t0 = time.monotonic()
        self.q = np.array(q0, float)
        self.q_min, self.q_max = self.q.copy(), self.q.copy()  # the joints' range so far
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.target = self.q.copy()
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.claimed = {}  # input register name -> connection id
        self.runtime_state = STOPPED
        self.safety_mode = SAFETY_NORMAL
        self.robot_mode = ROBOT_RUNNING
        self.offset = 0
        self.script = ""
        self.executing = False
        self.pending_move = False
        self.mode = "idle"  # idle | servo | move | stop
        self.servo_time, self.lookahead = 0.008, 0.1
        self.servo_ff = np.zeros(6)
        self.move_v, self.move_a, self.stop_a = 1.0, 1.0, 10.0
        self.watchdog_freq = 0.0
        self.last_cmd_write = time.monotonic()
        self.payload, self.payload_cog, self.tcp = 0.0, [0.0] * 3, [0.0] * 6
        self.events: list[str] = []
        self.servo_count = 0
        self.stalled_until = 0.0

    # ---- script ------------------------------------------------------------------
    def load_script(self, text: str) -> None:
        with self.lock:
            m = re.search(r"global reg_offset_int\s*=\s*(\d+)", text)
            self.offset = int(m.group(1)) if m else 0
            self.script = text
            if self.safety_mode != SAFETY_NORMAL:
                self.events.append("script refused: robot not in normal safety mode")
                return
            self.runtime_state = PLAYING
            self.executing = False
            self.pending_move = False
            self.mode = "idle"
            self.watchdog_freq = 0.0
            self.out_int[self.offset] = 1
            self.events.append(f"script started ({len(text)} bytes, register offset {self.offset})")

    def stop_program(self, why: str) -> None:
        if self.runtime_state in (PLAYING, PAUSED):
            self.events.append(f"program stopped: {why}")
        self.runtime_state = STOPPED
        self.mode = "stop"
        self.stop_a = float(A_LIMIT[0])
        self.out_int[self.offset] = 0

    def _reg_q(self, first: int) -> np.ndarray:
        return np.array(self.in_double[self.offset + first: self.offset + first + 6], float)

    def _process(self, cmd: int) -> bool:
        """Executes one script command; False while a blocking move is still running."""
        d = lambda i: self.in_double[self.offset + i]  # noqa: E731
        if cmd == 11:  # servoJ
            target = self._reg_q(0)
            if np.any(np.abs(target) > Q_LIMIT):
                self.protective_stop("servoj target beyond the joint limits")
                return True
            self.servo_time = max(d(8), TICK)
            self.lookahead = min(max(d(9), 0.03), 0.2)
            if self.mode == "servo":
                self.servo_ff = (target - self.target) / self.servo_time
            else:
                self.servo_ff = np.zeros(6)
            self.target = target
            self.mode = "servo"
        elif cmd in (15, 16, 34):  # speedStop, servoStop, stopJ
            self.mode, self.stop_a = "stop", max(d(0), 0.1)
        elif cmd == 1:  # moveJ (blocking)
            if not self.pending_move:
                self.target, self.move_v, self.move_a = self._reg_q(0), d(6), d(7)
                self.mode, self.pending_move = "move", True
            if self.mode == "move" and (np.abs(self.target - self.q).max() > 1e-4 or np.abs(self.qd).max() > 1e-3):
                return False
            self.pending_move = False
        elif cmd == 17:  # setPayload
            self.payload, self.payload_cog = d(0), [d(1), d(2), d(3)]
        elif cmd == 29:  # setTcp
            self.tcp = list(self._reg_q(0))
        elif cmd == 35:  # set watchdog: rtde_set_watchdog("input_int_register_0", f, "stop")
            self.watchdog_freq = d(0)
            self.last_cmd_write = time.monotonic()
        elif cmd == 31:  # triggerProtectiveStop
            self.protective_stop("protective stop triggered by the script")
        elif cmd == 255:  # stopScript
            self.stop_program("stopScript")
        else:
            self.stop_program(f"command {cmd} is not emulated")
        return True

    def _script_tick(self) -> None:
        if self.runtime_state != PLAYING:
            return
        if self.watchdog_freq > 0 and time.monotonic() - self.last_cmd_write > 1.0 / self.watchdog_freq:
            self.stop_program(f"RTDE watchdog: input_int_register_{self.offset} not updated at "
                              f"{self.watchdog_freq:g} Hz")
            return
        reg = self.offset
        cmd = self.in_int[reg]
        if cmd in REALTIME_CMDS:
            self._process(cmd)
            if self.runtime_state == PLAYING:
                self.out_int[reg] = 1
        elif cmd == 0:
            self.executing = False
            self.out_int[reg] = 1
        elif not self.executing or self.pending_move:
            done = self._process(cmd)
            if done and self.runtime_state == PLAYING:
                self.out_int[reg] = 2
                self.executing = True

    # ---- safety ------------------------------------------------------------------
    def protective_stop(self, why: str) -> None:
        with self.lock:
            self.safety_mode = SAFETY_PROTECTIVE
            self.mode, self.stop_a = "stop", float(A_LIMIT[0])
            if self.runtime_state == PLAYING:
                self.runtime_state = PAUSED
            self.events.append(f"protective stop: {why}")

    def emergency_stop(self) -> None:
        with self.lock:
            self.safety_mode = SAFETY_ROBOT_ESTOP
            self.robot_mode = ROBOT_POWER_OFF
            self.qd[:] = 0.0  # the brakes engage
            self.mode = "idle"
            self.stop_program("emergency stop")

    def unlock(self) -> None:
        with self.lock:
            if self.safety_mode == SAFETY_PROTECTIVE:
                self.safety_mode = SAFETY_NORMAL
                if self.runtime_state == PAUSED:
                    self.stop_program("protective stop unlocked")

    # ---- motion ------------------------------------------------------------------
    def tick(self) -> None:
        with self.lock:
            self._script_tick()
            if self.robot_mode != ROBOT_RUNNING:
                return
            a_max = A_LIMIT
            if self.mode == "servo":
                v_des = self.servo_ff + (self.target - self.q) / self.lookahead
            elif self.mode == "move":
                e = self.target - self.q
                v_des = np.sign(e) * np.minimum(abs(self.move_v), np.sqrt(2 * abs(self.move_a) * np.abs(e)))
                a_max = np.minimum(A_LIMIT, abs(self.move_a))
            else:
                v_des = np.zeros(6)
                if self.mode == "stop":
                    a_max = np.minimum(A_LIMIT, self.stop_a)
            v_des = np.clip(v_des, -V_LIMIT, V_LIMIT)
            dv = np.clip(v_des - self.qd, -a_max * TICK, a_max * TICK)
            self.qdd = dv / TICK
            self.qd = self.qd + dv
            self.q = self.q + self.qd * TICK
            self.q_min, self.q_max = np.minimum(self.q_min, self.q), np.maximum(self.q_max, self.q)
            if self.mode == "stop" and not self.qd.any():
                self.mode = "idle"

    # ---- RTDE values ---------------------------------------------------------------
    def value(self, name: str):
        m = _REGISTER.match(name)
        if m:
            bank = {("input", "int"): self.in_int, ("input", "double"): self.in_double,
                    ("output", "int"): self.out_int, ("output", "double"): self.out_double}.get(
                (m.group(1), m.group(2)))
            return bank[int(m.group(3))] if bank is not None else False
        protective = self.safety_mode == SAFETY_PROTECTIVE
        estop = self.safety_mode == SAFETY_ROBOT_ESTOP
        values = {
            "timestamp": time.monotonic() - self.t0, "actual_q": self.q, "actual_qd": self.qd,
            "actual_qdd": self.qdd, "target_q": self.target if self.mode == "servo" else self.q,
            "target_qd": self.qd, "target_qdd": self.qdd, "actual_TCP_pose": fk_tcp(self.q, self.tcp),
            "target_TCP_pose": fk_tcp(self.target, self.tcp), "robot_mode": self.robot_mode,
            "safety_mode": self.safety_mode, "runtime_state": self.runtime_state,
            "robot_status_bits": (1 if self.robot_mode == ROBOT_RUNNING else 0)
            | (2 if self.runtime_state == PLAYING else 0),
            "safety_status_bits": (1 if self.safety_mode == SAFETY_NORMAL else 0) | (4 if protective else 0)
            | (64 | 128 if estop else 0),
            "speed_scaling": 1.0, "target_speed_fraction": 1.0, "payload": self.payload,
            "payload_cog": self.payload_cog, "joint_mode": [253] * 6,
            "joint_temperatures": [30.0] * 6, "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0,
        }
        if name in values:
            return values[name]
        kind = type_of(name)
        return {"VECTOR6D": [0.0] * 6, "VECTOR3D": [0.0] * 3, "VECTOR6INT32": [0] * 6}.get(kind, 0)

    def write_input(self, name: str, value, conn_id: int) -> None:
        m = _REGISTER.match(name)
        if not m or m.group(1) != "input":
            return
        i = int(m.group(3))
        if m.group(2) == "int":
            self.in_int[i] = int(value)
            if i == self.offset:
                self.last_cmd_write = time.monotonic()
                if int(value) == 11:
                    self.servo_count += 1  # servoJ packages received
        elif m.group(2) == "double":
            self.in_double[i] = float(value)


class Emulator:
    """The sockets of a fake controller on one loopback address."""

    def __init__(self, host: str, q0, idle: float, lifetime: float, script_file: str | None):
        self.host = host
        self.robot = Controller(q0)
        self.idle, self.lifetime, self.script_file = idle, lifetime, script_file
        self.started = time.monotonic()
        self.last_activity = time.monotonic()
        self.alive = True
        self.dropped = False
        self.conns: set[socket.socket] = set()
        self.listeners = [self._listen(p) for p in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT)]
        self.counts = {"rtde": 0, "script": 0, "dashboard": 0}
        self._next_id = 0
        for listener, serve in zip(self.listeners, (self._dashboard, self._script, self._rtde)):
            threading.Thread(target=self._accept, args=(listener, serve), daemon=True).start()
        threading.Thread(target=self._run_robot, daemon=True).start()

    def _listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, port))
        s.listen(8)
        s.settimeout(0.2)
        return s

    def _accept(self, listener, serve) -> None:
        while self.alive and not self.dropped:
            try:
                conn, _ = listener.accept()
            except (socket.timeout, OSError):
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(0.2)
            self.conns.add(conn)
            self.last_activity = time.monotonic()
            self._next_id += 1
            threading.Thread(target=self._guard, args=(serve, conn, self._next_id), daemon=True).start()

    def _guard(self, serve, conn, conn_id) -> None:
        try:
            serve(conn, conn_id)
        except (OSError, ConnectionError, struct.error):
            pass
        finally:
            with self.robot.lock:
                for name in [n for n, c in self.robot.claimed.items() if c == conn_id]:
                    del self.robot.claimed[name]
            self.conns.discard(conn)
            try:
                conn.close()
            except OSError:
                pass

    def _run_robot(self) -> None:
        t_next = time.monotonic()
        while self.alive:
            self.robot.tick()
            t_next += TICK
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                t_next = time.monotonic()

    def should_exit(self) -> bool:
        now = time.monotonic()
        if self.conns:
            self.last_activity = now
        return now - self.started > self.lifetime or now - self.last_activity > self.idle

    def drop(self) -> None:
        """A pulled cable: every connection closes and nothing listens any more."""
        self.dropped = True
        for s in list(self.conns) + self.listeners:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            try:
                s.close()
            except OSError:
                pass
        self.conns.clear()

    # ---- line-oriented servers ------------------------------------------------------
    def _lines(self, conn):
        buf = b""
        while self.alive and not self.dropped:
            try:
                data = conn.recv(4096)
            except socket.timeout:
                continue
            if not data:
                return
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                yield line.decode(errors="replace").strip()

    def _dashboard(self, conn, conn_id) -> None:
        self.counts["dashboard"] += 1
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        for line in self._lines(conn):
            reply = self._dashboard_reply(line)
            conn.sendall((reply + "\n").encode())
            if line == "quit":
                return

    def _dashboard_reply(self, line: str) -> str:
        r = self.robot
        with r.lock:
            safety = {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE: "PROTECTIVE_STOP",
                      SAFETY_ROBOT_ESTOP: "ROBOT_EMERGENCY_STOP"}[r.safety_mode]
            playing = r.runtime_state == PLAYING
            replies = {
                "PolyscopeVersion": POLYSCOPE, "version": ".".join(map(str, CONTROLLER_VERSION)),
                "get serial number": "20195599999", "get robot model": "UR5",
                "is in remote control": "true", "robotmode": "Robotmode: " + (
                    "RUNNING" if r.robot_mode == ROBOT_RUNNING else "POWER_OFF"),
                "safetystatus": "Safetystatus: " + safety, "safetymode": "Safetymode: " + safety,
                "programState": ("PLAYING rtde_control" if playing else "STOPPED <unnamed>"),
                "running": f"Program running: {'true' if playing else 'false'}",
                "get loaded program": "No program loaded", "isProgramSaved": "true <unnamed>",
                "close safety popup": "closing safety popup", "close popup": "closing popup",
                "quit": "Disconnected",
            }
            if line in replies:
                return replies[line]
            if line == "power on":
                if r.safety_mode == SAFETY_ROBOT_ESTOP:
                    return "Failed to execute: power on"
                r.robot_mode = ROBOT_RUNNING
                return "Powering on"
            if line == "power off":
                r.robot_mode = ROBOT_POWER_OFF
                r.stop_program("power off")
                return "Powering off"
            if line == "brake release":
                return "Brake releasing"
            if line == "unlock protective stop":
                if r.safety_mode != SAFETY_PROTECTIVE:
                    return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of " \
                           "protective stop before unlocking"
                r.unlock()
                return "Protective stop releasing"
            if line == "stop":
                r.stop_program("dashboard stop")
                return "Stopped"
            if line == "play":
                return "Failed to execute: play"
            if line.startswith("addToLog") or line.startswith("popup") or line.startswith("setUserRole"):
                return "Added log message" if line.startswith("addToLog") else "showing popup"
        return f"could not understand: '{line}'"

    def _script(self, conn, conn_id) -> None:
        self.counts["script"] += 1
        buf = b""
        while self.alive and not self.dropped:
            try:
                data = conn.recv(65536)
            except socket.timeout:
                data = None
            if data == b"":
                return
            if data:
                buf += data
            text = buf.decode(errors="replace")
            if text.lstrip().startswith("def ") and text.rstrip().endswith("end") and (
                    data is None or text.endswith("end\n")):
                if "rtde_control" in text.split("\n", 1)[0]:
                    if self.script_file:
                        Path(self.script_file).write_text(text)
                    self.robot.load_script(text)
                else:
                    self.robot.events.append(f"program {text.split(chr(10), 1)[0]!r} not emulated")
                buf = b""

    # ---- RTDE --------------------------------------------------------------------
    def _rtde(self, conn, conn_id) -> None:
        self.counts["rtde"] += 1
        send_lock = threading.Lock()
        state = {"outputs": [], "out_fmt": "", "freq": 500.0, "started": False, "inputs": {}, "protocol": 1}

        def send(kind: str, payload: bytes) -> None:
            with send_lock:
                conn.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)

        buf = b""
        while self.alive and not self.dropped:
            try:
                data = conn.recv(65536)
            except socket.timeout:
                continue
            if not data:
                return
            buf += data
            while len(buf) >= 3:
                size, kind = struct.unpack(">HB", buf[:3])
                if size < 3:
                    return  # a malformed header: the controller drops the client
                if len(buf) < size:
                    break
                payload, buf = buf[3:size], buf[size:]
                self._rtde_message(chr(kind), payload, state, send, conn_id)

    def _rtde_message(self, kind, payload, state, send, conn_id) -> None:
        r = self.robot
        if kind == "V":
            (version,) = struct.unpack(">H", payload[:2])
            state["protocol"] = version
            send("V", struct.pack(">B", 1 if version in (1, 2) else 0))
        elif kind == "v":
            send("v", struct.pack(">4I", *CONTROLLER_VERSION))
        elif kind == "O":
            freq = struct.unpack(">d", payload[:8])[0] if state["protocol"] >= 2 else 125.0
            text = payload[8:] if state["protocol"] >= 2 else payload
            names = [n for n in text.decode().split(",") if n]
            types = [type_of(n) for n in names]
            state.update(outputs=names, freq=min(max(freq, 1.0), 500.0),
                         out_fmt=">B" + "".join(FORMATS[t][1:] for t in types if t != "NOT_FOUND"))
            send("O", struct.pack(">B", 1 if "NOT_FOUND" not in types else 0) + ",".join(types).encode())
        elif kind == "I":
            names = [n for n in payload.decode().split(",") if n]
            types = []
            with r.lock:
                for n in names:
                    t = type_of(n)
                    if t != "NOT_FOUND" and r.claimed.get(n, conn_id) != conn_id:
                        t = "IN_USE"
                    types.append(t)
                ok = all(t not in ("NOT_FOUND", "IN_USE") for t in types)
                if ok:
                    for n in names:
                        r.claimed[n] = conn_id
            recipe = len(state["inputs"]) + 1 if ok else 0
            if ok:
                state["inputs"][recipe] = (names, ">" + "".join(FORMATS[t][1:] for t in types))
            send("I", struct.pack(">B", recipe) + ",".join(types).encode())
        elif kind == "S":
            ok = bool(state["outputs"])
            send("S", struct.pack(">B", 1 if ok else 0))
            if ok and not state["started"]:
                state["started"] = True
                threading.Thread(target=self._stream, args=(state, send), daemon=True).start()
        elif kind == "P":
            state["started"] = False
            send("P", struct.pack(">B", 1))
        elif kind == "U":
            recipe = payload[0]
            if recipe in state["inputs"]:
                names, fmt = state["inputs"][recipe]
                values = struct.unpack(fmt, payload[1:1 + struct.calcsize(fmt)])
                with r.lock:
                    for n, v in zip(names, values):
                        r.write_input(n, v, conn_id)
        # 'M' (text message) and anything else: nothing to answer

    def _stream(self, state, send) -> None:
        period = 1.0 / state["freq"]
        t_next = time.monotonic()
        names = state["outputs"]
        while self.alive and not self.dropped and state["started"]:
            if time.monotonic() >= self.robot.stalled_until:
                with self.robot.lock:
                    flat = []
                    for n in names:
                        v = self.robot.value(n)
                        flat.extend(v if isinstance(v, (list, tuple, np.ndarray)) else [v])
                try:
                    send("U", struct.pack(state["out_fmt"], 1, *flat))
                except OSError:
                    return
            t_next += period
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                t_next = time.monotonic()

    # ---- test control ----------------------------------------------------------------
    def handle(self, cmd: dict) -> dict:
        r = self.robot
        name = cmd["cmd"]
        if name == "protective_stop":
            r.protective_stop(cmd.get("why", "injected by the test"))
        elif name == "emergency_stop":
            r.emergency_stop()
        elif name == "drop":
            self.drop()
        elif name == "stall":
            r.stalled_until = time.monotonic() + float(cmd.get("seconds", 1.0))
        elif name == "unlock":
            r.unlock()
        elif name == "wait_servo":  # block until n servoJ commands arrived (bounded)
            deadline = time.monotonic() + float(cmd.get("timeout", 5.0))
            while r.servo_count < int(cmd.get("n", 1)) and time.monotonic() < deadline:
                time.sleep(0.005)
        elif name != "state":
            return {"error": f"unknown command {name!r}"}
        with r.lock:
            return {"q": r.q.tolist(), "qd": r.qd.tolist(), "q_min": r.q_min.tolist(), "q_max": r.q_max.tolist(), "target": r.target.tolist(),
                    "runtime_state": r.runtime_state, "safety_mode": r.safety_mode, "mode": r.mode,
                    "watchdog_freq": r.watchdog_freq, "servo_count": r.servo_count, "offset": r.offset,
                    "payload": r.payload, "tcp": r.tcp, "events": list(r.events), "counts": dict(self.counts),
                    "script_bytes": len(r.script)}


class FakeUr(EmulatorProcess):
    """Starts `fake_ur.py` on `host` (a 127.0.0.x address) in a subprocess."""

    def __init__(self, host: str = "127.0.0.2", q0=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0), idle: float = 60.0,
                 lifetime: float = 600.0, script_file: str | None = None):
        args = ["--host", host, "--q0=" + ",".join(str(v) for v in q0), "--idle", str(idle),
                "--lifetime", str(lifetime)]
        if script_file:
            args += ["--script-file", script_file]
        self.host = host
        super().__init__(Path(__file__), args)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--host", default="127.0.0.2")
    p.add_argument("--q0", default="0,-1.57,1.57,-1.57,-1.57,0")
    p.add_argument("--idle", type=float, default=60.0, help="exit after this many s with no client")
    p.add_argument("--lifetime", type=float, default=600.0, help="exit after this many s in any case")
    p.add_argument("--script-file", help="write the uploaded control script here")
    args = p.parse_args(argv)
    if not args.host.startswith("127."):
        print('{"error": "the fake UR binds loopback addresses only"}', flush=True)
        return 2
    try:
        emulator = Emulator(args.host, [float(v) for v in args.q0.split(",")], args.idle, args.lifetime,
                            args.script_file)
    except OSError as e:
        print(f'{{"error": "cannot listen on {args.host}: {e}"}}', flush=True)
        return 2
    print('{"ready": true}', flush=True)
    try:
        serve_commands(emulator.handle, emulator.should_exit)
    finally:
        emulator.alive = False
        emulator.drop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
