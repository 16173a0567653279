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
(on the 2-DOF gripper the pad in front of each finger tilts with the block; of the
finger body behind it only a strut of half side `strut_half_width` reaches below
z_G = `tilt_room`, so that cubes turning in hand past the finger clear it:
`finger_body_boxes`). Above the fingers sits the palm (a box `palm_size`, centred
on the wrist axis x_G = 0, y_G = 0, from z_G = finger_length - pad_height / 2
upwards), then the wrist flange (tool0 of the UR5e) at z_G = finger_length -
pad_height / 2 + palm_size[2].
Above the flange sit the arm's wrist links (`ArmWrist`, the UR5e's by default), as
boxes that cover their cylinders wherever the arm's joints put them near the blocks
(see `collision_boxes`). The planner and the checker keep every box at least
`clearance` from the table and from every block but the one being grasped, at the
approach opening grasp width + 2 * grasp_clearance; the 2-DOF fingertips (the pads)
tilt about y_G, the finger bodies do not.

Two grippers, both first-class (paper §3.1):
  * "2dof": the paper's custom parallel gripper; its fingertips turn about the
    closing axis y_G within ±tilt_limit, changing the block's pitch in hand.
  * "1dof": a Robotiq 2F-85-sized parallel gripper with short, off-centre fingers;
    a lateral release turns the wrist instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from soma_drake.errors import ConfigError


@dataclass(frozen=True)
class ArmWrist:
    """The arm's last three links next to the gripper, as the planner models them.

    Sizes of the UR5e (models/ur5e/generate.py): every wrist housing is a cylinder of
    `radius`; the joint-6 axis (the tool axis) runs `d6` from the flange back to the
    joint-5 axis, which runs `d5` to the joint-4 axis, which runs `d4` to the forearm.
    `housing` is how far a housing reaches past the joint axis it surrounds (the
    joint-6 housing 0.045 m past the joint-5 axis, the joint-5 housing 0.05 m past the
    joint-4 axis, the forearm 0.035 m past wrist 1).
    """

    radius: float = 0.045
    d6: float = 0.0996
    d5: float = 0.0997
    d4: float = 0.1333
    housing: float = 0.05
    # Where the arm can hold a lateral (1-DOF, wrist turned) release, as the grasp frame's
    # heading psi (the angle, counter-clockwise, from the base-to-G direction to z_G in the
    # table plane) and the horizontal distance of the joint-5 axis point (G + (flange + d6)
    # z_G) from the base axis. The arm turns its wrist at the clear height and lowers with
    # wrist 2 standing up from the tool axis (below it is the table); its forearm then comes
    # down onto wrist 1 from the shoulder, d4 to one side. Turned past psi ~ +90 deg (z_G
    # across the side of the d4 offset) or past ~ -110 deg (z_G back towards the base) the
    # forearm meets the palm or the arm has no Cartesian turn and lowering; the joint-5
    # point farther out than ~0.78 m leaves no solution (the straight-arm bound
    # sqrt((a2 + a3)^2 + d4^2) = 0.83 m less the wrist-1 link standing up). Measured on the
    # UR5e model with the closed-form IK, the trajectory builder's turn and lowering, and
    # Drake's collision checker (the robot against itself and the table), every 15 deg and
    # 25 mm from 0.25 to 0.75 m: every pose inside these bounds passed.
    lateral_heading_min: float = math.radians(-90.0)
    lateral_heading_max: float = math.radians(75.0)
    lateral_wrist_reach: float = 0.77


UR5E_WRIST = ArmWrist()


