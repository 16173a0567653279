"""Sensor noise on the simulated station's rendered images (the scenario's `camera_noise`).

Drake renders ideal images; a real D405 does not. These systems sit between a camera's
RgbdSensor and the station's exported `{camera}.depth_image` / `{camera}.rgb_image` ports
and apply `soma_drake.perception.sensor_noise` (axial disparity noise, flying pixels and
dropouts at edges, stereo occlusion, quantisation; exposure, white balance, vignetting,
pixel noise), so perception in the closed loop sees what it would see on hardware.

The noise of a frame is a function of (the config's seed, the scenario's seed, the frame
number at the camera's rate): reproducible, different from frame to frame, and the same
whenever Drake re-evaluates the port within a frame.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from soma_drake.perception.camera import CameraIntrinsics
from soma_drake.perception.sensor_noise import ColorNoiseConfig, DepthNoiseConfig, apply_color_noise, apply_depth_noise


def _frame_rng(seed: int, scenario_seed: int, time: float, fps: float) -> np.random.Generator:
    frame = int(math.floor(time * fps + 1e-6))
    return np.random.default_rng([int(seed), int(scenario_seed), frame])


class DepthNoiseSystem(LeafSystem):
    """`depth_image_in` (ImageDepth32F, ideal) -> `depth_image` (the same with sensor noise)."""

    def __init__(self, intrinsics: CameraIntrinsics, config: DepthNoiseConfig, *, fps: float, scenario_seed: int = 0):
        super().__init__()
        self._intrinsics, self._config, self._fps, self._seed = intrinsics, config, float(fps), int(scenario_seed)
        w, h = intrinsics.width, intrinsics.height
        self._in = self.DeclareAbstractInputPort("depth_image_in", AbstractValue.Make(ImageDepth32F(w, h)))
        self.DeclareAbstractOutputPort(
            "depth_image", lambda: AbstractValue.Make(ImageDepth32F(w, h)), self._calc,
            prerequisites_of_calc={self.time_ticket(), self.input_port_ticket(self._in.get_index())})

    def _calc(self, context, output):
        clean = self._in.Eval(context)
        depth = np.array(clean.data[:, :, 0], dtype=np.float32)
        depth[~np.isfinite(depth)] = 0.0  # too near / too far: no measurement
        rng = _frame_rng(self._config.seed, self._seed, context.get_time(), self._fps)
        noisy = apply_depth_noise(depth, self._intrinsics, self._config, rng)
        output.get_mutable_value().mutable_data[:, :, 0] = noisy


class ColorNoiseSystem(LeafSystem):
    """`rgb_image_in` (ImageRgba8U, ideal) -> `rgb_image` (lighting change and pixel noise)."""

    def __init__(self, width: int, height: int, config: ColorNoiseConfig, *, fps: float, scenario_seed: int = 0):
        super().__init__()
        self._config, self._fps, self._seed = config, float(fps), int(scenario_seed)
        self._in = self.DeclareAbstractInputPort("rgb_image_in", AbstractValue.Make(ImageRgba8U(width, height)))
        self.DeclareAbstractOutputPort(
            "rgb_image", lambda: AbstractValue.Make(ImageRgba8U(width, height)), self._calc,
            prerequisites_of_calc={self.time_ticket(), self.input_port_ticket(self._in.get_index())})

    def _calc(self, context, output):
        clean = self._in.Eval(context)
        rng = _frame_rng(self._config.seed, self._seed, context.get_time(), self._fps)
        out = output.get_mutable_value().mutable_data
        out[:, :, :3] = apply_color_noise(clean.data[:, :, :3], self._config, rng)
        out[:, :, 3] = clean.data[:, :, 3]


__all__ = ["ColorNoiseSystem", "DepthNoiseSystem"]
