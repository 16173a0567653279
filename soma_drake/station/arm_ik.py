"""Numerical inverse kinematics of the UR5e + gripper, on a plant built from a scenario.

A stop-gap for the simulated demos (`InverseKinematics` + SNOPT/IPOPT): the analytic
UR5e IK of the motion layer replaces it. The plant holds only the arm and gripper
(no blocks), welded as the scenario's directives say.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.solvers import IpoptSolver, SnoptSolver

from soma_drake.errors import ConfigError, PlanningError
from soma_drake.station.scenario import Scenario


class ArmIk:
    """IK for the grasp frame G of the scenario's gripper: X_WG -> six UR5e joint angles."""

    def __init__(self, scenario: Scenario):
        from soma_drake.station.sim_station import ARM, GRIPPER, add_station_models

        bare = dc.replace(scenario, blocks=[], random_blocks=None, target_model=[])
        self.plant = MultibodyPlant(time_step=0.0)
        instances = add_station_models(self.plant, bare)
        if ARM not in instances:
            raise ConfigError("scenario has no 'ur5e' model to solve IK for")
        self.plant.Finalize()
        self._arm = instances[ARM]
        self._gripper = instances[GRIPPER]
        self._context = self.plant.CreateDefaultContext()
        self._arm_indices = np.array(sorted(
            self.plant.get_joint(j).position_start() for j in self.plant.GetJointIndices(self._arm)
            if self.plant.get_joint(j).num_positions() == 1))
        self.grasp_frame = self.plant.GetFrameByName("grasp", self._gripper)
        self.tool0 = self.plant.GetFrameByName("tool0", self._arm)
        snopt = SnoptSolver()
        self._solver = snopt if snopt.available() and snopt.enabled() else IpoptSolver()

    def _full_q(self, q_arm) -> np.ndarray:
        q = self.plant.GetPositions(self._context).copy()
        self.plant.SetPositionsInArray(self._arm, np.asarray(q_arm, dtype=float), q)
        return q

    def forward(self, q_arm) -> RigidTransform:
        """X_WG at arm joint angles q_arm."""
        self.plant.SetPositions(self._context, self._arm, np.asarray(q_arm, dtype=float))
        return self.grasp_frame.CalcPoseInWorld(self._context)

    def solve(self, X_WG: RigidTransform, q_seed, *, position_tolerance: float = 1e-6,
              angle_tolerance: float = 1e-4) -> np.ndarray:
        """Joint angles placing G at X_WG, nearest to q_seed; PlanningError if none."""
        q_seed = np.asarray(q_seed, dtype=float)
        ik = InverseKinematics(self.plant, with_joint_limits=True)
        q_vars = ik.q()
        tol = np.full(3, position_tolerance)
        ik.AddPositionConstraint(self.grasp_frame, [0, 0, 0], self.plant.world_frame(),
                                 X_WG.translation() - tol, X_WG.translation() + tol)
        ik.AddOrientationConstraint(self.grasp_frame, RigidTransform().rotation(), self.plant.world_frame(),
                                    X_WG.rotation(), angle_tolerance)
        prog = ik.get_mutable_prog()
        full_seed = self._full_q(q_seed)
        q_arm_vars = q_vars[self._arm_indices]
        # Keep the gripper joints where they are; only the arm moves.
        others = np.setdiff1d(np.arange(len(q_vars)), self._arm_indices)
        prog.AddBoundingBoxConstraint(full_seed[others], full_seed[others], q_vars[others])
        prog.AddQuadraticErrorCost(np.eye(6), q_seed, q_arm_vars)
        result = self._solver.Solve(prog, full_seed)
        if not result.is_success():
            raise PlanningError(f"IK: no UR5e configuration reaches grasp pose p_WG = "
                                f"{np.round(X_WG.translation(), 4).tolist()} near q = {np.round(q_seed, 3).tolist()}")
        return result.GetSolution(q_vars)[self._arm_indices]
