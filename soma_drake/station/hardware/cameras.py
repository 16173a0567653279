"""Camera driver systems: recorded frames (ReplayCamera), a RealSense, a gphoto2 still camera.

Each is a LeafSystem whose periodic update fetches the newest frame into abstract state
(file reads for the replay camera, `poll_for_frames` for the RealSense, a capture thread's
latest picture for gphoto2, whose captures take seconds); the outputs `rgb_image`
(ImageRgba8U), `depth_image` (ImageDepth32F, metres; depth cameras only) and `status`
(CameraStatus) copy from that state, so no output waits on a device. `status.late` is
True while the newest frame is older than `max_frame_age` (or none came yet); perception
should then wait (`require_fresh_frame`) rather than trust old images.

A replay folder holds `index.yaml`:

    width: 640, height: 480            # the images' size
    intrinsics: {fx, fy, cx, cy}       # pixels, optional
    frames:
    - {t: 0.0, rgb: rgb_0000.png, depth: depth_0000.npy, X_TC: [16 numbers, row-major]}

`t` is the frame's capture time on the station's clock (s from the start); `rgb` a PNG
(colour), `depth` an NPY of float32 metres (0 = no return); either may be missing.
`write_replay_folder` writes one; `WristRecorder` (station.hardware.wrist_recorder)
records one from a simulated closed loop, a frame at every wrist capture.

The replay camera plays its frames by time (`play: time`, the default) or, for a closed
loop whose timing is not the recording's, by the camera's pose (`play: pose`: the frame
recorded nearest the pose on the camera's `X_WC` input, the station's `{camera}.X_WC`).

pyrealsense2 and gphoto2 belong to the optional `hardware` extra and are imported when
such a camera connects; neither device can be emulated here, so those two drivers are
exercised only up to the missing-library error in the tests.
"""

from __future__ import annotations

import dataclasses as dc
import logging
import math
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from soma_drake.errors import ConfigError, DriverError, PerceptionError
from soma_drake.station.hardware.configs import GPhoto2Camera, RealSenseCamera, ReplayCamera
from soma_drake.station.hardware.device_status import CameraStatus
from soma_drake.station.hardware.extras import import_extra

log = logging.getLogger(__name__)

INDEX_FILE = "index.yaml"


@dc.dataclass(frozen=True)
class _Frame:
    rgb: np.ndarray | None  # (H, W, 4) uint8
    depth: np.ndarray | None  # (H, W) float32
    status: CameraStatus

    def __deepcopy__(self, memo):
        return self


def require_fresh_frame(status: CameraStatus, name: str) -> None:
    """PerceptionError unless the camera's status shows a frame that is not late."""
    if status.frames == 0:
        raise PerceptionError(f"camera {name}: no frame received yet ({status.error or 'none arrived'})")
    if status.late:
        raise PerceptionError(f"camera {name}: the newest frame is {status.age:.2f} s old (late)")


