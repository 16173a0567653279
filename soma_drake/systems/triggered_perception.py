"""TriggeredPerception: PerceptionSystem that captures only when the planner asks.

`PerceptionSystem` renders and detects at every period; in the closed loop the wrist camera
is worth reading only when the arm stands still at a survey pose, and a render plus a
detection cost far more wall time than a simulation step. This subclass keeps its
detector, ports and output, and adds:

  * input `capture` (CaptureRequest): a new `serial` asks for one capture at the next
    update; `fresh` starts a new set of views (else the view joins the ones kept, up to
    `max_views`, and all are fused); `expected` names the pieces that should be seen;
  * input `label_image` (optional): the robot's own pixels (`robot_labels`, the body
    indices the renderer labels them with) are dropped from the depth image, as a robot
    self-filter does from its model (grown by `camera.ROBOT_MASK_MARGIN_PX`: the flying
    pixels at the robot's outline);
  * input `depth_time` (optional, a 1-vector): when the depth frame was taken; a frame taken
    before the request (late), or one with almost no depth (dropped), is not used: the
    capture is taken again from the next frame;
  * output `capture_done` (int): the serial of the last capture processed, so the planner
    knows the `detections` output answers its request;
  * output `views` (tuple of `perception.camera.View`): the views those detections fused,
    the last one the newest (robot pixels removed): the planner's build check reads it;
  * output `target` (TargetSeen): with a request's `target` set, the view joins the
    target views instead (an example assembly, paper §4.2) and, when `detect` is set,
    `detect_target_shape` reads its cells from all of them; `view=False` only detects.
"""

from __future__ import annotations

import dataclasses as dc
import logging
import time
from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.sensors import ImageLabel16I

from soma_drake.core.pieces import SOMA
from soma_drake.errors import PerceptionError
from soma_drake.perception.camera import CameraIntrinsics
from soma_drake.perception.results import TargetObservation
from soma_drake.perception.camera import robot_pixels
from soma_drake.perception.system import PerceptionSystem
from soma_drake.perception.target_shape import TargetDetectorConfig, detect_target_shape
from soma_drake.systems.controller import _Immutable

log = logging.getLogger(__name__)

#: A depth frame with fewer valid pixels than this fraction is a dropped frame (a camera
#: that delivered no depth), and one taken before the capture was asked for (its `depth_time`
#: earlier than the update that saw the request, by more than STALE_FRAME_S) is a late one:
#: either way the capture is taken again from the next frame, at the next update, up to
#: MAX_FRAME_RETRIES times (then the frame is used as it is).
DROPPED_FRAME_VALID = 0.05
STALE_FRAME_S = 1e-3
MAX_FRAME_RETRIES = 10


@dc.dataclass(frozen=True)
class CaptureRequest(_Immutable):
    """A request for one wrist-camera capture (the planner's `capture` output)."""

    serial: int = 0
    fresh: bool = True
    expected: tuple = ()  # pieces that should be in the fused views ('' none)
    name: str = ""
    target: bool = False  # a view of the example assembly (target views, not block views)
    detect: bool = True  # target: run the target detector on the views kept
    view: bool = True  # target: take a view (False: only detect on the views kept)


@dc.dataclass(frozen=True)
class TargetSeen(_Immutable):
    """What the target views show (the `target` output): the observation of the last
    detection (None before one, or when it failed: `error` says why)."""

    serial: int = 0  # the capture it answers
    observation: TargetObservation | None = None
    error: str = ""
    n_views: int = 0
    time_s: float = 0.0  # wall time of the detection
    intrinsics: CameraIntrinsics | None = None


