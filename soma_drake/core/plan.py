"""The plan's data types: `Move`, `AssemblyPlan`, `PlanStats` and their JSON.

Kept apart from the search (`core/planner.py`): the motion layer, the systems and the
command line read and write plans without importing the planner. Frames follow
`core/poses.py` and `core/grippers.py`: every pose is X_TG of the grasp frame G (or
X_TB of a block) in the table frame T; the block is held rigidly in the pad frame
P = G * Trans(finger_offset, 0, 0) * Ry(tilt).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from soma_drake.core.layout import BlockPose, Layout
from soma_drake.core.shapes import Shape
from soma_drake.core.solver import Placement
from soma_drake.errors import PlanningError

#: What a plan's move does: onto a spot of its own before planning, onto the re-grasp
#: spot, or into the target. (The closed loop also makes "plow" moves that tip a tilted
#: block over, `core.righting`; a plan never holds them.)
MOVE_KINDS = ("preposition", "regrasp", "place")


@dataclass(frozen=True, eq=False)
class Move:
    """One pick and place of one block.

    The block is held rigidly in the pad frame P = G * Trans(finger_offset, 0, 0) *
    Ry(tilt): X_TB = X_TG * Trans(finger_offset, 0, 0) * Ry(tilt) * X_PB at pickup and
    at release. `kind`: "place" into the target, "regrasp" onto the re-grasp spot (the
    next move takes it from there), "preposition" onto a spot of its own; "plow": G goes
    down at pickup_X_TG with the fingers closed and pushes to release_X_TG (no grasp).
    """

    piece: str
    kind: str
    pickup_X_TG: np.ndarray
    pickup_tilt: float
    release_X_TG: np.ndarray
    release_tilt: float
    width: float
    opening: float
    cost: float
    X_PB: np.ndarray
    pickup_pose: BlockPose  # the block on the table before the move
    release_label: int  # orientation label of the block's body frame after release
    release_X_TB: np.ndarray  # the block's pose after release
    cells: tuple = ()  # target shape cells it fills ("place" only)
    release_pose: BlockPose | None = None  # its table pose after a "regrasp"/"preposition"

    @property
    def lateral(self) -> bool:
        """True when the release is lateral (the block turned ±90° about the finger axis)."""
        R_TP = self.release_X_TG[:3, :3] @ _ry(self.release_tilt)
        return abs(R_TP[2, 2]) < 0.5

    def describe(self) -> str:
        p = self.pickup_X_TG[:3, 3]
        r = self.release_X_TG[:3, 3]
        tilt = f" tilt {math.degrees(self.pickup_tilt):+.0f}->{math.degrees(self.release_tilt):+.0f} deg" \
            if (self.pickup_tilt or self.release_tilt) else ""
        how = "lateral" if self.lateral else "vertical"
        return (f"{self.kind:<11} {self.piece}: pick ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) -> "
                f"release ({r[0]:.3f}, {r[1]:.3f}, {r[2]:.3f}) {how}, width {self.width * 1e3:.0f} mm"
                f"{tilt}, cost {self.cost:.0f}")

    def to_json(self) -> dict:
        d = {
            "piece": self.piece, "kind": self.kind,
            "pickup_X_TG": self.pickup_X_TG.tolist(), "pickup_tilt": self.pickup_tilt,
            "release_X_TG": self.release_X_TG.tolist(), "release_tilt": self.release_tilt,
            "width": self.width, "opening": self.opening, "cost": self.cost,
            "X_PB": self.X_PB.tolist(), "pickup_pose": self.pickup_pose.to_json(),
            "release_label": self.release_label, "release_X_TB": self.release_X_TB.tolist(),
            "cells": [list(c) for c in self.cells],
        }
        if self.release_pose is not None:
            d["release_pose"] = self.release_pose.to_json()
        return d

    @staticmethod
    def from_json(d) -> "Move":
        if not isinstance(d, dict):
            raise PlanningError(f"plan JSON: a move must be an object, got {type(d).__name__}")
        if d.get("kind") not in MOVE_KINDS:
            raise PlanningError(f"plan JSON: move kind {d.get('kind')!r} is not one of {', '.join(MOVE_KINDS)}")
        try:
            return Move(
                d["piece"], d["kind"], _matrix(d["pickup_X_TG"]), float(d["pickup_tilt"]),
                _matrix(d["release_X_TG"]), float(d["release_tilt"]), float(d["width"]),
                float(d["opening"]), float(d["cost"]), _matrix(d["X_PB"]),
                BlockPose.from_json(d["pickup_pose"]), int(d["release_label"]), _matrix(d["release_X_TB"]),
                tuple(tuple(int(v) for v in c) for c in d.get("cells", [])),
                BlockPose.from_json(d["release_pose"]) if d.get("release_pose") else None)
        except (KeyError, TypeError, ValueError) as e:
            raise PlanningError(f"plan JSON: malformed move ({e})") from None


def _matrix(v) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.shape != (4, 4):
        raise ValueError("a pose must be a 4x4 matrix")
    return a


def _ry(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@dataclass(frozen=True)
class PlanStats:
    """The paper's Table 1-2 rows for one planning run (times in milliseconds).

    Fields that need every solution checked are None unless `analyze` was set.
    """

    strategy: str
    solutions: int
    solve_ms: float
    check_all_ms: float | None = None
    direct_solutions: int | None = None  # solutions with a plan without re-grasps
    first_direct_cost: float | None = None
    first_direct_ms: float | None = None
    best_direct_cost: float | None = None
    mean_direct_cost: float | None = None
    regrasp_ms: float | None = None  # time of the search with re-grasps, if one ran
    total_ms: float = 0.0
    solutions_searched: int = 0
    regrasps: int = 0
    prepositions: int = 0
    solutions_cached: bool = False  # solutions kept from `prepare`: solve_ms ~ 0


@dataclass(frozen=True, eq=False)
class AssemblyPlan:
    """The plan: solution, order, moves and their total cost, with statistics."""

    shape: Shape
    gripper: str
    strategy: str
    layout: Layout
    placements: tuple[Placement, ...]
    sequence: tuple[str, ...]
    moves: tuple[Move, ...]
    cost: float
    stats: PlanStats

    @property
    def regrasps(self) -> int:
        return sum(m.kind == "regrasp" for m in self.moves)

    def describe(self) -> str:
        return "\n".join(f"{i + 1:2d}. {m.describe()}" for i, m in enumerate(self.moves))

    def to_json(self) -> dict:
        return {
            "shape": self.shape.to_json(),
            "gripper": self.gripper,
            "strategy": self.strategy,
            "layout": self.layout.to_json(),
            "placements": [p.to_json() for p in self.placements],
            "sequence": list(self.sequence),
            "moves": [m.to_json() for m in self.moves],
            "cost": self.cost,
            "stats": asdict(self.stats),
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json()) + "\n")

    @staticmethod
    def from_json(data) -> "AssemblyPlan":
        """Reads back what `to_json` wrote (a dict, or a JSON string)."""
        if isinstance(data, str):
            try:
                data = json.loads(data)
            except json.JSONDecodeError as e:
                raise PlanningError(f"plan JSON: not valid JSON ({e.msg})") from None
        try:
            shape = Shape.from_json(data["shape"])
            placements = tuple(
                Placement(p["piece"], int(p["orientation"]), tuple(p["offset"]),
                          tuple(tuple(c) for c in p["cells"])) for p in data["placements"])
            stats = PlanStats(**data["stats"])
            return AssemblyPlan(shape, str(data["gripper"]), str(data["strategy"]),
                                Layout.from_json(data["layout"]), placements, tuple(data["sequence"]),
                                tuple(Move.from_json(m) for m in data["moves"]), float(data["cost"]), stats)
        except (KeyError, TypeError) as e:
            raise PlanningError(f"plan JSON: missing or malformed field ({e})") from None

    @staticmethod
    def load(path: str | Path) -> "AssemblyPlan":
        try:
            return AssemblyPlan.from_json(Path(path).read_text())
        except OSError as e:
            raise PlanningError(f"{path}: cannot read plan ({e})") from None
