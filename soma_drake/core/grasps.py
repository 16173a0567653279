"""Grasp planning for one block move (paper §5.3, Algorithm 3).

A move takes a block from its pose on the table (pickup) to a target placement
(release): into the shape being built, or onto a free spot of the table for a
re-grasp. The constraints of the paper:

  * pickup is vertical: the gripper body frame G has z_G along the table's +z;
  * release is vertical or lateral: the pad frame P is pitched by 0 or ±90° about the
    closing axis y. The 2-DOF gripper tilts its fingertips and keeps the body
    vertical; the 1-DOF gripper turns its wrist, so the whole gripper is pitched;
  * the fingers close along the block's x or y axis (X- and Y-axis grasps) on a
    contiguous row of unit cubes, the pads on the cube centres;
  * every rotation mapping the block's initial cell set onto the target cell set is
    a candidate (`Piece.equivalent_labels`: symmetric pieces have several);
  * the gripper's boxes (`GripperConfig.collision_boxes` at the approach opening, the
    arm's wrist links included), grown by `GripperConfig.clearance` and swept from
    above, must miss the blocks still on the table and the cells of the partial build
    at pickup and at release, and stay above the table;
  * a 2-DOF in-hand turn (pickup tilt -> release tilt) must not swing the held block
    through the gripper's own palm, fingers or wrist anywhere along the turn.

The 2-DOF gripper may also pre-tilt its pads at pickup (the fingers stay vertical, so
the pickup is still vertical); pickup and release tilts of ±90° then turn the block
by up to 180° in hand. That pre-tilt is the pickup pitch of the paper's cost:

    cost = k_width * width + k_pickup_pitch * |pickup pitch|
           + k_release_pitch * |release pitch| + k_yaw * |wrist yaw change|

All orientation reasoning is done with the 24 integer rotations; metres appear only
at the end (poses) and in the pickup check against neighbours, which lie at any yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np

from soma_drake.core.grippers import GripperConfig
from soma_drake.core.layout import BlockPose
from soma_drake.core.pieces import Piece
from soma_drake.core.poses import block_pose, make_transform, placement_pose
from soma_drake.core.rotations import rotation
from soma_drake.core.sequences import CellGrid

#: Numerical slack (cell units) of the box tests: boxes grown by the clearance that
#: just touch a face do not collide (the gap is then exactly the clearance).
_TOUCH = 1e-9
#: Angle step (radians) at which an in-hand turn is sampled; the boxes are grown by the
#: farthest a cube point moves between samples, so the test is conservative.
TILT_STEP = math.radians(1.0)


@dataclass(frozen=True)
class CostWeights:
    """Weights of the grasp cost (paper §5.3, Algorithm 3 line 20).

    Widths in metres, angles in radians. The defaults make one cell of grasp width
    (25 mm) cost 25, a 90° lateral release or pad pre-tilt cost ~94, and a 90° wrist
    turn ~47: wide grasps are less precise, tilted moves slower and riskier, wrist
    turns cost time. `k_regrasp` is charged per extra table move (a re-grasp or a
    pre-positioning), roughly the time of one more pick and place.
    """

    k_width: float = 1000.0
    k_pickup_pitch: float = 60.0
    k_release_pitch: float = 60.0
    k_yaw: float = 30.0
    k_regrasp: float = 400.0


DEFAULT_WEIGHTS = CostWeights()


@dataclass(frozen=True)
class Target:
    """Where a move releases a block: piece cells `offset + oriented_cells(label)` in a
    frame F whose cell grid is `grid`, F at `X_TF` in the table frame (F's z = 0 is the
    table top). `build`: F is the target shape's frame S and `grid` its cell grid (the
    masks of placed cells are in it); False for a spot on the table."""

    label: int
    offset: tuple[int, int, int]
    X_TF: np.ndarray = field(compare=False)
    grid: CellGrid = field(compare=False)
    build: bool = field(default=True, compare=False)


@dataclass(frozen=True, eq=False)
class Grasp:
    """One feasible pickup-release grasp of a block, with what may block it."""

    piece: str
    target_label: int  # label of the class giving the body frame at release
    width: float  # metres between the pads (block width along the closing axis)
    opening: float  # approach opening, metres
    pickup_X_TG: np.ndarray
    pickup_tilt: float
    release_X_TG: np.ndarray
    release_tilt: float
    X_PB: np.ndarray  # block in the pad frame, fixed during the move
    release_pitch: float  # pitch of the pad frame at release: 0 or ±pi/2
    dyaw: float  # wrist yaw change between pickup and release
    cost: float
    release_block: int  # target-grid cells the gripper sweeps at release (into the build)
    pickup_block: int  # bit i set: table block i (not the moved one) is hit at pickup or at release
    build_block: int = 0  # build cells the gripper sweeps at pickup (and at a release onto the table)
    into_build: bool = True  # released into the build (else onto a table spot)

    def free(self, occupied: int, on_table: int) -> bool:
        """True when neither the placed cells nor the blocks still on the table block it."""
        release = self.release_block if self.into_build else 0
        return not ((release | self.build_block) & occupied) and not (self.pickup_block & on_table)


# --- integer rotations -------------------------------------------------------------

_RZ = tuple(np.array(m, dtype=np.int64) for m in (
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
    [[-1, 0, 0], [0, -1, 0], [0, 0, 1]], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]))
_RY = {0: np.eye(3, dtype=np.int64),
       1: np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=np.int64),
       -1: np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], dtype=np.int64)}
_HALF = np.full(3, 0.5)


def _quarter_of_y(v: np.ndarray) -> int:
    """k with Rz(k * 90°) e_y = v (v a horizontal unit axis)."""
    for k, R in enumerate(_RZ):
        if np.array_equal(R[:, 1], v):
            return k
    raise AssertionError(f"{v} is not a horizontal axis")


def _tilt_of(R: np.ndarray) -> int | None:
    """t with R = Ry(t * 90°), t in {0, 1, -1}; None if R is not such a rotation."""
    for t, Ry in _RY.items():
        if np.array_equal(R, Ry):
            return t
    return None


def _yaw_of(R: np.ndarray) -> float:
    """Yaw of a gripper frame: the heading of its closing axis y (always horizontal)."""
    return math.atan2(R[1, 1], R[0, 1]) - math.pi / 2


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# --- voxelised gripper -------------------------------------------------------------


@lru_cache(maxsize=200000)
def _gripper_boxes(gripper: GripperConfig, R_key: bytes, p_units: tuple, opening: float, unit: float):
    """The gripper's boxes (lo, hi) in cell units in a frame F with vertical z, G at
    R_FG, p_FG (units), each grown by the gripper's clearance: what must stay free."""
    R = np.frombuffer(R_key, dtype=np.int64).reshape(3, 3)
    p = np.array(p_units, dtype=float)
    grow = gripper.clearance / unit
    out = []
    for lo, hi in gripper.collision_boxes(opening, up=tuple(R[2].tolist())):
        corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]) / unit
        pts = corners @ R.T + p
        out.append((tuple((pts.min(axis=0) - grow).tolist()), tuple((pts.max(axis=0) + grow).tolist())))
    return tuple(out)


