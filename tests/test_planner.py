"""Tests of the multi-stage planner: every plan passes the checker; strategies; errors."""


import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from soma_drake.core.checker import check_plan
from soma_drake.core.layout import BlockPose, Layout, random_layout
from soma_drake.core.pieces import SOMA, Piece, PieceSet
from soma_drake.core.plan import AssemblyPlan
from soma_drake.core.planner import _Context, _search_solution, plan_assembly
from soma_drake.core.shapes import Shape, library_names, library_shape
from soma_drake.core.solver import solve
from soma_drake.errors import LayoutError, PlanningError

SOLUTIONS = {}


def _sols(name):
    if name not in SOLUTIONS:
        SOLUTIONS[name] = solve(library_shape(name)).solutions
    return SOLUTIONS[name]


@pytest.mark.parametrize("gripper", ["2dof", "1dof"])
@pytest.mark.parametrize("name", library_names())
def test_every_library_shape_plans_and_checks(name, gripper):
    shape = library_shape(name)
    lay = random_layout(SOMA, 11)
    first = plan_assembly(shape, lay, gripper, strategy="first", solutions=_sols(name))
    check_plan(first)
    best = plan_assembly(shape, lay, gripper, strategy="best", solutions=_sols(name))
    check_plan(best)
    assert best.cost <= first.cost + 1e-6
    assert sorted(best.sequence) == sorted(shape.pieces.names)
    assert sum(m.kind == "place" for m in best.moves) == len(shape.pieces)
    s = first.stats
    assert s.solutions == len(_sols(name)) and s.total_ms > 0 and s.solutions_searched >= 1


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 100_000), st.sampled_from(["2dof", "1dof"]), st.sampled_from(["cube", "bridge", "stair"]),
       st.booleans())
def test_random_layouts_give_checked_plans(seed, gripper, name, upright):
    lay = random_layout(SOMA, seed, upright=upright)
    plan = plan_assembly(library_shape(name), lay, gripper, strategy="best", solutions=_sols(name))
    check_plan(plan)


@pytest.mark.parametrize("name", ["cube", "bridge", "stair"])
def test_a_flagged_block_whose_own_spot_is_refused_is_put_down_on_another(name):
    """Layout seed 1716 with upright blocks (a counterexample a fresh hypothesis run found): the
    L stands upright at x = 0.65 m, and with the 1-DOF gripper every put-down on the spot it
    is given first is refused (its pickup blocked by a neighbour on the way). The planner tries
    the other free spots, and the plan passes the checker."""
    from soma_drake.core.grippers import gripper_config
    from soma_drake.core.grasps import DEFAULT_WEIGHTS, MovePlanner
    from soma_drake.core.layout import DEFAULT_REACH
    from soma_drake.core.planner import Neighbours
    from soma_drake.core.regrasp import find_spots, plan_preposition

    lay = random_layout(SOMA, 1716, upright=True)
    g = gripper_config("1dof")
    planner = MovePlanner(g, DEFAULT_WEIGHTS, lay.unit, base=(DEFAULT_REACH.base_x, DEFAULT_REACH.base_y))
    radius = g.wrist.lateral_wrist_reach - g.flange_height - g.wrist.d6 - 1.5 * lay.unit
    first = find_spots(lay, library_shape(name).extent, DEFAULT_REACH, 2, SOMA, wrist_reach=g.lateral_reach,
                       wrist_radius=radius)[0]
    index = {n: i for i, n in enumerate(SOMA.names)}
    others = [(index[o.piece], SOMA[o.piece], o) for o in lay.blocks if o.piece != "L"]
    with pytest.raises(PlanningError, match="pre-positioning stage: block L"):
        plan_preposition(planner, SOMA["L"], lay.block("L"), first, Neighbours(others, lay.unit),
                         sum(1 << i for _, _, o in others for i in [index[o.piece]]))
    plan = plan_assembly(library_shape(name), lay, "1dof", strategy="best", solutions=_sols(name))
    check_plan(plan)
    (pre,) = [m for m in plan.moves if m.kind == "preposition"]
    assert pre.piece == "L"


