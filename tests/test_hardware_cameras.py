"""Camera driver systems: the replay camera's frames, no frames, late frames and recovery;
the RealSense / gphoto2 drivers' clear error when their library (hardware extra) is missing."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from soma_drake.errors import ConfigError, PerceptionError
from soma_drake.station.hardware.cameras import make_camera_system, require_fresh_frame, write_replay_folder
from soma_drake.station.hardware.configs import GPhoto2Camera, RealSenseCamera, ReplayCamera

W, H = 8, 6


def frames(times):
    rng = np.random.default_rng(0)
    return [{"t": t, "rgb": rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
             "depth": np.full((H, W), 0.3 + 0.01 * i, np.float32)} for i, t in enumerate(times)]


def run(system, t):
    simulator = Simulator(system)
    simulator.Initialize()
    simulator.AdvanceTo(t)
    return simulator.get_context()


def test_frames_play_at_their_times_late_frames_are_flagged_and_recovery_follows(tmp_path):
    recorded = frames([0.0, 0.1, 1.5])
    folder = write_replay_folder(tmp_path / "cam", recorded, width=W, height=H)
    camera = make_camera_system(ReplayCamera(folder=str(folder), fps=20.0, max_frame_age=0.5), "cam")
    simulator = Simulator(camera)
    simulator.Initialize()
    context = simulator.get_context()
    simulator.AdvanceTo(0.12)
    status = camera.status(context)
    require_fresh_frame(status, "cam")
    assert status.frame_index == 1 and status.frames == 2
    rgb = camera.GetOutputPort("rgb_image").Eval(context).data
    depth = camera.GetOutputPort("depth_image").Eval(context).data
    assert np.array_equal(rgb[:, :, :3], recorded[1]["rgb"]) and np.all(rgb[:, :, 3] == 255)
    assert np.allclose(depth[:, :, 0], 0.31)
    simulator.AdvanceTo(1.0)  # the next frame is 1.4 s after the last: late
    status = camera.status(context)
    assert status.late and 0.8 <= status.age <= 0.9  # at the last update, one period ago at most
    with pytest.raises(PerceptionError, match=r"camera cam: the newest frame is 0\.\d\d s old \(late\)"):
        require_fresh_frame(status, "cam")
    assert np.allclose(camera.GetOutputPort("depth_image").Eval(context).data[:, :, 0], 0.31)  # held, flagged
    simulator.AdvanceTo(1.6)
    status = camera.status(context)
    require_fresh_frame(status, "cam")  # recovered
    assert status.frame_index == 2 and status.frames == 3


def test_a_camera_with_no_frames_yet_gives_blank_images_and_a_clear_refusal(tmp_path):
    folder = write_replay_folder(tmp_path / "cam", frames([5.0]), width=W, height=H)
    camera = make_camera_system(ReplayCamera(folder=str(folder)), "cam")
    context = run(camera, 1.0)
    status = camera.status(context)
    assert status.frames == 0 and status.late
    assert not camera.GetOutputPort("depth_image").Eval(context).data.any()
    with pytest.raises(PerceptionError, match="camera cam: no frame received yet"):
        require_fresh_frame(status, "cam")


def test_replay_folder_problems_are_one_line_config_errors(tmp_path):
    empty = write_replay_folder(tmp_path / "empty", [], width=W, height=H)
    with pytest.raises(ConfigError, match=r"model_drivers.cam: .*index.yaml lists no frames"):
        make_camera_system(ReplayCamera(folder=str(empty)), "cam")
    (tmp_path / "bare").mkdir()
    with pytest.raises(ConfigError, match=r"model_drivers.cam.folder .*: no index.yaml in it"):
        make_camera_system(ReplayCamera(folder=str(tmp_path / "bare")), "cam")
    with pytest.raises(ConfigError, match="fps must be a positive number"):
        make_camera_system(ReplayCamera(folder=str(empty), fps=0.0), "cam")


@pytest.mark.parametrize("config, module", [(RealSenseCamera(serial="123"), "pyrealsense2"),
                                            (GPhoto2Camera(port="usb:001,005"), "gphoto2")])
def test_live_cameras_name_the_hardware_extra_when_their_library_is_missing(config, module):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed; the device itself cannot be emulated here")
    camera = make_camera_system(config, "cam_x")  # builds without the library
    with pytest.raises(ConfigError, match=rf"model_drivers.cam_x .* needs the Python module '{module}': "
                                          r"install the hardware extra \(pip install 'soma_drake\[hardware\]'\)"):
        camera.connect()


def test_play_by_pose_serves_the_frame_recorded_nearest_the_camera_pose_in_capture_order(tmp_path):
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.systems.sensors import CameraConfig

    A = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.4, 0.0, 0.3])
    B = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.5, 0.1, 0.25])
    recorded = frames([3.0, 7.0, 9.0])  # recorded times that a closed loop will not repeat
    for f, X in zip(recorded, (A, B, A)):  # the same view taken twice: first and last
        f["X_TC"] = X.GetAsMatrix4()
    folder = write_replay_folder(tmp_path / "cam", recorded, width=W, height=H)
    camera = make_camera_system(ReplayCamera(folder=str(folder), fps=50.0, play="pose"), "cam",
                                CameraConfig(width=W, height=H, rgb=True, depth=True))
    simulator = Simulator(camera)
    context = simulator.get_mutable_context()
    pose = camera.GetInputPort("X_WC")
    served = []
    # at A (2 mm off), at B, away from both, at A again
    for X, t in ((A @ RigidTransform([0.002, 0.0, 0.0]), 0.1), (B, 0.2), (RigidTransform([0.0, 0.0, 1.0]), 0.3),
                 (A, 0.4)):
        pose.FixValue(context, X)
        if t == 0.1:
            simulator.Initialize()
        simulator.AdvanceTo(t)
        status = camera.status(context)
        served.append((status.frame_index, float(camera.GetOutputPort("depth_image").Eval(context).data.max())))
        if status.frame_index < 0:
            assert "no recorded frame within 0.01 m / 0.05 rad of the camera pose" in status.error
    assert served == [(0, pytest.approx(0.30)), (1, pytest.approx(0.31)), (-1, 0.0), (2, pytest.approx(0.32))]


def test_play_by_pose_needs_recorded_poses_and_a_known_mode(tmp_path):
    from pydrake.systems.sensors import CameraConfig

    folder = write_replay_folder(tmp_path / "cam", frames([0.0]), width=W, height=H)  # no X_TC
    config = CameraConfig(width=W, height=H, rgb=True, depth=True)
    camera = make_camera_system(ReplayCamera(folder=str(folder), play="pose"), "cam", config)
    with pytest.raises(ConfigError, match=r"model_drivers.cam: play: pose needs every frame's camera pose, but "
                                          r"frames\[0\] .* has no X_TC"):
        camera.connect()
    with pytest.raises(ConfigError, match=r"model_drivers.cam.play must be one of time, pose, got 'order'"):
        make_camera_system(ReplayCamera(folder=str(folder), play="order"), "cam", config)
    with pytest.raises(ConfigError, match=r"model_drivers.cam: play: pose needs the camera's pose: add cameras.cam"):
        make_camera_system(ReplayCamera(folder=str(folder), play="pose"), "cam")
    with pytest.raises(ConfigError, match=r"model_drivers.cam.angle_tolerance must be a positive number"):
        make_camera_system(ReplayCamera(folder=str(folder), play="pose", angle_tolerance=-1.0), "cam", config)


def test_recorded_intrinsics_are_what_perception_uses_and_must_match_the_camera_config(tmp_path):
    """A replay folder's recorded intrinsics (a RealSense's calibration likewise, read when it
    connects) are the camera's for perception; the scenario's CameraConfig, through which the
    hardware station renders the robot mask, must agree within a pixel, else one ConfigError
    naming what to set."""
    from pydrake.systems.sensors import CameraConfig

    from soma_drake.perception.camera import CameraIntrinsics
    from soma_drake.station.hardware.cameras import check_device_intrinsics

    config = CameraConfig(width=W, height=H, rgb=True, depth=True, focal=CameraConfig.FocalLength(x=6.0, y=6.0),
                          center_x=3.6, center_y=2.4)
    matching = CameraIntrinsics(W, H, 6.2, 6.0, 3.5, 2.5)
    folder = write_replay_folder(tmp_path / "ok", frames([0.0]), width=W, height=H, intrinsics=matching)
    camera = make_camera_system(ReplayCamera(folder=str(folder)), "cam", config)
    assert camera.intrinsics() is None  # not connected: nothing read yet
    camera.connect()
    assert camera.intrinsics() == matching
    other = write_replay_folder(tmp_path / "other", frames([0.0]), width=W, height=H,
                                intrinsics=CameraIntrinsics(W, H, 9.0, 9.0, 3.5, 2.5))
    with pytest.raises(ConfigError, match=r"cameras.cam: the frames in .* were taken 8x6, fx 9.00, fy 9.00, cx 3.50, "
                                          r"cy 2.50; the scenario says 8x6, fx 6.00, .*: set its width, height, focal"):
        make_camera_system(ReplayCamera(folder=str(other)), "cam", config).connect()
    assert check_device_intrinsics("cam", (W, H, 6.0, 6.0, 3.6, 2.4), config).fx == 6.0
    with pytest.raises(ConfigError, match=r"cameras.cam: the device is calibrated 16x12"):
        check_device_intrinsics("cam", (16, 12, 6.0, 6.0, 3.6, 2.4), config)
    bad = tmp_path / "bad"
    write_replay_folder(bad, frames([0.0]), width=W, height=H, intrinsics=matching)
    (bad / "index.yaml").write_text((bad / "index.yaml").read_text().replace("fx: 6.2", "fx: -1"))
    with pytest.raises(ConfigError, match=r"intrinsics need positive numbers fx, fy, cx and cy"):
        make_camera_system(ReplayCamera(folder=str(bad)), "cam", config).connect()
