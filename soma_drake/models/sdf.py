"""Small helpers to write SDFormat / URDF text: poses, inertia, contact properties.

The generated models (blocks, grippers, table) are written as text from the
configuration dataclasses, so that no dimension is ever copied by hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix


def as_transform(X) -> RigidTransform:
    """A RigidTransform from a RigidTransform or a 4x4 homogeneous matrix."""
    if isinstance(X, RigidTransform):
        return X
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4):
        raise ValueError(f"expected a 4x4 transform, got shape {X.shape}")
    R = RotationMatrix.ProjectToRotationMatrix(X[:3, :3])
    return RigidTransform(R, X[:3, 3])


def pose_text(X=None, *, p=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> str:
    """'x y z roll pitch yaw' of a transform (or of p and rpy) for <pose>/<origin>."""
    if X is not None:
        X = as_transform(X)
        p = X.translation()
        rpy = RollPitchYaw(X.rotation()).vector()
    return " ".join(f"{v:.17g}" for v in (*p, *rpy))


def xyz_text(v) -> str:
    return " ".join(f"{float(c):.9g}" for c in v)


def rgba_text(color, alpha: float = 1.0) -> str:
    return " ".join(f"{float(c):.4g}" for c in (*color, alpha))


def box_inertia(mass: float, size) -> np.ndarray:
    """Inertia (3x3, about the centre) of a solid box."""
    x, y, z = size
    return mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])


def cylinder_inertia(mass: float, radius: float, length: float) -> np.ndarray:
    """Inertia (3x3, about the centre) of a solid cylinder along z."""
    ixx = mass * (3 * radius * radius + length * length) / 12.0
    return np.diag([ixx, ixx, mass * radius * radius / 2.0])


def inertia_text(I: np.ndarray) -> str:
    """The <inertia> element body (SDFormat tag names)."""
    return (f"<ixx>{I[0, 0]:.9g}</ixx><ixy>{I[0, 1]:.9g}</ixy><ixz>{I[0, 2]:.9g}</ixz>"
            f"<iyy>{I[1, 1]:.9g}</iyy><iyz>{I[1, 2]:.9g}</iyz><izz>{I[2, 2]:.9g}</izz>")


@dataclass(frozen=True)
class ContactMaterial:
    """Friction and hydroelastic stiffness of one material (SI units).

    `hydroelastic_modulus` None means rigid hydroelastic; `compliant` False with
    modulus None and `hydroelastic` False means point contact only.
    """

    mu_static: float
    mu_dynamic: float
    hydroelastic: bool = True
    compliant: bool = True
    hydroelastic_modulus: float | None = None
    hunt_crossley_dissipation: float | None = None

    def proximity_text(self, resolution_hint: float | None = None) -> str:
        """A <drake:proximity_properties> element (SDFormat and URDF alike)."""
        lines = ["<drake:proximity_properties>"]
        if self.hydroelastic:
            if self.compliant:
                lines.append("<drake:compliant_hydroelastic/>")
                if self.hydroelastic_modulus is not None:
                    lines.append(f"<drake:hydroelastic_modulus>{self.hydroelastic_modulus:.6g}</drake:hydroelastic_modulus>")
            else:
                lines.append("<drake:rigid_hydroelastic/>")
            if resolution_hint is not None:
                lines.append(f"<drake:mesh_resolution_hint>{resolution_hint:.6g}</drake:mesh_resolution_hint>")
        if self.hunt_crossley_dissipation is not None:
            lines.append(f"<drake:hunt_crossley_dissipation>{self.hunt_crossley_dissipation:.6g}</drake:hunt_crossley_dissipation>")
        lines.append(f"<drake:mu_static>{self.mu_static:.6g}</drake:mu_static>")
        lines.append(f"<drake:mu_dynamic>{self.mu_dynamic:.6g}</drake:mu_dynamic>")
        lines.append("</drake:proximity_properties>")
        return "".join(lines)


#: Dry wood on wood / on a laminate table top.
WOOD = ContactMaterial(mu_static=0.6, mu_dynamic=0.5, hydroelastic_modulus=5.0e7,
                       hunt_crossley_dissipation=5.0)
#: Silicone-rubber gripper pads: soft and grippy (combined with wood, mu ~ 0.86).
RUBBER = ContactMaterial(mu_static=1.5, mu_dynamic=1.2, hydroelastic_modulus=2.0e6,
                         hunt_crossley_dissipation=5.0)
#: The table top: rigid hydroelastic, laminate.
TABLE_TOP = ContactMaterial(mu_static=0.6, mu_dynamic=0.5, compliant=False)
#: Robot links and gripper housings: point contact, aluminium/plastic.
HOUSING = ContactMaterial(mu_static=0.4, mu_dynamic=0.3, hydroelastic=False)