def test_best_is_the_optimum_over_all_solutions():
    shape = library_shape("bridge")
    lay = random_layout(SOMA, 2)
    plan = plan_assembly(shape, lay, "2dof", strategy="best", solutions=_sols("bridge"))
    # Exhaustive: the cheapest order of every solution, no bound.
    from soma_drake.core.grasps import DEFAULT_WEIGHTS, MovePlanner
    from soma_drake.core.regrasp import find_spots
    from soma_drake.core.layout import DEFAULT_REACH
    from soma_drake.core.grippers import TWO_DOF
    spot = find_spots(lay, shape.extent, DEFAULT_REACH, 1, SOMA)[0]
    ctx = _Context(shape, lay, MovePlanner(TWO_DOF), spot, DEFAULT_WEIGHTS)
    costs = [f.cost for s in _sols("bridge") if (f := _search_solution(ctx, s.placements, True)) is not None]
    assert plan.cost == pytest.approx(min(costs))
    assert plan.stats.solutions_searched <= len(_sols("bridge"))


def test_first_strategy_and_analysis_fill_the_table_rows():
    shape = library_shape("pyramid")
    lay = random_layout(SOMA, 0)
    plan = plan_assembly(shape, lay, "2dof", strategy="first", analyze=True, solutions=_sols("pyramid"))
    s = plan.stats
    assert s.check_all_ms is not None and s.direct_solutions is not None
    if s.direct_solutions:
        assert plan.regrasps == 0
        assert s.best_direct_cost <= s.first_direct_cost + 1e-9
        assert s.best_direct_cost <= s.mean_direct_cost + 1e-9
        assert plan.cost == pytest.approx(s.first_direct_cost)


def test_json_round_trip(tmp_path):
    shape = library_shape("cube")
    plan = plan_assembly(shape, random_layout(SOMA, 6, upright=True), "1dof", solutions=_sols("cube"))
    path = tmp_path / "plan.json"
    plan.save(path)
    back = AssemblyPlan.load(path)
    assert back.sequence == plan.sequence and back.cost == pytest.approx(plan.cost)
    assert [m.kind for m in back.moves] == [m.kind for m in plan.moves]
    check_plan(back)
    with pytest.raises(PlanningError, match="plan JSON"):
        AssemblyPlan.from_json("{}")


def test_failures_name_the_stage():
    post = Piece("post", ((0, 0, 0),))
    bar = Piece("bar", ((0, 0, 0), (1, 0, 0), (2, 0, 0)))
    pieces = PieceSet((post, bar), name="test")
    # The bar would rest on the post by its end: no stable order.
    shape = Shape("t", ((0, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1)), pieces)
    lay = Layout((BlockPose("post", 1, 0.45, 0.1), BlockPose("bar", 1, 0.45, 0.2)))
    with pytest.raises(PlanningError, match="sequence stage"):
        plan_assembly(shape, lay, "2dof")
    with pytest.raises(PlanningError, match="unknown strategy"):
        plan_assembly(library_shape("cube"), random_layout(SOMA, 0), strategy="fast")
    with pytest.raises(LayoutError):
        plan_assembly(library_shape("cube"), Layout(random_layout(SOMA, 0).blocks[:-1]))
    # A gripper too narrow for every row of the block: the grasp stage fails.
    from soma_drake.core.grippers import GripperConfig
    tiny = GripperConfig("tiny", dof=1, max_opening=0.02)
    with pytest.raises(PlanningError, match="grasp stage"):
        plan_assembly(library_shape("bridge"), random_layout(SOMA, 0), tiny, solutions=_sols("bridge"))