@lru_cache(maxsize=200000)
def _gripper_cells(gripper: GripperConfig, R_key: bytes, p_units: tuple, opening: float, unit: float):
    """Integer cell boxes [lo, hi) (in a frame F) that the gripper at R_FG, p_FG (units),
    grown by its clearance, enters.

    Returns (below_table, boxes): below_table is True when a box comes closer to z = 0
    than the clearance.
    """
    boxes = []
    below = False
    for blo, bhi in _gripper_boxes(gripper, R_key, p_units, opening, unit):
        if blo[2] < -_TOUCH:
            below = True
        c_lo = tuple(math.floor(v + _TOUCH) for v in blo)
        c_hi = tuple(math.ceil(v - _TOUCH) for v in bhi)  # exclusive
        boxes.append((c_lo, c_hi))
    return below, tuple(boxes)


def _box_hits(boxes, cells: set) -> bool:
    """True when a cell box [lo, hi), or anything above it (the gripper comes down from
    above and leaves upwards), contains one of `cells`."""
    for lo, hi in boxes:
        for c in cells:
            if lo[0] <= c[0] < hi[0] and lo[1] <= c[1] < hi[1] and lo[2] <= c[2]:
                return True
    return False


@lru_cache(maxsize=200000)
def _swept_mask(ex: int, ey: int, ez: int, boxes) -> int:
    """Grid cells in the boxes or anywhere above them (the gripper comes from above)."""
    m = 0
    for lo, hi in boxes:
        x0, y0, z0 = max(lo[0], 0), max(lo[1], 0), max(lo[2], 0)
        x1, y1 = min(hi[0], ex), min(hi[1], ey)
        if x0 >= x1 or y0 >= y1 or z0 >= ez:
            continue
        for z in range(z0, ez):
            for y in range(y0, y1):
                row = ((1 << (x1 - x0)) - 1) << (x0 + ex * (y + ey * z))
                m |= row
    return m


# --- the planner of one move --------------------------------------------------------


