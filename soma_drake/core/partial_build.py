"""Planning the rest of an assembly from a partial build: recovery without a reset (issue 10 §3).

The closed loop looks at the build after every placement and at the loose blocks before
every pickup. When something is off it does not start over: the pieces that sit where the
plan put them (within the 2 mm / 2 deg tolerance) are kept, a misplaced block is taken out
again where it lies and re-placed with the grasp it was released with (`replace_move`), and
the pieces still on the table -- wherever they lie now -- are planned into the same solution
from the partial build (`plan_rest`: a cheapest-first search over the builds that contain the
kept ones, the planner's own grasp tests against the placed cells and the blocks still on the
table, a re-grasp via a free table spot where no direct move is free).

`replan_from_partial` puts the two together. NumPy only, like the rest of the core.
"""

from __future__ import annotations

import functools
import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from soma_drake.core.grasps import DEFAULT_WEIGHTS, CostWeights, MovePlanner
from soma_drake.core.grippers import GripperConfig, gripper_config
from soma_drake.core.layout import DEFAULT_REACH, BlockPose, Layout, ReachArea, near_target
from soma_drake.core.plan import AssemblyPlan, Move
from soma_drake.core.regrasp import find_spots
from soma_drake.errors import PlanningError

#: A placed block within this distance (m, at its centre) and angle (rad) of its planned
#: pose counts as placed (the issue's success criterion).
POSITION_TOLERANCE = 0.002
ANGLE_TOLERANCE = math.radians(2.0)
#: m, least gap kept between a pad and the block it goes down beside when a misplaced block
#: is picked again (`replace_move` centres the pads on its planned place as far as this allows).
REGRASP_PAD_MARGIN = 0.0015


@dataclass(frozen=True)
class PlacementCheck:
    """How far a block sits from its planned pose (at the block's centre)."""

    piece: str
    position_error: float  # m
    angle_error: float  # rad
    position_tolerance: float = POSITION_TOLERANCE
    angle_tolerance: float = ANGLE_TOLERANCE

    @property
    def ok(self) -> bool:
        return self.position_error <= self.position_tolerance and self.angle_error <= self.angle_tolerance

    def describe(self) -> str:
        return (f"{self.piece} {1e3 * self.position_error:.1f} mm / {math.degrees(self.angle_error):.1f} deg "
                f"from its planned pose")


def pose_error(X_planned: np.ndarray, X_actual: np.ndarray, p_BC: np.ndarray | None = None) -> tuple[float, float]:
    """(distance of the block's centre p_BC (its frame's origin by default), rotation angle)
    between two 4x4 poses of one block."""
    Xp, Xa = np.asarray(X_planned, dtype=float), np.asarray(X_actual, dtype=float)
    c = np.zeros(3) if p_BC is None else np.asarray(p_BC, dtype=float)
    dp = (Xa[:3, :3] @ c + Xa[:3, 3]) - (Xp[:3, :3] @ c + Xp[:3, 3])
    R = Xp[:3, :3].T @ Xa[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0)))
    return float(np.linalg.norm(dp)), angle


@functools.lru_cache(maxsize=256)
def _symmetries(piece, unit: float) -> tuple[np.ndarray, ...]:
    """The piece's symmetries as body-frame transforms S (4x4): a block at X and at X @ S
    fills the same space (the identity first; a V or a T has two, an L one)."""
    from soma_drake.core.rotations import ROTATIONS

    cells = np.asarray(piece.cells_array, dtype=np.int64)
    lo = cells.min(axis=0)
    base = sorted(map(tuple, (cells - lo).tolist()))
    out = []
    for R in ROTATIONS:
        R = np.asarray(R, dtype=np.int64)
        rc = cells @ R.T
        m = rc.min(axis=0)
        if sorted(map(tuple, (rc - m).tolist())) != base:
            continue
        S = np.eye(4)
        S[:3, :3] = R
        S[:3, 3] = (lo - m + 0.5 * (np.ones(3) - R @ np.ones(3))) * unit
        out.append(S)
    out.sort(key=lambda S: -np.trace(S[:3, :3]))  # the identity first
    return tuple(out)


