"""Table layouts: where the loose blocks lie and where the target is built (paper §4, §7).

A `Layout` is what perception hands the planner: one `BlockPose` per loose block and
the pose of the target build area, all in the table frame T (z up, table top z = 0).

  * A block's (x, y) is the centre of its bounding box on the table, its rotation is
    Rz(yaw) @ R(label) -- exactly `soma_drake.core.poses.block_pose`.
  * The target's (target_x, target_y) is the centre of the target shape's bounding-box
    footprint on the table, and target_yaw turns the shape frame S about T's z axis:
    X_TS = Trans(target_x, target_y, 0) @ Rz(target_yaw) @ Trans(-ex * unit / 2,
    -ey * unit / 2, 0), with (ex, ey) the shape's extent in cells (`Layout.X_TS`).

`ReachArea` says where the arm can pick and place vertically: a rectangle in T and an
annulus about the robot base. `random_layout` makes seeded test scenes (stable resting
orientations, random yaw, blocks more than one unit apart, clear of the target area);
`validate_layout` rejects layouts the planner cannot use, and `validate_scene` scenes
that cannot lie on the table (overlapping blocks, unstable orientations), with a
`LayoutError` that names the block and what is wrong.

JSON: ``{"unit": 0.025, "target": {"x": .., "y": .., "yaw": ..}, "blocks": [{"piece":
"L", "label": 1, "x": .., "y": .., "yaw": .., "ambiguous": false}, ...]}``, read strictly
(`Layout.from_json`): "target" and "blocks" are required, and so are every target's x,
y, yaw and every block's piece, label, x, y, yaw; "unit" (default 0.025 m) and
"ambiguous" (default false) are optional. Numbers must be finite JSON numbers (not
strings, booleans, NaN or 1e400), a label a whole number 1..24, a piece a non-empty
string, "ambiguous" true or false, "unit" positive; a key not listed here, or repeated
in one object, is an error. Positions are metres, yaws radians.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from soma_drake.core.pieces import DEFAULT_UNIT, SOMA, Piece, PieceSet, convex_hull_2d, load_json
from soma_drake.core.poses import block_pose, make_transform, rot_z
from soma_drake.errors import LayoutError

#: Blocks taller than this many cells count as upright (paper §7.2: "tall blocks that
#: could collide with the gripper during pickup" are pre-positioned).
UPRIGHT_CELLS = 2


@dataclass(frozen=True)
class BlockPose:
    """A loose block on the table: piece name, orientation label, footprint centre, yaw.

    `ambiguous` is set by perception when the orientation could not be told apart from
    another one (the planner then pre-positions the block, paper §7.2).
    """

    piece: str
    label: int
    x: float
    y: float
    yaw: float = 0.0
    ambiguous: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.x) and math.isfinite(self.y) and math.isfinite(self.yaw)):
            raise LayoutError(f"block {self.piece}: x, y, yaw must be finite, got "
                              f"({self.x}, {self.y}, {self.yaw})")

    def X_TB(self, piece: Piece, unit: float = DEFAULT_UNIT) -> np.ndarray:
        """The block's pose in the table frame (4x4)."""
        return block_pose(piece, self.label, self.x, self.y, self.yaw, unit)

    def to_json(self) -> dict:
        d = {"piece": self.piece, "label": int(self.label), "x": float(self.x),
             "y": float(self.y), "yaw": float(self.yaw)}
        if self.ambiguous:
            d["ambiguous"] = True
        return d

    @staticmethod
    def from_json(data, what: str = "block") -> "BlockPose":
        """A block from its JSON object, read strictly (module docstring)."""
        if not isinstance(data, Mapping):
            raise LayoutError(f"{what}: expected an object with piece, label, x, y, yaw, got {_show(data)}")
        piece = data.get("piece")
        if isinstance(piece, str) and piece:
            what = f"{what} (piece {piece!r})"
        _check_keys(data, _BLOCK_KEYS, _BLOCK_REQUIRED, what)
        if not isinstance(piece, str) or not piece:
            raise LayoutError(f"{what}: piece must be a non-empty string, got {_show(piece)}")
        label = data["label"]
        if isinstance(label, bool) or not isinstance(label, int) or not 1 <= label <= 24:
            raise LayoutError(f"{what}: label must be a whole number 1..24, got {_show(label)}")
        x, y, yaw = (json_number(data[k], f"{what}: {k}") for k in ("x", "y", "yaw"))
        ambiguous = data.get("ambiguous", False)
        if not isinstance(ambiguous, bool):
            raise LayoutError(f"{what}: ambiguous must be true or false, got {_show(ambiguous)}")
        return BlockPose(piece, label, x, y, yaw, ambiguous)