class Neighbours:
    """Blocks on the table that a pickup might hit: column squares and their tops.

    The block being moved is never its own neighbour: `hits(..., skip=bit)` leaves it
    out (`bit_of` maps piece names to their bits).
    """

    def __init__(self, items: Sequence[tuple[int, Piece, BlockPose]], unit: float):
        self.unit = unit
        self.items = tuple(items)
        self.bit_of = {piece.name: bit for bit, piece, _ in self.items}
        # Per block a circle (centre, radius) holding every column square's bounding
        # circle, and its top: the quick all-clear of `hits` in plain Python. Most
        # grasps are far from every neighbour, so the squares themselves are only
        # built on the first near miss.
        self.blocks = []
        for bit, piece, pose in self.items:
            sx, sy, sz = _footprint_size(piece, pose.label, unit)
            r = math.hypot(sx, sy) / 2 + unit * 0.7072 + 1e-6
            self.blocks.append((bit, pose.x, pose.y, r, sz + 1e-9))
        self._arrays = None
        self.cache: dict = {}  # grasp geometry -> mask of the blocks hit

    @property
    def squares(self) -> np.ndarray:
        """(m, 4, 2) corners, in order, of the unit squares of every block's columns."""
        return self._columns()[0]

    @property
    def tops(self) -> np.ndarray:
        """(m,) top z of each column."""
        return self._columns()[1]

    @property
    def bits(self) -> np.ndarray:
        """(m,) block bit of each column."""
        return self._columns()[2]

    @property
    def centres(self) -> np.ndarray:
        """(m, 2) centre of each column's square."""
        return self._columns()[3]

    def _columns(self):
        if self._arrays is not None:
            return self._arrays
        unit = self.unit
        xs, ys, cs, ss, tops, bits = [], [], [], [], [], []
        half = unit / 2
        for bit, piece, pose in self.items:
            X = pose.X_TB(piece, unit)
            c = ((piece.cells_array + 0.5) * unit @ X[:3, :3].T + X[:3, 3]).tolist()
            cols: dict[tuple, float] = {}
            for q in c:
                key = (round(q[0], 6), round(q[1], 6))
                cols[key] = max(cols.get(key, 0.0), q[2] + half)
            c_, s_ = math.cos(pose.yaw), math.sin(pose.yaw)
            for (x, y), top in cols.items():
                xs.append(x)
                ys.append(y)
                cs.append(c_)
                ss.append(s_)
                tops.append(top)
                bits.append(bit)
        # Each column's unit square, turned by its block's yaw: corners in order.
        local = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        cs_, ss_ = np.array(cs)[:, None], np.array(ss)[:, None]
        squares = np.stack([local[:, 0] * cs_ - local[:, 1] * ss_ + np.array(xs)[:, None],
                            local[:, 0] * ss_ + local[:, 1] * cs_ + np.array(ys)[:, None]],
                           axis=2).reshape(-1, 4, 2)
        centres = squares.mean(axis=1) if len(tops) else np.zeros((0, 2))
        self._arrays = (squares, np.array(tops, dtype=float), np.array(bits, dtype=np.int64), centres)
        return self._arrays

    def hits(self, X_TF: np.ndarray, boxes_F, skip: int = -1) -> int:
        """Bitmask of the neighbours but block `skip` that gripper boxes (lo, hi) given
        in a frame F with vertical z (X_TF a yaw and a translation), swept down from
        above, enter (boxes that only touch a block do not; callers pass boxes grown
        by the clearance they need)."""
        if not self._maybe_hits(X_TF, boxes_F, skip):
            return 0
        R2 = X_TF[:2, :2]
        # One vectorised bound for all boxes and squares: a square farther than the
        # box's circumradius plus its own, or lower than the box, cannot be hit (most
        # grasps are far from every neighbour).
        b = np.array(boxes_F)  # (k, 2, 3)
        cen = (b[:, 0, :2] + b[:, 1, :2]) / 2 @ R2.T + X_TF[:2, 3]
        rad = np.hypot(b[:, 1, 0] - b[:, 0, 0], b[:, 1, 1] - b[:, 0, 1]) / 2 + self.unit * 0.7072
        d2 = ((self.centres[None] - cen[:, None]) ** 2).sum(axis=2)
        near = (d2 < (rad ** 2)[:, None]) & (self.tops[None] > X_TF[2, 3] + b[:, 0, 2][:, None] + _TOUCH * self.unit)
        if skip >= 0:
            near &= (self.bits != skip)[None]
        bi, si = np.nonzero(near)
        if not len(bi):
            return 0
        # Exact test of the remaining (box, square) pairs at once, separating axes.
        lo, hi = b[bi, 0, :2], b[bi, 1, :2]  # (P, 2)
        rect = np.stack([lo, np.stack([hi[:, 0], lo[:, 1]], 1), hi, np.stack([lo[:, 0], hi[:, 1]], 1)], 1)
        rect = rect @ R2.T + X_TF[:2, 3]
        hit = _sat_pairs(rect, self.squares[si], _TOUCH * self.unit)
        mask = 0
        for bit in set(self.bits[si[hit]].tolist()):
            mask |= 1 << bit
        return mask


    def _maybe_hits(self, X_TF: np.ndarray, boxes_F, skip: int) -> bool:
        """False when no box can come near any block (a superset of the exact test's
        first bound): most grasps are far from every neighbour, and this costs no
        NumPy call."""
        (r00, r01, tx), (r10, r11, ty), (_, _, tz) = X_TF[:3, [0, 1, 3]].tolist()
        for bx, by, br, bz in _box_circles(boxes_F):
            x = r00 * bx + r01 * by + tx
            y = r10 * bx + r11 * by + ty
            z = tz + bz
            for bit, cx, cy, r, top in self.blocks:
                if bit != skip and top > z and (x - cx) ** 2 + (y - cy) ** 2 < (br + r) ** 2:
                    return True
        return False


class BuildArea:
    """The cells of the target shape's grid in the table frame, to test a gripper
    against the partial build: `hits` gives the mask (bits of `grid`) of the cells that
    gripper boxes swept down from above enter, whatever is placed yet; the caller ANDs
    it with the cells placed so far."""

    def __init__(self, X_TS: np.ndarray, grid: CellGrid, unit: float):
        self.X_TS = X_TS
        self.grid = grid
        self.unit = unit
        ex, ey, ez = grid.ex, grid.ey, grid.ez
        half = unit / 2
        local = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        cols = [(x, y) for y in range(ey) for x in range(ex)]
        R2, t2 = X_TS[:2, :2], X_TS[:2, 3]
        c_S = (np.array(cols, dtype=float) + 0.5) * unit
        self.centres = c_S @ R2.T + t2  # (m, 2)
        self.squares = (c_S[:, None, :] + local[None]) @ R2.T + t2  # (m, 4, 2), corners in order
        # Per column, the mask of its cells from layer z0 up, for z0 = 0..ez.
        self.from_layer = [[sum(1 << grid.index((x, y, z)) for z in range(z0, ez)) for z0 in range(ez + 1)]
                           for x, y in cols]
        self.height = ez * unit
        mid = np.array([ex * unit / 2, ey * unit / 2]) @ R2.T + t2
        self.circle = (float(mid[0]), float(mid[1]), math.hypot(ex * unit, ey * unit) / 2 + 1e-9)
        self.cache: dict = {}  # grasp geometry -> mask of the cells hit

    def hits(self, X_TF: np.ndarray, boxes_F) -> int:
        """Mask of the grid cells that boxes (lo, hi), in a frame F with vertical z (X_TF
        a yaw and a translation), swept down from above, enter (touching is free:
        callers pass boxes grown by their clearance)."""
        (r00, r01, tx), (r10, r11, ty), (_, _, tz) = X_TF[:3, [0, 1, 3]].tolist()
        mx, my, mr = self.circle
        near = []
        for j, (bx, by, br, bz) in enumerate(_box_circles(boxes_F)):
            x = r00 * bx + r01 * by + tx
            y = r10 * bx + r11 * by + ty
            if tz + bz < self.height - _TOUCH * self.unit and (x - mx) ** 2 + (y - my) ** 2 < (br + mr) ** 2:
                near.append(j)
        if not near:
            return 0
        b = np.array(boxes_F)[near]  # (k, 2, 3)
        R2 = X_TF[:2, :2]
        cen = (b[:, 0, :2] + b[:, 1, :2]) / 2 @ R2.T + X_TF[:2, 3]
        rad = np.hypot(b[:, 1, 0] - b[:, 0, 0], b[:, 1, 1] - b[:, 0, 1]) / 2 + self.unit * 0.7072
        d2 = ((self.centres[None] - cen[:, None]) ** 2).sum(axis=2)
        bi, si = np.nonzero(d2 < (rad ** 2)[:, None])
        if not len(bi):
            return 0
        lo, hi = b[bi, 0, :2], b[bi, 1, :2]
        rect = np.stack([lo, np.stack([hi[:, 0], lo[:, 1]], 1), hi, np.stack([lo[:, 0], hi[:, 1]], 1)], 1)
        rect = rect @ R2.T + X_TF[:2, 3]
        hit = _sat_pairs(rect, self.squares[si], _TOUCH * self.unit)
        mask = 0
        ez = self.grid.ez
        for j, m in zip(bi[hit].tolist(), si[hit].tolist()):
            bottom = (tz + float(b[j, 0, 2])) / self.unit
            z0 = min(max(math.floor(bottom + _TOUCH), 0), ez)
            mask |= self.from_layer[m][z0]
        return mask