@dataclass(frozen=True)
class GripperConfig:
    """Dimensions (metres, radians) and capabilities of a parallel gripper."""

    name: str
    dof: int  # 1: open/close only; 2: open/close plus finger tilt about y_G
    finger_thickness: float = 0.008  # along y_G
    finger_width: float = 0.020  # along x_G
    finger_length: float = 0.045  # along z_G, pad centre height + reach above the block
    pad_height: float = 0.020  # along z_G, pad centred on the grasped cube centre
    pad_thickness: float = 0.003  # along y_G, the pad on the finger's inner face (tilts with the block)
    # 2-DOF: behind each tilting pad the finger body is full width only from tilt_room
    # above the pad axis up; below that a strut (half side strut_half_width in x and z)
    # holds the tilt bearing, so that cubes turning past the finger clear it.
    tilt_room: float = 0.016
    strut_half_width: float = 0.006
    max_opening: float = 0.085  # largest gap between the pads
    min_opening: float = 0.0
    finger_offset: float = 0.0  # pad centre offset from the wrist axis along x_G
    tilt_limit: float = 0.0  # |finger tilt| about y_G (2-DOF only)
    palm_size: tuple[float, float, float] = (0.06, 0.11, 0.07)  # box along x_G, y_G, z_G
    mass: float = 0.9  # kg, whole gripper
    max_force: float = 40.0  # N, grip force limit
    max_speed: float = 0.1  # m/s, finger speed
    grasp_clearance: float = 0.005  # per side: approach opening = grasp width + 2 * this
    clearance: float = 0.002  # least free distance of every box to the table and to other blocks
    wrist: ArmWrist = UR5E_WRIST  # the arm's wrist links above the flange

    def __post_init__(self):
        if self.dof not in (1, 2):
            raise ConfigError(f"gripper {self.name!r}: dof must be 1 or 2, got {self.dof}")
        for field_name in ("finger_thickness", "finger_width", "finger_length", "pad_height", "pad_thickness",
                           "max_opening"):
            if not getattr(self, field_name) > 0:
                raise ConfigError(f"gripper {self.name!r}: {field_name} must be positive")
        if not 0 <= self.min_opening < self.max_opening:
            raise ConfigError(f"gripper {self.name!r}: need 0 <= min_opening < max_opening")
        if self.grasp_clearance < 0:
            raise ConfigError(f"gripper {self.name!r}: grasp_clearance must be >= 0")
        if not 0 < self.clearance < self.pad_height / 2:
            raise ConfigError(f"gripper {self.name!r}: clearance must be positive and less than half the "
                              f"pad height, got {self.clearance}")
        if self.dof == 1 and self.tilt_limit != 0:
            raise ConfigError(f"gripper {self.name!r}: a 1-DOF gripper cannot tilt its fingers")
        if self.dof == 2 and not 0 < self.tilt_limit <= math.pi:
            raise ConfigError(f"gripper {self.name!r}: a 2-DOF gripper needs 0 < tilt_limit <= pi")
        if not (0 < self.strut_half_width <= self.finger_width / 2
                and self.strut_half_width <= self.tilt_room <= self.finger_length - self.pad_height / 2):
            raise ConfigError(f"gripper {self.name!r}: need 0 < strut_half_width <= finger_width / 2 and "
                              f"strut_half_width <= tilt_room <= finger_length - pad_height / 2")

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

    def collision_boxes(self, opening: float, up=(0.0, 0.0, 1.0)) -> tuple[tuple[tuple[float, float, float],
                                                                               tuple[float, float, float]], ...]:
        """(lo, hi) corners in G of the boxes the planner keeps clear: the two fingers at
        `opening`, the palm, and the arm's wrist links above the flange.

        `up` is the world's up direction in G: +z_G for a vertical gripper, +-x_G for the
        1-DOF gripper turned by -+90 deg about y_G (a lateral release). The wrist links
        sit where the arm can put them in that pose: the joint-6 housing along the tool
        axis; vertical: the wrist-2 and wrist-1 links level with the joint-5 axis, in any
        horizontal direction; lateral: the wrist-2 link standing up from the tool axis
        (joint 5 vertical: below the tool axis is the table) and wrist 1 and the start of
        the forearm level with the joint-4 axis above it, in any horizontal direction.
        Callers sweep the boxes up from where they are (the gripper comes from above), so
        the forearm and upper arm above them need no box of their own.
        """
        h0 = self.finger_length - self.pad_height / 2
        q = opening / 2
        fx = (self.finger_offset - self.finger_width / 2, self.finger_offset + self.finger_width / 2)
        fz = (-self.pad_height / 2, h0)
        px, py, pz = self.palm_size
        w = self.wrist
        hf = h0 + pz  # the flange
        r = w.radius
        j5 = hf + w.d6  # z_G of the joint-5 axis
        boxes = [
            ((fx[0], q, fz[0]), (fx[1], q + self.finger_thickness, fz[1])),
            ((fx[0], -q - self.finger_thickness, fz[0]), (fx[1], -q, fz[1])),
            ((-px / 2, -py / 2, h0), (px / 2, py / 2, hf)),
            ((-r, -r, hf), (r, r, j5 + w.housing)),  # wrist 3 on the tool axis
        ]
        u = tuple(float(v) for v in up)
        if max(abs(u[0] - 0.0), abs(u[1]), abs(u[2] - 1.0)) < 1e-9:
            # Wrist 2 then wrist 1 run horizontally from the joint-5 axis.
            reach = math.hypot(w.d5 + w.housing, w.d4 + w.housing)
            boxes.append(((-reach, -reach, j5 - r), (reach, reach, j5 + r)))
        elif abs(abs(u[0]) - 1.0) < 1e-9 and abs(u[1]) < 1e-9 and abs(u[2]) < 1e-9:
            s = 1.0 if u[0] > 0 else -1.0
            col = sorted((0.0, s * (w.d5 + w.housing)))
            boxes.append(((col[0], -r, j5 - r), (col[1], r, j5 + r)))  # wrist 2, standing up
            level = sorted((s * (w.d5 - r), s * (w.d5 + r)))
            reach = w.d4 + w.housing + r
            boxes.append(((level[0], -reach, j5 - reach), (level[1], reach, j5 + reach)))  # wrist 1, forearm
        else:
            raise ConfigError(f"gripper {self.name!r}: no wrist model for up = {u} in G "
                              f"(only a vertical or a lateral gripper)")
        return tuple(boxes)

    def finger_body_boxes(self, opening: float) -> tuple[tuple[tuple[float, float, float],
                                                               tuple[float, float, float]], ...]:
        """(lo, hi) in G of the parts of the two fingers that do not tilt (2-DOF): per
        side the full-width body from `tilt_room` up and the bearing strut below it,
        both behind the pad. `collision_boxes`' finger boxes contain them."""
        h0 = self.finger_length - self.pad_height / 2
        fo, w2, s = self.finger_offset, self.finger_width / 2, self.strut_half_width
        y0, y1 = opening / 2 + self.pad_thickness, opening / 2 + self.finger_thickness
        out = []
        for lo_y, hi_y in ((y0, y1), (-y1, -y0)):
            out.append(((fo - w2, lo_y, self.tilt_room), (fo + w2, hi_y, h0)))
            out.append(((fo - s, lo_y, -s), (fo + s, hi_y, self.tilt_room)))
        return tuple(out)

    @property
    def lateral_reach(self) -> float:
        """How far (metres) a lateral wrist reaches sideways from G near the table: the
        end of the joint-6 housing (the 1-DOF gripper's lateral release)."""
        return self.flange_height + self.wrist.d6 + max(self.wrist.housing, self.wrist.radius)

    def lateral_wrist_ok(self, p_xy, z_xy, base_xy=(0.0, 0.0)) -> bool:
        """True when the arm can hold this gripper in a lateral release with G's origin
        over `p_xy` and z_G along the horizontal `z_xy` (table frame, the arm's base axis
        at `base_xy`): `ArmWrist`'s heading window and wrist reach."""
        return bool(lateral_wrist_mask(self, [p_xy], [z_xy], base_xy)[0])

    @property
    def flange_height(self) -> float:
        """z_G of the wrist flange (UR tool0) above the grasp frame origin."""
        return self.finger_length - self.pad_height / 2 + self.palm_size[2]