#: Keys of a layout's JSON objects (module docstring), all required but the noted ones.
_LAYOUT_KEYS, _LAYOUT_REQUIRED = ("unit", "target", "blocks"), ("target", "blocks")
_TARGET_KEYS = ("x", "y", "yaw")
_BLOCK_KEYS, _BLOCK_REQUIRED = ("piece", "label", "x", "y", "yaw", "ambiguous"), ("piece", "label", "x", "y", "yaw")


def _show(value) -> str:
    """A short repr of a JSON value for an error message (huge ints and long texts cut)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"a {len(str(value)) if value.bit_length() < 10000 else 'many'}-digit integer"
    if isinstance(value, (dict, list)):
        return f"a JSON {'object' if isinstance(value, dict) else 'array'}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def json_number(value, what: str) -> float:
    """`value` as a float when it is a finite JSON number (not a string, bool, NaN or
    an overflowing 1e400 / huge integer); else LayoutError naming `what`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LayoutError(f"{what} must be a number, got {_show(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise LayoutError(f"{what} must be a finite number, got {_show(value) if isinstance(value, int) else number}")
    return number


def _check_keys(data: Mapping, known: Sequence[str], required: Sequence[str], what: str) -> None:
    unknown = [k for k in data if k not in known]
    if unknown:
        raise LayoutError(f"{what}: unknown key {_show(unknown[0])}; the keys are {', '.join(known)}")
    missing = [k for k in required if k not in data]
    if missing:
        raise LayoutError(f"{what}: missing {', '.join(missing)}")


@dataclass(frozen=True)
class ReachArea:
    """Where blocks may lie and the target may be built, in the table frame (metres).

    A rectangle [x_min, x_max] x [y_min, y_max], intersected with the annulus
    r_min <= |p - base| <= r_max about the robot base (the UR5e reaches ~0.85 m; a
    vertical pickup with the gripper on needs less).
    """

    x_min: float = 0.20
    x_max: float = 0.70
    y_min: float = -0.40
    y_max: float = 0.40
    base_x: float = 0.0
    base_y: float = 0.0
    r_min: float = 0.25
    r_max: float = 0.75

    def __post_init__(self):
        if not (self.x_min < self.x_max and self.y_min < self.y_max and 0 <= self.r_min < self.r_max):
            raise LayoutError(f"reach area {self}: needs x_min < x_max, y_min < y_max, 0 <= r_min < r_max")

    def contains(self, points: np.ndarray) -> bool:
        """True when every (x, y) row of `points` is inside the area."""
        p = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        r = np.hypot(p[:, 0] - self.base_x, p[:, 1] - self.base_y)
        return bool(np.all((p[:, 0] >= self.x_min) & (p[:, 0] <= self.x_max)
                           & (p[:, 1] >= self.y_min) & (p[:, 1] <= self.y_max)
                           & (r >= self.r_min) & (r <= self.r_max)))


DEFAULT_REACH = ReachArea()

#: Default target: built at the near right of the reach area, unrotated.
DEFAULT_TARGET = (0.42, -0.22, 0.0)


@dataclass(frozen=True)
class Layout:
    """The loose blocks and the target build pose on the table (see module doc)."""

    blocks: tuple[BlockPose, ...]
    target_x: float = DEFAULT_TARGET[0]
    target_y: float = DEFAULT_TARGET[1]
    target_yaw: float = DEFAULT_TARGET[2]
    unit: float = DEFAULT_UNIT

    def __post_init__(self):
        object.__setattr__(self, "blocks", tuple(self.blocks))
        if not (math.isfinite(self.unit) and self.unit > 0):
            raise LayoutError(f"layout: unit must be a positive finite number, got {self.unit}")
        if not all(math.isfinite(v) for v in (self.target_x, self.target_y, self.target_yaw)):
            raise LayoutError(f"layout: target x, y, yaw must be finite, got "
                              f"({self.target_x}, {self.target_y}, {self.target_yaw})")

    def block(self, piece: str) -> BlockPose:
        for b in self.blocks:
            if b.piece == piece:
                return b
        raise LayoutError(f"layout has no block {piece!r}; it has {[b.piece for b in self.blocks]}")

    def X_TS(self, extent: Sequence[int]) -> np.ndarray:
        """Pose of the shape frame S in T for a shape of `extent` (cells along x, y, z)."""
        ex, ey = extent[0], extent[1]
        X_TC = make_transform(rot_z(self.target_yaw), np.array([self.target_x, self.target_y, 0.0]))
        X_CS = make_transform(np.eye(3), np.array([-ex * self.unit / 2, -ey * self.unit / 2, 0.0]))
        return X_TC @ X_CS

    def with_block(self, block: BlockPose) -> "Layout":
        """This layout with `block` replacing the block of the same piece (added when it has none)."""
        if not any(b.piece == block.piece for b in self.blocks):
            return replace(self, blocks=self.blocks + (block,))
        return replace(self, blocks=tuple(block if b.piece == block.piece else b for b in self.blocks))

    def to_json(self) -> dict:
        return {
            "unit": self.unit,
            "target": {"x": self.target_x, "y": self.target_y, "yaw": self.target_yaw},
            "blocks": [b.to_json() for b in self.blocks],
        }

    @staticmethod
    def from_json(data) -> "Layout":
        """A layout from its JSON object, read strictly (see the module docstring)."""
        if not isinstance(data, Mapping):
            raise LayoutError(f"layout: expected an object with 'target' and 'blocks', got {_show(data)}")
        _check_keys(data, _LAYOUT_KEYS, _LAYOUT_REQUIRED, "layout")
        target = data["target"]
        if not isinstance(target, Mapping):
            raise LayoutError(f"layout target: expected an object with x, y, yaw, got {_show(target)}")
        _check_keys(target, _TARGET_KEYS, _TARGET_KEYS, "layout target")
        tx, ty, tyaw = (json_number(target[k], f"layout target: {k}") for k in _TARGET_KEYS)
        unit = json_number(data.get("unit", DEFAULT_UNIT), "layout: unit")
        if unit <= 0:
            raise LayoutError(f"layout: unit must be positive, got {unit}")
        if not isinstance(data["blocks"], list):
            raise LayoutError(f"layout: 'blocks' must be a list, got {_show(data['blocks'])}")
        blocks = tuple(BlockPose.from_json(b, f"layout block {i}") for i, b in enumerate(data["blocks"]))
        return Layout(blocks, tx, ty, tyaw, unit)

    def save(self, path: str | Path) -> None:
        """Writes the layout JSON; an unwritable path is a LayoutError naming it."""
        try:
            Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")
        except OSError as e:
            raise LayoutError(f"{path}: cannot write the layout file ({e.strerror or e})") from None

    @staticmethod
    def load(path: str | Path) -> "Layout":
        """Reads a layout JSON file strictly; errors name the file."""
        path = Path(path)
        if path.exists() and not path.is_file():
            raise LayoutError(f"{path}: not a regular file")
        if path.is_file() and path.stat().st_size > MAX_LAYOUT_BYTES:
            raise LayoutError(f"{path}: larger than {MAX_LAYOUT_BYTES // 2**20} MiB, not a layout file")
        try:
            data = load_json(path, "layout", LayoutError)
        except RecursionError:
            raise LayoutError(f"{path}: JSON nested too deeply for a layout") from None
        except LayoutError:
            raise
        except ValueError as e:  # not a JSONDecodeError: e.g. an integer of more than 4300 digits
            raise LayoutError(f"{path}: not a layout JSON file ({' '.join(str(e).split())[:120]})") from None
        try:
            return Layout.from_json(data)
        except LayoutError as e:
            raise LayoutError(f"{path}: {e}") from None


#: A layout file is a few kB; anything much larger is the wrong file.
MAX_LAYOUT_BYTES = 16 * 2**20


# --- footprints ------------------------------------------------------------------


@lru_cache(maxsize=4096)
def _local_footprint(piece: Piece, label: int) -> tuple[np.ndarray, int]:
    """Convex hull (in units, centred on the bounding box) of the oriented piece seen
    from above, and its height in cells."""
    cells = piece.oriented_cells(label)
    corners = np.concatenate([cells[:, :2] + d for d in ((0, 0), (1, 0), (0, 1), (1, 1))]).astype(float)
    hull = convex_hull_2d(corners)
    centre = (cells[:, :2].max(axis=0) + 1) / 2.0
    return hull - centre, int(cells[:, 2].max()) + 1


def block_height_cells(piece: Piece, label: int) -> int:
    """Height in cells of the piece resting in orientation `label`."""
    return _local_footprint(piece, label)[1]


def is_upright(piece: Piece, label: int) -> bool:
    """True when the block stands taller than `UPRIGHT_CELLS` (paper §7.2 pre-positioning)."""
    return block_height_cells(piece, label) > UPRIGHT_CELLS


def block_footprint(piece: Piece, block: BlockPose, unit: float = DEFAULT_UNIT) -> np.ndarray:
    """(k, 2) convex footprint of a loose block in the table frame, counter-clockwise."""
    hull, _ = _local_footprint(piece, block.label)
    return hull * unit @ rot_z(block.yaw)[:2, :2].T + np.array([block.x, block.y])


def target_footprint(layout: Layout, extent: Sequence[int], margin: float = 0.0) -> np.ndarray:
    """(4, 2) footprint of the target area (shape bounding box grown by `margin`) in T."""
    hx = extent[0] * layout.unit / 2 + margin
    hy = extent[1] * layout.unit / 2 + margin
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return corners @ rot_z(layout.target_yaw)[:2, :2].T + np.array([layout.target_x, layout.target_y])


def polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two convex polygons (0 when they overlap or touch).

    Exact up to 0.25 m; beyond that a lower bound (still above 0.25 m), which is all
    the clearance tests need.
    """
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    ra = np.sqrt(((a - ca) ** 2).sum(axis=1).max())
    rb = np.sqrt(((b - cb) ** 2).sum(axis=1).max())
    gap = float(np.hypot(*(ca - cb))) - ra - rb
    if gap > 0.25:  # far apart: the circle bound is all a caller compares with
        return gap
    if _convex_overlap(a, b):
        return 0.0
    return min(_points_to_polygon_edges(a, b), _points_to_polygon_edges(b, a))


def _convex_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex polygons (touching counts as overlap)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa = a @ normals.T
        pb = b @ normals.T
        if np.any((pa.max(axis=0) < pb.min(axis=0) - 1e-12) | (pb.max(axis=0) < pa.min(axis=0) - 1e-12)):
            return False
    return True


def _points_to_polygon_edges(points: np.ndarray, poly: np.ndarray) -> float:
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("pkd,kd->pk", ap, ab) / np.einsum("kd,kd->k", ab, ab), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return float(np.min(np.linalg.norm(points[:, None, :] - closest, axis=2)))


# --- validation ------------------------------------------------------------------


def validate_scene(layout: Layout, pieces: PieceSet) -> None:
    """Raises LayoutError unless the loose blocks can lie on the table as given.

    The checks every scene must pass, planned or only simulated: every block a piece
    of `pieces`, at most one block per piece, every label a stable resting orientation,
    no two blocks overlapping (seen from above, cell by cell). A scene may leave pieces
    out (or hold no block at all); `validate_layout` adds what planning needs.
    """
    _check_block_names(layout, pieces, "scene")
    feet = []
    for b in layout.blocks:
        piece = pieces[b.piece]
        _check_stable(piece, b)
        feet.append((b, piece, block_footprint(piece, b, layout.unit)))
    _check_overlaps(feet, layout.unit)


def validate_layout(layout: Layout, shape, *, reach: ReachArea = DEFAULT_REACH,
                    target_margin: float | None = None) -> None:
    """Raises LayoutError unless `layout` can be planned for `shape`.

    Checks: exactly one block per piece of the shape's piece set; every label a stable
    resting orientation of its piece; blocks not overlapping each other; every block
    and the target area inside `reach`; no block within `target_margin` of the target's
    bounding box (default: one unit, the room the fingers need).
    """
    pieces: PieceSet = shape.pieces
    _check_block_names(layout, pieces, f"shape {shape.name!r}")
    names = [b.piece for b in layout.blocks]
    missing = [n for n in pieces.names if n not in names]
    if missing:
        raise LayoutError(f"layout lacks block(s) {missing} needed for shape {shape.name!r}")
    margin = layout.unit if target_margin is None else target_margin
    target = target_footprint(layout, shape.extent)
    if not reach.contains(target):
        raise LayoutError(f"target area of {shape.name!r} at ({layout.target_x:.3f}, {layout.target_y:.3f}) "
                          f"is out of reach ({reach})")
    feet = []
    for b in layout.blocks:
        piece = pieces[b.piece]
        _check_stable(piece, b)
        foot = block_footprint(piece, b, layout.unit)
        if not reach.contains(foot):
            raise LayoutError(f"block {b.piece} at ({b.x:.3f}, {b.y:.3f}) is out of reach")
        feet.append((b, piece, foot))
    near = near_target(layout, shape, margin)
    if near:
        b = layout.block(near[0])
        raise LayoutError(f"block {b.piece} at ({b.x:.3f}, {b.y:.3f}) lies within {margin:.3f} m "
                          f"of the target area")
    _check_overlaps(feet, layout.unit)


def near_target(layout: Layout, shape, margin: float | None = None) -> list[str]:
    """The pieces of `layout`'s blocks whose footprints come within `margin` (default one
    unit, the room the fingers need) of `shape`'s target area, or overlap it: blocks a
    plan must not leave where they lie (`validate_layout` refuses them; a re-plan from a
    partial build moves them first, `partial_build.plan_rest`)."""
    margin = layout.unit if margin is None else margin
    target = target_footprint(layout, shape.extent)
    target_c, target_r = _bounding_circle(target)
    out = []
    for b in layout.blocks:
        foot = block_footprint(shape.pieces[b.piece], b, layout.unit)
        c, r = _bounding_circle(foot)
        # Bounding circles farther apart than the margin: no polygon test needed.
        if math.hypot(c[0] - target_c[0], c[1] - target_c[1]) - r - target_r < margin - 1e-9:
            # polygon_distance is 0 for overlapping polygons, so with a positive margin
            # it also catches an overlap.
            if polygon_distance(foot, target) < margin - 1e-9 or (margin <= 0 and _convex_overlap(foot, target)):
                out.append(b.piece)
    return out


def _check_block_names(layout: Layout, pieces: PieceSet, what: str) -> None:
    names = [b.piece for b in layout.blocks]
    unknown = sorted({n for n in names if n not in pieces})
    if unknown:
        raise LayoutError(f"layout has blocks {unknown} that are not pieces of {what} "
                          f"({', '.join(pieces.names)})")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise LayoutError(f"layout has more than one block of piece(s) {dup}")


def _check_stable(piece: Piece, b: BlockPose) -> None:
    if not piece.is_stable(b.label):
        raise LayoutError(f"block {b.piece}: orientation {b.label} cannot rest stably on the table")


def _check_overlaps(feet: list[tuple[BlockPose, Piece, np.ndarray]], unit: float) -> None:
    for i, (bi, pi, fi) in enumerate(feet):
        for bj, pj, fj in feet[i + 1:]:
            if math.hypot(bi.x - bj.x, bi.y - bj.y) > 5 * unit:
                continue  # footprints are at most 3 x 3 cells: they cannot touch
            if _convex_overlap(fi, fj) and _cells_overlap(pi, bi, pj, bj, unit):
                raise LayoutError(f"blocks {bi.piece} at ({bi.x:.3f}, {bi.y:.3f}) and {bj.piece} at "
                                  f"({bj.x:.3f}, {bj.y:.3f}) overlap")


def _bounding_circle(poly: np.ndarray) -> tuple[tuple[float, float], float]:
    """(centre, radius) of a circle around a polygon's vertices (centred on their mean)."""
    cx, cy = poly.mean(axis=0).tolist()
    r = max(math.hypot(x - cx, y - cy) for x, y in poly.tolist())
    return (cx, cy), r