@lru_cache(maxsize=4096)
def _footprint_size(piece: Piece, label: int, unit: float) -> tuple[float, float, float]:
    """Size (x, y, z), metres, of the bounding box of `piece` resting in orientation
    `label` (before its yaw)."""
    cells = piece.oriented_cells(label)
    return tuple(float(v) * unit for v in (cells.max(axis=0) + 1))


@lru_cache(maxsize=200000)
def _box_circles(boxes_F) -> tuple:
    """(centre x, centre y, circumradius in xy, bottom z) of each box (lo, hi)."""
    return tuple(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, math.hypot(hi[0] - lo[0], hi[1] - lo[1]) / 2, lo[2])
                 for lo, hi in boxes_F)


def _sat_pairs(a: np.ndarray, b: np.ndarray, touch: float = 0.0) -> np.ndarray:
    """For pairs of (4, 2) rectangles a[i], b[i] (corners in order), True when they
    overlap by more than `touch` (metres): the separating-axis test, whose axes for
    rectangles are their edges."""
    axes = np.stack([a[:, 1] - a[:, 0], a[:, 3] - a[:, 0], b[:, 1] - b[:, 0], b[:, 3] - b[:, 0]], 1)  # (P, 4, 2)
    axes = axes / np.linalg.norm(axes, axis=2, keepdims=True)
    pa = np.einsum("pkd,pad->pak", a, axes)  # (P, 4 axes, 4 corners)
    pb = np.einsum("pkd,pad->pak", b, axes)
    sep = (pb.max(axis=2) <= pa.min(axis=2) + touch) | (pb.min(axis=2) >= pa.max(axis=2) - touch)
    return ~sep.any(axis=1)


@lru_cache(maxsize=200000)
def _boxes_in_frame(gripper: GripperConfig, R_key: bytes, p_units: tuple, opening: float, unit: float):
    """The gripper's boxes (lo, hi), metres, grown by its clearance, in a frame F where
    G is at R_FG, p_FG (units)."""
    return tuple((tuple(v * unit for v in lo), tuple(v * unit for v in hi))
                 for lo, hi in _gripper_boxes(gripper, R_key, p_units, opening, unit))


_SHARED_CACHES: dict = {}


