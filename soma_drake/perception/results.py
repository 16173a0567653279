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


@dataclass(frozen=True)
class PerceptionIssue:
    """Something perception saw but could not turn into a trustworthy block."""

    kind: str
    message: str
    x: float = float("nan")
    y: float = float("nan")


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

    def layout(self, **layout_options) -> Layout:
        """A planner `Layout` of the detected blocks (target pose from the options)."""
        return Layout(tuple(b.block_pose() for b in self.blocks), **layout_options)


@dataclass(frozen=True)
class TargetObservation:
    """A target shape seen on the table: its cells and what could not be seen.

    `cells` are integer cells in the observed assembly's box frame (x along the box's
    yaw, z up from the table), normalised to start at 0. `unobservable` lists cells
    assumed filled (they lie under an observed cell and no view saw into them);
    `shape` is the validated `Shape` when the cells fit the piece set, else None with
    `message` saying why.
    """

    cells: tuple[tuple[int, int, int], ...]
    unobservable: tuple[tuple[int, int, int], ...]
    x: float
    y: float
    yaw: float
    shape: object | None = None
    message: str = ""
    issues: tuple[PerceptionIssue, ...] = field(default=())

    @property
    def exact(self) -> bool:
        """True when every cell was observed (nothing assumed) and the shape is valid."""
        return self.shape is not None and not self.unobservable
