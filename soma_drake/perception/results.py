"""What perception reports: detected blocks, problems it noticed, a target shape."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from soma_drake.core.layout import BlockPose, Layout
from soma_drake.core.pieces import DEFAULT_UNIT, PieceSet
from soma_drake.core.poses import block_pose

#: Kinds of `PerceptionIssue`.
ISSUE_KINDS = ("unknown_object", "touching_blocks", "truncated", "not_flat", "missing_piece",
               "duplicate_piece", "low_confidence")


@dataclass(frozen=True)
class BlockDetection:
    """One block: piece, orientation label (canonical, 1..24), pose and how sure we are.

    (x, y) is the centre of the block's bounding box in the table frame T, yaw in
    [0, pi/2) about T's z (the label carries the quarter turns), as in
    `soma_drake.core.poses.block_pose`. `ambiguous` means a top view cannot tell the
    orientation apart from the `alternatives` (paper §7.2: such blocks are
    pre-positioned); `confidence` in [0, 1] is the fraction of observed height cells
    that agree with the model times the fraction of cells observed.
    """

    piece: str
    label: int
    x: float
    y: float
    yaw: float
    confidence: float = 1.0
    ambiguous: bool = False
    alternatives: tuple[tuple[str, int], ...] = ()
    position_sigma: float = float("nan")  # m, 1-sigma from the model fit
    yaw_sigma: float = float("nan")       # rad
    edge_points: int = 0                  # points used by the model fit
    views: int = 1
    color_piece: str | None = None        # the piece the block's colour says, if seen

    def X_TB(self, pieces: PieceSet, unit: float = DEFAULT_UNIT) -> np.ndarray:
        """The block's pose in the table frame (4x4)."""
        return block_pose(pieces[self.piece], self.label, self.x, self.y, self.yaw, unit)

    def block_pose(self) -> BlockPose:
        """The planner's `BlockPose` of this detection."""
        return BlockPose(self.piece, int(self.label), float(self.x), float(self.y), float(self.yaw),
                         bool(self.ambiguous))


#: `TiltedBlockPose.status` values: a pose to act on, one of several that fit as well,
#: and a fit too poor to trust (its pose is withheld).
TILTED_STATUSES = ("ok", "ambiguous", "poor_fit")


@dataclass(frozen=True, eq=False)
class TiltedBlockPose:
    """The full 6-DoF pose of a block that does not lie flat (`perception.tilted_pose`).

    `X_TB` (4x4, table frame; `X_WB(X_WT)` in the world) is set when `status` is "ok"
    or "ambiguous" (then `alternatives` holds the other (piece, X_TB) that fit as well);
    for "poor_fit" it is None and `best_guess` holds the rejected fit, for diagnosis
    only. Fit quality: `fit_rmse` (m, point-to-plane residual of the observed points the
    model explains), `coverage` (the part of the observed tilted-face points the model
    explains), `see_through` (the part of the model's predicted visible pixels where the
    view measures a surface behind it: model in front of the measured surface).
    """

    status: str
    piece: str | None
    X_TB: np.ndarray | None
    fit_rmse: float = float("nan")
    coverage: float = 0.0
    see_through: float = 1.0
    points: int = 0                   # observed points used
    alternatives: tuple[tuple[str, np.ndarray], ...] = ()
    best_guess: tuple[str, np.ndarray] | None = None
    message: str = ""
    view: str = ""
    time_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def summary(self) -> str:
        """One line: status, piece, fit quality."""
        what = self.piece if self.X_TB is not None else "pose withheld"
        text = (f"{self.status} ({what}; rmse {self.fit_rmse * 1000:.2f} mm, coverage {self.coverage:.0%}, "
                f"see-through {self.see_through:.1%})")
        return f"{text}: {self.message}" if self.message else text

    def X_WB(self, X_WT: np.ndarray) -> np.ndarray | None:
        """The pose in the world for a table at X_WT (None when withheld)."""
        return None if self.X_TB is None else np.asarray(X_WT, dtype=float) @ self.X_TB


