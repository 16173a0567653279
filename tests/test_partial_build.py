"""Planning from a partial build (core/partial_build.py): the recovery planner of the closed loop.

Checked against the planner's own full plans (the rest of an optimal plan is what planning the
rest finds, at the same cost), against the plan checker (`core.checker`) as an independent
replay, and on moved blocks: a block nudged on the table is picked where it lies now, a
misplaced block in the build is re-placed with the grasp it was released with."""

import dataclasses as dc
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from soma_drake.core.checker import check_plan
from soma_drake.core.layout import Layout, random_layout
from soma_drake.core.partial_build import (REGRASP_PAD_MARGIN, check_placement, plan_rest, planned_placements, pose_error, replace_move,
                                           replan_from_partial, resting_on, table_pose)
from soma_drake.core.pieces import SOMA
from soma_drake.core.planner import plan_assembly
from soma_drake.core.poses import block_pose, cell_centres, rot_z
from soma_drake.core.shapes import library_shape
from soma_drake.errors import PlanningError

UNIT = 0.025


def _loose(plan, placed, blocks=None) -> Layout:
    lay = plan.layout
    blocks = blocks if blocks is not None else lay.blocks
    return Layout(tuple(b for b in blocks if b.piece not in placed), lay.target_x, lay.target_y, lay.target_yaw,
                  lay.unit)


@pytest.fixture(scope="module")
def cube_plan():
    return plan_assembly(library_shape("cube"), random_layout(SOMA, seed=2), "2dof")


