"""Hardware driver configs, chosen by YAML tag in `Scenario.model_drivers` (like the sim ones).

`!UrRtdeDriver {host: ...}` for the UR5e (ur_rtde), `!Robotiq2f85Driver {host, port}` for
the 1-DOF gripper (the Robotiq URCap socket), `!DynamixelGripperDriver {port, baud, ...}`
for the 2-DOF gripper's servos (Protocol 2.0), `!RealSenseCamera {serial}`,
`!GPhoto2Camera {port}` and `!ReplayCamera {folder}` for the cameras (the key in
`model_drivers` is the camera's name, e.g. `cam_wrist`). Each has a `control_period`
(s): the period of its driver system's update, where all of its device I/O happens.

No `from __future__ import annotations`, no frozen dataclasses, no tuples: these are read
by `pydrake.common.yaml.yaml_load_typed`.
"""

import dataclasses as dc
import math

#: The UR5e's joint range (rad): +-360 deg on every joint but the elbow (+-180 deg).
UR5E_LOWER = [-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi]
UR5E_UPPER = [2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi]


@dc.dataclass
class UrRtdeDriver:
    """The UR5e through ur_rtde: servoJ streaming from `ur5e.position`, state read back.

    Every command is checked before it is sent: inside [joint_lower, joint_upper], no faster
    than `joint_velocity` and `joint_acceleration` from the previous command, within
    `max_tracking_error` of the measured joints, and with tool0 inside `workspace`
    [x_min, x_max, y_min, y_max, z_min, z_max] (m, in the robot's base frame as the
    pendant shows it). The robot's RTDE watchdog stops the control script when no
    command arrives for 1/watchdog_frequency s; the driver halts when no new robot
    data arrives for `stale_timeout` s. The closed loop plans and perceives inside updates
    that pause the diagram for up to seconds, while the arm is commanded at rest: once the
    commanded speed has been below 0.01 rad/s for 0.05 s the driver relaxes the watchdog to
    `rest_watchdog_frequency` (and restores `watchdog_frequency` before the next moving
    command), and after half a watchdog period without an update a background thread
    streams servoJ at the last command sent (the arm stands at the commanded position), for
    at most `max_hold` s; then it stops and the robot's watchdog stops the script.
    """

    host: str = "192.168.1.10"
    frequency: float = 500.0  # Hz: the servoJ / read rate (500 on e-Series)
    joint_velocity: list[float] = dc.field(default_factory=lambda: [math.pi] * 6)  # rad/s
    joint_acceleration: list[float] = dc.field(default_factory=lambda: [40.0] * 6)  # rad/s^2
    joint_lower: list[float] = dc.field(default_factory=lambda: list(UR5E_LOWER))
    joint_upper: list[float] = dc.field(default_factory=lambda: list(UR5E_UPPER))
    workspace: list[float] = dc.field(default_factory=lambda: [-0.9, 0.9, -0.9, 0.9, 0.0, 1.0])
    payload: float = 1.0  # kg, gripper + camera
    payload_cog: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.05])  # m, in tool0
    tcp_offset: list[float] = dc.field(default_factory=lambda: [0.0] * 6)  # [x, y, z, rx, ry, rz]
    lookahead_time: float = 0.1  # s, servoJ smoothing (0.03 .. 0.2)
    gain: float = 300.0  # servoJ proportional gain (100 .. 2000)
    watchdog_frequency: float = 10.0  # Hz
    stale_timeout: float = 0.25  # s
    max_tracking_error: float = 0.25  # rad
    max_start_distance: float = 0.05  # rad, planned start vs measured joints (--dry-run)
    connect_timeout: float = 5.0  # s
    max_hold: float = 60.0  # s, the longest hold of the arm while the diagram is paused
    rest_watchdog_frequency: float = 0.2  # Hz, the watchdog while the command stands still

    @property
    def control_period(self) -> float:
        return 1.0 / self.frequency if self.frequency > 0 else math.nan


