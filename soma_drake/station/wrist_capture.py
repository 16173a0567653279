"""Wrist-camera views from the simulated station: perception's `capture` in simulation.

`soma_drake.perception.pipeline` asks for views as `capture(name, X_TC) -> View`. On
the simulated station that means: solve the arm's IK so that the wrist camera frame C
lands at X_TC, put the arm there, and render `cam_wrist.depth_image` (and its colour
image) through the station's own ports -- the same cameras, models and port names the
closed loop uses, so nothing here is a second scene. The arm is placed kinematically
(no dynamics), which is what a settled camera stop before a capture amounts to.

The camera sits on the gripper's tilted `camera_mount` (it looks under the pads), so a
view straight down holds the gripper at a tilt and may show the fingers at the image
edge: their depth pixels are dropped (a robot self-filter from the robot's own model),
and a pose the arm cannot reach is taken with the camera turned about its optical axis
(the View carries the pose it was rendered at).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context, Diagram

from soma_drake.errors import ConfigError, PlanningError
from soma_drake.perception.camera import CameraIntrinsics, View, robot_pixels
from soma_drake.perception.camera_models import rendered_intrinsics
from soma_drake.station.execution import arm_ik, station_arm
from soma_drake.station.scenario import Scenario
from soma_drake.station.sim_station import GRIPPER, station_plant

CAMERA = "cam_wrist"


def wrist_intrinsics(scenario: Scenario, camera: str = CAMERA) -> CameraIntrinsics:
    """Intrinsics of a rendered station camera as perception needs them, with the
    renderer's half-pixel correction (`camera_models.rendered_intrinsics`)."""
    try:
        config = scenario.cameras[camera]
    except KeyError:
        raise ConfigError(f"scenario has no camera {camera!r}; it has {sorted(scenario.cameras)}") from None
    return rendered_intrinsics(config)


class StationWristCapture:
    """Moves the simulated arm so the wrist camera sits at X_TC and renders the view."""

    #: Turns of the camera about its optical axis tried, in order, when the arm cannot
    #: reach the pose asked for: the same view up to an image rotation (the tilted camera
    #: mount puts the wrist on one side of the optical axis); the View says how it was taken.
    AXIS_TURNS = (0.0, np.pi, np.pi / 2, -np.pi / 2)

    def __init__(self, station: Diagram, scenario: Scenario, context: Context | None = None, *,
                 self_filter: bool = True):
        self._station = station
        self._context = station.CreateDefaultContext() if context is None else context
        self._plant = station_plant(station)
        self._plant_context = self._plant.GetMyMutableContextFromRoot(self._context)
        self._arm = self._plant.GetModelInstanceByName(scenario.arm)
        self._grasp = self._plant.GetFrameByName("grasp", self._plant.GetModelInstanceByName(GRIPPER))
        self._ik = arm_ik(station_arm(scenario))  # the scenario arm's IK (closed form for a UR)
        self._intrinsics = wrist_intrinsics(scenario)
        self._q = np.asarray(scenario.arm_initial_q(), dtype=float)
        self._depth_port = station.GetOutputPort(f"{CAMERA}.depth_image")
        self._rgb_port = station.GetOutputPort(f"{CAMERA}.rgb_image")
        self._X_WC_port = station.GetOutputPort(f"{CAMERA}.X_WC")
        # Self-filter: the depth pixels where the robot's own bodies (the fingers at the
        # image edge) are rendered are removed, as a robot self-filter does from its model.
        self._label_port = (station.GetOutputPort(f"{CAMERA}.label_image")
                            if self_filter and station.HasOutputPort(f"{CAMERA}.label_image") else None)
        robot = [self._plant.GetModelInstanceByName(n) for n in (scenario.arm, GRIPPER)]
        self._robot_labels = np.array(sorted(int(b) for m in robot for b in self._plant.GetBodyIndices(m)))
        # The camera is rigid on the gripper: X_GC, read once from the station itself.
        self._plant.SetPositions(self._plant_context, self._arm, self._q)
        X_WG = self._grasp.CalcPoseInWorld(self._plant_context)
        self._X_GC = X_WG.inverse() @ self._X_WC_port.Eval(self._context)
        self._X_WT = RigidTransform()  # the station's world frame is the table frame

    @property
    def context(self) -> Context:
        return self._context

    @property
    def q(self) -> np.ndarray:
        """The arm joint angles of the last capture."""
        return self._q.copy()

    def _solve_ik(self, X_WG: RigidTransform) -> np.ndarray:
        """IK from the last configuration (the solution nearest it); if none is found, from
        the same configuration with the last wrist joint turned (a camera yaw is mostly q6)."""
        error = None
        for dq6 in (0.0, np.pi / 2, -np.pi / 2, np.pi, -np.pi):
            seed = self._q.copy()
            seed[5] += dq6
            try:
                return self._ik.solve(X_WG, seed)
            except PlanningError as e:
                error = e
        raise error

    def _reach(self, X_WC: RigidTransform) -> np.ndarray:
        """Arm joint angles putting the camera at X_WC, or turned about its optical axis
        (AXIS_TURNS) when X_WC itself is out of reach."""
        error = None
        for turn in self.AXIS_TURNS:
            X_WG = X_WC @ RigidTransform(RotationMatrix.MakeZRotation(turn)) @ self._X_GC.inverse()
            try:
                return self._solve_ik(X_WG)
            except PlanningError as e:
                error = e
        raise error

    def __call__(self, name: str, X_TC) -> View:
        X_WC = self._X_WT @ RigidTransform(np.asarray(X_TC, dtype=float))
        self._q = self._reach(X_WC)
        self._plant.SetPositions(self._plant_context, self._arm, self._q)
        depth = np.array(self._depth_port.Eval(self._context).data, dtype=np.float32)[:, :, 0]
        depth[~np.isfinite(depth)] = 0.0
        if self._label_port is not None:
            labels = self._label_port.Eval(self._context).data[:, :, 0]
            depth[robot_pixels(labels, self._robot_labels)] = 0.0
        rgb = np.array(self._rgb_port.Eval(self._context).data)[:, :, :3]
        X_TC_rendered = (self._X_WT.inverse() @ self._X_WC_port.Eval(self._context)).GetAsMatrix4()
        return View(self._intrinsics, X_TC_rendered, depth=depth, rgb=rgb, name=name)
