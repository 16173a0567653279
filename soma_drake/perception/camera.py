"""Pinhole camera model and a rendered or captured view: image + intrinsics + pose.

Drake's camera frame C (and every depth camera's driver frame) has +z along the optical
axis, +x to the right and +y down the image; a depth image holds the z coordinate of
the hit point in C, in metres (0, NaN or inf where nothing was measured). Perception
works in the table frame T (z up, table top at z = 0), so a view carries X_TC.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from soma_drake.errors import PerceptionError


#: Pixel-centre shift (px, on both axes) of each image source relative to the principal
#: point its Drake `CameraInfo` states, so that pixel (u, v) of the image is the ray
#: through ((u - cx) / fx, (v - cy) / fy) with cx = center_x() + shift:
#:   "vtk": Drake's RenderEngineVtk (RgbdSensor, QueryObject.Render*Image, every
#:          CameraConfig camera here) samples pixel (u, v) half a pixel off
#:          CameraInfo's centre, in depth, colour and label images alike; measured by
#:          ray-casting a rendered box (tests/test_cameras.py): taken as given, every
#:          position moves by half a pixel on both axes, 0.41 mm at 0.25 m and 0.82 mm
#:          at 0.5 m for the wrist camera (0.66 mm for the ceiling camera at 1.2 m);
#:   "calibrated": a CameraInfo filled from a real camera's calibration, taken as given.
RENDERER_PIXEL_SHIFT = {"vtk": -0.5, "calibrated": 0.0}


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an undistorted (rectified) image, pixels.

    Pixel (u, v) (integer indices, u along a row) sees the ray through
    ((u - cx) / fx, (v - cy) / fy, 1) in the camera frame C. For images rendered by
    Drake, build it with `from_camera_info(info, renderer="vtk")`: RenderEngineVtk's
    images are half a pixel off the principal point Drake's `CameraInfo` states
    (`RENDERER_PIXEL_SHIFT`), and taking CameraInfo as given biases every position by
    0.4-0.8 mm. A real camera's calibrated intrinsics need no correction
    (`renderer="calibrated"`, or the constructor).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise PerceptionError(f"camera intrinsics {self}: sizes and focal lengths must be positive")

    @staticmethod
    def from_camera_info(info, *, renderer: str) -> "CameraIntrinsics":
        """From a Drake `CameraInfo` (e.g. `DepthRenderCamera.core().intrinsics()`), with
        the pixel-centre correction of the image source `renderer` ("vtk" for images
        Drake's RenderEngineVtk rendered, "calibrated" for a real camera's calibration;
        see `RENDERER_PIXEL_SHIFT`). There is no default: which one applies depends on
        where the images come from, and the wrong one costs 0.4-0.8 mm."""
        try:
            shift = RENDERER_PIXEL_SHIFT[renderer]
        except KeyError:
            raise PerceptionError(f"camera intrinsics: unknown renderer {renderer!r}; "
                                  f"known: {', '.join(RENDERER_PIXEL_SHIFT)}") from None
        return CameraIntrinsics(int(info.width()), int(info.height()), float(info.focal_x()),
                                float(info.focal_y()), float(info.center_x()) + shift,
                                float(info.center_y()) + shift)

    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@lru_cache(maxsize=16)
def normalized_grid(intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(xn, yn): per-column (W,) and per-row (H,) normalised coordinates (u - cx) / fx."""
    xn = ((np.arange(intr.width) - intr.cx) / intr.fx).astype(np.float32)
    yn = ((np.arange(intr.height) - intr.cy) / intr.fy).astype(np.float32)
    xn.setflags(write=False)
    yn.setflags(write=False)
    return xn, yn


def ray_directions(intr: CameraIntrinsics, R_TC: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3) directions in T of the rays through pixel coordinates (u, v), scaled so that
    their C-frame z component is 1 (so p = p_TC + depth * d for a z-depth)."""
    d_C = np.stack([(np.asarray(u, float) - intr.cx) / intr.fx,
                    (np.asarray(v, float) - intr.cy) / intr.fy,
                    np.ones(np.shape(u))], axis=-1)
    return d_C @ np.asarray(R_TC).T


def project(intr: CameraIntrinsics, X_TC: np.ndarray, p_T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) and z-depth of points given in T; depth <= 0 is behind."""
    X_CT = invert(X_TC)
    p_C = np.atleast_2d(p_T) @ X_CT[:3, :3].T + X_CT[:3, 3]
    z = p_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p_C[:, 0] / z + intr.cx
        v = intr.fy * p_C[:, 1] / z + intr.cy
    return u, v, z


def invert(X: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    R = X[:3, :3]
    Xi = np.eye(4)
    Xi[:3, :3] = R.T
    Xi[:3, 3] = -R.T @ X[:3, 3]
    return Xi


#: Pixels a robot self-filter drops around the robot's own rendered pixels: a depth camera's
#: flying pixels at the robot's outline mix its depth with the background's and are no object.
ROBOT_MASK_MARGIN_PX = 2


def robot_pixels(labels: np.ndarray, robot_labels, margin_px: int = ROBOT_MASK_MARGIN_PX) -> np.ndarray:
    """(H, W) bool: the pixels of a label image showing one of `robot_labels`, grown by
    `margin_px` (the robot self-filter of the wrist captures)."""
    mask = np.isin(np.asarray(labels), np.asarray(robot_labels, dtype=np.int64))
    if margin_px > 0 and mask.any():
        import cv2

        k = 2 * int(margin_px) + 1
        mask = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    return mask


@dataclass(frozen=True, eq=False)
class View:
    """One camera image with what is needed to interpret it in the table frame.

    `depth`: (H, W) float32 z-depth in metres (None for an RGB-only camera);
    `rgb`: (H, W, 3) uint8 (None for a depth-only camera); `X_TC`: 4x4 camera pose in T.
    """

    intrinsics: CameraIntrinsics
    X_TC: np.ndarray
    depth: np.ndarray | None = None
    rgb: np.ndarray | None = None
    name: str = "view"
    labels: np.ndarray | None = field(default=None, repr=False)  # ground truth, sim only

    def __post_init__(self):
        X = np.asarray(self.X_TC, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise PerceptionError(f"view {self.name!r}: X_TC must be a finite 4x4 transform")
        object.__setattr__(self, "X_TC", X)
        shape = (self.intrinsics.height, self.intrinsics.width)
        if self.depth is not None:
            d = np.asarray(self.depth)
            if d.ndim == 3 and d.shape[2] == 1:
                d = d[:, :, 0]
            if d.shape != shape:
                raise PerceptionError(f"view {self.name!r}: depth image is {d.shape}, intrinsics say {shape}")
            object.__setattr__(self, "depth", np.ascontiguousarray(d, dtype=np.float32))
        if self.rgb is not None:
            c = np.asarray(self.rgb)
            if c.ndim != 3 or c.shape[:2] != shape or c.shape[2] not in (3, 4):
                raise PerceptionError(f"view {self.name!r}: colour image is {c.shape}, intrinsics say {shape} x 3")
            object.__setattr__(self, "rgb", np.ascontiguousarray(c[:, :, :3], dtype=np.uint8))
        if self.depth is None and self.rgb is None:
            raise PerceptionError(f"view {self.name!r}: has neither a depth nor a colour image")
