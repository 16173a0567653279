"""A fake pair of Dynamixel X servos (XM430-W350) on a pseudo-terminal, Protocol 2.0.

Run in a process of its own: it opens a pty (`os.openpty()`), reports the slave's path
("/dev/pts/N") in its ready line, and answers Protocol 2.0 instruction packets written
there: header FF FF FD 00, id, length, instruction, parameters (byte-stuffed), CRC-16
(polynomial 0x8005, computed here independently of dynamixel_sdk). Instructions: PING,
READ, WRITE, SYNC_READ, SYNC_WRITE, REBOOT; status packets carry the error byte (0x80
"alert" while a hardware error is set, 0x07 for a write to a read-only address, 0x04 for
a value out of range). Control table (X series): 0 model number (1020), 6 firmware, 7 id,
11 operating mode, 48/52 max/min position limit, 64 torque enable, 70 hardware error
status, 112 profile velocity, 116 goal position, 122 moving, 126 present current,
128 present velocity, 132 present position, 146 present temperature.

With torque on, the present position moves to the goal at the profile velocity (0.229
rpm units; 46 rpm when 0). The finger servo (the first id) stops at `--object-tick` when
closing onto an object and draws stall current there. Faults over stdin: overload
(hardware error bit 5 on a motor, torque off, as the servo does), mute (no more answers), drop
(lose the answers to the next `count` requests).
The process exits when stdin closes or after `--idle` s.
"""

from __future__ import annotations

import argparse
import os
import select
import struct
import sys
import threading
import time
import tty
from pathlib import Path

try:
    from emulators._process import EmulatorProcess, serve_commands
except ImportError:
    from _process import EmulatorProcess, serve_commands

MODEL_XM430_W350 = 1020
PING, READ, WRITE, REBOOT, STATUS, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x08, 0x55, 0x82, 0x83
BROADCAST = 0xFE
ERR_RANGE, ERR_ACCESS, ERR_ALERT = 0x04, 0x07, 0x80
READ_ONLY = set(range(0, 7)) | set(range(122, 147)) | {70}
TICKS_PER_RPM_UNIT = 0.229 / 60.0 * 4096  # ticks/s per profile-velocity unit


