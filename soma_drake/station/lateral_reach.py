"""Where the station's arm holds a 1-DOF lateral release: the measurement behind `ArmWrist`.

The planning core keeps a lateral release (the 1-DOF wrist turned by 90 deg about y_G)
only inside a heading window and a wrist reach (`core.grippers.ArmWrist`,
`GripperConfig.lateral_wrist_ok`). This module measures, on the scenario's own arm, where
such a release works as the trajectory builder makes it: the vertical turn pose at the
clear height reached in the IK branch nearest the arm's initial joints, the Cartesian
wrist turn, the vertical lowering to the release, every knot kept `clearance` from the
table and from the arm itself by Drake's collision checker (no blocks). Run it to redo
the map and to check that the core's rule is conservative:

    python -m soma_drake.station.lateral_reach [--layer 0] [--z-turn 0.30]

It prints one row per radius (G's distance from the base axis) and one column per heading
psi (z_G's angle from the base-to-G direction, counter-clockwise): "S" works, "s" collides,
"." has no Cartesian path or no IK solution, and a "*" after it marks the poses the core's
rule allows. Exit code 1 when the rule allows a pose that does not work.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import math
import sys

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from soma_drake.errors import PlanningError


class LateralProbe:
    """The scenario's arm, the trajectory builder and the collision checker, to try
    lateral releases one at a time."""

    def __init__(self, scenario):
        from soma_drake.motion.config import TrajectoryConfig
        from soma_drake.motion.trajectories import _Builder
        from soma_drake.station.execution import arm_ik, make_checker, station_arm

        sc = dc.replace(scenario, blocks=[], random_blocks=None).validate()
        arm = station_arm(sc)
        self.gripper = sc.gripper_config()
        self.builder = _Builder(arm_ik(arm), arm, self.gripper, sc.arm_limits, TrajectoryConfig())
        self.checker = make_checker(sc)
        self.q_home = np.asarray(sc.arm_initial_q(), dtype=float)

    def clearance(self, p_xy, z_xy, layer: int, z_turn: float = 0.30) -> float | None:
        """Least distance (m) of the arm and gripper to the table and to themselves along
        the wrist turn at `z_turn` and the lowering to a release with the pads on a cube
        centre of `layer` (x_G down), G over `p_xy` with z_G along `z_xy`; None when the
        builder finds no Cartesian path (or no IK solution)."""
        from soma_drake.motion.keyframes import rotation_about_y

        x = np.array([z_xy[0], z_xy[1], 0.0])
        R = np.column_stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]])
        p = np.array([p_xy[0], p_xy[1], 0.0])
        X_turn = RigidTransform(RotationMatrix(R), p + [0.0, 0.0, z_turn])
        X_above = rotation_about_y(X_turn, math.pi / 2)
        unit = 0.025
        X_release = RigidTransform(X_above.rotation(),
                                   p + [0.0, 0.0, self.gripper.finger_offset + unit / 2 + unit * layer])
        b = self.builder
        try:
            q = b._starts("probe", "turn pose", X_turn, self.q_home)[0]
            turn = b.cartesian_run("probe", "turn", lambda u: rotation_about_y(X_turn, math.pi / 2 * u), 80, q)
            lower = b.line("probe", "lower", X_above, X_release, turn.q[-1])
        except PlanningError:
            return None
        least = math.inf
        for qq in list(turn.q[::4]) + list(lower.q):
            for _, _, d in self.checker.distances(qq, 0.03, max_distance=0.05):
                least = min(least, d)
        return least


def main(argv=None) -> int:
    from soma_drake.station.scenario import load_scenario

    ap = argparse.ArgumentParser(prog="python -m soma_drake.station.lateral_reach", description=__doc__.split("\n")[0])
    ap.add_argument("--layer", type=int, default=0, help="cube layer of the release (default 0)")
    ap.add_argument("--z-turn", type=float, default=0.30, help="height (m) of the wrist turn (default 0.30)")
    ap.add_argument("--clearance", type=float, default=0.001, help="least distance (m) that passes (default 0.001)")
    args = ap.parse_args(argv)
    sc = load_scenario(None, "default", "{gripper: 1dof}")
    probe = LateralProbe(sc)
    g = probe.gripper
    headings = list(range(-180, 180, 15))
    print("r \\ psi " + "".join(f"{h:>6d}" for h in headings))
    wrong = 0
    for r in np.arange(0.25, 0.751, 0.025):
        row = ""
        for h in headings:
            psi = math.radians(h)
            p, z = (r, 0.0), (math.cos(psi), math.sin(psi))
            least = probe.clearance(p, z, args.layer, args.z_turn)
            mark = "." if least is None else ("S" if least >= args.clearance else "s")
            allowed = g.lateral_wrist_ok(p, z)
            wrong += allowed and mark != "S"
            row += f"{mark + ('*' if allowed else ' '):>6s}"
        print(f"{r:6.3f}  " + row, flush=True)
    print(f"the core's rule allows {'no pose that fails' if not wrong else f'{wrong} poses that fail'}")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
