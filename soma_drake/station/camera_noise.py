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


class _ImageNoiseSystem(LeafSystem):
    """`{port}_in` (an ideal image) -> `{port}` (the same frame with its sensor noise); the
    subclass says how one frame's noise is applied (`_apply`)."""

    def __init__(self, port: str, image, config, *, fps: float, scenario_seed: int):
        super().__init__()
        self._config, self._fps, self._seed = config, float(fps), int(scenario_seed)
        self._in = self.DeclareAbstractInputPort(f"{port}_in", AbstractValue.Make(image))
        self.DeclareAbstractOutputPort(
            port, lambda: AbstractValue.Make(type(image)(image.width(), image.height())), self._calc,
            prerequisites_of_calc={self.time_ticket(), self.input_port_ticket(self._in.get_index())})

    def _calc(self, context, output):
        rng = _frame_rng(self._config.seed, self._seed, context.get_time(), self._fps)
        self._apply(self._in.Eval(context).data, output.get_mutable_value().mutable_data, rng)


class DepthNoiseSystem(_ImageNoiseSystem):
    """`depth_image_in` (ImageDepth32F, ideal) -> `depth_image` (the same with sensor noise)."""

    def __init__(self, intrinsics: CameraIntrinsics, config: DepthNoiseConfig, *, fps: float, scenario_seed: int = 0):
        self._intrinsics = intrinsics
        super().__init__("depth_image", ImageDepth32F(intrinsics.width, intrinsics.height), config, fps=fps,
                         scenario_seed=scenario_seed)

    def _apply(self, clean, out, rng):
        depth = np.array(clean[:, :, 0], dtype=np.float32)
        depth[~np.isfinite(depth)] = 0.0  # too near / too far: no measurement
        out[:, :, 0] = apply_depth_noise(depth, self._intrinsics, self._config, rng)


class ColorNoiseSystem(_ImageNoiseSystem):
    """`rgb_image_in` (ImageRgba8U, ideal) -> `rgb_image` (lighting change and pixel noise)."""

    def __init__(self, width: int, height: int, config: ColorNoiseConfig, *, fps: float, scenario_seed: int = 0):
        super().__init__("rgb_image", ImageRgba8U(width, height), config, fps=fps, scenario_seed=scenario_seed)

    def _apply(self, clean, out, rng):
        out[:, :, :3] = apply_color_noise(clean[:, :, :3], self._config, rng)
        out[:, :, 3] = clean[:, :, 3]


__all__ = ["ColorNoiseSystem", "DepthNoiseSystem"]
