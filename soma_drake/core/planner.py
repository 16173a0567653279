"""The multi-stage assembly planner: solutions -> sequence -> grasps -> re-grasps (paper §5).

`plan_assembly(shape, layout, gripper)` returns an `AssemblyPlan`: the chosen
solution, its assembly order and the `Move`s that realise it, each with the pickup
and release poses X_TG of the gripper frame G in the table frame, finger tilts,
opening and cost, plus the figures of the paper's Tables 1-2 (`PlanStats`).

How it searches. A move's cost depends only on which pieces are already placed
(they may block the fingers at release, and at pickup when the block lies near the
build) and which are still on the table (they may block them at pickup), so for one
solution the cheapest assembly order is a shortest path over the 2^n builds, not an
enumeration of the n! orders. Every test uses the gripper's boxes grown by its
clearance (fingers, palm and the UR5e's wrist links, `GripperConfig.collision_boxes`):
at pickup against the table blocks and the cells placed so far (`grasps.BuildArea`),
at release against the build's cells and the table blocks, a re-grasp's put-down on
its spot against both. We run A* over the builds the sequence stage allows
(`AssemblyGraph.viable_next`: lowerable, statically stable, and the shape still
completable) with an admissible heuristic: for each piece still to place, its
cheapest grasp not blocked by the pieces that must precede it (those under it) or
follow it (those over it). Without re-grasps, a build in which some piece has every
grasp blocked by placed cells is a dead end (placed cells only accumulate). With
re-grasps, a blocked move enters the queue at a lower bound of its two-move cost and
the re-grasp search (`regrasp.plan_regrasp`) runs only when it reaches the front.

Bounds across solutions (branch and bound). The cheapest direct move of every
distinct placement is read off a layout-independent table (`_move_table`: per
placement and resting label, the cheapest width-and-pitch cost per quarter-turn of
wrist yaw), so ranking all solutions builds no grasp candidate. A solution is first
ranked by the sum of those, then, when it reaches the front, by its precedence bound
(`_solution_bound`), and searched only when that still beats the incumbent. When no
solution has a plan without re-grasps, every plan re-grasps some piece, which adds
the cheapest re-grasp surplus to each bound; re-grasp floors are then per placement
(penalty + cheapest move onto the spot + cheapest move from there into the
placement, `_Context.fill_placement_floors`).

Strategies:
  * "first" (the paper's fast strategy): the solutions in solver order, moves without
    re-grasps only; the first solution with such a plan wins, with its cheapest order
    (solutions with a piece that has no direct move at all are skipped at once). If no
    solution has one, the cheapest plan with re-grasps over all solutions.
  * "best": the lowest total cost over all solutions and orders, re-grasps allowed
    (each charged `CostWeights.k_regrasp`), by branch and bound: solutions in order of
    their lower bound, each searched only below the best cost found so far, stopping
    when the next lower bound cannot beat it -- first without re-grasps, whose optimum
    then bounds the search with re-grasps.

`prepare(shape, gripper)` fills the layout-independent tables (solutions, integer
grasp candidates from every resting orientation, the move table, and every
reachable build of every sequence graph) ahead of time.

`analyze=True` also checks every solution for a plan without re-grasps, which fills
the rows of Tables 1-2 that need all solutions (count, first/best/average cost).
"""

from __future__ import annotations

import functools
import heapq
import itertools
import logging
import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from soma_drake.core.grasps import (DEFAULT_WEIGHTS, BuildArea, Candidate, CostWeights, MovePlanner, Neighbours,
                                    Target, _wrap, _yaw_of)
from soma_drake.core.grippers import GripperConfig, gripper_config
from soma_drake.core.layout import (DEFAULT_REACH, BlockPose, Layout, ReachArea, is_upright,
                                    validate_layout)
# The plan's types live in `core.plan`; re-exported here so `from soma_drake.core.planner
# import AssemblyPlan, Move` keeps working.
from soma_drake.core.plan import MOVE_KINDS, AssemblyPlan, Move, PlanStats  # noqa: F401
from soma_drake.core.poses import placement_pose
from soma_drake.core.regrasp import Regrasp, find_spots, moves_to_spot, plan_preposition, plan_regrasp
from soma_drake.core.sequences import AssemblyGraph, CellGrid
from soma_drake.core.shapes import Shape
from soma_drake.core.solver import Placement, solve
from soma_drake.errors import PlanningError

log = logging.getLogger(__name__)

STRATEGIES = ("first", "best")
#: How many free spots a flagged block tries for its pre-positioning before the plan fails.
MAX_PREPOSITION_SPOTS = 6


# --- search -------------------------------------------------------------------------


