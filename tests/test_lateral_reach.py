"""The 1-DOF lateral release: the planner's reach model of the arm agrees with the real arm.

The planning core keeps a lateral release only inside the UR5e's heading window and wrist
reach (`GripperConfig.lateral_wrist_ok`); here that rule is checked against the arm itself
(the closed-form IK, the trajectory builder's Cartesian wrist turn and lowering, and
Drake's collision checker), and whole plans -- the issue's cases and random layouts with
tall blocks next to the build -- are turned into trajectories and verified.
"""

import dataclasses as dc
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix

from soma_drake.core.grippers import ONE_DOF
from soma_drake.core.layout import random_layout
from soma_drake.core.pieces import SOMA
from soma_drake.core.planner import plan_assembly
from soma_drake.core.shapes import library_shape
from soma_drake.errors import LayoutError, PlanningError
from soma_drake.station.scenario import load_scenario

BUILD = np.array([0.42, -0.22])  # the default target's centre (diagrams/sim.yaml)
SHAPES = ["cube", "pyramid", "bridge", "bathtub", "apartment", "stair", "tower"]


def _heading(r_hat, psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * r_hat[0] - s * r_hat[1], s * r_hat[0] + c * r_hat[1]])


def _lateral(move) -> bool:
    return abs(move.release_X_TG[2, 2]) < 0.5


def _scenario(shape="cube", gripper="1dof", seed=0, **fields):
    sc = load_scenario(None, "default", "{}")
    return dc.replace(sc, target_shape=shape, gripper=gripper, random_seed=seed, **fields).validate()


# --- the rule --------------------------------------------------------------------------


def test_a_wrist_towards_the_base_is_refused():
    r_hat = BUILD / np.linalg.norm(BUILD)
    ok = ONE_DOF.lateral_wrist_ok
    assert ok(BUILD, r_hat) and ok(BUILD, _heading(r_hat, math.radians(-62)))
    assert not ok(BUILD, -r_hat)  # z_G back towards the base: the forearm folds over the palm
    assert not ok(BUILD, _heading(r_hat, math.radians(118)))  # +y_T at the build: the cube's move 1
    assert not ok(BUILD, _heading(r_hat, math.radians(-153)))  # -x_T at the build: its moves 2, 4, 5
    assert not ok((0.70, 0.0), (1.0, 0.0))  # the wrist 0.92 m out: no IK solution
    assert ok((0.70, 0.0), (0.0, -1.0))
    assert ok((0.70, 0.3), (0.3, 0.7) / np.hypot(0.3, 0.7), base_xy=(0.3, 0.3))  # the base elsewhere


def test_the_planner_returns_only_lateral_releases_the_arm_holds():
    """And without the rule the same layouts get releases towards the base (the issue's
    failures), so the rule is what keeps them out."""
    free = dc.replace(ONE_DOF, wrist=dc.replace(ONE_DOF.wrist, lateral_heading_min=-math.pi,
                                                lateral_heading_max=math.pi, lateral_wrist_reach=math.inf))
    refused = 0
    for shape, seed in (("cube", 0), ("bridge", 0), ("stair", 0), ("cube", 1)):
        sc = _scenario(shape, seed=seed)
        for gripper, counts in ((ONE_DOF, False), (free, True)):
            plan = plan_assembly(sc.shape(), sc.layout(), gripper)
            for m in plan.moves:
                if _lateral(m):
                    good = ONE_DOF.lateral_wrist_ok(m.release_X_TG[:2, 3], m.release_X_TG[:2, 2])
                    assert good or counts, (shape, seed, m.kind, m.piece)
                    refused += counts and not good
    assert refused >= 3


def test_the_planners_filter_is_the_rule():
    """`MovePlanner`'s cached filter of lateral candidates keeps exactly those that
    `lateral_wrist_mask` accepts, at targets around the base (and the base moved)."""
    from soma_drake.core.grasps import _RY, _RZ, MovePlanner
    from soma_drake.core.grippers import lateral_wrist_mask
    from soma_drake.core.poses import make_transform, rot_z
    from soma_drake.core.sequences import CellGrid

    piece = SOMA["L"]
    rng = np.random.default_rng(3)
    kept = refused = 0
    for base in ((0.0, 0.0), (0.1, -0.2)):
        planner = MovePlanner(ONE_DOF, base=base)
        items = planner._integer_candidates(piece, 1, 5, (0, 0, 0), CellGrid((3, 3, 3)))
        lateral = [j for j, it in enumerate(items) if it[2] != 0]
        assert lateral
        for _ in range(20):
            X_TF = make_transform(rot_z(rng.uniform(-math.pi, math.pi)), np.r_[rng.uniform(-0.7, 0.7, 2), 0.0])
            p = np.array([items[j][7][:2] for j in lateral]) * 0.025 @ X_TF[:2, :2].T + X_TF[:2, 3]
            z = np.array([(_RZ[items[j][1]] @ _RY[items[j][2]])[:2, 2] for j in lateral], float) @ X_TF[:2, :2].T
            want = {j for j, ok in zip(lateral, lateral_wrist_mask(ONE_DOF, p, z, base)) if ok}
            got = set(planner._reachable(items, X_TF)) - {j for j, it in enumerate(items) if it[2] == 0}
            assert got == want
            kept += len(got)
            refused += len(lateral) - len(got)
    assert kept and refused


