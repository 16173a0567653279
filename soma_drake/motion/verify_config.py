"""Tolerances of the collision-checked verification of timed motions (a YAML-typed config).

No `from __future__ import annotations`: yaml_load_typed reads the real field types.
"""

import dataclasses as dc


@dc.dataclass
class VerifyConfig:
    """What `soma_drake.motion.collision.MotionChecker` accepts as collision-free (SI units).

    Every pair of geometries that is not an intended contact must keep `clearance`.
    Intended contacts: the finger pads (and, behind them, the fingers) with the block being
    grasped while the grip closes, holds and opens; and the held block with the table, the
    spot or the build while it slides vertically into or out of its resting pose (its pose a
    pure vertical shift of the pose at the grasp or at the release, within `rest_offset`
    horizontally and `rest_angle`); these may touch but not penetrate more than
    `contact_tolerance`.

    Sampling is adaptive (conservative advancement): from a sample with margin m over the
    required distance, the next one is taken before any point of the robot or of the held
    block can have moved m + `sweep_tolerance` (a joint-speed bound evaluated on a
    `grid_step` grid), so no violation deeper than `sweep_tolerance` fits between samples.
    """

    clearance: float = 0.001  # m, required gap between non-contacting geometries
    contact_tolerance: float = 0.0005  # m, largest penetration of an intended resting contact
    influence_distance: float = 0.05  # m, pairs farther apart are not computed
    sweep_tolerance: float = 0.0005  # m, largest violation that may hide between two samples
    grid_step: float = 0.001  # s, grid of the joint-speed bound (refined when needed)
    max_step: float = 0.1  # s, longest interval between two samples
    rest_offset: float = 0.002  # m, horizontal slack of the vertical "resting" band
    rest_angle: float = 0.02  # rad, rotation slack of the resting band
    grasp_tolerance: float = 0.002  # m, how far a block may lie from where the gripper takes it
    grasp_centring: float = 0.004  # m, ... along the grasp axis y_G: the closing pads centre it
    continuity_tolerance: float = 0.001  # rad or m, largest jump between consecutive motions