class MovePlanner:
    """Finds every feasible grasp for moving one block to one target (Algorithm 3)."""

    def __init__(self, gripper: GripperConfig, weights: CostWeights = DEFAULT_WEIGHTS,
                 unit: float = 0.025, base: tuple[float, float] = (0.0, 0.0)):
        self.gripper = gripper
        self.weights = weights
        self.unit = unit
        self.base = (float(base[0]), float(base[1]))  # the arm's base axis in the table frame
        self._lateral_cache: dict = {}  # (candidate table, X_TF) -> indices the arm can hold
        self._tilts = (0, 1, -1) if (gripper.can_tilt and gripper.tilt_limit >= math.pi / 2 - 1e-9) else (0,)
        self._release_pitches = (0, 1, -1)  # both grippers can release laterally
        self._yaws = (0, 1) if gripper.symmetric else (0, 1, 2, 3)
        # Integer tables depend on the gripper only, not on the layout: shared by all
        # planners of the same gripper (the paper's pre-calculated transform lists).
        caches = _SHARED_CACHES.setdefault((gripper, unit), ({}, {}, {}, {}, {}))
        self._int_cache, self._combo_cache, self._rel_cache, self._pick_cache, self._turn_cache = caches
        self._cost_cache = _SHARED_CACHES.setdefault((gripper, unit, weights), {})

    def grasps(self, piece: Piece, source: BlockPose, target: Target,
               neighbours: Neighbours | None = None, build: BuildArea | None = None) -> list["Candidate"]:
        """All feasible grasps moving `piece` from `source` to `target`, cheapest first.

        Candidates carry cost and blocking masks (against the table blocks of
        `neighbours` and the cells of `build`, computed on first use);
        `Candidate.grasp()` builds the poses.
        """
        items = self._integer_candidates(piece, source.label, target.label, tuple(target.offset), target.grid)
        if not items:
            return []
        fixed, dq = self._cost_lists(items)
        # The wrist yaw change takes one of 7 values (quarter turns dq = -3..3 between
        # release and pickup on top of the layout's yaw difference): 7 wraps, not one
        # per candidate.
        base = _yaw_of(target.X_TF[:3, :3]) - source.yaw
        half_pi = math.pi / 2
        dyaws = [_wrap(base + q * half_pi) for q in range(-3, 4)]
        k_yaw = self.weights.k_yaw
        yaw_costs = [k_yaw * abs(d) for d in dyaws]
        costs = [f + yaw_costs[q] for f, q in zip(fixed, dq)]
        order = sorted(self._reachable(items, target.X_TF), key=costs.__getitem__)
        return [Candidate(self, piece, source, target, items[j], dyaws[dq[j]], costs[j], items[j][11], neighbours,
                          build)
                for j in order]

    def _reachable(self, items: tuple, X_TF: np.ndarray) -> range | list[int]:
        """Indices of `items` the arm can hold at their release: all for a gripper that
        keeps its body vertical; for the 1-DOF gripper the lateral releases inside the arm's
        heading window and wrist reach (`GripperConfig.lateral_wrist_ok`) and every vertical
        one. Cached per candidate table and target pose."""
        if self.gripper.can_tilt:
            return range(len(items))
        key = (id(items), X_TF.tobytes())
        hit = self._lateral_cache.get(key)
        if hit is not None and hit[0] is items:
            return hit[1]
        vertical, lateral, rows = self._lateral_parts(items)
        keep = vertical
        if lateral:
            # `lateral_wrist_mask` in plain Python: a few dozen rows, cheaper than NumPy calls.
            w = self.gripper.wrist
            lo, hi, reach2 = w.lateral_heading_min - 1e-9, w.lateral_heading_max + 1e-9, w.lateral_wrist_reach ** 2
            L = self.gripper.flange_height + w.d6
            (r00, r01, tx), (r10, r11, ty) = X_TF[:2, [0, 1, 3]].tolist()
            tx, ty = tx - self.base[0], ty - self.base[1]
            good = []
            for j, (px, py, zx, zy) in zip(lateral, rows):
                x, y = r00 * px + r01 * py + tx, r10 * px + r11 * py + ty
                u, v = r00 * zx + r01 * zy, r10 * zx + r11 * zy
                if (lo <= math.atan2(x * v - y * u, x * u + y * v) <= hi and (x * x + y * y) > 1e-18
                        and (x + L * u) ** 2 + (y + L * v) ** 2 <= reach2):
                    good.append(j)
            keep = sorted(vertical + good)
        if len(self._lateral_cache) > 100000:
            self._lateral_cache.clear()
        self._lateral_cache[key] = (items, keep)
        return keep

    def _lateral_parts(self, items: tuple):
        """(vertical indices, lateral indices, and per lateral one G's xy (metres) and z_G's
        xy in the target frame) of a candidate table; layout-independent, cached."""
        hit = self._cost_cache.get(("lateral", id(items)))
        if hit is not None and hit[0] is items:
            return hit[1]
        vertical = [j for j, it in enumerate(items) if it[2] == 0]
        lateral = [j for j, it in enumerate(items) if it[2] != 0]
        rows = []
        for j in lateral:
            z = (_RZ[items[j][1]] @ _RY[items[j][2]])[:2, 2].tolist()
            rows.append((items[j][7][0] * self.unit, items[j][7][1] * self.unit, float(z[0]), float(z[1])))
        parts = (vertical, lateral, rows)
        self._cost_cache[("lateral", id(items))] = (items, parts)
        return parts

    def _cost_lists(self, items: tuple) -> tuple[list[float], list[int]]:
        """`_cost_parts` as Python lists (cheaper than NumPy for a few dozen items)."""
        hit = self._cost_cache.get(("lists", id(items)))
        if hit is not None and hit[0] is items:
            return hit[1], hit[2]
        fixed, dq = self._cost_parts(items)
        r = (items, fixed.tolist(), dq.tolist())
        self._cost_cache[("lists", id(items))] = r
        return r[1], r[2]

    def _cost_parts(self, items: tuple) -> tuple[np.ndarray, np.ndarray]:
        """The layout-independent part of each candidate's cost (width and pitches, the
        same sum in the same order as before the yaw term is added) and the index
        dq + 3 of its quarter-turn difference; cached per candidate table."""
        hit = self._cost_cache.get(id(items))
        if hit is not None and hit[0] is items:
            return hit[1], hit[2]
        w = self.weights
        k0, k1, k2 = w.k_width, w.k_pickup_pitch * (math.pi / 2), w.k_release_pitch * (math.pi / 2)
        fixed = np.array([k0 * it[9] + k1 * abs(it[4]) + k2 * abs(it[2]) for it in items])
        dq = np.array([it[1] - it[3] + 3 for it in items], dtype=np.int64)
        self._cost_cache[id(items)] = (items, fixed, dq)
        return fixed, dq

    def table_hits(self, c: "Candidate") -> int:
        """Bitmask of the table blocks (of `c.neighbours`) the gripper hits at pickup, or
        with a lateral wrist at release; cached per block and grasp geometry."""
        nb = c.neighbours
        if nb is None or not nb.blocks:
            return 0
        g, unit = self.gripper, self.unit
        l1, k, rp, kp, tp, tilt_rel, p_FP, p_FG, p_OG, width, opening, _ = c.item
        skip = nb.bit_of.get(c.piece.name, -1)
        key = (c.source, kp, p_OG, opening, skip)
        pb = nb.cache.get(key)
        if pb is None:
            pb = nb.hits(_X_TO0(c.piece, c.source, unit), _boxes_in_frame(g, _RZ[kp].tobytes(), p_OG, opening, unit),
                         skip)
            nb.cache[key] = pb
        R_FG = _RZ[k] if g.can_tilt else _RZ[k] @ _RY[rp]
        key = (c.target.X_TF.tobytes(), R_FG.tobytes(), p_FG, opening, skip)
        rb = nb.cache.get(key)
        if rb is None:
            rb = nb.hits(c.target.X_TF, _boxes_in_frame(g, R_FG.tobytes(), p_FG, opening, unit), skip)
            nb.cache[key] = rb
        return pb | rb

    def build_hits(self, c: "Candidate") -> int:
        """Mask of the build cells (of `c.build`) the gripper sweeps at pickup, and at a
        release onto the table; a release into the build is `c.release_block`. Cached
        per grasp geometry."""
        b = c.build
        if b is None:
            return 0
        g, unit = self.gripper, self.unit
        l1, k, rp, kp, tp, tilt_rel, p_FP, p_FG, p_OG, width, opening, _ = c.item
        key = (c.source, kp, p_OG, opening)
        pb = b.cache.get(key)
        if pb is None:
            pb = b.hits(_X_TO0(c.piece, c.source, unit), _boxes_in_frame(g, _RZ[kp].tobytes(), p_OG, opening, unit))
            b.cache[key] = pb
        if c.target.build:
            return pb
        R_FG = _RZ[k] if g.can_tilt else _RZ[k] @ _RY[rp]
        key = (c.target.X_TF.tobytes(), R_FG.tobytes(), p_FG, opening)
        rb = b.cache.get(key)
        if rb is None:
            rb = b.hits(c.target.X_TF, _boxes_in_frame(g, R_FG.tobytes(), p_FG, opening, unit))
            b.cache[key] = rb
        return pb | rb

    def _integer_candidates(self, piece: Piece, l0: int, label: int, offset: tuple, grid: CellGrid):
        key = (piece.name, piece.cells, l0, label, offset, grid.ex, grid.ey, grid.ez)
        r = self._int_cache.get(key)
        if r is None:
            r = self._compute_integer_candidates(piece, l0, label, offset, grid)
            self._int_cache[key] = r
            if not self.gripper.can_tilt:
                self._lateral_parts(r)  # with the table: `prepare` fills both
        return r

    def _compute_integer_candidates(self, piece: Piece, l0: int, label: int, offset: tuple, grid: CellGrid):
        out = []
        off = np.array(offset, dtype=float)
        for l1 in piece.equivalent_labels(label):
            for k, rp, kp, tp, tilt_rel in self._combos(l0, l1):
                for p_FP, p_FG, boxes, zmin, width, opening, q in self._release_rel(piece, l1, k, rp):
                    if zmin + offset[2] < -_TOUCH:
                        continue  # the gripper would come closer to the table than its clearance
                    p_OG = self._pickup_rel(piece, l0, kp, q, opening)
                    if p_OG is None:
                        continue
                    if tp != tilt_rel and not self._turn_free(piece, l0, kp, p_OG, tp, tilt_rel, width):
                        continue  # the in-hand turn swings the block through the gripper
                    shifted = tuple((tuple(a + o for a, o in zip(lo, offset)), tuple(a + o for a, o in zip(hi, offset)))
                                    for lo, hi in boxes)
                    release_block = _swept_mask(grid.ex, grid.ey, grid.ez, shifted)
                    out.append((l1, k, rp, kp, tp, tilt_rel, tuple((np.array(p_FP) + off).tolist()),
                                tuple((np.array(p_FG) + off).tolist()), p_OG, width, opening, release_block))
        return tuple(out)

    def _combos(self, l0: int, l1: int) -> list:
        """(release yaw k, release pitch rp, pickup yaw kp, pickup tilt tp, release tilt)
        for which a vertical pickup of orientation l0 releases in orientation l1."""
        key = (l0, l1)
        r = self._combo_cache.get(key)
        if r is None:
            r = []
            Q = rotation(l0) @ rotation(l1).T
            for k in self._yaws:
                for rp in self._release_pitches:
                    R_OP = Q @ _RZ[k] @ _RY[rp]
                    y_O = R_OP[:, 1]
                    if y_O[2] != 0:
                        continue
                    kp = _quarter_of_y(y_O)
                    tp = _tilt_of(_RZ[kp].T @ R_OP)
                    if tp is None or tp not in self._tilts:
                        continue
                    if self.gripper.can_tilt:
                        if rp not in self._tilts:
                            continue
                        r.append((k, rp, kp, tp, rp))
                    else:
                        r.append((k, rp, kp, tp, 0))
            self._combo_cache[key] = r
        return r

    def _release_rel(self, piece: Piece, l1: int, k: int, rp: int) -> list:
        """Grasp rows of orientation l1 released with yaw k and pitch rp, in the frame of
        its oriented cells: pad and gripper positions, gripper cell boxes, their lowest
        z, width, opening and the pad centre in body cell coordinates."""
        key = (piece.name, piece.cells, l1, k, rp)
        r = self._rel_cache.get(key)
        if r is None:
            g, unit = self.gripper, self.unit
            cells = piece.oriented_cells(l1)
            own = set(map(tuple, cells.tolist()))
            R1 = rotation(l1)
            t1 = -(piece.cells_array @ R1.T).min(axis=0)
            Rz = _RZ[k]
            R_FG = Rz if g.can_tilt else Rz @ _RY[rp]
            fo = np.array([g.finger_offset / unit, 0.0, 0.0])
            axis = 0 if Rz[0, 1] != 0 else 1
            r = []
            for p_FP, n in _runs(cells, axis):
                width = n * unit
                if not g.can_grasp(width):
                    continue
                opening = round(g.opening_for(width), 9)
                p_FG = tuple(np.round(p_FP - R_FG @ fo, 6).tolist())
                _, boxes = _gripper_cells(g, R_FG.tobytes(), p_FG, opening, unit)
                if _box_hits(boxes, own):
                    continue
                zmin = _gripper_zmin(g, R_FG.tobytes(), p_FG, opening, unit)
                q = tuple((R1.T @ (p_FP - t1 - _HALF) + _HALF).tolist())
                r.append((tuple(p_FP.tolist()), p_FG, boxes, zmin, width, opening, q))
            self._rel_cache[key] = r
        return r

    def _pickup_rel(self, piece: Piece, l0: int, kp: int, q: tuple, opening: float):
        """Gripper position p_OG (cell units, O0 frame) for a vertical pickup of body point
        q, or None when the gripper would hit the block itself or the table."""
        key = (piece.name, piece.cells, l0, kp, q, opening)
        if key in self._pick_cache:
            return self._pick_cache[key]
        g, unit = self.gripper, self.unit
        R0 = rotation(l0)
        body = piece.cells_array
        t0 = -(body @ R0.T).min(axis=0)
        own0 = set(map(tuple, (body @ R0.T + t0).tolist()))
        p_OP = R0 @ np.array(q) + t0 + _HALF - R0 @ _HALF
        R_OG = _RZ[kp]
        fo = np.array([g.finger_offset / unit, 0.0, 0.0])
        p_OG = tuple(np.round(p_OP - R_OG @ fo, 6).tolist())
        below0, boxes0 = _gripper_cells(g, R_OG.tobytes(), p_OG, opening, unit)
        r = None if (below0 or _box_hits(boxes0, own0)) else p_OG
        self._pick_cache[key] = r
        return r


    def _turn_free(self, piece: Piece, l0: int, kp: int, p_OG: tuple, tp: int, tr: int, width: float) -> bool:
        """True when turning the held block in hand from pad tilt tp to tr (quarter
        turns, the 2-DOF fingertips) keeps it clear of the gripper's palm, finger
        bodies and wrist along the whole turn (the pads hold it, the rest of it must
        keep the clearance)."""
        key = (piece.name, piece.cells, l0, kp, p_OG, tp, tr, width)
        r = self._turn_cache.get(key)
        if r is None:
            R0 = rotation(l0)
            own0 = piece.cells_array @ R0.T - (piece.cells_array @ R0.T).min(axis=0)
            c_G = (own0 + 0.5 - np.array(p_OG)) @ _RZ[kp]  # cube centres in G, cell units
            r = self._turn_cache[key] = turn_is_free(self.gripper, c_G, tp * math.pi / 2, tr * math.pi / 2,
                                                     width, self.unit)
        return r


