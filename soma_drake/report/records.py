"""Per-motion records of a run and the time split per block (the paper's Tables 1-2).

Every played motion becomes a `MotionRecord` (label, kind, piece, start and end in simulation
time, its phases). The split puts each second of a motion into one category:

* a "place" motion: **grasp** = from the descent (`descend`) before the (first) `close` phase
  to the end of the `lift` after it; **move** = from there to the end of the (last) `open` phase
  (transit, tilt, lower, open); **return** = the rest (the approach from where the arm was,
  the retreat after the release) — the unloaded travel back to the blocks;
* "regrasp", "preposition", "plow" motions: **regrasp** (the paper's extra time for
  re-grasping and initial repositioning);
* "home": **return**; "survey": **survey**; anything else: **other**.

A motion's seconds go to the block it carries (`piece`; from its attachments when not given).
Time between motions is **idle**. So grasp + move + return + regrasp + survey + other + idle is
the simulated assembly time.

The closed loop's split (`report.loop_split`) adds **perception** and **recovery** and carries
its own categories in the `TimeSplit` (`categories`, `block_categories`); the open loop's
split keeps the ones above.
"""

from __future__ import annotations

import dataclasses as dc
import logging
from typing import Iterable, Sequence

from soma_drake.motion.timed_motion import Phase

log = logging.getLogger(__name__)

#: Categories of the split, in plotting order.
CATEGORIES = ("grasp", "move", "return", "regrasp", "survey", "other")
#: The categories a block's row of the table and the plot shows.
BLOCK_CATEGORIES = ("grasp", "move", "return", "regrasp")
#: The closed loop's categories (see `report.loop_split`): survey motions count as perception.
LOOP_CATEGORIES = ("grasp", "move", "return", "regrasp", "perception", "recovery", "other")
LOOP_BLOCK_CATEGORIES = ("grasp", "move", "return", "regrasp", "perception", "recovery")
_KIND_CATEGORY = {"regrasp": "regrasp", "preposition": "regrasp", "plow": "regrasp", "home": "return",
                  "survey": "survey"}
_EPS = 1e-9
#: Phase names of the vertical moves down to and up from a pickup.
_DESCENTS = {"descend", "descent", "lower"}
_LIFTS = {"lift", "ascend", "raise"}


@dc.dataclass(frozen=True)
class MotionRecord:
    """One motion as it ran: simulation times t_start, t_end (s); phases in the motion's own
    time (0 at its start), as `TimedMotion.phases`."""

    label: str
    kind: str
    piece: str | None
    move_index: int | None
    t_start: float
    t_end: float
    phases: tuple[Phase, ...] = ()
    path_length: float = 0.0

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    def to_json(self) -> dict:
        return {"label": self.label, "kind": self.kind, "piece": self.piece, "move_index": self.move_index,
                "t_start_s": self.t_start, "t_end_s": self.t_end, "path_length_m": self.path_length,
                "phases": [{"name": p.name, "t0_s": p.t0, "t1_s": p.t1} for p in self.phases]}


def records_from_schedule(schedule: Iterable, until: float | None = None) -> list[MotionRecord]:
    """Records of the controller's schedule (`ScheduledMotion`s); motions not finished by
    `until` (simulation time) are cut there, those not started are left out."""
    records = []
    for sm in schedule:
        m = sm.motion
        t_end = sm.t_start + m.duration
        if until is not None:
            if sm.t_start >= until:
                continue
            t_end = min(t_end, until)
        piece = m.attachments[0].piece if m.attachments else None
        records.append(MotionRecord(m.label, m.kind, piece, m.move_index, sm.t_start, t_end, tuple(m.phases),
                                    m.path_length))
    return records


def _find(phases: Sequence[Phase], name: str, last: bool = False) -> Phase | None:
    hits = [p for p in phases if p.name == name]
    return (hits[-1] if last else hits[0]) if hits else None