class TriggeredPerception(PerceptionSystem):
    """Depth detection of the loose blocks on request (see the module docstring)."""

    def __init__(self, intrinsics, *, robot_labels: Sequence[int] = (), period: float = 0.02,
                 target_config: TargetDetectorConfig | None = None, max_target_views: int = 16, **kwargs):
        super().__init__(intrinsics, period=period, **kwargs)
        self._pieces = kwargs.get("pieces", SOMA)
        self._target_config = target_config or TargetDetectorConfig()
        self._max_target_views = int(max_target_views)
        self._target = self.DeclareAbstractState(AbstractValue.Make(((), TargetSeen())))
        self.DeclareAbstractOutputPort("target", lambda: AbstractValue.Make(TargetSeen()),
                                       lambda context, output: output.set_value(
                                           context.get_abstract_state(self._target).get_value()[1]),
                                       prerequisites_of_calc={self.all_state_ticket()})
        self._robot_labels = np.asarray(sorted(int(v) for v in robot_labels), dtype=np.int64)
        self._label = self.DeclareAbstractInputPort("label_image", AbstractValue.Make(ImageLabel16I()))
        self._request = self.DeclareAbstractInputPort("capture", AbstractValue.Make(CaptureRequest()))
        self._done = self.DeclareAbstractState(AbstractValue.Make(0))
        # (serial, frames dropped or late, the time the request was first seen)
        self._retries = self.DeclareAbstractState(AbstractValue.Make((0, 0, 0.0)))
        self._depth_time = self.DeclareVectorInputPort("depth_time", 1)  # optional: when the depth frame was taken
        self.DeclareAbstractOutputPort("capture_done", lambda: AbstractValue.Make(0),
                                       lambda context, output: output.set_value(
                                           context.get_abstract_state(self._done).get_value()),
                                       prerequisites_of_calc={self.all_state_ticket()})
        self.DeclareAbstractOutputPort("views", lambda: AbstractValue.Make(()),
                                       lambda context, output: output.set_value(
                                           context.get_abstract_state(self._state).get_value()[0]),
                                       prerequisites_of_calc={self.all_state_ticket()})

    def _capture(self, context, state):
        if not self._request.HasValue(context):
            return
        request = self._request.Eval(context)
        if request.serial == context.get_abstract_state(self._done).get_value():
            return
        state.get_mutable_abstract_state(self._done).set_value(request.serial)
        if not self._depth.HasValue(context) or not self._pose.HasValue(context):
            log.warning("perception: capture %d asked for, but no depth image or camera pose is connected",
                        request.serial)
            return
        if request.target:
            self._capture_target(context, state, request)
            return
        view = self._view(context, request.name or f"t={context.get_time():.2f}")
        if view is None:
            return
        serial, n, t_seen = context.get_abstract_state(self._retries).get_value()
        if serial != request.serial:
            n, t_seen = 0, context.get_time()
        dropped = np.count_nonzero(view.depth > 0) < DROPPED_FRAME_VALID * view.depth.size
        late = self._depth_time.HasValue(context) and \
            float(self._depth_time.Eval(context)[0]) < t_seen - STALE_FRAME_S
        if (dropped or late) and n < MAX_FRAME_RETRIES:
            state.get_mutable_abstract_state(self._retries).set_value((request.serial, n + 1, t_seen))
            log.warning("perception: capture %d (%s): the depth frame %s; taking the next one", request.serial,
                        request.name, "has almost no depth (dropped)" if dropped else
                        f"was taken at {float(self._depth_time.Eval(context)[0]):.3f} s, before the request (late)")
            state.get_mutable_abstract_state(self._done).set_value(
                context.get_abstract_state(self._done).get_value())  # not answered yet
            return
        state.get_mutable_abstract_state(self._retries).set_value((request.serial, n, t_seen))
        views, _ = context.get_abstract_state(self._state).get_value()
        views = (view,) if request.fresh else (views + (view,))[-self._max_views:]
        detections = self._detector.detect(list(views), expected=request.expected or None)
        state.get_mutable_abstract_state(self._state).set_value((views, detections))

    def _capture_target(self, context, state, request: CaptureRequest) -> None:
        views, _ = context.get_abstract_state(self._target).get_value()
        if request.view:
            view = self._view(context, request.name or f"t={context.get_time():.2f}")
            if view is not None:
                views = (view,) if request.fresh else (views + (view,))[-self._max_target_views:]
        seen = TargetSeen(request.serial, None, "", len(views), 0.0, self._intrinsics)
        if request.detect:
            t0 = time.perf_counter()
            try:
                if not views:
                    raise PerceptionError("target detector: no view taken (no depth image)")
                obs = detect_target_shape(list(views), self._pieces, self._target_config, "observed")
                seen = dc.replace(seen, observation=obs)
            except PerceptionError as e:
                seen = dc.replace(seen, error=str(e))
            seen = dc.replace(seen, time_s=time.perf_counter() - t0)
        state.get_mutable_abstract_state(self._target).set_value((views, seen))

    def _mask_depth(self, context, depth: np.ndarray) -> None:
        """The robot's own pixels (by the label image) are no block."""
        if len(self._robot_labels) and self._label.HasValue(context):
            labels = self._label.Eval(context)
            if labels.width() == depth.shape[1] and labels.height() == depth.shape[0]:
                depth[robot_pixels(np.array(labels.data)[:, :, 0], self._robot_labels)] = 0.0


__all__ = ["CaptureRequest", "TargetSeen", "TriggeredPerception"]