def turn_is_free(gripper: GripperConfig, centres_G: np.ndarray, tilt0: float, tilt1: float, width: float,
                 unit: float, step: float = TILT_STEP) -> bool:
    """True when unit cubes at `centres_G` (cell units, in G, the pads at tilt `tilt0`),
    turned with the pads about their axis (y_G through x_G = finger_offset) to `tilt1`,
    stay `gripper.clearance` away from the gripper's boxes at the closed opening
    `width` all along the turn. The pads turn with the block, so the fingers are the
    parts that do not (`GripperConfig.finger_body_boxes`); the cubes of the grasped row
    (on the pad axis) are held between the pads and tested against the palm and
    wrist only.

    The turn is sampled every `step` radians and each box grown by the farthest a
    point of the cube moves between samples, so a pass is a proof."""
    n = max(2, int(math.ceil(abs(tilt1 - tilt0) / step)) + 1)
    th = np.linspace(tilt0, tilt1, n)
    dth = abs(tilt1 - tilt0) / (n - 1)
    fo = gripper.finger_offset / unit
    c0, s0 = math.cos(tilt0), math.sin(tilt0)
    # Centres in the pad frame P (Ry(tilt0) undone about the pad axis): x, y, z.
    d = np.asarray(centres_G, dtype=float) - np.array([fo, 0.0, 0.0])
    px = c0 * d[:, 0] - s0 * d[:, 2]
    pz = s0 * d[:, 0] + c0 * d[:, 2]
    py = d[:, 1]
    on_axis = (np.abs(px) < 1e-6) & (np.abs(pz) < 1e-6)
    grow = gripper.clearance / unit
    fingers = gripper.finger_body_boxes(width)  # the pads turn with the block
    boxes = list(fingers) + list(gripper.collision_boxes(width)[2:])
    lo = np.array([b[0] for b in boxes]) / unit  # (b, 3)
    hi = np.array([b[1] for b in boxes]) / unit
    rho = np.hypot(px, pz) + math.sqrt(0.5)
    e = (grow + rho * dth / 2 + _TOUCH)[:, None, None]  # (k, 1, 1)
    lo_u, hi_u = lo[None] - e, hi[None] + e  # (k, b, 3)
    # Boxes a cube can meet at all: overlapping in y (the turn keeps y), and not the
    # finger bodies for the held row.
    pair = (py[:, None] + 0.5 > lo_u[..., 1]) & (py[:, None] - 0.5 < hi_u[..., 1])
    pair[:, :len(fingers)] &= ~on_axis[:, None]
    ki, bi = np.nonzero(pair)
    if not len(ki):
        return True
    hx, hz = (hi_u[ki, bi, 0] - lo_u[ki, bi, 0])[:, None] / 2, (hi_u[ki, bi, 2] - lo_u[ki, bi, 2])[:, None] / 2
    mx, mz = (hi_u[ki, bi, 0] + lo_u[ki, bi, 0])[:, None] / 2, (hi_u[ki, bi, 2] + lo_u[ki, bi, 2])[:, None] / 2
    cos, sin = np.cos(th)[None], np.sin(th)[None]  # (1, n)
    # Cube centres in G along the turn (Ry(th) applied to (px, pz)) and their offsets.
    dx = fo + cos * px[ki, None] + sin * pz[ki, None] - mx
    dz = -sin * px[ki, None] + cos * pz[ki, None] - mz
    ac, as_ = np.abs(cos), np.abs(sin)
    ext = 0.5 * (ac + as_)  # half extent of the turned square along x and z
    # Separating axes: x and z of G, then the square's own axes.
    sep = (np.abs(dx) >= hx + ext) | (np.abs(dz) >= hz + ext)
    sep |= np.abs(dx * cos - dz * sin) >= 0.5 + hx * ac + hz * as_
    sep |= np.abs(dx * sin + dz * cos) >= 0.5 + hx * as_ + hz * ac
    return bool(sep.all())


