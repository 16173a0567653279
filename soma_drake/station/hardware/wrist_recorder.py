"""WristRecorder: records the wrist camera's frames at every capture into a replay folder.

In a closed loop the planner asks `TriggeredPerception` for a capture (a new serial on its
`capture` output) once the arm stands at a view pose. This system reads the same request
and, at the same update, keeps the images perception reads (`depth_image`, `rgb_image`,
the robot's pixels NOT removed: a replay's robot mask comes from its own station) and the
camera pose `X_WC` (W is the table frame T). `write(folder)` writes them with
`cameras.write_replay_folder`: a folder a `!ReplayCamera {play: pose}` plays in a closed
loop on the hardware station (the frame recorded nearest the camera's pose there).

input ports  capture (CaptureRequest), depth_image (ImageDepth32F), rgb_image (ImageRgba8U,
             optional), X_WC (RigidTransform)
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from soma_drake.systems.triggered_perception import CaptureRequest


@dc.dataclass(frozen=True)
class _Recorded:
    serial: int = 0  # the last capture recorded
    frames: tuple = ()  # dicts {t, name, depth, rgb, X_TC}

    def __deepcopy__(self, memo):
        return self


class WristRecorder(LeafSystem):
    """Keeps a frame at each new capture request (see the module docstring)."""

    def __init__(self, width: int, height: int, period: float = 0.02):
        super().__init__()
        self.width, self.height = int(width), int(height)
        self._request = self.DeclareAbstractInputPort("capture", AbstractValue.Make(CaptureRequest()))
        self._depth = self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(ImageDepth32F()))
        self._rgb = self.DeclareAbstractInputPort("rgb_image", AbstractValue.Make(ImageRgba8U()))
        self._pose = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Recorded()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def _update(self, context, state):
        rec = context.get_abstract_state(self._state).get_value()
        if not self._request.HasValue(context):
            return EventStatus.DidNothing()
        request = self._request.Eval(context)
        if request.serial == rec.serial:
            return EventStatus.DidNothing()
        frame = {"t": context.get_time(), "name": request.name, "depth": None, "rgb": None,
                 "X_TC": self._pose.Eval(context).GetAsMatrix4()}
        if self._depth.HasValue(context) and request.view:
            frame["depth"] = np.array(self._depth.Eval(context).data, dtype=np.float32)[:, :, 0]
        if self._rgb.HasValue(context) and request.view:
            frame["rgb"] = np.array(self._rgb.Eval(context).data)[:, :, :3]
        keep = frame["depth"] is not None or frame["rgb"] is not None
        state.get_mutable_abstract_state(self._state).set_value(
            _Recorded(request.serial, rec.frames + ((frame,) if keep else ())))
        return EventStatus.Succeeded()

    def frames(self, context) -> tuple:
        """The frames recorded so far (dicts {t, name, depth, rgb, X_TC})."""
        return context.get_abstract_state(self._state).get_value().frames

    def write(self, context, folder: str | Path, intrinsics=None) -> Path:
        """Writes the frames recorded into a replay folder; returns it."""
        from soma_drake.station.hardware.cameras import write_replay_folder

        return write_replay_folder(folder, self.frames(context), width=self.width, height=self.height,
                                   intrinsics=intrinsics)


__all__ = ["WristRecorder"]