def lateral_wrist_mask(gripper: GripperConfig, p_xy, z_xy, base_xy=(0.0, 0.0)):
    """Per row of `p_xy` (G's origin, table frame) and `z_xy` (z_G, a horizontal unit
    vector), True when the arm can hold `gripper` in that lateral release
    (`GripperConfig.lateral_wrist_ok`)."""
    w = gripper.wrist
    p = np.asarray(p_xy, dtype=float).reshape(-1, 2) - np.asarray(base_xy, dtype=float)
    z = np.asarray(z_xy, dtype=float).reshape(-1, 2)
    r = np.hypot(p[:, 0], p[:, 1])
    psi = np.arctan2(p[:, 0] * z[:, 1] - p[:, 1] * z[:, 0], p[:, 0] * z[:, 0] + p[:, 1] * z[:, 1])
    wrist = p + (gripper.flange_height + w.d6) * z
    return ((r > 1e-9) & (psi >= w.lateral_heading_min - 1e-9) & (psi <= w.lateral_heading_max + 1e-9)
            & (np.hypot(wrist[:, 0], wrist[:, 1]) <= w.lateral_wrist_reach))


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
    # Off-centre enough that in a lateral release at the bottom layer the wrist's
    # joint-6 housing (radius 0.045 about the tool axis) clears the table:
    # finger_offset >= 0.045 - unit / 2 + clearance.
    finger_offset=0.035,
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