@lru_cache(maxsize=200000)
def _gripper_zmin(gripper: GripperConfig, R_key: bytes, p_units: tuple, opening: float, unit: float) -> float:
    """Lowest z (cell units) of the gripper's boxes, grown by its clearance, at R_FG, p_FG."""
    return float(min(lo[2] for lo, _ in _gripper_boxes(gripper, R_key, p_units, opening, unit)))


@lru_cache(maxsize=4096)
def _X_TO0(piece: Piece, source: BlockPose, unit: float) -> np.ndarray:
    """Pose in T of the oriented-cells frame O0 of a block at `source`."""
    R0 = rotation(source.label)
    t0 = -(piece.cells_array @ R0.T).min(axis=0)
    X_TB0 = block_pose(piece, source.label, source.x, source.y, source.yaw, unit)
    X_BO0 = make_transform(R0.T.astype(float), unit * (_HALF - R0.T @ (t0 + _HALF)))
    return X_TB0 @ X_BO0


class Candidate:
    """A feasible grasp before its poses are built: cost, the target cells its gripper
    sweeps at release, and (computed on first use) the table blocks it would hit."""

    __slots__ = ("planner", "piece", "source", "target", "item", "dyaw", "cost",
                 "release_block", "neighbours", "build", "_pickup_block", "_build_block")

    def __init__(self, planner, piece, source, target, item, dyaw, cost, release_block, neighbours, build=None):
        self.planner = planner
        self.piece = piece
        self.source = source
        self.target = target
        self.item = item
        self.dyaw = dyaw
        self.cost = cost
        self.release_block = release_block
        self.neighbours = neighbours
        self.build = build
        self._pickup_block = None
        self._build_block = None

    @property
    def pickup_block(self) -> int:
        """Bit i set: table block i (never the moved block itself) is hit at pickup or
        (lateral wrist) at release."""
        if self._pickup_block is None:
            self._pickup_block = self.planner.table_hits(self)
        return self._pickup_block

    @property
    def build_block(self) -> int:
        """Build cells the gripper sweeps at pickup, and at a release onto the table."""
        if self._build_block is None:
            self._build_block = self.planner.build_hits(self)
        return self._build_block

    def free(self, occupied: int, on_table: int) -> bool:
        """True when neither the placed cells (`occupied`, bits of the build's grid) nor
        the blocks still on the table block it."""
        if occupied:
            if self.target.build and self.release_block & occupied:
                return False
            if self.build_block & occupied:
                return False
        return not on_table or not (self.pickup_block & on_table)

    def grasp(self) -> Grasp:
        """The full grasp with its pickup and release poses."""
        l1, k, rp, kp, tp, tilt_rel, p_FP, p_FG, p_OG, width, opening, release_block = self.item
        unit = self.planner.unit
        X_FG, X_OG, X_PB = _grasp_frames(self.planner.gripper.can_tilt, self.piece, self.item[:9],
                                         tuple(self.target.offset), unit)
        return Grasp(self.piece.name, l1, width, opening,
                     _X_TO0(self.piece, self.source, unit) @ X_OG, tp * math.pi / 2,
                     self.target.X_TF @ X_FG, tilt_rel * math.pi / 2,
                     X_PB.copy(), rp * math.pi / 2, self.dyaw, self.cost,
                     self.release_block, self.pickup_block, self.build_block, self.target.build)