class CameraSystem(LeafSystem):
    """The common shape of the camera systems: state, outputs, the update that calls
    `_fetch(t) -> (rgb, depth, t_frame, index) | None` and keeps the newest frame."""

    def __init__(self, name: str, width: int, height: int, period: float, max_frame_age: float,
                 has_rgb: bool, has_depth: bool):
        super().__init__()
        self.name, self.width, self.height = name, int(width), int(height)
        self.max_frame_age = float(max_frame_age)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Frame(None, None, CameraStatus())))
        on_state = {self.abstract_state_ticket(self._state)}
        if has_rgb:
            self.DeclareAbstractOutputPort("rgb_image",
                                           lambda: AbstractValue.Make(ImageRgba8U(self.width, self.height)),
                                           self._calc_rgb, prerequisites_of_calc=on_state)
        if has_depth:
            self.DeclareAbstractOutputPort("depth_image",
                                           lambda: AbstractValue.Make(ImageDepth32F(self.width, self.height)),
                                           self._calc_depth, prerequisites_of_calc=on_state)
            # When the frame on the outputs was taken (the sim station's port of the same name).
            self.DeclareVectorOutputPort("depth_time", 1, lambda c, o: o.SetAtIndex(0, self._get(c).status.t_frame),
                                         prerequisites_of_calc=on_state)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(CameraStatus()),
                                       lambda c, o: o.set_value(self._get(c).status), prerequisites_of_calc=on_state)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _get(self, context) -> _Frame:
        return context.get_abstract_state(self._state).get_value()

    def status(self, context) -> CameraStatus:
        return self._get(context).status

    def _calc_rgb(self, context, output):
        frame = self._get(context)
        image = output.get_mutable_value()
        image.mutable_data[:] = frame.rgb if frame.rgb is not None else 0

    def _calc_depth(self, context, output):
        frame = self._get(context)
        image = output.get_mutable_value()
        image.mutable_data[:, :, 0] = frame.depth if frame.depth is not None else 0.0

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def _fetch(self, context, t: float, status: CameraStatus):
        """The newest frame not yet on the outputs as (rgb, depth, t_frame, index), or None
        (a fifth element, a note, goes to `status.error`)."""
        raise NotImplementedError

    def _initialize(self, context, state):
        self.connect()
        state.get_mutable_abstract_state(self._state).set_value(_Frame(None, None, CameraStatus(connected=True)))
        return EventStatus.Succeeded()

    def _update(self, context, state):
        t = context.get_time()
        frame = self._get(context)
        try:
            fetched = self._fetch(context, t, frame.status)
            error = frame.status.error  # what the frame on the outputs came with, until the next
        except DriverError as e:
            fetched, error = None, str(e)
        s = frame.status
        if fetched is not None:
            rgb, depth, t_frame, index, *note = fetched
            error = note[0] if note else ""
            s = dc.replace(s, frames=s.frames + 1, t_frame=float(t_frame), frame_index=int(index),
                           cursor=int(index) if index >= 0 else s.cursor)
            frame = _Frame(rgb if rgb is not None else frame.rgb, depth if depth is not None else frame.depth, s)
        age = float(t - s.t_frame) if s.frames else math.inf
        s = dc.replace(s, age=age, late=bool(age > self.max_frame_age), error=error)
        if s.late and not frame.status.late and s.frames:
            log.warning("camera %s: frame %.2f s old (late)", self.name, age)
        state.get_mutable_abstract_state(self._state).set_value(dc.replace(frame, status=s))
        return EventStatus.Succeeded()


def _rgba(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=np.uint8)
    if rgb.shape[2] == 4:
        return rgb
    return np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)