class _Context:
    """Per-plan caches: grasp candidates per placement, re-grasp options, stability."""

    def __init__(self, shape: Shape, layout: Layout, planner: MovePlanner, spot,
                 weights: CostWeights):
        self.shape = shape
        self.layout = layout
        self.planner = planner
        self.spot = spot
        self.weights = weights
        self.pieces = shape.pieces
        self.grid = CellGrid(shape.extent)
        self.X_TS = layout.X_TS(shape.extent)
        self.index = {n: i for i, n in enumerate(self.pieces.names)}
        # One set of table blocks for every move: a move's own block is masked out of
        # `on_table` when its candidates are tested.
        table = Neighbours([(self.index[b.piece], self.pieces[b.piece], b) for b in layout.blocks], layout.unit)
        self.neighbours = [table] * len(self.pieces)
        # The target's cells, for the gripper at pickups and table releases against
        # the partial build.
        self.build = BuildArea(self.X_TS, self.grid, layout.unit)
        self._direct: dict = {}
        self._regrasp: dict = {}
        self._first_moves: dict = {}
        self._floor: dict = {}
        self._tight: dict = {}
        self._release: dict = {}
        self._placement_floor: dict = {}
        # Exact re-grasp floors cost a move search per piece: worth it only when no
        # plan without re-grasps bounds the search.
        self.precise_floors = False
        self.stability = None  # the process-wide stability cache
        self.min_move = weights.k_width * layout.unit  # no move costs less
        self.regrasp_seconds = 0.0

    def target(self, p: Placement) -> Target:
        return Target(p.label, tuple(p.offset), self.X_TS, self.grid)

    def direct(self, p: Placement) -> list[Candidate]:
        key = (p.piece, p.label, p.offset)
        r = self._direct.get(key)
        if r is None:
            i = self.index[p.piece]
            r = self.planner.grasps(self.pieces[p.piece], self.layout.block(p.piece), self.target(p),
                                    self.neighbours[i], self.build)
            self._direct[key] = r
        return r

    def regrasp(self, p: Placement) -> Regrasp | None:
        key = (p.piece, p.label, p.offset)
        if key not in self._regrasp:
            t = time.perf_counter()
            i = self.index[p.piece]
            if callable(self.spot):  # found on first use: most plans need no spot
                self.spot = self.spot()
            self._regrasp[key] = None if self.spot is None else plan_regrasp(
                self.planner, self.pieces[p.piece], self.layout.block(p.piece), self.target(p),
                self.spot, self.neighbours[i], self._first_moves, self.build)
            self.regrasp_seconds += time.perf_counter() - t
        return self._regrasp[key]

    def regrasp_floor(self, piece: str) -> float:
        """No re-grasp of `piece` costs less: the penalty, its cheapest move onto the
        spot and the cheapest conceivable second move."""
        r = self._floor.get(piece)
        if r is None:
            r = self.weights.k_regrasp + 2 * self.min_move
            if not self.precise_floors:
                return r
            if callable(self.spot):
                self.spot = self.spot()
            if self.spot is not None:
                t = time.perf_counter()
                i = self.index[piece]
                firsts = [self.planner.grasps(self.pieces[piece], self.layout.block(piece),
                                              self.spot.target(self.pieces[piece], cls[0], self.planner.unit),
                                              self.neighbours[i])
                          for cls in self.pieces[piece].stable_classes()]
                costs = [f[0].cost for f in firsts if f]
                r = self.weights.k_regrasp + (min(costs) if costs else math.inf) + self.min_move
                self.regrasp_seconds += time.perf_counter() - t
            self._floor[piece] = r
        return r

    def tight_bound(self, p: Placement, occupied: int, on_table: int) -> float:
        """Cost of the cheapest direct move of `p` free with at least the cells
        `occupied` placed and at least the pieces `on_table` on the table (inf if none)."""
        key = (p.piece, p.label, p.offset, occupied, on_table)
        r = self._tight.get(key)
        if r is None:
            c = next((c for c in self.direct(p) if c.free(occupied, on_table)), None)
            r = self._tight[key] = c.cost if c is not None else math.inf
        return r

    def release_masks(self, p: Placement) -> tuple[int, ...]:
        """The distinct target cells swept at release by the direct moves of `p`."""
        key = (p.piece, p.label, p.offset)
        r = self._release.get(key)
        if r is None:
            r = self._release[key] = tuple({c.release_block for c in self.direct(p)})
        return r

    def fill_placement_floors(self, solutions, reps) -> None:
        """Re-grasp floors per placement, tighter than `regrasp_floor`: the penalty plus,
        over the labels the block can lie in at the spot, the cheapest first move onto
        the spot plus the cheapest second move from there into that placement (read
        off the move table, one NumPy minimum per piece and label). Only with
        `precise_floors`: it needs the spot and the first moves."""
        if not self.precise_floors or self._placement_floor:
            return
        if callable(self.spot):
            self.spot = self.spot()
        if self.spot is None:
            return
        t = time.perf_counter()
        spot = self.spot
        table = _move_table(self.planner, self.shape, solutions, reps)
        k_yaw = self.planner.weights.k_yaw
        base = _yaw_of(self.X_TS[:3, :3]) - spot.yaw
        yaw_cost = np.array([k_yaw * abs(_wrap(base + dq * (math.pi / 2))) for dq in range(-3, 4)])
        out = np.full(len(reps), math.inf)
        for name in self.pieces.names:
            rows = table[name][0]
            if not len(rows):
                continue
            firsts = moves_to_spot(self.planner, self.pieces[name], self.layout.block(name), spot,
                                   self.neighbours[self.index[name]], self._first_moves, self.build)
            best = np.full(len(rows), math.inf)
            for label, first in firsts.items():
                _, fixed = _move_rows(self.planner, self.shape, table, name, label)
                best = np.minimum(best, first[0].cost + (fixed + yaw_cost).min(axis=1))
            out[rows] = self.weights.k_regrasp + best
        for p, f in zip(reps, out.tolist()):
            self._placement_floor[(p.piece, p.label, p.offset)] = f
        self.regrasp_seconds += time.perf_counter() - t

    def placement_floor(self, p: Placement) -> float:
        """No re-grasp of `p` costs less (see `fill_placement_floors`)."""
        f = self._placement_floor.get((p.piece, p.label, p.offset))
        return self.regrasp_floor(p.piece) if f is None else max(f, self.regrasp_floor(p.piece))

    def lower_bound(self, p: Placement, allow_regrasp: bool) -> float:
        d = self.direct(p)
        lb = d[0].cost if d else math.inf
        if allow_regrasp:
            lb = min(lb, self.placement_floor(p))
        return lb