def _X_TB(move, gripper_offset):
    c, s = math.cos(move.pickup_tilt), math.sin(move.pickup_tilt)
    X_GP = np.array([[c, 0, s, gripper_offset], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    return move.pickup_X_TG @ X_GP @ move.X_PB


@pytest.mark.parametrize("k", [0, 1, 3, 6])
def test_the_rest_of_an_optimal_plan_is_found_again_at_its_cost(cube_plan, k):
    plan = cube_plan
    assert plan.regrasps == 0 and not plan.stats.prepositions
    placed = plan.sequence[:k]
    rest = plan_rest(plan, placed, _loose(plan, placed))
    assert {m.piece for m in rest} == set(plan.sequence[k:])
    # The planner's own order from here is one of the orders searched: never cheaper than the best.
    assert sum(m.cost for m in rest) == pytest.approx(sum(m.cost for m in plan.moves[k:]), rel=1e-9)
    # Every move puts its block where the solution says.
    place = planned_placements(plan)
    for m in rest:
        np.testing.assert_allclose(m.release_X_TB, place[m.piece].release_X_TB, atol=1e-12)


def test_a_finished_build_needs_no_moves(cube_plan):
    assert plan_rest(cube_plan, cube_plan.sequence, _loose(cube_plan, cube_plan.sequence)) == ()


def test_a_block_moved_on_the_table_is_picked_where_it_lies_now(cube_plan):
    from soma_drake.core.grippers import gripper_config

    plan = cube_plan
    placed = plan.sequence[:2]
    piece = plan.sequence[3]
    b = plan.layout.block(piece)
    moved = type(b)(b.piece, b.label, b.x + 0.03, b.y - 0.02, b.yaw + 0.3)
    lay = _loose(plan, placed, plan.layout.with_block(moved).blocks)
    rest = plan_rest(plan, placed, lay)
    m = next(m for m in rest if m.piece == piece)
    # Independently of the planner's frames: the held block is where the block lies now.
    X_expected = moved.X_TB(SOMA[piece], UNIT)
    np.testing.assert_allclose(_X_TB(m, gripper_config("2dof").finger_offset), X_expected, atol=1e-9)
    # The independent plan checker replays the moves made so far and the new rest on the new table.
    whole = dc.replace(plan, layout=plan.layout.with_block(moved), moves=plan.moves[:2] + rest,
                       sequence=plan.sequence[:2] + tuple(m.piece for m in rest if m.kind == "place"))
    check_plan(whole)


@pytest.mark.parametrize("shape, gripper, seed", [("cube", "2dof", 2), ("cube", "1dof", 2), ("stair", "2dof", 0),
                                                  ("pyramid", "2dof", 0)])
def test_a_block_lying_inside_the_build_area_is_cleared_before_anything_is_placed(shape, gripper, seed):
    """The plan's last block knocked into the middle of the empty build area: it cannot be
    placed first, so it is put down on a free spot before any placement (without that rule
    `plan_rest` found no plan here: its grasp tests do not test a release into the build
    against the blocks on the table). The independent checker replays the rest on the table
    with the block where it was knocked to."""
    from soma_drake.core.layout import BlockPose, near_target

    plan = plan_assembly(library_shape(shape), random_layout(SOMA, seed=seed), gripper)
    last = plan.sequence[-1]
    lay = plan.layout
    knocked = BlockPose(last, lay.block(last).label, lay.target_x + 0.004, lay.target_y - 0.006, lay.target_yaw + 0.2)
    table = lay.with_block(knocked)
    assert near_target(table, plan.shape) == [last]
    rest = plan_rest(plan, (), table)
    assert (rest[0].kind, rest[0].piece) == ("preposition", last)
    assert near_target(table.with_block(rest[0].release_pose), plan.shape) == []  # out of the way
    assert sorted(m.piece for m in rest if m.kind == "place") == sorted(plan.sequence)
    check_plan(dc.replace(plan, layout=table, moves=rest,
                          sequence=tuple(m.piece for m in rest if m.kind == "place")))


@pytest.mark.parametrize("shape, gripper, seed, d, turn", [
    ("cube", "2dof", 1, (0.0038, 0.0122), 0.263),
    ("stair", "2dof", 3, (0.0027, 0.0185), 0.074),
    ("apartment", "1dof", 1, (0.0039, -0.0195), -0.009),
    ("pyramid", "1dof", 1, (-0.0074, 0.0169), 0.005)])
def test_a_first_block_nudged_out_of_its_place_is_moved_before_any_other(shape, gripper, seed, d, turn):
    """The plan's first placed block nudged (slid and turned on the table) off its place
    before anything else is built: it lies in the build area, so it is the first to move --
    straight into its place where a grasp allows, else onto a free spot first (the 1-DOF
    pyramid: no order finished the build with it lying there) -- and the rest replays in
    the independent checker on that table."""
    from soma_drake.core.layout import near_target

    plan = plan_assembly(library_shape(shape), random_layout(SOMA, seed=seed), gripper)
    table = plan.layout
    k = next(i for i, m in enumerate(plan.moves) if m.kind == "place")
    for m in plan.moves[:k]:  # pre-positioned blocks lie on their spots
        table = table.with_block(m.release_pose)
    first = plan.moves[k]
    piece = SOMA[first.piece]
    X = np.array(first.release_X_TB, float)
    c = X[:3, :3] @ ((piece.cells_array + 0.5).mean(axis=0) * UNIT) + X[:3, 3]
    R = rot_z(turn)
    X_now = X.copy()
    X_now[:3, :3] = R @ X[:3, :3]
    X_now[:3, 3] = R @ (X[:3, 3] - c) + c + [d[0], d[1], 0.0]
    table = table.with_block(table_pose(piece, X_now, UNIT))
    assert near_target(table, plan.shape) == [first.piece]
    rest = plan_rest(plan, (), table)
    assert rest[0].piece == first.piece
    assert sorted(m.piece for m in rest if m.kind == "place") == sorted(plan.sequence)
    check_plan(dc.replace(plan, layout=table, moves=rest, sequence=tuple(m.piece for m in rest if m.kind == "place")))


def test_misplaced_block_is_replaced_with_its_release_grasp(cube_plan):
    from soma_drake.core.grippers import gripper_config

    plan = cube_plan
    k = 3
    placed = plan.sequence[:k]
    place = planned_placements(plan)
    now = {p: place[p].release_X_TB.copy() for p in placed}
    top = placed[-1]
    assert not resting_on({p: place[p].cells for p in placed}, top)
    X = now[top].copy()
    X[:3, :3] = rot_z(math.radians(4.0)) @ X[:3, :3]
    X[:3, 3] += [0.004, -0.003, 0.0]
    now[top] = X
    rec = replan_from_partial(plan, now, _loose(plan, placed))
    assert rec.replaced == (top,) and set(rec.kept) == set(placed[:-1])
    first = rec.moves[0]
    assert first.piece == top and first.kind == "place"
    f = gripper_config("2dof").finger_offset
    # Picked where it lies now: turned with it and, across the grasp axis y_G, moved with it;
    # along y_G the pads go down where the plan had them, as far as their clearance allows
    # (the closing pads centre the block).
    held = _X_TB(first, f)  # where the block would be, held as at its release
    np.testing.assert_allclose(held[:3, :3], X[:3, :3], atol=1e-9)
    y_G = first.pickup_X_TG[:3, 1]
    d = X[:3, 3] - held[:3, 3]
    np.testing.assert_allclose(d - (d @ y_G) * y_G, 0.0, atol=1e-9)
    room = 0.5 * (first.opening - first.width) - REGRASP_PAD_MARGIN
    assert 0 < abs(d @ y_G) <= room + 1e-12
    off = y_G @ (first.pickup_X_TG[:3, 3] - place[top].release_X_TG[:3, 3])
    assert abs(off) <= max(0.0, abs(y_G @ (X[:3, 3] - place[top].release_X_TB[:3, 3])) - room) + 0.002
    np.testing.assert_allclose(first.release_X_TB, place[top].release_X_TB, atol=1e-12)  # put where planned
    assert abs(first.pickup_X_TG[2, 2] - 1.0) < 1e-12  # a vertical pickup
    assert {m.piece for m in rec.moves[1:]} == set(plan.sequence[k:])


def test_blocks_placed_after_a_misplaced_one_are_taken_out_then_it_is_replaced(cube_plan):
    """The first misplaced block in placement order is re-placed; every block placed after it
    (those resting on it among them) is first taken out, last placed first, onto a free spot."""
    from soma_drake.core.grippers import gripper_config
    from soma_drake.core.layout import validate_scene

    plan = cube_plan
    place = planned_placements(plan)
    cells = {p: place[p].cells for p in plan.sequence}
    placed = plan.sequence[:4]
    in_build = {p: cells[p] for p in placed}
    carrier = next(p for p in placed if resting_on(in_build, p))
    above = resting_on(in_build, carrier)
    now = {p: place[p].release_X_TB.copy() for p in placed}
    now[carrier][:3, 3] += [0.005, 0, 0]
    loose = _loose(plan, placed)
    rec = replan_from_partial(plan, now, loose)
    after = placed[placed.index(carrier) + 1:]
    assert above <= set(after)
    assert rec.taken_out == after[::-1] and rec.replaced == (carrier,)
    assert set(rec.kept) == set(placed) - set(after) - {carrier}
    f = gripper_config("2dof").finger_offset
    outs = rec.moves[:len(after)]
    assert [m.kind for m in outs] == ["preposition"] * len(after)
    spots = []
    for m in outs:
        np.testing.assert_allclose(_X_TB(m, f), now[m.piece], atol=1e-9)  # picked where it lies in the build
        assert abs(m.pickup_X_TG[2, 2] - 1.0) < 1e-12 and abs(m.release_X_TG[2, 2] - 1.0) < 1e-12
        c, s_ = math.cos(m.release_tilt), math.sin(m.release_tilt)
        X_GP = np.array([[c, 0, s_, f], [0, 1, 0, 0], [-s_, 0, c, 0], [0, 0, 0, 1.0]])
        np.testing.assert_allclose(m.release_X_TG @ X_GP @ m.X_PB, m.release_X_TB, atol=1e-9)
        z = cell_centres(SOMA[m.piece], m.release_X_TB, UNIT)[:, 2]
        assert z.min() == pytest.approx(UNIT / 2)  # on the table
        spots.append(m.release_pose)
    # The spots are free: the table with them is a valid scene (no overlaps, stable).
    validate_scene(Layout(loose.blocks + tuple(spots), loose.target_x, loose.target_y, loose.target_yaw, UNIT), SOMA)
    replace = rec.moves[len(after)]
    assert replace.piece == carrier and replace.kind == "place"
    np.testing.assert_allclose(replace.release_X_TB, place[carrier].release_X_TB)
    # Each taken-out block is then placed from its spot.
    for m in outs:
        nxt = next(n for n in rec.moves[len(after) + 1:] if n.piece == m.piece)
        assert nxt.kind in ("place", "regrasp")
        np.testing.assert_allclose(_X_TB(nxt, f), m.release_X_TB, atol=1e-9)
    assert {m.piece for m in rec.moves if m.kind == "place"} == set(plan.sequence) - set(rec.kept)


def test_resting_on_is_transitive():
    cells = {"a": [(0, 0, 0), (1, 0, 0)], "b": [(1, 0, 1)], "c": [(1, 0, 2), (2, 0, 2)], "d": [(3, 0, 0)]}
    assert resting_on(cells, "a") == {"b", "c"}
    assert resting_on(cells, "b") == {"c"}
    assert resting_on(cells, "d") == set()


def test_pose_error_at_the_block_centre():
    X = np.eye(4)
    Y = np.eye(4)
    Y[:3, :3] = rot_z(math.radians(3.0))
    d, a = pose_error(X, Y, np.array([0.05, 0.0, 0.0]))
    assert a == pytest.approx(math.radians(3.0))
    assert d == pytest.approx(2 * 0.05 * math.sin(math.radians(1.5)))
    c = check_placement("L", X, Y, np.zeros(3))
    assert not c.ok and c.position_error == pytest.approx(0.0, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(piece=st.sampled_from(SOMA.names), label=st.integers(1, 24), x=st.floats(-0.5, 0.5),
       y=st.floats(-0.5, 0.5), yaw=st.floats(-7.0, 7.0))
def test_table_pose_gives_back_the_pose(piece, label, x, y, yaw):
    X = block_pose(SOMA[piece], label, x, y, yaw, UNIT)
    b = table_pose(SOMA[piece], X, UNIT)
    assert 0.0 <= b.yaw < math.pi / 2 + 1e-9
    # Same cubes in the same places (labels of a symmetric piece may differ).
    A = np.sort(np.round(cell_centres(SOMA[piece], X, UNIT), 9), axis=0)
    B = np.sort(np.round(cell_centres(SOMA[piece], b.X_TB(SOMA[piece], UNIT), UNIT), 9), axis=0)
    np.testing.assert_allclose(A, B, atol=1e-8)


def test_a_tilted_block_is_not_a_table_pose():
    X = block_pose(SOMA["L"], 1, 0.3, 0.1, 0.2, UNIT)
    c, s = math.cos(0.3), math.sin(0.3)
    X[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ X[:3, :3]
    with pytest.raises(PlanningError, match="tilted"):
        table_pose(SOMA["L"], X, UNIT)


def test_replace_refuses_a_lateral_wrist_release(cube_plan):
    m = planned_placements(cube_plan)[cube_plan.sequence[0]]
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # z_G horizontal: a turned wrist
    lateral = type(m)(**{**m.__dict__, "release_X_TG": np.block([[R, m.release_X_TG[:3, 3:]], [0, 0, 0, 1]])})
    with pytest.raises(PlanningError, match="laterally"):
        replace_move(lateral, m.release_X_TB)


def test_a_piece_neither_placed_nor_on_the_table_is_named(cube_plan):
    plan = cube_plan
    lay = _loose(plan, plan.sequence[:3] + (plan.sequence[4],))
    with pytest.raises(PlanningError, match=plan.sequence[4]):
        plan_rest(plan, plan.sequence[:3], lay)


def test_a_plan_with_a_preposition_and_a_regrasp_is_finished_from_any_of_its_builds():
    """Seed 1: one pre-positioned block and one re-grasp. From each point of the plan (a re-grasped
    block lying on its spot included), the rest from where the earlier moves left the blocks passes
    the independent checker."""
    plan = plan_assembly(library_shape("cube"), random_layout(SOMA, seed=1), "2dof")
    assert plan.regrasps == 1 and plan.stats.prepositions == 1
    table = plan.layout
    for n in range(len(plan.moves) + 1):
        done = plan.moves[:n]
        placed = tuple(m.piece for m in done if m.kind == "place")
        rest = plan_rest(plan, placed, _loose(plan, placed, table.blocks))
        assert sorted(m.piece for m in rest if m.kind == "place") == sorted(set(plan.sequence) - set(placed))
        whole = dc.replace(plan, moves=done + rest, sequence=placed + tuple(m.piece for m in rest if m.kind == "place"))
        check_plan(whole)
        if n < len(plan.moves) and plan.moves[n].release_pose is not None:
            table = table.with_block(plan.moves[n].release_pose)


@pytest.mark.parametrize("piece, count", [("V", 2), ("L", 1), ("T", 2), ("Z", 2), ("A", 2), ("B", 2), ("P", 3)])
def test_a_symmetric_block_turned_onto_itself_is_in_its_place(piece, count):
    """The piece's symmetries (counted independently: rotations mapping its cells onto
    themselves): a block at X and at X @ S fills the same cubes, and checks as placed."""
    from soma_drake.core.partial_build import _symmetries, equivalent_pose
    from soma_drake.core.rotations import ROTATIONS

    p = SOMA[piece]
    cells = {tuple(c) for c in p.cells_array.tolist()}
    n = 0
    for R in ROTATIONS:
        rc = np.asarray(p.cells_array) @ np.asarray(R).T
        n += {tuple(c) for c in (rc - rc.min(axis=0) + p.cells_array.min(axis=0)).tolist()} == cells
    syms = _symmetries(p, UNIT)
    assert len(syms) == n == count
    X = block_pose(p, 7, 0.3, -0.1, 0.4, UNIT)
    for S in syms:
        Y = X @ S
        A = np.sort(np.round(cell_centres(p, X, UNIT), 9), axis=0)
        B = np.sort(np.round(cell_centres(p, Y, UNIT), 9), axis=0)
        np.testing.assert_allclose(A, B, atol=1e-9)
        assert check_placement(p, X, Y, unit=UNIT).ok
        np.testing.assert_allclose(equivalent_pose(p, X, Y, UNIT), X, atol=1e-9)
    if count > 1:  # by name only, the poses are compared as they are: half a turn off
        assert not check_placement(piece, X, X @ syms[1]).ok