def _cells_overlap(pa: Piece, a: BlockPose, pb: Piece, b: BlockPose, unit: float) -> bool:
    """Exact test: does any unit square of block a overlap one of block b (seen from above)?"""
    sa = _cell_squares(pa, a, unit)
    sb = _cell_squares(pb, b, unit)
    shrink = 1e-6
    for qa in sa:
        for qb in sb:
            if _convex_overlap(_shrink(qa, shrink), _shrink(qb, shrink)):
                return True
    return False


def _cell_squares(piece: Piece, block: BlockPose, unit: float) -> list[np.ndarray]:
    X = block.X_TB(piece, unit)
    squares = []
    p_B = (piece.cells_array + 0.5) * unit
    centres = p_B @ X[:3, :3].T + X[:3, 3]
    keys = set()
    for c in centres:
        k = (round(c[0] / 1e-6), round(c[1] / 1e-6))
        if k in keys:
            continue
        keys.add(k)
        half = unit / 2
        sq = np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) @ rot_z(block.yaw)[:2, :2].T
        squares.append(sq + c[:2])
    return squares


def _shrink(poly: np.ndarray, d: float) -> np.ndarray:
    c = poly.mean(axis=0)
    v = poly - c
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return c + v * (1 - d / np.maximum(n, 1e-12))