def equivalent_pose(piece, X_ref: np.ndarray, X: np.ndarray, unit: float) -> np.ndarray:
    """X @ S for the symmetry S of `piece` that brings X's rotation nearest X_ref's: the same
    block in the same place, in the body-frame convention nearest X_ref (a symmetric piece's
    detected label may differ from the plant's by a symmetry)."""
    X = np.asarray(X, dtype=float)
    R_ref = np.asarray(X_ref, dtype=float)[:3, :3]
    return max((X @ S for S in _symmetries(piece, unit)), key=lambda Y: float(np.trace(R_ref.T @ Y[:3, :3])))


def check_placement(piece, X_planned: np.ndarray, X_actual: np.ndarray, p_BC: np.ndarray | None = None, *,
                    unit: float | None = None, position_tolerance: float = POSITION_TOLERANCE,
                    angle_tolerance: float = ANGLE_TOLERANCE) -> PlacementCheck:
    """The error of one placed block against its planned pose. With `piece` a Piece and
    `unit` given, up to the piece's symmetries (`equivalent_pose`); with a name, as the poses are."""
    name = piece if isinstance(piece, str) else piece.name
    if not isinstance(piece, str) and unit is not None:
        X_actual = equivalent_pose(piece, X_planned, X_actual, unit)
    d, a = pose_error(X_planned, X_actual, p_BC)
    return PlacementCheck(name, d, a, position_tolerance, angle_tolerance)


def planned_placements(plan: AssemblyPlan) -> dict[str, Move]:
    """Piece -> its (last) "place" move of the plan."""
    return {m.piece: m for m in plan.moves if m.kind == "place"}


def resting_on(cells: Mapping[str, Sequence[Sequence[int]]], piece: str) -> set[str]:
    """The pieces of `cells` (piece -> its target cells) that rest on `piece`, directly or
    through others: each has a cell right above a cell of one under it."""
    occupied = {tuple(int(v) for v in c): p for p, cs in cells.items() for c in cs}
    above: set[str] = set()
    frontier = [piece]
    while frontier:
        p = frontier.pop()
        for c in cells[p]:
            q = occupied.get((int(c[0]), int(c[1]), int(c[2]) + 1))
            if q is not None and q != p and q != piece and q not in above:
                above.add(q)
                frontier.append(q)
    return above