@dataclass
class _Found:
    cost: float
    placements: tuple[Placement, ...]
    steps: list  # (piece index, ("direct", cand) | ("regrasp", (c1, c2)))


def _search_solution(ctx: _Context, placements: Sequence[Placement], allow_regrasp: bool,
                     bound: float = math.inf, no_direct: bool = False) -> _Found | None:
    """Cheapest assembly order of one solution (A* over builds), cost below `bound`.

    `no_direct`: the solution is known to have no plan without re-grasps (see
    `_branch_and_bound`), which raises its lower bound by the cheapest re-grasp surplus.
    """
    n = len(placements)
    graph = _graph(ctx.shape, placements)
    full = graph.full
    k_regrasp = ctx.weights.k_regrasp
    cands = [ctx.direct(p) for p in placements]
    lbs, floors = _piece_bounds(ctx, graph, placements, allow_regrasp)
    if any(math.isinf(v) for v in lbs) or sum(lbs) >= bound:
        return None
    if no_direct and allow_regrasp and sum(lbs) + min(f - v for f, v in zip(floors, lbs)) >= bound:
        return None
    h_of: dict[int, float] = {}

    def h(build: int) -> float:
        v = h_of.get(build)
        if v is None:
            v = h_of[build] = sum(lbs[i] for i in range(n) if not build >> i & 1)
        return v

    # Placed blocks only accumulate, so a piece all of whose release sweeps are hit by
    # the cells placed so far can never go in directly: without re-grasps such a build
    # is a dead end (this proves most infeasible solutions infeasible in a few steps).
    release_masks = None if allow_regrasp else [ctx.release_masks(p) for p in placements]

    def dead(build: int) -> bool:
        occ_b = graph.occupied(build)
        return any(not build >> j & 1 and all(m & occ_b for m in release_masks[j]) for j in range(n))

    # A* with lazy re-grasps: a move that needs one enters the queue with a lower bound
    # of its cost and is only worked out when it reaches the front, so the costly
    # two-move search runs only where it can still matter. Only builds from which the
    # shape can still be completed are expanded (`AssemblyGraph.viable_next`).
    g_best = {0: 0.0}
    parent: dict[int, tuple] = {}
    tie = itertools.count()  # heap entries never compare their payloads
    heap = [(h(0), 0.0, next(tie), 0, None)]
    while heap:
        f, g, _, build, pending = heapq.heappop(heap)
        if f >= bound:
            return None
        if pending is not None:
            prev, i, g_prev = pending
            if g_best.get(build, math.inf) <= g:
                continue
            rg = ctx.regrasp(placements[i])
            r = None if rg is None else rg.best(graph.occupied(prev), full & ~prev & ~(1 << i))
            if r is None:
                continue
            ng = g_prev + r[0] + k_regrasp
            if ng < g_best.get(build, math.inf):
                g_best[build] = ng
                parent[build] = (prev, i, ("regrasp", (r[1], r[2])))
                heapq.heappush(heap, (ng + h(build), ng, next(tie), build, None))
            continue
        if g > g_best.get(build, math.inf):
            continue
        if build == full:
            steps = []
            b = build
            while b:
                prev, i, choice = parent[b]
                steps.append((i, choice))
                b = prev
            steps.reverse()
            return _Found(g, tuple(placements), steps)
        occ = graph.occupied(build)
        for i in graph.viable_next(build):
            on_table = full & ~build & ~(1 << i)
            nb = build | 1 << i
            choice = None
            for c in cands[i]:
                if (not c.release_block & occ and (not on_table or not c.pickup_block & on_table)
                        and (not occ or not c.build_block & occ)):
                    choice = c
                    break
            if choice is None:
                if allow_regrasp:
                    tentative = g + floors[i]
                    if tentative + h(nb) < bound and tentative < g_best.get(nb, math.inf):
                        heapq.heappush(heap, (tentative + h(nb), tentative, next(tie), nb, (build, i, g)))
                continue
            ng = g + choice.cost
            if ng < g_best.get(nb, math.inf):
                if release_masks is not None and nb != full and dead(nb):
                    g_best[nb] = -math.inf  # never expand it
                    continue
                g_best[nb] = ng
                parent[nb] = (build, i, ("direct", choice))
                heapq.heappush(heap, (ng + h(nb), ng, next(tie), nb, None))
    return None