def crc16(data: bytes) -> int:
    """CRC-16 of Protocol 2.0: polynomial 0x8005, initial value 0, MSB first."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffed FD
        i += 1
    return bytes(out)


def packet(dxl_id: int, instruction: int, params: bytes) -> bytes:
    body = stuff(bytes([instruction]) + params)
    head = b"\xff\xff\xfd\x00" + bytes([dxl_id]) + struct.pack("<H", len(body) + 2)
    data = head + body
    return data + struct.pack("<H", crc16(data))


class Motor:
    def __init__(self, dxl_id: int, position: int):
        self.table = bytearray(147)
        self.id = dxl_id
        struct.pack_into("<H", self.table, 0, MODEL_XM430_W350)
        self.table[6], self.table[7], self.table[8], self.table[11] = 45, dxl_id, 1, 3
        struct.pack_into("<i", self.table, 48, 4095)
        struct.pack_into("<i", self.table, 52, 0)
        struct.pack_into("<i", self.table, 116, position)
        struct.pack_into("<i", self.table, 132, position)
        self.table[146] = 35
        self.pos = float(position)
        self.block_at = None  # tick an object stops the motor at, moving upwards
        self.goals: tuple[int, int] | None = None  # lowest and highest goal position written

    def get(self, addr: int, size: int) -> int:
        return int.from_bytes(self.table[addr:addr + size], "little", signed=True)

    def write(self, addr: int, data: bytes) -> int:
        if addr + len(data) > len(self.table) or any(a in READ_ONLY for a in range(addr, addr + len(data))):
            return ERR_ACCESS
        if addr == 116 and len(data) == 4:
            goal = int.from_bytes(data, "little", signed=True)
            if not self.get(52, 4) <= goal <= self.get(48, 4):
                return ERR_RANGE
            self.goals = (min(self.goals[0], goal), max(self.goals[1], goal)) if self.goals else (goal, goal)
        if addr <= 64 < addr + len(data) and self.table[70] and data[64 - addr]:
            return ERR_ALERT  # no torque while a hardware error is set (reboot clears it)
        self.table[addr:addr + len(data)] = data
        return 0

    def tick(self, dt: float) -> None:
        goal = self.get(116, 4)
        speed = (self.get(112, 4) or 200) * TICKS_PER_RPM_UNIT
        step = 0.0
        if self.table[64] and not self.table[70]:
            step = max(-speed * dt, min(speed * dt, goal - self.pos))
        new = self.pos + step
        current = 0
        if self.block_at is not None and self.pos <= self.block_at < new:
            new, current = float(self.block_at), 600  # stalled on the object (x 2.69 mA)
        elif self.block_at is not None and self.pos == self.block_at and goal > self.block_at and self.table[64]:
            current = 600
        velocity = (new - self.pos) / dt / TICKS_PER_RPM_UNIT
        self.pos = new
        struct.pack_into("<h", self.table, 126, current)
        struct.pack_into("<i", self.table, 128, int(round(velocity)))
        struct.pack_into("<i", self.table, 132, int(round(self.pos)))
        self.table[122] = 1 if step else 0


class Bus:
    def __init__(self, motors: dict[int, Motor], idle: float):
        self.motors, self.idle = motors, idle
        self.lock = threading.Lock()
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.alive, self.muted = True, False
        self.drop = 0  # answers still to lose (the `drop` command)
        self.packets = 0
        self.crc_errors = 0
        self.last_activity = time.monotonic()
        threading.Thread(target=self._serve, daemon=True).start()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        while self.alive:
            with self.lock:
                for m in self.motors.values():
                    m.tick(0.005)
            time.sleep(0.005)

    def _serve(self):
        buf = b""
        while self.alive:
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if not ready:
                continue
            try:
                buf += os.read(self.master, 4096)
            except OSError:
                time.sleep(0.05)
                continue
            self.last_activity = time.monotonic()
            while True:
                start = buf.find(b"\xff\xff\xfd\x00")
                if start < 0:
                    buf = buf[-3:]
                    break
                buf = buf[start:]
                if len(buf) < 7:
                    break
                length = struct.unpack_from("<H", buf, 5)[0]
                if len(buf) < 7 + length:
                    break
                raw, buf = buf[:7 + length], buf[7 + length:]
                if crc16(raw[:-2]) != struct.unpack_from("<H", raw, len(raw) - 2)[0]:
                    self.crc_errors += 1
                    continue
                self.packets += 1
                replies = self._handle(raw[4], unstuff(raw[7:-2]))
                if self.drop and replies:
                    self.drop -= 1  # a lossy bus: this request's answers are lost
                    continue
                if not self.muted:
                    for reply in replies:
                        os.write(self.master, reply)

    def _status(self, m: Motor, error: int, params: bytes = b"") -> bytes:
        return packet(m.id, STATUS, bytes([error | (ERR_ALERT if m.table[70] else 0)]) + params)

    def _handle(self, dxl_id: int, body: bytes) -> list[bytes]:
        inst, params = body[0], body[1:]
        with self.lock:
            targets = list(self.motors.values()) if dxl_id == BROADCAST else (
                [self.motors[dxl_id]] if dxl_id in self.motors else [])
            if inst == PING:
                return [self._status(m, 0, struct.pack("<HB", m.get(0, 2), m.table[6])) for m in targets]
            if inst == READ and len(params) == 4 and dxl_id != BROADCAST:
                addr, size = struct.unpack("<HH", params)
                return [self._status(m, 0, bytes(m.table[addr:addr + size])) for m in targets]
            if inst == WRITE and len(params) >= 3:
                addr = struct.unpack_from("<H", params)[0]
                out = [m.write(addr, params[2:]) for m in targets]
                return [] if dxl_id == BROADCAST else [self._status(m, e) for m, e in zip(targets, out)]
            if inst == REBOOT:
                for m in targets:
                    m.table[70], m.table[64] = 0, 0
                return [self._status(m, 0) for m in targets if dxl_id != BROADCAST]
            if inst == SYNC_READ and dxl_id == BROADCAST and len(params) >= 5:
                addr, size = struct.unpack_from("<HH", params)
                return [self._status(self.motors[i], 0, bytes(self.motors[i].table[addr:addr + size]))
                        for i in params[4:] if i in self.motors]
            if inst == SYNC_WRITE and dxl_id == BROADCAST and len(params) >= 4:
                addr, size = struct.unpack_from("<HH", params)
                data = params[4:]
                for k in range(0, len(data) - size, size + 1):
                    if data[k] in self.motors:
                        self.motors[data[k]].write(addr, data[k + 1:k + 1 + size])
                return []
        return []

    def should_exit(self) -> bool:
        return time.monotonic() - self.last_activity > self.idle

    def handle(self, cmd: dict) -> dict:
        name = cmd["cmd"]
        with self.lock:
            if name == "overload":
                m = self.motors[int(cmd.get("id", min(self.motors)))]
                m.table[70], m.table[64] = 0x20, 0
            elif name == "mute":
                self.muted = True
            elif name == "drop":
                self.drop = int(cmd.get("count", 1))
            elif name != "state":
                return {"error": f"unknown command {name!r}"}
            return {"port": self.path, "packets": self.packets, "crc_errors": self.crc_errors,
                    "motors": {str(i): {"position": m.get(132, 4), "goal": m.get(116, 4), "torque": m.table[64],
                                        "error": m.table[70], "profile_velocity": m.get(112, 4),
                                        "goal_range": list(m.goals or ())}
                               for i, m in self.motors.items()}}


class FakeDynamixel(EmulatorProcess):
    """Starts `fake_dynamixel.py` in a subprocess; `.port` is the pty to open."""

    def __init__(self, ids=(1, 2), positions=(1024, 2048), object_tick: int | None = None, idle: float = 60.0):
        args = ["--ids", ",".join(map(str, ids)), "--positions", ",".join(map(str, positions)), "--idle", str(idle)]
        if object_tick is not None:
            args += ["--object-tick", str(object_tick)]
        super().__init__(Path(__file__), args)
        self.port = self.ready["port"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ids", default="1,2")
    p.add_argument("--positions", default="1024,2048")
    p.add_argument("--object-tick", type=int, default=None)
    p.add_argument("--idle", type=float, default=60.0)
    args = p.parse_args(argv)
    ids = [int(v) for v in args.ids.split(",")]
    motors = {i: Motor(i, int(pos)) for i, pos in zip(ids, args.positions.split(","))}
    if args.object_tick is not None:
        motors[ids[0]].block_at = args.object_tick
    bus = Bus(motors, args.idle)
    print(f'{{"ready": true, "port": "{bus.path}"}}', flush=True)
    try:
        serve_commands(bus.handle, bus.should_exit)
    finally:
        bus.alive = False
    return 0


if __name__ == "__main__":
    sys.exit(main())