def _yaw(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def replace_move(move: Move, X_TB_now: np.ndarray, *, max_tilt: float = math.radians(10.0), piece=None,
                 unit: float | None = None) -> Move:
    """A move taking a misplaced block out of the build where it lies now (X_TB_now) and
    putting it back where `move` (its "place" move) put it, with the grasp it was released
    with: pickup frame = the release frame moved by the block's displacement (its yaw and
    position; the pickup stays vertical), pickup tilt = release tilt. PlanningError when
    that grasp cannot be taken vertically (a lateral 1-DOF release turns the wrist) or the
    block lies tilted by more than `max_tilt` (it is no longer flat on its support). Given
    the block's `piece` and `unit`, X_TB_now is first taken to the plan's body-frame
    convention (`equivalent_pose`: a symmetric block looks the same turned)."""
    if move.kind != "place":
        raise PlanningError(f"re-place {move.piece}: needs its 'place' move, got a {move.kind!r} move")
    X_rel = np.asarray(move.release_X_TG, dtype=float)
    if abs(X_rel[2, 2] - 1.0) > 1e-6:
        raise PlanningError(f"re-place {move.piece}: it was released laterally with the wrist turned; its grasp "
                            "cannot be taken again from above")
    X_now = np.asarray(X_TB_now, dtype=float)
    X_plan = np.asarray(move.release_X_TB, dtype=float)
    if piece is not None and unit is not None:  # in the plan's body-frame convention
        X_now = equivalent_pose(piece, X_plan, X_now, unit)
    R_delta = X_now[:3, :3] @ X_plan[:3, :3].T  # in T: planned -> actual
    tilt = math.acos(max(-1.0, min(1.0, float(R_delta[2, 2]))))
    if tilt > max_tilt:
        raise PlanningError(f"re-place {move.piece}: the block lies tilted by {math.degrees(tilt):.1f} deg "
                            f"(more than {math.degrees(max_tilt):.0f}); it is not flat on its support")
    dyaw = _yaw(R_delta)
    R = _rz(dyaw)
    # The release grasp turned by the yaw error about the block's planned origin, moved with it.
    X_pick = np.eye(4)
    X_pick[:3, :3] = R @ X_rel[:3, :3]
    X_pick[:3, 3] = X_now[:3, 3] + R @ (X_rel[:3, 3] - X_plan[:3, 3])
    # Along the grasp axis y_G the closing pads centre the block between them: the pads
    # go down where the plan had them (their clearance to the neighbours as verified for the
    # placement) as far as the approach clearance allows, and the closing moves the block
    # back; across it they follow the block.
    y_G = X_pick[:3, 1]
    off = float(y_G @ (X_pick[:3, 3] - X_rel[:3, 3]))
    room = max(0.0, 0.5 * (float(move.opening) - float(move.width)) - REGRASP_PAD_MARGIN)
    X_pick[:3, 3] -= math.copysign(min(abs(off), room), off) * y_G
    yaw_b = _yaw(X_now[:3, :3])
    pose = BlockPose(move.piece, int(move.release_label), float(X_now[0, 3]), float(X_now[1, 3]), yaw_b)
    return Move(move.piece, "place", X_pick, float(move.release_tilt), X_rel, float(move.release_tilt),
                move.width, move.opening, move.cost, move.X_PB, pose, move.release_label, X_plan, move.cells, None)


def plan_rest(plan: AssemblyPlan, placed: Sequence[str], layout: Layout, gripper: GripperConfig | str | None = None,
              *, weights: CostWeights = DEFAULT_WEIGHTS, reach: ReachArea = DEFAULT_REACH) -> tuple[Move, ...]:
    """The moves that finish `plan`'s solution from the partial build `placed` (pieces in
    their planned places), taking the other pieces from where `layout` (the loose blocks
    as they lie now, the plan's build area) has them: the cheapest order (uniform-cost
    search over the builds containing `placed`, only builds the shape can be finished
    from), a direct move where one is free of the placed cells and the table blocks,
    else a re-grasp via a free spot. PlanningError when no order finishes it.

    A loose block lying in the build area, or within a unit of it (`layout.near_target`:
    one nudged or knocked out of its place, where a plan for a fresh layout would never
    find one), is moved before any other: placed first where the build allows it from
    where it lies, else first cleared -- picked and put down on a free spot, a
    "preposition" move (the paper's plowing of blocks away from the build, §7.2, done
    with a grasp) -- and then planned from there like any loose block."""
    from soma_drake.core.planner import _Context, _graph, _move, preposition_moves  # the planner's own grasp tests

    shape = plan.shape
    pieces = shape.pieces
    g = gripper_config(plan.gripper if gripper is None else gripper) if not isinstance(gripper, GripperConfig) \
        else gripper
    placements = plan.placements
    order = [p.piece for p in placements]
    if order != list(pieces.names):
        raise PlanningError(f"partial build: the plan's placements ({', '.join(order)}) are not in the piece "
                            f"order {', '.join(pieces.names)}")
    unknown = sorted(set(placed) - set(order))
    if unknown:
        raise PlanningError(f"partial build: placed pieces {', '.join(unknown)} are not in the plan")
    rest = [p for p in order if p not in placed]
    loose = {b.piece for b in layout.blocks}
    missing = [p for p in rest if p not in loose]
    if missing:
        raise PlanningError(f"partial build: pieces {', '.join(missing)} are neither placed nor on the table")
    if not rest:
        return ()
    layout = Layout(tuple(b for b in layout.blocks if b.piece in rest), plan.layout.target_x, plan.layout.target_y,
                    plan.layout.target_yaw, plan.layout.unit)
    wrist_reach = g.lateral_reach if not g.can_tilt else 0.0

    def spots_for(count):
        return find_spots(layout, shape.extent, reach, count, pieces, wrist_reach=wrist_reach)

    def spot():
        spots = spots_for(1)
        return spots[0] if spots else None

    ctx = _Context(shape, layout, MovePlanner(g, weights, layout.unit), spot, weights)
    graph = _graph(shape, placements)
    start = sum(1 << order.index(p) for p in placed)
    if start and not graph.can_finish(start):
        raise PlanningError(f"partial build: no order of {', '.join(rest)} finishes {shape.name!r} from the "
                            f"build of {', '.join(placed)}")
    near = near_target(layout, shape)
    steps = _cheapest_order(ctx, graph, placements, start, first=sum(1 << order.index(p) for p in near))
    if steps is not None:
        return tuple(_moves(ctx, placements, steps, _move))
    if near:  # cleared onto free spots first, then the rest planned with them there
        clear, layout, _, _ = preposition_moves(ctx.planner, pieces, layout, [layout.block(p) for p in near],
                                                spots_for, build=ctx.build, occupied=graph.occupied(start))
        return tuple(clear) + plan_rest(plan, placed, layout, g, weights=weights, reach=reach)
    raise PlanningError(f"partial build: no free grasp finishes {shape.name!r} from the build of "
                        f"{', '.join(placed) or 'nothing'} with {', '.join(rest)} where they lie now, with the "
                        f"{g.name} gripper")


def _cheapest_order(ctx, graph, placements, start: int, first: int = 0):
    """The cheapest steps [(placement index, ("direct", candidate) | ("regrasp", (c1, c2)))]
    from the build `start` to the full shape (uniform-cost search), the pieces of the mask
    `first` before any other; None when there is none."""
    weights = ctx.weights
    full = graph.full
    best = {start: 0.0}
    parent: dict[int, tuple] = {}
    tie = itertools.count()
    heap = [(0.0, next(tie), start)]
    while heap:
        cost, _, build = heapq.heappop(heap)
        if cost > best.get(build, math.inf):
            continue
        if build == full:
            steps = []
            while build != start:
                prev, i, choice = parent[build]
                steps.append((i, choice))
                build = prev
            return steps[::-1]
        occ = graph.occupied(build)
        for i in graph.viable_next(build):
            if first & ~build and not first >> i & 1:
                continue  # a block lying in the build area goes first
            on_table = full & ~build & ~(1 << i)
            nb = build | 1 << i
            c = next((c for c in ctx.direct(placements[i]) if c.free(occ, on_table)), None)
            if c is not None:
                step, step_cost = ("direct", c), c.cost
            else:
                rg = ctx.regrasp(placements[i])
                r = None if rg is None else rg.best(occ, on_table)
                if r is None:
                    continue
                step, step_cost = ("regrasp", (r[1], r[2])), r[0] + weights.k_regrasp
            if cost + step_cost < best.get(nb, math.inf):
                best[nb] = cost + step_cost
                parent[nb] = (build, i, step)
                heapq.heappush(heap, (cost + step_cost, next(tie), nb))
    return None


def _moves(ctx, placements, steps, make_move):
    for i, (kind, choice) in steps:
        if kind == "direct":
            yield make_move(choice, "place", cells=placements[i].cells)
        else:
            c1, c2 = choice
            yield make_move(c1, "regrasp", release_pose=ctx.spot.pose(c1.piece.name, c1.item[0]))
            yield make_move(c2, "place", cells=placements[i].cells)


@dataclass(frozen=True)
class Recovery:
    """What `replan_from_partial` decided: the pieces kept, those re-placed where they lie,
    those taken out onto table spots, and the moves that finish the build (take-outs first,
    then re-placements)."""

    kept: tuple[str, ...]
    replaced: tuple[str, ...]
    checks: tuple[PlacementCheck, ...]
    moves: tuple[Move, ...]
    taken_out: tuple[str, ...] = ()  # onto table spots, planned from there
    moved_first: tuple[str, ...] = ()  # loose blocks lying in the build area (`plan_rest`)

    def describe(self) -> str:
        bad = ", ".join(c.describe() for c in self.checks if not c.ok)
        out = f"; take out {', '.join(self.taken_out)}" if self.taken_out else ""
        first = f"; {', '.join(self.moved_first)} lying in the build area moved first" if self.moved_first else ""
        return (f"kept {', '.join(self.kept) or 'none'}{out}; re-place {', '.join(self.replaced) or 'none'}"
                f"{' (' + bad + ')' if bad else ''}{first}; {len(self.moves)} moves to finish")


def take_out_move(move: Move, X_TB_now: np.ndarray, spot, piece, unit: float,
                  gripper: GripperConfig | None = None) -> Move:
    """A move taking a block out of the build where it lies now (with the grasp it was
    released with, as `replace_move` picks) and putting it down on the table spot `spot`
    (a `regrasp.Spot`): a "preposition" move, so the block is then planned from the spot
    like any loose block. It is put down in its build orientation if that rests stably on
    the table, else (a 2-DOF gripper) turned in hand by a quarter turn of the fingertips
    about y_G, within the tilt limit. PlanningError when no such orientation is stable."""
    from soma_drake.core.poses import block_pose

    pick = replace_move(move, X_TB_now, piece=piece, unit=unit)
    X_rel0 = np.asarray(move.release_X_TG, float)
    R_TB0 = np.asarray(move.release_X_TB, float)[:3, :3]
    turns = [0.0]
    if gripper is not None and gripper.can_tilt:
        turns += [d for d in (math.pi / 2, -math.pi / 2) if abs(move.release_tilt + d) <= gripper.tilt_limit + 1e-9]
    R_G = X_rel0[:3, :3]  # vertical: the put-down keeps the gripper's yaw
    for d in turns:
        c, s_ = math.cos(d), math.sin(d)
        Ry = np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])
        R = R_G @ Ry @ R_G.T @ R_TB0  # the block turned by d about y_G
        X = np.eye(4)
        X[:3, :3] = R
        bp = table_pose(piece, X, unit)
        if not piece.is_stable(bp.label):
            continue
        X_TB = block_pose(piece, bp.label, spot.x, spot.y, bp.yaw, unit)
        tilt = float(move.release_tilt + d)
        c, s_ = math.cos(tilt), math.sin(tilt)
        X_GP = np.array([[c, 0, s_, gripper.finger_offset if gripper is not None else 0.0], [0, 1, 0, 0],
                         [-s_, 0, c, 0], [0, 0, 0, 1.0]])
        if gripper is None:  # no tilt: the block sits in G as it did at the release into the build
            X_rel = X_TB @ np.linalg.inv(np.linalg.inv(X_rel0) @ np.asarray(move.release_X_TB, float))
        else:
            X_rel = X_TB @ np.linalg.inv(X_GP @ np.asarray(move.X_PB, float))
        pose = BlockPose(move.piece, bp.label, float(spot.x), float(spot.y), float(bp.yaw))
        return Move(move.piece, "preposition", pick.pickup_X_TG, pick.pickup_tilt, X_rel, tilt, move.width,
                    move.opening, move.cost, move.X_PB, pick.pickup_pose, bp.label, X_TB, (), pose)
    raise PlanningError(f"take out {move.piece}: neither its orientation in the build ({move.release_label}) nor a "
                        "quarter turn of it in hand can rest on the table")