@dataclass(frozen=True)
class PerceptionIssue:
    """Something perception saw but could not turn into a trustworthy block.

    A `not_flat` issue carries the block's 6-DoF fit in `pose_3d` (a `TiltedBlockPose`)
    when the detector's `tilted.enabled` is on.
    """

    kind: str
    message: str
    x: float = float("nan")
    y: float = float("nan")
    pose_3d: TiltedBlockPose | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Detections:
    """All blocks found in one or more views, and the issues met on the way."""

    blocks: tuple[BlockDetection, ...] = ()
    issues: tuple[PerceptionIssue, ...] = ()
    time_s: float = 0.0

    def by_piece(self) -> dict[str, BlockDetection]:
        return {b.piece: b for b in self.blocks}

    def issue_kinds(self) -> set[str]:
        return {i.kind for i in self.issues}

    def tilted(self) -> tuple[TiltedBlockPose, ...]:
        """The 6-DoF fits of the `not_flat` blocks (every status)."""
        return tuple(i.pose_3d for i in self.issues if i.kind == "not_flat" and i.pose_3d is not None)

    def layout(self, **layout_options) -> Layout:
        """A planner `Layout` of the detected blocks (target pose from the options)."""
        return Layout(tuple(b.block_pose() for b in self.blocks), **layout_options)


@dataclass(frozen=True)
class TargetObservation:
    """A target shape seen on the table: the cells seen filled, the cells no view
    settled, and the shapes the pieces could make of them.

    Cells are integer cells (i, j, k) of the assembly's box grid: cell (i, j, k) is the
    unit cube [i, i+1] x [j, j+1] x [k, k+1] (in units) of the box frame S, whose pose
    in the table frame is `X_TS` (origin at the box corner on the table, x along the
    box's yaw, z up) and whose size is `box_cells` cells (`box_size` metres): map a
    cell to the world with `cell_centres_T()` and X_WT.

    `cells` holds only cells with evidence: a face of the cell seen by some view (and
    no view seeing through it). `unobservable` holds the cells of the box no view saw
    filled or empty. When the seen cells are fewer than the pieces' cells, the
    `completions` are the subsets of `unobservable` that, added to `cells`, give a
    shape the piece set can build (enumerated up to `TargetDetectorConfig` bounds;
    `completions_complete` says whether the list is exhaustive). `shape` is the Shape
    when exactly one completion is possible (`inferred` then lists the unobservable
    cells it fills), else None with `message` saying why; `unknown` are the cells
    still undecided (filled in some completions, empty in others, or all of
    `unobservable` when the enumeration was cut short).
    """

    cells: tuple[tuple[int, int, int], ...]
    unobservable: tuple[tuple[int, int, int], ...]
    x: float
    y: float
    yaw: float
    shape: object | None = None
    message: str = ""
    issues: tuple[PerceptionIssue, ...] = field(default=())
    X_TS: np.ndarray = field(default_factory=lambda: np.eye(4), compare=False)
    box_cells: tuple[int, int, int] = (0, 0, 0)
    unit: float = DEFAULT_UNIT
    completions: tuple[tuple[tuple[int, int, int], ...], ...] = ()
    completions_complete: bool = True

    @property
    def exact(self) -> bool:
        """True when the cells are determined: `shape` is the one shape the views and
        the piece set allow (cells seen, and those inferred from the piece count)."""
        return self.shape is not None and not self.unknown

    @property
    def inferred(self) -> tuple[tuple[int, int, int], ...]:
        """Unobservable cells every completion fills (deduced, not seen)."""
        if not self.completions or not self.completions_complete:
            return ()
        common = set(self.completions[0]).intersection(*map(set, self.completions[1:]))
        return tuple(sorted(common))

    @property
    def unknown(self) -> tuple[tuple[int, int, int], ...]:
        """Cells still undecided: filled in some completions and empty in others."""
        if not self.completions_complete:
            return self.unobservable
        if not self.completions:
            return () if self.shape is not None else self.unobservable
        union = set().union(*map(set, self.completions))
        return tuple(sorted(union - set(self.inferred)))

    @property
    def filled(self) -> tuple[tuple[int, int, int], ...]:
        """The cells seen plus the cells inferred (all of the shape when `exact`)."""
        return tuple(sorted(set(self.cells) | set(self.inferred)))

    @property
    def box_size(self) -> tuple[float, float, float]:
        """The box's size in metres (x, y along the box axes, z up)."""
        return tuple(float(n * self.unit) for n in self.box_cells)

    def cell_centres_T(self, cells=None) -> np.ndarray:
        """(n, 3) table-frame centres of `cells` (default: `filled`)."""
        c = np.array(self.filled if cells is None else cells, dtype=float).reshape(-1, 3)
        p_S = (c + 0.5) * self.unit
        return p_S @ self.X_TS[:3, :3].T + self.X_TS[:3, 3]
