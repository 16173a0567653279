"""The closed loop's time split and recovery entries, from the planner's state timeline.

The open loop's split (`records.time_split`) sorts each played motion into grasp / move /
return / re-grasp / survey / other. The closed loop also perceives and recovers, and the
split shows both (issue 10 item 6), every simulated second in exactly one category:

* **perception**: the survey and look motions (the arm driving to a camera pose and back),
  the time the arm stands still at a view pose until its capture is answered (from the
  `DetectionLog`), and any other idle time while the planner is in OBSERVE_TARGET,
  SURVEY_BLOCKS or VERIFY (the look at a placed block);
* **recovery**: the moves a recovery added -- walking through the moves made in order, a
  move of a (piece, kind) beyond the number the first plan had of it (a block taken out of
  the build, re-placed, or re-grasped again) -- and idle time in RECOVER. A re-made move
  that only replaces a planned one (the block picked from where it was seen again) is not
  extra time: it counts as that move's grasp / move / return;
* grasp / move / return / re-grasp / other as in the open loop; **idle** the rest.

Per block: a view above a block ("closeup_V", "look V"), the VERIFY of its move and the
moves carrying it belong to that block; the overview, the way home and the final look
belong to the run only (`total`). The planner is read, never changed: its `timeline`
(t, state, note), `recoveries`, the plan it made first and the moves it made.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Iterable, Mapping, Sequence

from soma_drake.report.records import (LOOP_BLOCK_CATEGORIES, LOOP_CATEGORIES, MotionRecord, TimeSplit,
                                       split_motion)

_EPS = 1e-9
#: Planner states whose idle time is perception (the arm waits while the planner looks).
PERCEPTION_STATES = ("OBSERVE_TARGET", "SURVEY_BLOCKS", "VERIFY")
_CARRYING = ("place", "regrasp", "preposition", "plow")


def viewed_piece(name: str, pieces: Iterable[str]) -> str | None:
    """The piece a view or viewing motion is of: "survey closeup_V", "closeup_V_side2" and
    "look V" are of V; "survey overview", "survey done" of none."""
    name = name.removeprefix("survey ")
    for head in ("closeup_", "look "):
        if name.startswith(head):
            rest = name[len(head):]
            hits = [p for p in pieces if rest == p or rest.startswith(p + "_")]
            return max(hits, key=len) if hits else None
    return None


def state_intervals(timeline: Sequence, t_end: float) -> list[tuple[float, float, str, str]]:
    """(t0, t1, state, note) of the planner's timeline: each state holds until the next entry."""
    out = []
    for i, (t, state, note) in enumerate(timeline):
        t1 = timeline[i + 1][0] if i + 1 < len(timeline) else max(t_end, t)
        out.append((float(t), float(t1), state, note))
    return out


def recovery_motions(records: Sequence[MotionRecord], plan_moves: Sequence, made: Sequence) -> set[int]:
    """Indices (into `records`) of the motions a recovery added: a (piece, kind) move made
    more often than the first plan has it (see the module docstring)."""
    planned = Counter((m.piece, m.kind) for m in plan_moves)
    seen: Counter = Counter()
    extra_moves = set()
    for i, m in enumerate(made):
        seen[(m.piece, m.kind)] += 1
        if seen[(m.piece, m.kind)] > planned[(m.piece, m.kind)]:
            extra_moves.add(i)
    return {k for k, r in enumerate(records) if r.move_index is not None and r.move_index in extra_moves}


def _piece_of(record: MotionRecord, made: Sequence, pieces: Sequence[str]) -> str | None:
    if record.move_index is not None and 0 <= record.move_index < len(made):
        return made[record.move_index].piece
    return record.piece if record.piece is not None else viewed_piece(record.label, pieces)


def _culprit(text: str) -> str:
    """The piece a planner error names first ("V 12.3 mm / 0.0 deg from ...")."""
    return text.split(" ", 1)[0] if text else ""