_GRAPHS: dict[tuple, AssemblyGraph] = {}


def _graph(shape: Shape, placements: Sequence[Placement]) -> AssemblyGraph:
    """The (layout-independent) sequence graph of a solution, kept for the process."""
    key = (shape, tuple((p.piece, p.label, p.offset) for p in placements))
    g = _GRAPHS.get(key)
    if g is None:
        if len(_GRAPHS) > 50000:
            _GRAPHS.clear()
        g = _GRAPHS[key] = AssemblyGraph(shape, placements)
    return g


_INDEX: dict[int, tuple] = {}


def _solution_index(solutions) -> tuple[list, list, np.ndarray]:
    """(placements per solution, distinct placements, their index per solution):
    built once per solutions tuple, so that bounds are one NumPy gather."""
    hit = _INDEX.get(id(solutions))
    if hit is not None and hit[0] is solutions:
        return hit[1:]
    all_pls = [s.placements for s in solutions]
    keys: dict[tuple, int] = {}
    reps: list[Placement] = []
    ids = np.empty((len(all_pls), len(all_pls[0])), dtype=np.int64)
    for r, pls in enumerate(all_pls):
        for c, p in enumerate(pls):
            k = (p.piece, p.label, p.offset)
            j = keys.get(k)
            if j is None:
                j = keys[k] = len(reps)
                reps.append(p)
            ids[r, c] = j
    if len(_INDEX) > 64:
        _INDEX.clear()
    _INDEX[id(solutions)] = (solutions, all_pls, reps, ids)
    return all_pls, reps, ids


_MOVE_TABLES: dict[tuple, dict] = {}


def _move_table(mp: MovePlanner, shape: Shape, solutions, reps) -> dict:
    """Per piece and resting label l0, the cheapest layout-independent part of the
    direct move cost of each distinct placement, per wrist quarter-turn difference
    dq = -3..3 between release and pickup (inf where no grasp has it).

    The cost of a grasp is that part plus k_yaw * |wrap(base + dq * pi/2)|, where only
    `base` depends on the layout (target yaw minus block yaw), so the cheapest move of
    every placement is one NumPy minimum per piece, with no `Candidate` built.
    """
    # Keyed by content, not by the solutions tuple: a fresh `solve` of the same shape
    # gives equal placements in a new tuple.
    key = (shape, mp.gripper, mp.unit, mp.weights)
    hit = _MOVE_TABLES.get(key)
    if hit is not None and (hit["reps"] is reps or hit["keys"] == _placement_keys(reps)):
        hit["reps"] = reps
        return hit
    if len(_MOVE_TABLES) > 64:
        _MOVE_TABLES.clear()
    table: dict = {"reps": reps, "keys": _placement_keys(reps)}
    for name in shape.pieces.names:
        table[name] = (np.array([j for j, p in enumerate(reps) if p.piece == name], dtype=np.int64), {})
    _MOVE_TABLES[key] = table
    return table