def replan_from_partial(plan: AssemblyPlan, placed_now: Mapping[str, np.ndarray], layout: Layout,
                        centres: Mapping[str, np.ndarray] | None = None, *,
                        position_tolerance: float = POSITION_TOLERANCE, angle_tolerance: float = ANGLE_TOLERANCE,
                        weights: CostWeights = DEFAULT_WEIGHTS, reach: ReachArea = DEFAULT_REACH,
                        gripper: GripperConfig | str | None = None) -> Recovery:
    """The rest of `plan` from a partial build: `placed_now` maps each piece in the build
    area to its pose X_TB as seen now, `layout` holds the loose blocks as they lie now,
    `centres[piece]` the block's centre in its own frame (errors are taken there);
    `placed_now` lists the pieces in the order they were placed.

    Blocks within tolerance of their planned poses are kept, up to the first misplaced
    one in placement order: every block placed after it is taken out first, last placed
    first, onto a free table spot (`take_out_move`; the blocks resting on it are among
    them); the misplaced block is then re-placed where it lies (`replace_move`); the
    pieces on the table, the taken-out ones on their spots included, are planned from
    there (`plan_rest`)."""
    place = planned_placements(plan)
    pieces, unit = plan.shape.pieces, plan.layout.unit
    checks = []
    for piece, X in placed_now.items():
        if piece not in place:
            raise PlanningError(f"partial build: block {piece} is in the build but the plan does not place it")
        checks.append(check_placement(pieces[piece], place[piece].release_X_TB, X, None if centres is None
                                      else centres.get(piece), unit=unit, position_tolerance=position_tolerance,
                                      angle_tolerance=angle_tolerance))
    bad = [c.piece for c in checks if not c.ok]
    order = list(placed_now)  # placement order
    # Every block placed after the first misplaced one comes out (last placed first): each
    # was released into the build as it stood then, so its grasp and the re-placement's
    # find that build again (a neighbour put beside a block can block the fingers' way
    # back to it, not only a block resting on it).
    first = min((order.index(p) for p in bad), default=len(order))
    out_order = order[first + 1:][::-1]
    out = set(out_order)
    replaced = [order[first]] if bad else []
    moves: list[Move] = []
    if out:
        g = gripper_config(plan.gripper if gripper is None else gripper) if not isinstance(gripper, GripperConfig) \
            else gripper
        wrist_reach = g.lateral_reach if not g.can_tilt else 0.0
        spots = find_spots(layout, plan.shape.extent, reach, len(out), pieces, wrist_reach=wrist_reach)
        if len(spots) < len(out):
            raise PlanningError(f"partial build: no free table spot to take out {', '.join(sorted(out))}")
        for p, spot in zip(out_order, spots):
            m = take_out_move(place[p], placed_now[p], spot, pieces[p], unit, g)
            moves.append(m)
            layout = Layout(layout.blocks + (m.release_pose,), layout.target_x, layout.target_y, layout.target_yaw,
                            layout.unit)
    moves += [replace_move(place[p], placed_now[p], piece=pieces[p], unit=unit) for p in replaced]
    in_build = tuple(p for p in placed_now if p not in out)
    rest = plan_rest(plan, in_build, layout, weights=weights, reach=reach)
    kept = tuple(c.piece for c in checks if c.ok and c.piece not in out)
    near = tuple(p for p in near_target(layout, plan.shape) if p not in placed_now)
    return Recovery(kept, tuple(replaced), tuple(checks), tuple(moves) + rest, tuple(out_order), near)