def loop_time_split(records: Sequence[MotionRecord], timeline: Sequence, *, plan_moves: Sequence, made: Sequence,
                    pieces: Sequence[str], captures: Sequence = (), t0: float = 0.0,
                    t1: float | None = None) -> TimeSplit:
    """The closed loop's split over [t0, t1] (see the module docstring). `captures`: the
    `DetectionLog`'s (depth perception), `pieces`: the piece names of the run."""
    records = sorted(records, key=lambda r: r.t_start)
    t1 = max([r.t_end for r in records], default=t0) if t1 is None else t1
    pieces = list(pieces)
    extra = recovery_motions(records, plan_moves, made)
    total = {k: 0.0 for k in LOOP_CATEGORIES}
    blocks: dict[str, dict[str, float]] = {}
    order: list[str] = []  # pieces by their first carrying motion, then by first mention

    def add(piece, category, seconds):
        if seconds <= 0.0:
            return
        total[category] += seconds
        if piece is not None:
            acc = blocks.setdefault(piece, {})
            acc[category] = acc.get(category, 0.0) + seconds

    # The motions.
    busy, cursor, gaps = 0.0, t0, []
    for k, r in enumerate(records):
        start, end = max(r.t_start, cursor, t0), min(r.t_end, t1)
        if start > cursor + _EPS:
            gaps.append((cursor, min(start, t1)))
        piece = _piece_of(r, made, pieces)
        if r.kind in _CARRYING and piece is not None and piece not in order:
            order.append(piece)
        if k in extra:
            parts = {"recovery": r.duration}
        elif r.kind == "survey":
            parts = {"perception": r.duration}
        else:
            parts = split_motion(r)
            if "survey" in parts:
                parts["perception"] = parts.pop("survey")
        scale = max(0.0, end - start) / r.duration if r.duration > _EPS else 0.0  # cut at t1 / overlaps
        for category, seconds in parts.items():
            add(piece, category, seconds * scale)
        busy += max(0.0, end - start)
        cursor = max(cursor, r.t_end)
    if cursor < t1 - _EPS:
        gaps.append((cursor, t1))

    # The time between motions: perception or recovery where the planner was looking or
    # re-planning (windows in priority order), idle otherwise.
    windows = []  # (t0, t1, category, piece)
    for c in captures:
        if getattr(c, "done", False):
            before = [r.t_end for r in records if r.t_end <= c.t_capture + _EPS]
            windows.append((max(before, default=c.t_capture), c.t_done, "perception", viewed_piece(c.name, pieces)))
    for a, b, state, note in state_intervals(timeline, t1):
        if state in PERCEPTION_STATES:
            piece = None
            if state == "VERIFY":  # note: "move N (kind piece)"
                words = note.rstrip(")").split()
                piece = words[-1] if words and words[-1] in pieces else None
            windows.append((a, b, "perception", piece))
        elif state == "RECOVER":
            windows.append((a, b, "recovery", _culprit(note.split(": ", 1)[-1])))
    idle = 0.0
    for a, b in gaps:
        cuts = sorted({a, b, *(x for w in windows for x in w[:2] if a < x < b)})
        for u, v in zip(cuts, cuts[1:]):
            mid = 0.5 * (u + v)
            hit = next((w for w in windows if w[0] - _EPS <= mid <= w[1] + _EPS), None)
            if hit is None:
                idle += v - u
            else:
                add(hit[3] if hit[3] in pieces else None, hit[2], v - u)
    ordered = order + [p for p in blocks if p not in order]
    rows = tuple((p, {k: blocks[p].get(k, 0.0) for k in LOOP_BLOCK_CATEGORIES}) for p in ordered if p in blocks)
    return TimeSplit(rows, total, idle, t1 - t0, LOOP_CATEGORIES, LOOP_BLOCK_CATEGORIES)


def recovery_entries(recoveries: Sequence[Mapping], records: Sequence[MotionRecord], timeline: Sequence, *,
                     plan_moves: Sequence, made: Sequence) -> list[dict]:
    """The planner's recoveries completed for the report: each keeps what the planner
    recorded ("t": when it was detected, "detected": what, "action": what was re-planned,
    "replaced", "taken_out", "moves", "planning_ms") and adds

      piece              the block detected off its pose
      where              where the loop saw it ("before move 2", "after move 3", "final look")
      moves_made         the moves made for it: [{"label", "kind", "piece", "t_start_s", "t_end_s"}]
      back_in_place_t_s  when the planner confirmed that block in its place again (null: never)
      duration_s         sim seconds from the detection to then
      restored_t_s       when every block it moved (it, the re-placed and the taken-out ones) was
                         confirmed in place again; restored_duration_s from the detection
      extra_motion_s     seconds of the moves it added to the plan (the split's "recovery")
    """
    records = sorted(records, key=lambda r: r.t_start)
    extra = recovery_motions(records, plan_moves, made)
    confirmations = [(float(t), note.split(" ", 1)[0]) for t, state, note in timeline
                     if state == "EXECUTE" and (" within " in note or " as planned in the wrist view" in note)]
    # ground truth: "V within 0.91 mm / 0.00 deg"; depth: "V as planned in the wrist view (12201 px)"
    notes = {round(float(t), 4): note for t, state, note in timeline if state == "RECOVER"}
    out = []
    for k, rec in enumerate(recoveries):
        t = float(rec["t"])
        t_next = float(recoveries[k + 1]["t"]) if k + 1 < len(recoveries) else math.inf
        piece = _culprit(rec.get("detected", ""))
        note = notes.get(round(t, 4), "")
        moved = [r for r in records if r.move_index is not None and t - _EPS <= r.t_start < t_next]
        indices = sorted({r.move_index for r in moved})[:int(rec.get("moves", 0))]
        mine = [r for r in moved if r.move_index in indices]

        def confirmed(p, after):
            return next((tc for tc, q in confirmations if q == p and tc >= after - _EPS), None)

        def last_end(p):  # the end of the last of its moves for block p
            return max([r.t_end for r in mine if _piece_of(r, made, []) == p], default=t)

        back = confirmed(piece, last_end(piece))
        group = {piece, *rec.get("replaced", ()), *rec.get("taken_out", ())} - {""}
        ends = [confirmed(p, last_end(p)) for p in group]
        restored = None if not ends or any(e is None for e in ends) else max(ends)
        entry = dict(rec)
        entry.update({
            "piece": piece,
            "where": note.split(": ", 1)[0] if ": " in note else "",
            "moves_made": [{"label": r.label, "kind": r.kind, "piece": _piece_of(r, made, []),
                            "t_start_s": r.t_start, "t_end_s": r.t_end} for r in mine],
            "back_in_place_t_s": back,
            "duration_s": None if back is None else back - t,
            "restored_t_s": restored,
            "restored_duration_s": None if restored is None else restored - t,
            "extra_motion_s": sum(records[i].duration for i in extra if any(records[i] is r for r in mine)),
        })
        out.append(entry)
    return out


__all__ = ["PERCEPTION_STATES", "loop_time_split", "recovery_entries", "recovery_motions", "state_intervals",
           "viewed_piece"]