def split_motion(record: MotionRecord) -> dict[str, float]:
    """Seconds of one motion per category (they sum to its duration)."""
    duration = max(record.duration, 0.0)
    category = _KIND_CATEGORY.get(record.kind)
    if category is not None:
        return {category: duration}
    if record.kind != "place":
        return {"other": duration}
    close, release = _find(record.phases, "close"), _find(record.phases, "open", last=True)
    if close is None or release is None or release.t0 < close.t1 - _EPS:
        log.warning("time split: %s has no close ... open phases; counted as 'other'", record.label)
        return {"other": duration}
    descents = [p for p in record.phases if p.name in _DESCENTS and p.t1 <= close.t0 + _EPS]
    lifts = [p for p in record.phases if p.name in _LIFTS and p.t0 >= close.t1 - _EPS and p.t1 <= release.t0 + _EPS]
    g0 = descents[-1].t0 if descents else close.t0
    g1 = lifts[0].t1 if lifts else close.t1
    end = min(release.t1, duration)
    grasp = max(0.0, min(g1, duration) - g0)
    move = max(0.0, end - min(g1, duration))
    return {"grasp": grasp, "move": move, "return": max(0.0, duration - grasp - move)}


@dc.dataclass(frozen=True)
class TimeSplit:
    """The split of a run: per block (in the order the blocks were first handled), totals
    per category, idle time, and the assembly time they add up to. `categories` are the
    total's (they and idle sum to the assembly time), `block_categories` a block row's."""

    blocks: tuple[tuple[str, dict[str, float]], ...]  # (piece, {category: s})
    total: dict[str, float]
    idle: float
    assembly_time: float
    categories: tuple[str, ...] = CATEGORIES
    block_categories: tuple[str, ...] = BLOCK_CATEGORIES

    def average(self) -> dict[str, float]:
        """Mean grasp / move / return seconds per placed block (Table 1-2 rows) and the
        total regrasp seconds (the tables' "extra time")."""
        placed = [c for _, c in self.blocks if c.get("grasp", 0.0) > 0.0]
        n = max(len(placed), 1)
        out = {k: sum(c.get(k, 0.0) for c in placed) / n for k in ("grasp", "move", "return")}
        out["regrasp_total"] = self.total.get("regrasp", 0.0)
        return out

    def to_json(self) -> dict:
        out = {
            "categories": list(self.categories),
            "per_block": [{"piece": piece, **{f"{k}_s": c.get(k, 0.0) for k in self.block_categories}}
                          for piece, c in self.blocks],
            "average_per_block": {f"{k}_s": v for k, v in self.average().items()},
            "total": {**{f"{k}_s": self.total.get(k, 0.0) for k in self.categories}, "idle_s": self.idle},
            "assembly_time_s": self.assembly_time,
        }
        if self.block_categories != BLOCK_CATEGORIES:
            out["block_categories"] = list(self.block_categories)
        return out


def time_split(records: Sequence[MotionRecord], t0: float = 0.0, t1: float | None = None) -> TimeSplit:
    """The split of the records over [t0, t1] (t1 default: the end of the last record)."""
    records = sorted(records, key=lambda r: r.t_start)
    t1 = max([r.t_end for r in records], default=t0) if t1 is None else t1
    blocks: dict[str, dict[str, float]] = {}
    total = {k: 0.0 for k in CATEGORIES}
    busy, cursor = 0.0, t0
    for r in records:
        parts = split_motion(r)
        for k, v in parts.items():
            total[k] += v
        if r.piece is not None:
            acc = blocks.setdefault(r.piece, {})
            for k, v in parts.items():
                acc[k] = acc.get(k, 0.0) + v
        start, end = max(r.t_start, cursor), min(r.t_end, t1)
        busy += max(0.0, end - start)
        cursor = max(cursor, r.t_end)
    return TimeSplit(tuple(blocks.items()), total, max(0.0, (t1 - t0) - busy), t1 - t0)