@lru_cache(maxsize=100000)
def _grasp_frames(can_tilt: bool, piece: Piece, item: tuple, offset: tuple, unit: float):
    """The layout-independent frames of a grasp: X_FG (gripper in the target frame F),
    X_OG (gripper in the source block's O0 frame) and X_PB (block in the pad frame).
    Read only: callers compose them with the layout's frames."""
    l1, k, rp, kp, _, _, p_FP, p_FG, p_OG = item
    R_FP = _RZ[k] @ _RY[rp]
    R_FG = _RZ[k] if can_tilt else R_FP
    X_FG = make_transform(R_FG.astype(float), np.array(p_FG) * unit)
    X_OG = make_transform(_RZ[kp].astype(float), np.array(p_OG) * unit)
    X_FP = make_transform(R_FP.astype(float), np.array(p_FP) * unit)
    return X_FG, X_OG, np.linalg.inv(X_FP) @ placement_pose(piece, l1, offset, unit)


def _runs(cells: np.ndarray, axis: int) -> list[tuple[np.ndarray, int]]:
    """Contiguous rows of cells along `axis`: (pad-centre point in cell units, length).

    A row whose cells along the line have a gap is not graspable there (the fingers
    would squeeze across empty space).
    """
    lines: dict[tuple, list[int]] = {}
    other = [a for a in range(3) if a != axis]
    for c in cells.tolist():
        lines.setdefault((c[other[0]], c[other[1]]), []).append(c[axis])
    out = []
    for (u, v), vals in sorted(lines.items()):
        lo, hi = min(vals), max(vals)
        if hi - lo + 1 != len(vals):
            continue
        p = np.zeros(3)
        p[axis] = (lo + hi + 1) / 2
        p[other[0]] = u + 0.5
        p[other[1]] = v + 0.5
        out.append((p, len(vals)))
    return out
