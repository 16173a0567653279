"""Re-grasps and pre-positioning through a stable intermediate pose (paper §5.4, §7.2).

When no single vertical-pickup move takes a block from its table pose to its target
pose, the block goes there in two moves: first onto a free spot of the table in a
stable intermediate orientation, then from there into the target (Algorithm 4). We
evaluate every stable intermediate orientation -- and every labelling of it, since a
symmetric block lands in the same cells under several body frames -- and keep the
cheapest pair of moves that is free at the time of the move.

The same first move pre-positions blocks before planning: blocks that perception
flagged `ambiguous`, and upright blocks (taller than `layout.UPRIGHT_CELLS`) that the
gripper could hit on its way down (paper §7.2). They go to spots of their own, lying
in their cheapest reachable stable, not upright orientation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from soma_drake.core.grasps import BuildArea, Candidate, MovePlanner, Neighbours, Target
from soma_drake.core.layout import BlockPose, Layout, ReachArea, block_footprint, is_upright, target_footprint
from soma_drake.core.pieces import Piece
from soma_drake.core.poses import make_transform, rot_z
from soma_drake.core.sequences import CellGrid
from soma_drake.errors import PlanningError

#: Room kept around a spot (metres): the largest Soma block's half diagonal plus the
#: palm's half width, so that the gripper misses everything else on the table.
SPOT_CLEARANCE = 0.05


@dataclass(frozen=True)
class Spot:
    """A free place on the table for a block in transit: centre and yaw in T."""

    x: float
    y: float
    yaw: float

    def target(self, piece: Piece, label: int, unit: float) -> Target:
        """The release target of `piece` lying at this spot in orientation `label`."""
        return _spot_target(self, piece, label, unit)

    def pose(self, piece: str, label: int) -> BlockPose:
        return BlockPose(piece, label, self.x, self.y, self.yaw)


@lru_cache(maxsize=4096)
def _spot_target(spot: Spot, piece: Piece, label: int, unit: float) -> Target:
    ext = piece.oriented_cells(label).max(axis=0) + 1
    X_TC = make_transform(rot_z(spot.yaw), np.array([spot.x, spot.y, 0.0]))
    X_CF = make_transform(np.eye(3), np.array([-ext[0] * unit / 2, -ext[1] * unit / 2, 0.0]))
    return Target(label, (0, 0, 0), X_TC @ X_CF, CellGrid(tuple(int(v) for v in ext)), build=False)


def find_spots(layout: Layout, extent: Sequence[int], reach: ReachArea, count: int,
               pieces, clearance: float = SPOT_CLEARANCE, step: float = 0.02,
               wrist_reach: float = 0.0, wrist_radius: float = math.inf) -> list[Spot]:
    """`count` free spots, nearest to the target first: a block's half diagonal plus
    `clearance` from every block and from the other spots, one unit more from the
    target area, and inside `reach`.

    `wrist_reach`: how far a lateral wrist reaches sideways from the block it puts
    down (`GripperConfig.lateral_reach` for the 1-DOF gripper). Spots at least that
    much farther from the target area come first, so that a put-down there cannot
    reach the build in any direction; nearer ones only when those run out (the
    planner tests every put-down against the partial build anyway). `wrist_radius`: spots
    at most that far from the arm's base come first still, so that a lateral wrist can put
    a block down there with z_G in any heading the arm holds (the 1-DOF gripper's reach,
    `GripperConfig.lateral_wrist_ok`; the planner tests every put-down against it anyway).

    Raises PlanningError when the table has no room left.
    """
    r = 1.9 * layout.unit  # half diagonal of a 3 x 2 block footprint
    xs = np.arange(reach.x_min + r, reach.x_max - r + 1e-9, step)
    ys = np.arange(reach.y_min + r, reach.y_max - r + 1e-9, step)
    pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    rad = np.hypot(pts[:, 0] - reach.base_x, pts[:, 1] - reach.base_y)
    ok = (rad >= reach.r_min + r) & (rad <= reach.r_max - r)
    d_target = _distance_to_convex(pts, target_footprint(layout, extent))
    ok &= d_target >= r + clearance + layout.unit
    for b in layout.blocks:
        ok &= _distance_to_convex(pts, block_footprint(pieces[b.piece], b, layout.unit)) >= r + clearance
    far = d_target[ok] >= r + max(clearance, wrist_reach) + layout.unit
    inner = rad[ok] <= wrist_radius
    pts = pts[ok]
    dist = np.hypot(pts[:, 0] - layout.target_x, pts[:, 1] - layout.target_y)
    order = np.lexsort((dist, ~far, ~inner))  # in the wrist's reach, far enough, then nearest to the target
    spots: list[Spot] = []
    for i in order:
        p = pts[i]
        if any(math.hypot(p[0] - s.x, p[1] - s.y) < 2 * r + clearance for s in spots):
            continue
        spots.append(Spot(float(p[0]), float(p[1]), layout.target_yaw))
        if len(spots) == count:
            return spots
    raise PlanningError(f"re-grasp stage: found only {len(spots)} of {count} free table spots "
                        f"for re-grasping or pre-positioning; clear the table or enlarge the reach area")


def _distance_to_convex(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point to a counter-clockwise convex polygon (0 inside)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    ap = pts[:, None, :] - a[None]
    t = np.clip(np.einsum("pkd,kd->pk", ap, ab) / np.einsum("kd,kd->k", ab, ab), 0.0, 1.0)
    d = np.linalg.norm(ap - t[..., None] * ab[None], axis=2).min(axis=1)
    inside = np.all(ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0] >= 0, axis=1)
    return np.where(inside, 0.0, d)


@dataclass
class Regrasp:
    """Two-move options for one block into one target: per intermediate labelling, the
    first move's candidates (to the spot) and the second's (from the spot)."""

    spot: Spot
    options: list[tuple[int, list[Candidate], list[Candidate]]]  # (label at spot, move 1, move 2)
    lower_bound: float  # cost of the cheapest pair ignoring what may block it

    def best(self, occupied: int, on_table: int) -> tuple[float, Candidate, Candidate] | None:
        """The cheapest free pair (cost, move 1, move 2), or None: both moves free of the
        blocks still on the table and of the cells `occupied` of the partial build (at
        the pickups, the put-down on the spot and the release into the build)."""
        best = None
        for _, first, second in self.options:
            c1 = next((c for c in first if c.free(occupied, on_table)), None)
            if c1 is None:
                continue
            if best is not None and c1.cost + second[0].cost >= best[0]:
                continue
            c2 = next((c for c in second if c.free(occupied, on_table)), None)
            if c2 is None:
                continue
            total = c1.cost + c2.cost
            if best is None or total < best[0]:
                best = (total, c1, c2)
        return best


def moves_to_spot(planner: MovePlanner, piece: Piece, source: BlockPose, spot: Spot,
                  neighbours: Neighbours, cache: dict | None = None,
                  build: BuildArea | None = None) -> dict[int, list[Candidate]]:
    """The first moves of a re-grasp: per label of the block lying at `spot` in a stable
    orientation, its candidates from `source`, cheapest first (cached in `cache`), their
    blocking masks against `neighbours` and `build`."""
    key = (piece.name, source, spot, id(build))
    by_label = None if cache is None else cache.get(key)
    if by_label is None:
        by_label = {}
        for cls in piece.stable_classes():
            for c in planner.grasps(piece, source, spot.target(piece, cls[0], planner.unit), neighbours, build):
                by_label.setdefault(c.item[0], []).append(c)
        if cache is not None:
            cache[key] = by_label
    return by_label


def plan_regrasp(planner: MovePlanner, piece: Piece, source: BlockPose, target: Target,
                 spot: Spot, neighbours: Neighbours, first_moves: dict | None = None,
                 build: BuildArea | None = None) -> Regrasp | None:
    """All two-move options through a stable orientation at `spot` (Algorithm 4);
    None when no intermediate orientation gives a feasible pair. `Regrasp.best` then
    picks the cheapest pair free of the table blocks and the partial build (`build`).

    `first_moves` caches the moves onto the spot, which do not depend on the target.
    """
    by_label = moves_to_spot(planner, piece, source, spot, neighbours, first_moves, build)
    options = []
    lb = math.inf
    for label, first in by_label.items():
        second = planner.grasps(piece, spot.pose(piece.name, label), target, neighbours, build)
        if not second:
            continue
        options.append((label, first, second))
        lb = min(lb, first[0].cost + second[0].cost)
    if not options:
        return None
    options.sort(key=lambda o: o[1][0].cost + o[2][0].cost)
    return Regrasp(spot, options, lb)


def put_down_targets(piece: Piece, spot: Spot, unit: float) -> list[list[tuple[Spot, Target]]]:
    """The release targets of `piece` put down on `spot` in a stable, not upright
    orientation: per yaw (the spot's, then turned by 45 deg either way: the spot keeps room
    for any yaw), (the spot at that yaw, the target) for each stable class."""
    out = []
    for yaw in (spot.yaw, spot.yaw + math.pi / 4, spot.yaw - math.pi / 4):
        at = Spot(spot.x, spot.y, yaw)
        out.append([(at, at.target(piece, cls[0], unit)) for cls in piece.stable_classes()
                    if not is_upright(piece, cls[0])])
    return out


def plan_preposition(planner: MovePlanner, piece: Piece, source: BlockPose, spot: Spot,
                     neighbours: Neighbours, on_table: int, build: BuildArea | None = None,
                     occupied: int = 0) -> tuple[Candidate, BlockPose]:
    """The cheapest move of a flagged block onto `spot` in a stable, not upright
    orientation, and the block's pose there, free of the table blocks `on_table` and (with
    `build`) of the cells `occupied` of a partial build. PlanningError when there is none.

    The block may lie at the spot's yaw or turned by 45 deg either way (the spot keeps
    room for any yaw): the arm holds a lateral wrist only in some headings
    (`GripperConfig.lateral_wrist_ok`), and turning the spot turns the headings a
    put-down can use."""
    best = None
    for yaws in put_down_targets(piece, spot, planner.unit):
        for at, mid in yaws:
            for c in planner.grasps(piece, source, mid, neighbours, build):
                if c.free(occupied, on_table):
                    if best is None or c.cost < best[0].cost:
                        best = (c, at)
                    break
        if best is not None:
            break
    if best is None:
        raise PlanningError(f"pre-positioning stage: block {piece.name} (orientation {source.label}) "
                            f"cannot be moved to a flat orientation at a free spot")
    return best[0], best[1].pose(piece.name, best[0].item[0])