# ---------------------------------------------------------------------------------
# Replay
# ---------------------------------------------------------------------------------
def read_replay_index(folder: str | Path, where: str) -> dict:
    """The checked index of a replay folder (ConfigError naming the folder if it is not one)."""
    import yaml

    folder = Path(folder)
    index_path = folder / INDEX_FILE
    if not folder.is_dir():
        raise ConfigError(f"{where}.folder {str(folder)!r}: no such folder")
    if not index_path.is_file():
        raise ConfigError(f"{where}.folder {str(folder)!r}: no {INDEX_FILE} in it")
    try:
        index = yaml.safe_load(index_path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ConfigError(f"{where}: {index_path} is not YAML ({' '.join(str(e).split())})") from None
    if not isinstance(index, dict) or not isinstance(index.get("frames"), list):
        raise ConfigError(f"{where}: {index_path} needs a 'frames' list")
    if not index["frames"]:
        raise ConfigError(f"{where}: {index_path} lists no frames")
    for key in ("width", "height"):
        if not isinstance(index.get(key), int) or index[key] < 1:
            raise ConfigError(f"{where}: {index_path} needs a positive integer {key!r}")
    k = index.get("intrinsics")
    if k is not None and not (isinstance(k, dict) and all(
            isinstance(k.get(n), (int, float)) and math.isfinite(k[n]) and k[n] > 0 for n in ("fx", "fy", "cx", "cy"))):
        raise ConfigError(f"{where}: {index_path} intrinsics need positive numbers fx, fy, cx and cy")
    last = -math.inf
    for i, f in enumerate(index["frames"]):
        if not isinstance(f, dict) or not isinstance(f.get("t"), (int, float)) or not math.isfinite(f["t"]):
            raise ConfigError(f"{where}: {index_path} frames[{i}] needs a finite time t")
        if f["t"] < last:
            raise ConfigError(f"{where}: {index_path} frames[{i}]: times must not decrease")
        last = f["t"]
        if not f.get("rgb") and not f.get("depth"):
            raise ConfigError(f"{where}: {index_path} frames[{i}] names no rgb or depth file")
        for key in ("rgb", "depth"):
            if f.get(key) and not (folder / f[key]).is_file():
                raise ConfigError(f"{where}: {index_path} frames[{i}].{key}: no file {f[key]!r}")
    return index


PLAY_MODES = ("time", "pose")


class ReplayCameraSystem(CameraSystem):
    """Plays the frames of a replay folder at their recorded times, or by the camera's pose
    (`config.play`; see the module docstring).

    With the scenario's CameraConfig of this camera, the ports follow it (size, rgb, depth)
    and the folder is read when the camera connects (building a station touches no file);
    without one, the folder's index is read here. With `play: pose` the system has an
    input `X_WC` (RigidTransform), the camera's pose now (W is the table frame T)."""

    def __init__(self, config: ReplayCamera, name: str, camera_config=None):
        self.where = f"model_drivers.{name}"
        self._camera_config = camera_config
        self.folder = Path(config.folder)
        self.loop, self.fps = config.loop, config.fps
        self.play = config.play
        self.tolerance = (float(config.position_tolerance), float(config.angle_tolerance))
        self.index = None
        if camera_config is None:
            self._read_index()
            frames = self.index["frames"]
            size, rgb, depth = (self.index["width"], self.index["height"]), any(f.get("rgb") for f in frames), any(
                f.get("depth") for f in frames)
        else:
            size, rgb, depth = (camera_config.width, camera_config.height), camera_config.rgb, camera_config.depth
        super().__init__(name, size[0], size[1], 1.0 / config.fps, config.max_frame_age, rgb, depth)
        self._has = (rgb, depth)
        if self.play == "pose":
            from pydrake.math import RigidTransform

            self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))

    def _read_index(self) -> None:
        index = read_replay_index(self.folder, self.where)
        if hasattr(self, "width") and (index["width"], index["height"]) != (self.width, self.height):
            raise ConfigError(f"{self.where}: the frames in {str(self.folder)!r} are {index['width']}x"
                              f"{index['height']}, the camera is {self.width}x{self.height}")
        k = index.get("intrinsics")
        if k and self._camera_config is not None:
            check_device_intrinsics(self.name, (index["width"], index["height"], k["fx"], k["fy"], k["cx"], k["cy"]),
                                    self._camera_config, f"the frames in {str(self.folder)!r} were taken")
        self.index = index
        self._times = np.array([f["t"] for f in index["frames"]])
        self.duration = index["frames"][-1]["t"] + 1.0 / self.fps
        if self.play == "pose":
            missing = [i for i, f in enumerate(index["frames"]) if f.get("X_TC") is None]
            if missing:
                raise ConfigError(f"{self.where}: play: pose needs every frame's camera pose, but frames[{missing[0]}] "
                                  f"in {str(self.folder / INDEX_FILE)!r} has no X_TC")
            X = [self.X_TC(i) for i in range(len(index["frames"]))]
            self._p = np.array([x[:3, 3] for x in X])
            self._R = np.array([x[:3, :3] for x in X])

    def connect(self) -> None:
        if self.index is None:
            self._read_index()

    def _fetch(self, context, t: float, status: CameraStatus):
        if self.play == "pose":
            return self._fetch_by_pose(context, t, status)
        t_play = t % self.duration if self.loop else t
        i = int(np.searchsorted(self._times, t_play, side="right")) - 1
        if i < 0 or (i == status.frame_index and status.frames):
            return None
        return (*self.load(i), t - (t_play - self._times[i]), i)

    def pose_errors(self, X_WC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position error m, angle error rad) of every frame's recorded pose from X_WC (4x4)."""
        d = np.linalg.norm(self._p - X_WC[:3, 3], axis=1)
        cos = (np.einsum("nij,ij->n", self._R, X_WC[:3, :3]) - 1.0) / 2.0
        return d, np.arccos(np.clip(cos, -1.0, 1.0))

    def _fetch_by_pose(self, context, t: float, status: CameraStatus):
        if not self._X_WC.HasValue(context):
            raise DriverError(f"camera {self.name}: play: pose needs the camera pose on its X_WC input")
        d, a = self.pose_errors(self._X_WC.Eval(context).GetAsMatrix4())
        ok = np.flatnonzero((d <= self.tolerance[0]) & (a <= self.tolerance[1]))
        if not ok.size:
            if status.frames and status.frame_index == -1:
                return None  # blank already
            j = int(np.argmin(d + 0.1 * a))  # 0.1 m per rad: the nearest, for the note only
            blank = (np.zeros((self.height, self.width, 4), np.uint8) if self._has[0] else None,
                     np.zeros((self.height, self.width), np.float32) if self._has[1] else None)
            return (*blank, t, -1, f"camera {self.name}: no recorded frame within {self.tolerance[0]:g} m / "
                                   f"{self.tolerance[1]:g} rad of the camera pose (nearest: frame {j}, "
                                   f"{1e3 * d[j]:.1f} mm, {np.degrees(a[j]):.1f} deg); the images are blank")
        later = ok[ok >= max(status.cursor, 0)]
        i = int(later[0] if later.size else ok[np.argmin(d[ok])])
        if i == status.frame_index:
            return None
        return (*self.load(i), t, i)

    def load(self, i: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(rgba, depth) of frame i, read from the folder (DriverError for a bad file)."""
        import cv2

        f = self.index["frames"][i]
        rgb = depth = None
        if f.get("rgb"):
            bgr = cv2.imread(str(self.folder / f["rgb"]), cv2.IMREAD_COLOR)
            if bgr is None or bgr.shape[:2] != (self.height, self.width):
                raise DriverError(f"camera {self.name}: {f['rgb']} is not a {self.width}x{self.height} image")
            rgb = _rgba(bgr[:, :, ::-1])
        if f.get("depth"):
            depth = np.load(self.folder / f["depth"]).astype(np.float32)
            if depth.shape != (self.height, self.width):
                raise DriverError(f"camera {self.name}: {f['depth']} is {depth.shape}, not "
                                  f"{self.height}x{self.width}")
        return rgb, depth

    def X_TC(self, i: int) -> np.ndarray | None:
        """The recorded camera pose of frame i (4x4 in the table frame), if the index has it."""
        X = self.index["frames"][i].get("X_TC")
        return None if X is None else np.asarray(X, dtype=float).reshape(4, 4)

    def intrinsics(self):
        """The recorded intrinsics as a perception CameraIntrinsics (None if not recorded)."""
        from soma_drake.perception.camera import CameraIntrinsics

        k = self.index.get("intrinsics") if self.index is not None else None
        if not k:
            return None
        return CameraIntrinsics(self.width, self.height, float(k["fx"]), float(k["fy"]), float(k["cx"]),
                                float(k["cy"]))


def write_replay_folder(folder: str | Path, frames: Sequence[dict], *, width: int, height: int,
                        intrinsics=None) -> Path:
    """Writes a replay folder: each frame a dict {t, rgb (H,W,3|4 uint8, optional),
    depth (H,W float32 m, optional), X_TC (4x4, optional)}; returns the folder."""
    import cv2
    import yaml

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, f in enumerate(frames):
        entry = {"t": float(f["t"])}
        if f.get("rgb") is not None:
            entry["rgb"] = f"rgb_{i:04d}.png"
            cv2.imwrite(str(folder / entry["rgb"]), np.asarray(f["rgb"])[:, :, 2::-1])
        if f.get("depth") is not None:
            entry["depth"] = f"depth_{i:04d}.npy"
            np.save(folder / entry["depth"], np.asarray(f["depth"], dtype=np.float32))
        if f.get("X_TC") is not None:
            entry["X_TC"] = [float(v) for v in np.asarray(f["X_TC"], dtype=float).ravel()]
        entries.append(entry)
    index = {"width": int(width), "height": int(height), "frames": entries}
    if intrinsics is not None:
        index["intrinsics"] = {k: float(getattr(intrinsics, k)) for k in ("fx", "fy", "cx", "cy")}
    (folder / INDEX_FILE).write_text(yaml.safe_dump(index, sort_keys=False))
    return folder


# ---------------------------------------------------------------------------------
# RealSense
# ---------------------------------------------------------------------------------
class RealSenseSystem(CameraSystem):
    """An Intel RealSense through pyrealsense2: depth aligned to colour, polled without blocking."""

    def __init__(self, config: RealSenseCamera, name: str, camera_config=None):
        self.config = config
        self._camera_config = camera_config
        self._pipeline = self._align = None
        self._depth_scale = 0.001
        self._intrinsics = None
        super().__init__(name, config.width, config.height, 1.0 / config.fps, config.max_frame_age, True, True)

    def intrinsics(self):
        """The device's calibrated colour intrinsics (depth is aligned to colour), read when
        it connects (None before): what perception uses on this camera."""
        return self._intrinsics

    def connect(self) -> None:
        if self._pipeline is not None:
            return
        rs = import_extra("pyrealsense2", f"model_drivers.{self.name} (!RealSenseCamera)")
        c = self.config
        pipeline, rs_config = rs.pipeline(), rs.config()
        if c.serial:
            rs_config.enable_device(c.serial)
        rs_config.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, int(c.fps))
        rs_config.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, int(c.fps))
        try:
            profile = pipeline.start(rs_config)
        except RuntimeError as e:
            raise DriverError(f"camera {self.name}: RealSense {c.serial or '(any)'} did not start "
                              f"({' '.join(str(e).split())})") from None
        self._depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
        self._pipeline, self._align = pipeline, rs.align(rs.stream.color)
        k = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self._intrinsics = check_device_intrinsics(self.name, (k.width, k.height, k.fx, k.fy, k.ppx, k.ppy),
                                                   self._camera_config)

    def close(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            pipeline.stop()

    def _fetch(self, context, t: float, status: CameraStatus):
        frames = self._pipeline.poll_for_frames()  # never blocks
        if not frames:
            return None
        frames = self._align.process(frames)
        depth = np.asanyarray(frames.get_depth_frame().get_data()).astype(np.float32) * self._depth_scale
        rgb = _rgba(np.asanyarray(frames.get_color_frame().get_data()))
        return rgb, depth, t, -1


# ---------------------------------------------------------------------------------
# gphoto2
# ---------------------------------------------------------------------------------
class GPhoto2System(CameraSystem):
    """A still camera through python-gphoto2: a background thread captures; the update
    takes the newest picture (a capture takes seconds, far longer than an update)."""

    def __init__(self, config: GPhoto2Camera, name: str, width: int, height: int):
        self.config = config
        self._camera = None
        self._latest = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        super().__init__(name, width, height, 1.0 / config.fps, config.max_frame_age, True, False)

    def connect(self) -> None:
        if self._camera is not None:
            return
        gp = import_extra("gphoto2", f"model_drivers.{self.name} (!GPhoto2Camera)")
        try:
            camera = gp.Camera()
            if self.config.port:
                ports = gp.PortInfoList()
                ports.load()
                camera.set_port_info(ports[ports.lookup_path(self.config.port)])
            camera.init()
        except gp.GPhoto2Error as e:
            raise DriverError(f"camera {self.name}: no camera on gphoto2 port {self.config.port!r} ({e})") from None
        self._camera, self._t0 = camera, time.monotonic()
        threading.Thread(target=self._capture_loop, args=(gp,), daemon=True).start()

    def _capture_loop(self, gp) -> None:
        import cv2

        while not self._stop.is_set():
            try:
                path = self._camera.capture(gp.GP_CAPTURE_IMAGE)
                data = self._camera.file_get(path.folder, path.name, gp.GP_FILE_TYPE_NORMAL).get_data_and_size()
                bgr = cv2.imdecode(np.frombuffer(memoryview(data), np.uint8), cv2.IMREAD_COLOR)
                if bgr is not None:
                    bgr = cv2.resize(bgr, (self.width, self.height), interpolation=cv2.INTER_AREA)
                    with self._lock:
                        self._latest = (_rgba(bgr[:, :, ::-1]), time.monotonic() - self._t0)
            except gp.GPhoto2Error as e:
                log.warning("camera %s: capture failed: %s", self.name, e)
                self._stop.wait(1.0)
            self._stop.wait(1.0 / self.config.fps)

    def close(self) -> None:
        self._stop.set()
        camera, self._camera = self._camera, None
        if camera is not None:
            camera.exit()

    def _fetch(self, context, t: float, status: CameraStatus):
        with self._lock:
            latest, self._latest = self._latest, None
        if latest is None:
            return None
        rgb, t_wall = latest
        return rgb, None, t - max(0.0, (time.monotonic() - self._t0) - t_wall), -1


#: px, largest difference between a device's calibrated intrinsics and the scenario's
#: CameraConfig of it (the hardware station renders the robot mask through the config).
INTRINSICS_TOLERANCE = 1.0


def check_device_intrinsics(name: str, device: tuple, camera_config=None, source: str = "the device is calibrated"):
    """CameraIntrinsics of a device's (width, height, fx, fy, cx, cy); ConfigError naming
    the config fields when the scenario's CameraConfig of the camera says otherwise by more
    than INTRINSICS_TOLERANCE px (its robot mask would not fall on the robot)."""
    from soma_drake.perception.camera import CameraIntrinsics

    w, h, fx, fy, cx, cy = device
    intr = CameraIntrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy))
    if camera_config is not None:
        _, depth = camera_config.MakeCameras()
        k = depth.core().intrinsics()
        said = (k.width(), k.height(), k.focal_x(), k.focal_y(), k.center_x(), k.center_y())
        if (said[0], said[1]) != (intr.width, intr.height) or max(
                abs(a - b) for a, b in zip(said[2:], (intr.fx, intr.fy, intr.cx, intr.cy))) > INTRINSICS_TOLERANCE:
            raise ConfigError(
                f"cameras.{name}: {source} {intr.width}x{intr.height}, fx {intr.fx:.2f}, fy "
                f"{intr.fy:.2f}, cx {intr.cx:.2f}, cy {intr.cy:.2f}; the scenario says {said[0]}x{said[1]}, "
                f"fx {said[2]:.2f}, fy {said[3]:.2f}, cx {said[4]:.2f}, cy {said[5]:.2f}: set its width, height, "
                f"focal {{x, y}}, center_x and center_y to match")
    return intr


def make_camera_system(config, name: str, camera_config=None) -> CameraSystem:
    """The camera driver system for a camera driver config (and the scenario's
    CameraConfig of that camera, whose size a replay folder must match)."""
    where = f"model_drivers.{name}"
    if not (math.isfinite(config.fps) and config.fps > 0):
        raise ConfigError(f"{where}.fps must be a positive number, got {config.fps}")
    if not (math.isfinite(config.max_frame_age) and config.max_frame_age > 0):
        raise ConfigError(f"{where}.max_frame_age must be a positive number, got {config.max_frame_age}")
    if isinstance(config, ReplayCamera):
        if config.play not in PLAY_MODES:
            raise ConfigError(f"{where}.play must be one of {', '.join(PLAY_MODES)}, got {config.play!r}")
        for field in ("position_tolerance", "angle_tolerance"):
            value = getattr(config, field)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{where}.{field} must be a positive number, got {value}")
        if config.play == "pose" and camera_config is None:
            raise ConfigError(f"{where}: play: pose needs the camera's pose: add cameras.{name} (its X_PB) to "
                              f"the scenario")
        system = ReplayCameraSystem(config, name, camera_config)
    elif isinstance(config, RealSenseCamera):
        system = RealSenseSystem(config, name, camera_config)
    elif isinstance(config, GPhoto2Camera):
        width, height = (camera_config.width, camera_config.height) if camera_config else (1920, 1440)
        system = GPhoto2System(config, name, width, height)
    else:
        raise ConfigError(f"{where}: {type(config).__name__} is not a camera driver")
    if camera_config is not None and (camera_config.width, camera_config.height) != (system.width, system.height):
        raise ConfigError(f"{where}: the driver gives {system.width}x{system.height} images, scenario cameras.{name} "
                          f"says {camera_config.width}x{camera_config.height}")
    return system


__all__ = ["CameraSystem", "ReplayCameraSystem", "RealSenseSystem", "GPhoto2System", "make_camera_system",
           "read_replay_index", "write_replay_folder", "require_fresh_frame", "check_device_intrinsics", "INDEX_FILE",
           "INTRINSICS_TOLERANCE", "PLAY_MODES"]