def test_best_is_the_optimum_when_a_regrasp_is_needed():
    # Cube, 2dof, layout 5: no solution has a plan without re-grasps, so the bound
    # of the re-grasp search (surplus of the cheapest re-grasp) is what is exercised.
    shape = library_shape("cube")
    lay = random_layout(SOMA, 5)
    plan = plan_assembly(shape, lay, "2dof", strategy="best", solutions=_sols("cube"))
    first = plan_assembly(shape, lay, "2dof", strategy="first", solutions=_sols("cube"))
    assert plan.regrasps >= 1 and plan.stats.solutions_searched < len(_sols("cube"))
    from soma_drake.core.grasps import DEFAULT_WEIGHTS, MovePlanner
    from soma_drake.core.regrasp import find_spots
    from soma_drake.core.layout import DEFAULT_REACH, is_upright
    from soma_drake.core.grippers import TWO_DOF
    assert not any(b.ambiguous or is_upright(SOMA[b.piece], b.label) for b in lay.blocks)
    spot = find_spots(lay, shape.extent, DEFAULT_REACH, 1, SOMA)[0]
    ctx = _Context(shape, lay, MovePlanner(TWO_DOF), spot, DEFAULT_WEIGHTS)
    assert all(_search_solution(ctx, s.placements, False) is None for s in _sols("cube"))
    costs = [f.cost for s in _sols("cube") if (f := _search_solution(ctx, s.placements, True)) is not None]
    assert plan.cost == pytest.approx(min(costs))
    # Without any direct plan, `first` also takes the cheapest plan with re-grasps.
    assert first.cost == pytest.approx(min(costs))


@pytest.mark.parametrize("gripper", ["2dof", "1dof"])
def test_vectorised_move_bounds_equal_the_cheapest_candidates(gripper):
    """The layout-free move table gives the cheapest candidate's cost exactly; for the
    1-DOF gripper, whose lateral releases the arm holds only in some headings (a layout
    matter), exactly that of a wrist without the heading and reach limits, and a lower
    bound of the limited one's."""
    import dataclasses as dc
    import math
    from soma_drake.core.grasps import CostWeights, MovePlanner
    from soma_drake.core.grippers import gripper_config
    from soma_drake.core.planner import _direct_bounds, _solution_index
    g = gripper_config(gripper)
    free = dc.replace(g, wrist=dc.replace(g.wrist, lateral_heading_min=-math.pi, lateral_heading_max=math.pi,
                                          lateral_wrist_reach=math.inf))
    for name, seed, weights in (("cube", 3, None), ("bridge", 7, CostWeights(k_width=10, k_yaw=300)),
                                ("stair", 2, None)):
        shape = library_shape(name)
        lay = random_layout(SOMA, seed)
        w = weights or CostWeights()
        _, reps, _ = _solution_index(_sols(name))
        ctx = _Context(shape, lay, MovePlanner(free, w), None, w)
        got = _direct_bounds(ctx, _sols(name), reps)
        want = [ctx.direct(p)[0].cost if ctx.direct(p) else math.inf for p in reps]
        assert list(got) == want  # exactly: the same sums in the same order
        limited = _Context(shape, lay, MovePlanner(g, w), None, w)
        real = [limited.direct(p)[0].cost if limited.direct(p) else math.inf for p in reps]
        assert list(_direct_bounds(limited, _sols(name), reps)) == want
        assert all(a <= b for a, b in zip(want, real))
        assert (real == want) == g.can_tilt  # the 1-DOF limits do bite


def test_prepare_does_not_change_plans():
    from soma_drake.core.planner import prepare
    shape = library_shape("stair")
    lay = random_layout(SOMA, 5)
    cold = [plan_assembly(shape, lay, "1dof", strategy=s, solutions=_sols("stair")) for s in ("first", "best")]
    prepare(shape, "1dof", _sols("stair"))
    warm = [plan_assembly(shape, lay, "1dof", strategy=s) for s in ("first", "best")]
    for a, b in zip(cold, warm):
        assert b.cost == pytest.approx(a.cost) and b.sequence == a.sequence
        check_plan(b)