@dc.dataclass
class Robotiq2f85Driver:
    """The Robotiq 2F-85 through its URCap socket (ASCII "SET POS 128" / "GET POS").

    The 2F-85 opens 85 mm at POS 0 and closes at POS 255; `speed` and `force` are its
    SPE and FOR registers (0..255)."""

    host: str = "192.168.1.10"
    port: int = 63352
    speed: int = 255
    force: int = 100
    stroke: float = 0.085  # m, the opening at POS 0
    rate: float = 50.0  # Hz
    timeout: float = 1.0  # s, per socket request
    rated_force: float = 235.0  # N at FOR 255 (datasheet), for gripper.force_measured

    @property
    def control_period(self) -> float:
        return 1.0 / self.rate if self.rate > 0 else math.nan


@dc.dataclass
class DynamixelGripperDriver:
    """The 2-DOF gripper's two Dynamixel X servos (Protocol 2.0, position mode).

    `motor_ids` = [finger, tilt]. The finger servo maps linearly from `finger_ticks`
    [open, closed] to the opening [max_opening, min_opening] of the scenario's gripper;
    the tilt servo turns `tilt_zero` +- tilt (4096 ticks per turn) within `tilt_limit`."""

    port: str = "/dev/ttyUSB0"
    baud: int = 57600
    motor_ids: list[int] = dc.field(default_factory=lambda: [1, 2])
    finger_ticks: list[int] = dc.field(default_factory=lambda: [1024, 3072])
    tilt_zero: int = 2048
    tilt_limit: float = math.pi / 2  # rad
    profile_velocity: int = 200  # x 0.229 rpm
    rate: float = 50.0  # Hz
    # Status reads in a row that may go unanswered before the driver halts (a serial bus
    # drops a packet now and then; a mute servo halts within (max_missed_reads + 1) / rate s).
    max_missed_reads: int = 3

    @property
    def control_period(self) -> float:
        return 1.0 / self.rate if self.rate > 0 else math.nan


@dc.dataclass
class RealSenseCamera:
    """An Intel RealSense (the D405 wrist camera) through pyrealsense2."""

    serial: str = ""
    width: int = 640
    height: int = 480
    fps: float = 30.0
    max_frame_age: float = 0.5  # s: an older frame is late

    @property
    def control_period(self) -> float:
        return 1.0 / self.fps if self.fps > 0 else math.nan


@dc.dataclass
class GPhoto2Camera:
    """A still camera through libgphoto2 (the ceiling camera), e.g. port "usb:001,005"."""

    port: str = ""
    fps: float = 0.5  # captures per second
    max_frame_age: float = 5.0

    @property
    def control_period(self) -> float:
        return 1.0 / self.fps if self.fps > 0 else math.nan


@dc.dataclass
class ReplayCamera:
    """Plays recorded frames: a folder with `index.yaml` (see cameras.write_replay_folder)
    listing each frame's time (s), its rgb (PNG) and depth (NPY, metres) files and the
    camera pose it was taken from (X_TC).

    `play` chooses the frame on the outputs: "time" (the default) the frame recorded last
    at or before the station's time; "pose" the frame recorded nearest the camera's pose
    now (the station's `{camera}.X_WC`, from the measured joints), within
    `position_tolerance` (m) and `angle_tolerance` (rad) -- for a closed loop, whose timing
    differs from the recording's; among frames within tolerance of the same pose the first
    not before the last one served (capture order). Away from every recorded pose the
    outputs are blank (depth 0: no return) and `status.error` says so."""

    folder: str = ""
    fps: float = 10.0  # how often the driver looks for the next frame
    max_frame_age: float = 1.0  # s: a frame older than this is late
    loop: bool = False  # start over after the last frame (play: time)
    play: str = "time"  # time | pose
    position_tolerance: float = 0.01  # m (play: pose)
    angle_tolerance: float = 0.05  # rad (play: pose)

    @property
    def control_period(self) -> float:
        return 1.0 / self.fps if self.fps > 0 else math.nan


#: Every hardware driver config type (the station builds the hardware Diagram if any is used).
HARDWARE_DRIVERS = (UrRtdeDriver, Robotiq2f85Driver, DynamixelGripperDriver, RealSenseCamera, GPhoto2Camera,
                    ReplayCamera)
CAMERA_DRIVERS = (RealSenseCamera, GPhoto2Camera, ReplayCamera)

__all__ = ["UrRtdeDriver", "Robotiq2f85Driver", "DynamixelGripperDriver", "RealSenseCamera", "GPhoto2Camera",
           "ReplayCamera", "HARDWARE_DRIVERS", "CAMERA_DRIVERS", "UR5E_LOWER", "UR5E_UPPER"]