# --- the rule against the real arm --------------------------------------------------------


@pytest.fixture(scope="module")
def probe():
    from soma_drake.station.lateral_reach import LateralProbe

    return LateralProbe(_scenario())


def test_every_release_the_rule_allows_is_clear_on_the_real_arm(probe):
    """Random lateral releases inside the window and reach (at random azimuths, radii and
    layers): the builder's first branch turns and lowers on a Cartesian path that keeps
    1 mm from the table and from the arm itself."""
    rng = np.random.default_rng(9)
    w = ONE_DOF.wrist
    done = 0
    while done < 10:
        az, r = rng.uniform(-1.2, 1.2), rng.uniform(0.27, 0.72)
        psi = rng.uniform(w.lateral_heading_min, w.lateral_heading_max)
        r_hat = np.array([math.cos(az), math.sin(az)])
        z = _heading(r_hat, psi)
        if not ONE_DOF.lateral_wrist_ok(r * r_hat, z):
            continue
        least = probe.clearance(r * r_hat, z, int(rng.integers(0, 3)))
        assert least is not None and least >= 0.001, (az, r, math.degrees(psi), least)
        done += 1


@pytest.mark.parametrize("psi_deg, r", [(118, 0.47), (-153, 0.47), (180, 0.40), (0, 0.68)])
def test_releases_the_rule_refuses_fail_on_the_real_arm(probe, psi_deg, r):
    r_hat = BUILD / np.linalg.norm(BUILD)
    z = _heading(r_hat, math.radians(psi_deg))
    assert not ONE_DOF.lateral_wrist_ok(r * r_hat, z)
    least = probe.clearance(r * r_hat, z, 0)
    assert least is None or least < 0.001


def test_the_wrist_turn_searches_the_ik_branches(probe):
    """Stair seed 3, move 5 (a re-grasp put-down near the base, G over (0.235, 0.228)):
    from the pickup's joints the nearest IK solution of the turn pose has the other
    shoulder, whose Cartesian turn meets a singularity; the builder turns from another
    branch on a Cartesian path instead of swinging in joint space, clear of the table and
    of the arm itself."""
    from types import SimpleNamespace

    from soma_drake.motion.keyframes import rotation_about_y

    builder, checker = probe.builder, probe.checker
    X_turn = RigidTransform(RotationMatrix(), [0.235, 0.2275, 0.3317])
    X_above = rotation_about_y(X_turn, math.pi / 2)
    kf = SimpleNamespace(X_turn=X_turn, turn_angle=math.pi / 2, X_above_release=X_above,
                         X_release=RigidTransform(X_above.rotation(), [0.235, 0.2275, 0.0975]))
    q_ap = np.array([-1.06, -2.2, 2.07, -1.44, -1.57, -3.78])
    nearest = builder._starts("move 5 (regrasp T)", "turn pose", X_turn, q_ap)[0]
    with pytest.raises(PlanningError, match="move 5 .regrasp T., turn: the joints jump"):
        builder.cartesian_run("move 5 (regrasp T)", "turn", lambda u: rotation_about_y(X_turn, math.pi / 2 * u),
                              80, nearest)
    q, turn, lower = builder._turn_and_lower("move 5 (regrasp T)", kf, q_ap)
    assert turn.name == "turn" and turn.cartesian and not np.allclose(q, nearest)
    least = min((d for qq in list(turn.q) + list(lower.q) for _, _, d in checker.distances(qq, 0.03, max_distance=0.05)),
                default=math.inf)
    assert least >= 0.001


# --- whole plans, verified ------------------------------------------------------------------


def _verify(sc, plan):
    from soma_drake.station.execution import make_checker, plan_motions, scenario_for_plan

    sc = scenario_for_plan(sc, plan)
    motions = plan_motions(sc, plan)
    return make_checker(sc).verify(motions)


@pytest.mark.slow
def test_the_cube_with_the_1dof_gripper_verifies():
    """Seed 0 of the default scenario: its first plan turned the wrist towards the base in
    four moves, and the forearm went through the palm (issue 9)."""
    sc = _scenario("cube", seed=0)
    plan = plan_assembly(sc.shape(), sc.layout(), sc.gripper_config())
    assert any(_lateral(m) for m in plan.moves)
    assert _verify(sc, plan).ok


@pytest.mark.slow
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), shape=st.sampled_from(SHAPES), gripper=st.sampled_from(["1dof", "2dof"]),
       upright=st.booleans())
def test_every_plan_on_random_layouts_passes_verify(seed, shape, gripper, upright):
    """Tall and upright blocks just over one unit from the build area included: a plan the
    planner returns runs on the whole robot without a collision (refusing is allowed)."""
    s = library_shape(shape)
    try:
        layout = random_layout(SOMA, seed, upright=upright, target_extent=s.extent, target_margin=0.026,
                               gap=0.026)
    except LayoutError:
        return
    try:
        plan = plan_assembly(s, layout, gripper)
    except PlanningError:
        return
    assert _verify(_scenario(shape, gripper), plan).ok


def test_the_verify_sweep_runs_a_case(capsys):
    from soma_drake.bench.__main__ import main

    assert main(["verify", "--shapes", "pyramid", "--grippers", "2dof", "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    assert "pyramid   2dof seed 0: ok" in out and "1/1 verified" in out