__all__ = ["POSITION_TOLERANCE", "ANGLE_TOLERANCE", "PlacementCheck", "pose_error", "check_placement", "table_pose", "tilt_from_flat",
           "planned_placements", "resting_on", "replace_move", "take_out_move", "plan_rest", "Recovery", "replan_from_partial"]


def _nearest_flat(R: np.ndarray) -> tuple[float, int, np.ndarray]:
    """(tilt, i, R_z) of the flat orientation nearest to R: R = R_z * ROTATIONS[i] up to the
    tilt, the angle between the block's would-be vertical and the table's normal."""
    from soma_drake.core.rotations import ROTATIONS

    best = None
    for i, R_L in enumerate(ROTATIONS):
        Rz = R @ np.asarray(R_L, dtype=float).T
        if best is None or Rz[2, 2] > best[0]:
            best = (Rz[2, 2], i, Rz)
    c, i, Rz = best
    return math.acos(max(-1.0, min(1.0, float(c)))), i, Rz


def tilt_from_flat(X_TB: np.ndarray) -> float:
    """How far (rad) a block at X_TB is tilted from lying flat on one of its faces: 0 flat,
    up to 45 deg on an edge (the report's record of a block pushed over or leaning)."""
    return _nearest_flat(np.asarray(X_TB, dtype=float)[:3, :3])[0]