# --- random scenes ---------------------------------------------------------------


def random_layout(pieces: PieceSet | Iterable[Piece] = SOMA, seed: int = 0, *,
                  area: ReachArea = DEFAULT_REACH,
                  target: tuple[float, float, float] = DEFAULT_TARGET,
                  target_extent: Sequence[int] = (5, 5),
                  target_margin: float = 0.04,
                  gap: float | None = None,
                  upright: bool = True,
                  yaw_range: tuple[float, float] = (0.0, math.pi / 2),
                  unit: float = DEFAULT_UNIT,
                  max_tries: int = 2000) -> Layout:
    """A seeded random layout of one block per piece.

    Each block gets a random stable resting label (all 24 labels, so the quarter turns
    are in the label; `upright=False` leaves out labels taller than UPRIGHT_CELLS), a
    yaw uniform in `yaw_range`, and a position inside `area` at least `gap` (default:
    more than one unit) from every other block and `target_margin` from the target
    area (`target_extent` cells, default 5 x 5: every library shape fits).
    Raises LayoutError when the blocks do not fit after `max_tries` attempts.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise LayoutError(f"random layout: the seed must be a whole number >= 0, got {seed!r}")
    pieces = tuple(pieces)
    rng = np.random.default_rng(seed)
    gap = unit * 1.05 if gap is None else gap
    tmp = Layout((), target[0], target[1], target[2], unit)
    keepout = target_footprint(tmp, target_extent)
    placed: list[tuple[BlockPose, np.ndarray]] = []
    for piece in pieces:
        labels = [l for l in piece.stable_labels() if upright or not is_upright(piece, l)]
        if not labels:
            raise LayoutError(f"piece {piece.name!r} has no stable resting orientation")
        for _ in range(max_tries):
            label = int(rng.choice(labels))
            yaw = float(rng.uniform(*yaw_range))
            x = float(rng.uniform(area.x_min, area.x_max))
            y = float(rng.uniform(area.y_min, area.y_max))
            b = BlockPose(piece.name, label, x, y, yaw)
            foot = block_footprint(piece, b, unit)
            if not area.contains(foot):
                continue
            if polygon_distance(foot, keepout) <= target_margin:
                continue
            if any(polygon_distance(foot, f) <= gap for _, f in placed):
                continue
            placed.append((b, foot))
            break
        else:
            raise LayoutError(f"random layout (seed {seed}): no room for block {piece.name!r} "
                              f"after {max_tries} tries; enlarge the area or reduce the gap")
    return Layout(tuple(b for b, _ in placed), target[0], target[1], target[2], unit)
