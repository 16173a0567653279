"""PerceptionSystem: the depth pipeline as a Drake LeafSystem for the closed loop.

Input ports
  * ``depth_image`` (ImageDepth32F): the wrist camera's depth image;
  * ``rgb_image`` (ImageRgba8U, optional): its colour image (types a block by colour
    as a cross-check);
  * ``X_WC`` (RigidTransform): the camera pose in the world, from forward kinematics.
Output port
  * ``detections`` (Detections): the blocks, fused over the views captured so far.

Images are read and processed in a periodic unrestricted update (the expensive part
runs once per capture, not at every output evaluation, as the style guide asks); the
output returns what the last update stored. The state keeps the last `max_views`
captures, so an overview and the close-ups that follow fuse into one estimate.
"""

from __future__ import annotations

import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from soma_drake.core.pieces import SOMA, PieceSet
from soma_drake.perception.camera import CameraIntrinsics, View
from soma_drake.perception.color_segmentation import LabColorSegmenter, majority_class
from soma_drake.perception.depth_detector import DepthBlockDetector, DepthDetectorConfig
from soma_drake.perception.results import Detections

log = logging.getLogger(__name__)


class PerceptionSystem(LeafSystem):
    """Detects blocks in the wrist camera's images every `period` seconds."""

    def __init__(self, intrinsics: CameraIntrinsics, *, pieces: PieceSet = SOMA,
                 X_WT: RigidTransform | None = None, period: float = 0.1, max_views: int = 8,
                 config: DepthDetectorConfig | None = None, use_color: bool = True):
        super().__init__()
        self._intrinsics = intrinsics
        self._X_TW = (X_WT or RigidTransform()).inverse().GetAsMatrix4()
        self._max_views = max_views
        segmenter = LabColorSegmenter.from_pieces(pieces) if use_color else None
        classifier = None
        if segmenter is not None:
            def classifier(view, us, vs):
                return majority_class(segmenter.segment(view.rgb), us, vs, segmenter.names)
        self._detector = DepthBlockDetector(pieces, config, color_classifier=classifier)
        self._depth = self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(ImageDepth32F()))
        self._rgb = self.DeclareAbstractInputPort("rgb_image", AbstractValue.Make(ImageRgba8U()))
        self._pose = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._state = self.DeclareAbstractState(AbstractValue.Make((tuple(), Detections())))
        self.DeclareAbstractOutputPort("detections", lambda: AbstractValue.Make(Detections()), self._calc_detections)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._capture)

    def _capture(self, context, state):
        view = self._view(context, f"t={context.get_time():.2f}")
        if view is None:
            return
        views, _ = context.get_abstract_state(self._state).get_value()
        views = (views + (view,))[-self._max_views:]
        detections = self._detector.detect(list(views))
        state.get_mutable_abstract_state(self._state).set_value((views, detections))

    def _view(self, context, name: str) -> View | None:
        """The View of the connected images and camera pose (None when none is connected or
        the depth image does not match the intrinsics); `_mask_depth` may blank pixels."""
        if not self._depth.HasValue(context) or not self._pose.HasValue(context):
            return None
        img = self._depth.Eval(context)
        if img.width() != self._intrinsics.width or img.height() != self._intrinsics.height:
            log.warning("perception: depth image is %dx%d, intrinsics say %dx%d; skipped",
                        img.width(), img.height(), self._intrinsics.width, self._intrinsics.height)
            return None
        depth = np.array(img.data, dtype=np.float32)[:, :, 0]
        depth[~np.isfinite(depth)] = 0.0
        self._mask_depth(context, depth)
        rgb = None
        if self._rgb.HasValue(context):
            c = self._rgb.Eval(context)
            if c.width() == img.width() and c.height() == img.height():
                rgb = np.array(c.data)[:, :, :3]
        X_TC = self._X_TW @ self._pose.Eval(context).GetAsMatrix4()
        return View(self._intrinsics, X_TC, depth=depth, rgb=rgb, name=name)

    def _mask_depth(self, context, depth: np.ndarray) -> None:
        """Hook: blank (set to 0) depth pixels that must not be detected; none here."""

    def _calc_detections(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value()[1])