def table_pose(piece, X_TB: np.ndarray, unit: float, *, max_tilt: float = math.radians(5.0)) -> BlockPose:
    """The planner's `BlockPose` (label, footprint centre, yaw in [0, pi/2)) of a block of
    `piece` lying flat on the table at X_TB (its rotation one of the 24 up to a yaw).
    PlanningError when it lies tilted by more than `max_tilt` (leaning, knocked over)."""
    from soma_drake.core.poses import oriented_box, rot_z
    from soma_drake.core.rotations import ROTATIONS, label_of

    X = np.asarray(X_TB, dtype=float)
    tilt, i, Rz = _nearest_flat(X[:3, :3])
    if tilt > max_tilt:
        raise PlanningError(f"block {piece.name}: lies tilted by {math.degrees(tilt):.1f} deg, not flat on the table")
    yaw = math.atan2(Rz[1, 0], Rz[0, 0])
    quarter = math.floor(yaw / (math.pi / 2) + 1e-9)
    yaw = max(0.0, yaw - quarter * math.pi / 2)  # into [0, pi/2); the label takes the quarter turns
    label = label_of(np.rint(rot_z(quarter * math.pi / 2) @ np.asarray(ROTATIONS[i], dtype=float)))
    centre, _ = oriented_box(piece, label, unit)
    p = X[:3, 3] + rot_z(yaw) @ centre
    return BlockPose(piece.name, int(label), float(p[0]), float(p[1]), float(yaw))
