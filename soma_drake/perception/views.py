"""Where to put the wrist camera: an overview of the table, then close-ups (§4.2).

The paper moves the RGBD camera with the arm to "the whole block observation
position, individual block observation positions and target shape observation
position": a close range beats the camera's low resolution. These helpers give the
camera poses X_TC; the arm planner turns them into wrist poses.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from soma_drake.perception.results import Detections


def look_at_pose(target: Sequence[float], height: float, yaw: float = 0.0, tilt: float = 0.0,
                 azimuth: float = 0.0) -> np.ndarray:
    """X_TC of a camera looking at table point `target` (x, y) from `height` above it.

    tilt = 0 looks straight down with the image +x axis along T's x turned by `yaw`;
    a tilt (radians from vertical) moves the camera towards `azimuth` (the direction,
    in T, from the target to the camera) while it keeps looking at the target.
    """
    x, y = float(target[0]), float(target[1])
    c, s = math.cos(yaw), math.sin(yaw)
    R_down = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    a = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])   # tilt axis
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R_tilt = np.eye(3) + math.sin(tilt) * K + (1 - math.cos(tilt)) * K @ K
    R = R_tilt @ R_down
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = np.array([x, y, 0.0]) - R[:, 2] * height / math.cos(tilt)
    return X


def overview_pose(centre: Sequence[float] = (0.45, 0.0), height: float = 0.62,
                  long_axis_yaw: float = math.pi / 2) -> np.ndarray:
    """X_TC of the whole-table view: the image's long side along `long_axis_yaw`."""
    return look_at_pose(centre, height, yaw=long_axis_yaw)


def closeup_poses(detections: Detections, height: float = 0.25, tilt: float = math.radians(35),
                  side_views_for_ambiguous: bool = True, unsure_only: bool = False) -> list[tuple[str, np.ndarray]]:
    """(name, X_TC) close-ups: one above each block or issue with a position, plus four
    tilted views along the axes of each ambiguous block (to look under its overhang).
    `unsure_only`: none above a block seen whole (confidence 1) and unambiguous, for a
    caller that looks at each block again before picking it (the closed loop's looks)."""
    poses = []
    spots = [(f"closeup_{b.piece}", (b.x, b.y), b.ambiguous, b.yaw) for b in detections.blocks
             if not unsure_only or b.ambiguous or b.confidence < 1.0]
    spots += [(f"closeup_{i.kind}_{k}", (i.x, i.y), True, 0.0) for k, i in enumerate(detections.issues)
              if np.isfinite(i.x) and i.kind in ("unknown_object", "touching_blocks", "truncated", "not_flat")]
    for name, xy, ambiguous, yaw in spots:
        poses.append((name, look_at_pose(xy, height)))
        if ambiguous and side_views_for_ambiguous:
            poses += side_poses(name, xy, yaw, height, tilt)
    return poses


def side_poses(name: str, xy: Sequence[float], yaw: float, height: float = 0.25,
               tilt: float = math.radians(35)) -> list[tuple[str, np.ndarray]]:
    """Four tilted views along a block's axes (`yaw`): they look into its gaps."""
    return [(f"{name}_side{k}", look_at_pose(xy, height, tilt=tilt, azimuth=yaw + k * math.pi / 2))
            for k in range(4)]


def target_poses(centre: Sequence[float], yaw: float = 0.0, height: float = 0.30,
                 tilts: Sequence[float] = (math.radians(40), math.radians(60))) -> list[tuple[str, np.ndarray]]:
    """(name, X_TC) views of an example assembly: one from above, then tilted views from
    the four sides along the assembly's axes (`yaw`, from the top view), which look into
    arches and under overhangs (steeper tilts see deeper into a tunnel)."""
    poses = [("target_top", look_at_pose(centre, height))]
    for tilt in tilts:
        for k in range(4):
            az = yaw + k * math.pi / 2
            poses.append((f"target_tilt{math.degrees(tilt):.0f}_side{k}",
                          look_at_pose(centre, height, tilt=tilt, azimuth=az)))
    return poses