def _move_rows(mp: MovePlanner, shape: Shape, table: dict, name: str, l0: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows of `name`'s placements among the distinct placements, their (k, 7) table
    for resting label l0), filled on first use: a plan before `prepare` only pays for
    the labels its layout has."""
    rows, per_l0 = table[name]
    fixed = per_l0.get(l0)
    if fixed is None:
        piece = shape.pieces[name]
        grid = CellGrid(shape.extent)
        reps = table["reps"]
        fixed = np.full((len(rows), 7), math.inf)
        for r, j in enumerate(rows.tolist()):
            p = reps[j]
            items = mp._integer_candidates(piece, l0, p.label, tuple(p.offset), grid)
            if items:
                f, dq = mp._cost_parts(items)
                np.minimum.at(fixed[r], dq, f)
        per_l0[l0] = fixed
    return rows, fixed


def _placement_keys(reps) -> tuple:
    return tuple((p.piece, p.label, p.offset) for p in reps)


def _direct_bounds(ctx: _Context, solutions, reps) -> np.ndarray:
    """The cost of the cheapest direct move of every distinct placement (as
    `ctx.direct(p)[0].cost`, inf when it has none), for the layout of `ctx`."""
    table = _move_table(ctx.planner, ctx.shape, solutions, reps)
    out = np.full(len(reps), math.inf)
    tyaw = _yaw_of(ctx.X_TS[:3, :3])
    k_yaw = ctx.planner.weights.k_yaw
    for name in ctx.pieces.names:
        if not len(table[name][0]):
            continue
        src = ctx.layout.block(name)
        rows, fixed = _move_rows(ctx.planner, ctx.shape, table, name, src.label)
        base = tyaw - src.yaw
        yaw_cost = np.array([k_yaw * abs(_wrap(base + dq * (math.pi / 2))) for dq in range(-3, 4)])
        out[rows] = (fixed + yaw_cost).min(axis=1)
    return out


def _branch_and_bound(ctx: _Context, solutions, allow_regrasp: bool,
                      incumbent: _Found | None = None, no_direct: bool = False) -> tuple[_Found | None, int]:
    """Lowest-cost plan over all solutions (cheaper than `incumbent`, if given); returns
    it, or the incumbent, and how many solutions were searched.

    `no_direct`: no solution has a plan without re-grasps (a search without them found
    none), so each plan re-grasps some piece i and costs at least the sum of the lower
    bounds plus the smallest `placement_floor(i) - bound(i)`.
    """
    if not solutions:
        return incumbent, 0
    all_pls, reps, ids = _solution_index(solutions)
    lb_of = _direct_bounds(ctx, solutions, reps)
    if allow_regrasp:
        ctx.fill_placement_floors(solutions, reps)
        floor_of = np.array([ctx.placement_floor(p) for p in reps])
        lb_of = np.minimum(lb_of, floor_of)
    lbs = lb_of[ids].sum(axis=1)
    if no_direct and allow_regrasp:
        with np.errstate(invalid="ignore"):
            gap = floor_of - lb_of
        gap[np.isnan(gap)] = 0.0  # no move at all: that solution's bound is inf anyway
        lbs = lbs + gap[ids].min(axis=1)
    # Best first with lazy refinement: a solution popped with its cheap bound gets
    # its precedence bound (`_solution_bound`) and goes back into the queue; one popped
    # with the refined bound is searched. Solutions whose cheap bound cannot beat the
    # incumbent are never touched.
    queue = [(float(lbs[r]), r, False) for r in np.argsort(lbs, kind="stable") if np.isfinite(lbs[r])]
    best: _Found | None = incumbent
    searched = 0
    while queue:
        lb, r, refined = heapq.heappop(queue)
        if best is not None and lb >= best.cost:
            break
        if not refined:
            lb2 = _solution_bound(ctx, all_pls[r], allow_regrasp, no_direct)
            if math.isfinite(lb2) and (best is None or lb2 < best.cost):
                heapq.heappush(queue, (max(lb, lb2), r, True))
            continue
        searched += 1
        found = _search_solution(ctx, all_pls[r], allow_regrasp, best.cost if best else math.inf,
                                 no_direct=no_direct)
        if found is not None and (best is None or found.cost < best.cost):
            best = found
    return best, searched


def _solution_bound(ctx: _Context, placements: Sequence[Placement], allow_regrasp: bool,
                    no_direct: bool = False) -> float:
    """The lower bound `_search_solution` starts from: per piece its cheapest move free
    of what must be placed before it and of what must still be on the table, plus the
    cheapest re-grasp surplus when the solution is known to need one."""
    lbs = _piece_bounds(ctx, _graph(ctx.shape, placements), placements, allow_regrasp)
    if any(math.isinf(v) for v in lbs[0]):
        return math.inf
    total = sum(lbs[0])
    if no_direct and allow_regrasp:
        total += min(f - v for f, v in zip(lbs[1], lbs[0]))
    return total


def _piece_bounds(ctx: _Context, graph: AssemblyGraph, placements: Sequence[Placement],
                  allow_regrasp: bool) -> tuple[list[float], list[float]]:
    """(lower bound per piece, re-grasp floor per piece) of one solution. When piece i
    goes in, every piece that must come before it is placed and every piece that must
    come after it is on the table, so grasps those block can never serve."""
    floors = [ctx.placement_floor(p) if allow_regrasp else math.inf for p in placements]
    lbs = [min(ctx.tight_bound(p, graph.occupied(graph.before[i]), graph.after[i]), floors[i])
           for i, p in enumerate(placements)]
    return lbs, floors


def preposition_moves(planner: MovePlanner, pieces, layout: Layout, blocks: Sequence[BlockPose], spots_for, *,
                      build: BuildArea | None = None, occupied: int = 0):
    """The moves putting each of `blocks` (of `layout`) down on a free spot of its own, in
    its cheapest stable, not upright orientation (`regrasp.plan_preposition`): paper §7.2's
    pre-positioning, and the clearing of blocks a re-plan finds lying in the build area.
    `spots_for(count)` gives `count` free spots (`regrasp.find_spots`, nearest first, one
    more than the blocks); each block tries those not taken in order, then more (a put-down
    or its pickup blocked near one spot may be free at another), up to
    `MAX_PREPOSITION_SPOTS` refused. With `build` and `occupied` (bits of its cells that are
    placed) the pickups are tested against a partial build too. Returns (moves, the layout
    with the blocks on their spots, the spots, those taken); PlanningError when a block
    finds no spot."""
    spots = spots_for(len(blocks) + 1)
    taken: list = []
    moves: list[Move] = []
    current = layout
    index = {n: i for i, n in enumerate(pieces.names)}
    for b in blocks:
        others = [(index[o.piece], pieces[o.piece], o) for o in current.blocks if o.piece != b.piece]
        on_table = sum(1 << index[o.piece] for o in current.blocks if o.piece != b.piece)
        error, tried = None, 0
        for i in itertools.count():
            if i == len(spots):  # every spot so far refused: the next one out
                try:
                    spots = spots_for(len(spots) + 1)
                except PlanningError:
                    raise error from None
            if spots[i] in taken:
                continue
            try:
                cand, pose = plan_preposition(planner, pieces[b.piece], b, spots[i], Neighbours(others, layout.unit),
                                              on_table, build=build, occupied=occupied)
                break
            except PlanningError as e:
                error, tried = error or e, tried + 1
                if tried >= MAX_PREPOSITION_SPOTS:
                    raise error from None
        taken.append(spots[i])
        moves.append(_move(cand, "preposition", release_pose=pose))
        current = current.with_block(pose)
    return moves, current, spots, taken


def plan_assembly(shape: Shape, layout: Layout, gripper: GripperConfig | str = "2dof", *,
                  strategy: str = "first", weights: CostWeights = DEFAULT_WEIGHTS,
                  reach: ReachArea = DEFAULT_REACH, analyze: bool = False,
                  solutions=None) -> AssemblyPlan:
    """Plans how to build `shape` from the blocks of `layout` with `gripper`.

    `solutions` may pass precomputed solver solutions (else `solve(shape)` runs and is
    timed). Raises LayoutError for an unusable layout and PlanningError, naming the
    stage, when no plan exists.
    """
    t_start = time.perf_counter()
    if strategy not in STRATEGIES:
        raise PlanningError(f"unknown strategy {strategy!r}; use one of {', '.join(STRATEGIES)}")
    g = gripper_config(gripper) if isinstance(gripper, str) else gripper
    validate_layout(layout, shape, reach=reach)
    pieces = shape.pieces
    planner = MovePlanner(g, weights, layout.unit, base=(reach.base_x, reach.base_y))

    # Pre-positioning (paper §7.2): ambiguous and upright blocks go to spots of their own.
    flagged = [b for b in layout.blocks if b.ambiguous or is_upright(pieces[b.piece], b.label)]
    wrist_reach = g.lateral_reach if not g.can_tilt else 0.0  # the 1-DOF gripper turns its wrist
    # Spots where the lateral wrist holds every heading it can (the block's G within 1.5 units of its centre).
    wrist_radius = (g.wrist.lateral_wrist_reach - g.flange_height - g.wrist.d6 - 1.5 * layout.unit
                    if not g.can_tilt else math.inf)
    if flagged:
        def spots_for(count):
            return find_spots(layout, shape.extent, reach, count, pieces, wrist_reach=wrist_reach,
                              wrist_radius=wrist_radius)

        pre_moves, current, spots, taken = preposition_moves(planner, pieces, layout, flagged, spots_for)
        regrasp_spot = next(sp for sp in spots if sp not in taken)  # one spot more than flagged blocks
    else:
        pre_moves, current = [], layout

        def regrasp_spot():
            return find_spots(layout, shape.extent, reach, 1, pieces, wrist_reach=wrist_reach,
                              wrist_radius=wrist_radius)[0]
    ctx = _Context(shape, current, planner, regrasp_spot, weights)

    # Solutions (paper §5.1): solved now, or kept from `prepare`.
    t = time.perf_counter()
    cached = solutions is None and shape in _PREPARED
    if solutions is not None:
        sols = solutions if isinstance(solutions, tuple) else tuple(solutions)
    elif cached:
        sols = _PREPARED[shape]
    else:
        sols = solve(shape).solutions
    solve_ms = (time.perf_counter() - t) * 1e3
    if not sols:
        raise PlanningError(f"solving stage: shape {shape.name!r} has no assembly solution "
                            f"with pieces {', '.join(pieces.names)}")

    stats = dict(strategy=strategy, solutions=len(sols), solve_ms=solve_ms, solutions_cached=cached)
    if analyze:
        t = time.perf_counter()
        costs = []
        for s in sols:
            f = _search_solution(ctx, s.placements, allow_regrasp=False)
            if f is not None:
                costs.append(f.cost)
        stats.update(check_all_ms=(time.perf_counter() - t) * 1e3, direct_solutions=len(costs),
                     best_direct_cost=min(costs) if costs else None,
                     mean_direct_cost=float(np.mean(costs)) if costs else None)

    found = None
    searched = 0
    t = time.perf_counter()
    if strategy == "first":
        # Solutions with a piece that has no direct move at all are skipped at once
        # (one vectorised bound for all solutions, once `prepare` filled the table).
        all_pls, reps, ids = _solution_index(sols)
        table = _move_table(planner, shape, sols, reps)
        if all(b.label in table[b.piece][1] for b in ctx.layout.blocks):  # after `prepare`
            possible = np.isfinite(_direct_bounds(ctx, sols, reps)[ids].sum(axis=1)).tolist()
        else:  # cold: filling the table would cost more than the searches it saves
            possible = [True] * len(sols)
        for s, ok in zip(sols, possible):
            searched += 1
            if not ok:
                continue
            found = _search_solution(ctx, s.placements, allow_regrasp=False)
            if found is not None:
                stats.update(first_direct_cost=found.cost, first_direct_ms=(time.perf_counter() - t) * 1e3)
                break
        if found is None:
            t = time.perf_counter()
            ctx.precise_floors = True
            found, n = _branch_and_bound(ctx, sols, allow_regrasp=True, no_direct=True)
            searched += n
            stats.update(regrasp_ms=(time.perf_counter() - t) * 1e3)
    else:
        # The best plan without re-grasps first: a cheap, tight bound for the search
        # with re-grasps, which then only opens re-grasps that can still win.
        found, searched = _branch_and_bound(ctx, sols, allow_regrasp=False)
        ctx.precise_floors = found is None
        found, n = _branch_and_bound(ctx, sols, allow_regrasp=True, incumbent=found,
                                     no_direct=found is None)
        searched += n
        if ctx.regrasp_seconds:
            stats.update(regrasp_ms=ctx.regrasp_seconds * 1e3)
    if found is None:
        raise PlanningError(_failure_reason(ctx, sols))

    moves = list(pre_moves)
    for i, (kind, choice) in found.steps:
        if kind == "direct":
            moves.append(_move(choice, "place", cells=found.placements[i].cells))
        else:
            c1, c2 = choice
            moves.append(_move(c1, "regrasp", release_pose=ctx.spot.pose(c1.piece.name, c1.item[0])))
            moves.append(_move(c2, "place", cells=found.placements[i].cells))
    cost = sum(m.cost for m in moves) + weights.k_regrasp * sum(m.kind != "place" for m in moves)
    regrasps = sum(m.kind == "regrasp" for m in moves)
    stats.update(total_ms=(time.perf_counter() - t_start) * 1e3, solutions_searched=searched,
                 regrasps=regrasps, prepositions=len(pre_moves))
    names = pieces.names
    plan = AssemblyPlan(shape, g.name, strategy, layout, found.placements,
                        tuple(names[i] for i, _ in found.steps), tuple(moves), float(cost), PlanStats(**stats))
    log.info("planned %s with %s (%s): %d moves, cost %.0f, %.1f ms", shape.name, g.name, strategy,
             len(moves), cost, plan.stats.total_ms)
    return plan


def _move(c: Candidate, kind: str, cells=(), release_pose: BlockPose | None = None) -> Move:
    gr = c.grasp()
    X_TB = c.target.X_TF @ _placement_pose(c.piece, gr.target_label, tuple(c.target.offset), c.planner.unit)
    return Move(c.piece.name, kind, gr.pickup_X_TG, gr.pickup_tilt, gr.release_X_TG, gr.release_tilt,
                gr.width, gr.opening, gr.cost, gr.X_PB, c.source, gr.target_label, X_TB,
                tuple(tuple(x) for x in cells), release_pose)


@functools.lru_cache(maxsize=100000)
def _placement_pose(piece, label: int, offset: tuple, unit: float) -> np.ndarray:
    """`poses.placement_pose`, kept: it depends on the shape only (read only)."""
    return placement_pose(piece, label, offset, unit)


def _failure_reason(ctx: _Context, sols) -> str:
    """Which stage stopped every solution (for the PlanningError message)."""
    no_sequence = 0
    no_grasp: dict[str, int] = {}
    for s in sols:
        graph = _graph(ctx.shape, s.placements)
        if not graph.can_finish(0):
            no_sequence += 1
            continue
        for p in s.placements:
            if not ctx.direct(p) and ctx.regrasp(p) is None:
                no_grasp[p.piece] = no_grasp.get(p.piece, 0) + 1
    if no_sequence == len(sols):
        return (f"sequence stage: none of the {len(sols)} solutions of {ctx.shape.name!r} can be built "
                f"by lowering blocks vertically into stable intermediate builds")
    if no_grasp:
        worst = ", ".join(f"{k} ({v})" for k, v in sorted(no_grasp.items(), key=lambda kv: -kv[1]))
        return (f"grasp stage: no direct move or re-grasp reaches the target pose for some blocks "
                f"in every buildable solution of {ctx.shape.name!r} "
                f"(blocks without a grasp, by number of solutions: {worst}) with the "
                f"{ctx.planner.gripper.name} gripper")
    return (f"grasp stage: every buildable solution of {ctx.shape.name!r} has a move whose fingers are "
            f"blocked by placed or neighbouring blocks in every order, with the "
            f"{ctx.planner.gripper.name} gripper")


#: Solutions of the shapes `prepare` was called for.
_PREPARED: dict[Shape, tuple] = {}


def prepare(shape: Shape, gripper: GripperConfig | str = "2dof", solutions=None,
            unit: float | None = None) -> float:
    """Fills the process-wide tables the planner uses for `shape` and `gripper`, for any
    layout: the integer grasp candidates of every placement of every solution from every
    stable resting orientation, the move table of their cheapest costs, and the next
    pieces and stability of every reachable build of every solution. Returns the
    seconds it took. Planning afterwards skips that work (call it when the target shape
    becomes known, before the blocks are perceived)."""
    t = time.perf_counter()
    g = gripper_config(gripper) if isinstance(gripper, str) else gripper
    from soma_drake.core.pieces import DEFAULT_UNIT
    mp = MovePlanner(g, DEFAULT_WEIGHTS, DEFAULT_UNIT if unit is None else unit)
    sols = solve(shape).solutions if solutions is None else tuple(solutions)
    _PREPARED[shape] = sols
    _, reps, _ = _solution_index(sols)
    grid = CellGrid(shape.extent)
    seen = set()
    for s in sols:
        _graph(shape, s.placements).tabulate()
        for p in s.placements:
            key = (p.piece, p.label, p.offset)
            if key in seen:
                continue
            seen.add(key)
            piece = shape.pieces[p.piece]
            for l0 in piece.stable_labels():
                mp._integer_candidates(piece, l0, p.label, tuple(p.offset), grid)
    for piece in shape.pieces:
        for l0 in piece.stable_labels():
            for cls in piece.stable_classes():
                ext = tuple(int(v) for v in piece.oriented_cells(cls[0]).max(axis=0) + 1)
                mp._integer_candidates(piece, l0, cls[0], (0, 0, 0), CellGrid(ext))
    table = _move_table(mp, shape, sols, reps)
    for piece in shape.pieces:
        for l0 in piece.stable_labels():
            _move_rows(mp, shape, table, piece.name, l0)
    return time.perf_counter() - t
