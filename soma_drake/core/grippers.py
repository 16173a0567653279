"""Gripper models as configuration: the one source of truth for planner and Drake models.

Grasp frame G (paper §5.3, DESIGN.md): origin on the wrist axis at the height of the
pad centres, midway between the two finger pads; fingers close along ±y_G; the gripper
approaches along -z_G, so z_G points from the block towards the wrist. A vertical
pickup has z_G parallel to world +z. The pads' centre line, and with it the centre
of the grasped unit cube(s), is at x_G = finger_offset: the pad frame
P = G * Trans(finger_offset, 0, 0) * Ry(tilt) holds the block rigidly during a move
(tilt = 0 for the 1-DOF gripper).

Finger geometry in G (each finger a box):
  x_G in [finger_offset - finger_width / 2, finger_offset + finger_width / 2]
  y_G in [q, q + finger_thickness] (and mirrored), q = opening / 2 (the pad surface)
  z_G in [-pad_height / 2, finger_length - pad_height / 2]
Above the fingers sits the palm (a box `palm_size`, centred on the wrist axis x_G =
0, y_G = 0, from z_G = finger_length - pad_height / 2 upwards), then the wrist
flange (tool0 of the UR5e) at z_G = finger_length - pad_height / 2 + palm_size[2].
The planner checks these boxes, at the approach opening grasp width + 2 *
grasp_clearance, for collisions; the 2-DOF fingertips (the pads) tilt about y_G,
the finger bodies do not.

Two grippers, both first-class (paper §3.1):
  * "2dof": the paper's custom parallel gripper; its fingertips turn about the
    closing axis y_G within ±tilt_limit, changing the block's pitch in hand.
  * "1dof": a Robotiq 2F-85-sized parallel gripper with short, off-centre fingers;
    a lateral release turns the wrist instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from soma_drake.errors import ConfigError


@dataclass(frozen=True)
class GripperConfig:
    """Dimensions (metres, radians) and capabilities of a parallel gripper."""

    name: str
    dof: int  # 1: open/close only; 2: open/close plus finger tilt about y_G
    finger_thickness: float = 0.008  # along y_G
    finger_width: float = 0.020  # along x_G
    finger_length: float = 0.045  # along z_G, pad centre height + reach above the block
    pad_height: float = 0.020  # along z_G, pad centred on the grasped cube centre
    max_opening: float = 0.085  # largest gap between the pads
    min_opening: float = 0.0
    finger_offset: float = 0.0  # pad centre offset from the wrist axis along x_G
    tilt_limit: float = 0.0  # |finger tilt| about y_G (2-DOF only)
    palm_size: tuple[float, float, float] = (0.06, 0.11, 0.07)  # box along x_G, y_G, z_G
    mass: float = 0.9  # kg, whole gripper
    max_force: float = 40.0  # N, grip force limit
    max_speed: float = 0.1  # m/s, finger speed
    grasp_clearance: float = 0.005  # per side: approach opening = grasp width + 2 * this
    wrist_size: tuple[float, float, float] = (0.075, 0.075, 0.10)  # flange + UR wrist 3 above the palm

    def __post_init__(self):
        if self.dof not in (1, 2):
            raise ConfigError(f"gripper {self.name!r}: dof must be 1 or 2, got {self.dof}")
        for field_name in ("finger_thickness", "finger_width", "finger_length", "pad_height", "max_opening"):
            if not getattr(self, field_name) > 0:
                raise ConfigError(f"gripper {self.name!r}: {field_name} must be positive")
        if not 0 <= self.min_opening < self.max_opening:
            raise ConfigError(f"gripper {self.name!r}: need 0 <= min_opening < max_opening")
        if self.grasp_clearance < 0:
            raise ConfigError(f"gripper {self.name!r}: grasp_clearance must be >= 0")
        if self.dof == 1 and self.tilt_limit != 0:
            raise ConfigError(f"gripper {self.name!r}: a 1-DOF gripper cannot tilt its fingers")
        if self.dof == 2 and not 0 < self.tilt_limit <= math.pi:
            raise ConfigError(f"gripper {self.name!r}: a 2-DOF gripper needs 0 < tilt_limit <= pi")

    @property
    def can_tilt(self) -> bool:
        return self.dof == 2

    @property
    def symmetric(self) -> bool:
        """True when turning the gripper half a turn about z_G gives the same gripper."""
        return self.finger_offset == 0.0

    def opening_for(self, width: float) -> float:
        """Approach opening for a grasp of `width` (metres)."""
        return width + 2 * self.grasp_clearance

    def can_grasp(self, width: float) -> bool:
        """True when a block `width` wide fits between the open fingers and can be held."""
        return self.min_opening <= width and self.opening_for(width) <= self.max_opening + 1e-12

    def collision_boxes(self, opening: float) -> tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]:
        """(lo, hi) corners in G of the boxes the planner keeps clear: the two fingers at
        `opening`, the palm, and the flange with the arm's last wrist link above it."""
        h0 = self.finger_length - self.pad_height / 2
        q = opening / 2
        fx = (self.finger_offset - self.finger_width / 2, self.finger_offset + self.finger_width / 2)
        fz = (-self.pad_height / 2, h0)
        px, py, pz = self.palm_size
        wx, wy, wz = self.wrist_size
        return (
            ((fx[0], q, fz[0]), (fx[1], q + self.finger_thickness, fz[1])),
            ((fx[0], -q - self.finger_thickness, fz[0]), (fx[1], -q, fz[1])),
            ((-px / 2, -py / 2, h0), (px / 2, py / 2, h0 + pz)),
            ((-wx / 2, -wy / 2, h0 + pz), (wx / 2, wy / 2, h0 + pz + wz)),
        )

    @property
    def flange_height(self) -> float:
        """z_G of the wrist flange (UR tool0) above the grasp frame origin."""
        return self.finger_length - self.pad_height / 2 + self.palm_size[2]


TWO_DOF = GripperConfig(
    name="2dof",
    dof=2,
    finger_length=0.040,
    tilt_limit=math.pi / 2,
)

ONE_DOF = GripperConfig(
    name="1dof",
    dof=1,
    finger_length=0.035,
    finger_offset=0.025,
    palm_size=(0.075, 0.13, 0.10),
    mass=0.925,
    max_force=100.0,
    max_speed=0.15,
)

GRIPPERS = {g.name: g for g in (TWO_DOF, ONE_DOF)}


def gripper_config(name: str) -> GripperConfig:
    """The named gripper ('2dof' or '1dof'); ConfigError otherwise."""
    try:
        return GRIPPERS[name]
    except KeyError:
        raise ConfigError(f"unknown gripper {name!r}; known: {', '.join(GRIPPERS)}") from None
