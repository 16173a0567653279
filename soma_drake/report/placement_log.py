"""Where each block's error comes from: its pose, read from the plant, at checkpoints of every move.

A `PlacementLog` is a `Simulator.set_monitor` callback. From the controller's schedule it
takes, for every motion that carries a block (an `Attachment`), four checkpoints:

* ``start``, ``closing``  the start of the motion and of its ``close`` phase: the block's world
  error against where the plan picks it up (``pickup_world_mm`` ...): a block moved before
  its pickup (by an earlier move, or by the fingers' descent) shows here;
* ``grasped``   the end of the grip (attachment t0): the block's pose in the grasp frame G,
  measured (X_WG of the station's gripper frame, X_WB of the block) against the plan's X_GB;
* ``released``  the start of the opening (attachment t1): in-hand error again (slip or turn
  in transit), and the world error against the planned put-down pose;
* ``opened``    the end of the ``open`` phase: the world error once the fingers let go;
* ``retreated`` the end of the motion: after the retreat.

The planned put-down pose of a motion is X_WG(q_planned(t1)) X_GB(t1) (forward kinematics of
the planned joints and the attachment turned by the fingertip tilt): for a ``place`` motion
this is the plan's release_X_TB, for a re-grasp or pre-positioning the spot it puts the
block down on. At the end of every motion the world error of every block already placed is
recorded too, so that a later move that nudges a block shows as an error jump
(`disturbances`). Errors are at the block's centre (the centroid of its cubes), as in
`block_errors`; angles in degrees, positions in millimetres in the JSON.

The JSON (`placement_errors` in report.json) is a list, one entry per block-carrying motion:
``{"label", "kind", "piece", "block", "grasped": {"in_hand_mm", "in_hand_deg"},
"released": {"in_hand_mm", "in_hand_deg", "world_mm", "world_deg", "dz_mm"},
"opened": {"world_mm", "world_deg", "dz_mm"}, "retreated": {...}, "final": {...} (place motions),
"disturbances": [{"label", "jump_mm", "jump_deg", "world_mm", "world_deg"}]}``.
`dz_mm` is the measured minus planned height of the block's centre (negative: below plan).
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Callable, Mapping

import numpy as np

#: A later move changing a placed block's error by more than this (m / rad) is a disturbance.
JUMP_POSITION = 0.1e-3
JUMP_ANGLE = math.radians(0.1)


def pose_error(X: np.ndarray, X_ref: np.ndarray, centre: np.ndarray) -> tuple[float, float, float, np.ndarray]:
    """(position error m at the centre, angle rad, dz m, dp (3,)) of X against X_ref (4x4)."""
    dp = (X[:3, :3] @ centre + X[:3, 3]) - (X_ref[:3, :3] @ centre + X_ref[:3, 3])
    R = X_ref[:3, :3].T @ X[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    return float(np.linalg.norm(dp)), angle, float(dp[2]), dp


def _world(X, X_ref, c) -> dict:
    e, a, dz, dp = pose_error(X, X_ref, c)
    return {"world_mm": 1e3 * e, "world_deg": math.degrees(a), "dz_mm": 1e3 * dz,
            "dp_mm": (1e3 * dp).tolist()}


@dc.dataclass
class _Checkpoint:
    t: float
    entry: int  # index into the log's entries
    name: str  # grasped, lowering, released, opened, retreated
    X_WG_plan: np.ndarray | None  # the planned grasp frame then (None: a pickup checkpoint)
    X_GB_plan: np.ndarray | None  # the planned in-hand pose then (None once released)


class PlacementLog:
    """Records the checkpoints (see the module docstring) of a controller's schedule.

    `plant` is the station plant, `grasp_frame` its gripper's grasp frame G, `schedule` the
    controller's ScheduledMotions (enqueued before the simulation starts),
    `forward_kinematics(q) -> RigidTransform` the planned X_WG of the arm joints (the
    controller's `player.forward_kinematics`), `planned` {block model: X_WB of its final
    place}, `centres` {piece: p_BC}, `finger_offset` the gripper's (for the tilt turn)."""

    def __init__(self, plant, grasp_frame, schedule, forward_kinematics: Callable, planned: Mapping[str, np.ndarray],
                 centres: Mapping[str, np.ndarray] | None = None, finger_offset: float = 0.0):
        from soma_drake.models.blocks import BODY_NAME

        self._plant, self._frame = plant, grasp_frame
        self._planned = {k: np.asarray(v, dtype=float) for k, v in planned.items()}
        self._centres = dict(centres or {})
        self._bodies = {}
        self.entries: list[dict] = []
        self._targets: list[tuple] = []  # (block, piece, planned put-down X_WB, X_GB at grasp, X_GB at release)
        self._checkpoints: list[_Checkpoint] = []
        self._pickups: list[np.ndarray] = []  # planned X_WB at the grasp, per entry
        self._motion_ends: list[tuple[float, str]] = []
        for sm in schedule:
            m = sm.motion
            self._motion_ends.append((sm.t_end, m.label))
            for a in m.attachments:
                if not plant.HasModelInstanceNamed(a.block):
                    continue
                self._bodies[a.block] = plant.GetBodyByName(BODY_NAME, plant.GetModelInstanceByName(a.block))
                X_GB1 = m.held_X_GB(a.t1, finger_offset)
                X_WB1 = forward_kinematics(m.q.value(m.q.start_time() + a.t1).ravel()).GetAsMatrix4() @ X_GB1
                open_end = next((p.t1 for p in m.phases if p.name == "open" and p.t0 >= a.t1 - 1e-9), a.t1)
                lower = [p.t0 for p in m.phases if p.name == "lower" and a.t0 <= p.t0 <= a.t1]
                lower_start = lower[-1] if lower else a.t1
                k = len(self.entries)
                self.entries.append({"label": m.label, "kind": m.kind, "piece": a.piece, "block": a.block,
                                     "disturbances": []})
                self._targets.append((a.block, a.piece, X_WB1, np.asarray(a.X_GB, dtype=float), X_GB1))
                close_start = next((p.t0 for p in m.phases if p.name == "close" and p.t1 <= a.t0 + 1e-9), a.t0)
                X_WB0 = forward_kinematics(m.q.value(m.q.start_time() + a.t0).ravel()).GetAsMatrix4() @ a.X_GB
                self._pickups.append(np.asarray(X_WB0, dtype=float))
                for t, name in ((0.0, "start"), (close_start, "closing"), (a.t0, "grasped"), (lower_start, "lowering"),
                                (a.t1, "released"), (open_end, "opened"), (m.duration, "retreated")):
                    X_WG_plan = forward_kinematics(m.q.value(m.q.start_time() + t).ravel()).GetAsMatrix4()
                    X_GB_plan = m.held_X_GB(t, finger_offset) if name in ("grasped", "lowering", "released") else None
                    X_WG_plan = X_WG_plan if name not in ("start", "closing") else None
                    self._checkpoints.append(_Checkpoint(sm.t_start + t, k, name, X_WG_plan, X_GB_plan))
        self._checkpoints.sort(key=lambda c: c.t)
        self._next = 0
        self._next_end = 0
        self._placed: dict[str, tuple[int, np.ndarray]] = {}  # block -> (entry, last measured X_WB)

    def _centre(self, piece: str) -> np.ndarray:
        return np.asarray(self._centres.get(piece, np.zeros(3)), dtype=float)

    def _X_WB(self, context, block: str) -> np.ndarray:
        return self._bodies[block].EvalPoseInWorld(context).GetAsMatrix4()

    def _record(self, context, cp: _Checkpoint) -> None:
        block, piece, X_WB1, X_GB0, X_GB1 = self._targets[cp.entry]
        entry = self.entries[cp.entry]
        c = self._centre(piece)
        X_WB = self._X_WB(context, block)
        rec: dict = {"t_s": float(context.get_time())}
        if cp.X_WG_plan is None:  # before the grasp: where the block is against where the plan picks it up
            w = _world(X_WB, self._pickups[cp.entry], c)
            rec.update({f"pickup_{k}": v for k, v in w.items()})
            entry[cp.name] = rec
            return
        X_WG = self._frame.CalcPoseInWorld(context).GetAsMatrix4()
        e, a, _, dp = pose_error(X_WG, cp.X_WG_plan, np.zeros(3))
        rec.update(arm_mm=1e3 * e, arm_deg=math.degrees(a), arm_dp_mm=(1e3 * dp).tolist())
        if cp.X_GB_plan is not None:
            X_GB = np.linalg.inv(X_WG) @ X_WB
            e, a, _, dp = pose_error(X_GB, cp.X_GB_plan, c)
            rec.update(in_hand_mm=1e3 * e, in_hand_deg=math.degrees(a), in_hand_dp_mm=(1e3 * dp).tolist())
        if cp.name not in ("grasped", "lowering"):
            rec.update(_world(X_WB, X_WB1, c))
        entry[cp.name] = rec
        if cp.name == "retreated":
            self._placed[block] = (cp.entry, X_WB)

    def _check_disturbances(self, context, label: str) -> None:
        for block, (k, X_last) in list(self._placed.items()):
            if self.entries[k]["label"] == label:
                continue
            X_WB = self._X_WB(context, block)
            piece = self.entries[k]["piece"]
            e, a, _, _ = pose_error(X_WB, X_last, self._centre(piece))
            if e > JUMP_POSITION or a > JUMP_ANGLE:
                self.entries[k]["disturbances"].append(
                    {"label": label, "jump_mm": 1e3 * e, "jump_deg": math.degrees(a),
                     **_world(X_WB, self._targets[k][2], self._centre(piece))})
            self._placed[block] = (k, X_WB)

    def monitor(self, root_context) -> None:
        """Call after every simulator step (see `chain_monitors`); records what is due."""
        context = self._plant.GetMyContextFromRoot(root_context)
        t = root_context.get_time() + 1e-9
        while self._next < len(self._checkpoints) and self._checkpoints[self._next].t <= t:
            self._record(context, self._checkpoints[self._next])
            self._next += 1
        while self._next_end < len(self._motion_ends) and self._motion_ends[self._next_end][0] <= t:
            self._check_disturbances(context, self._motion_ends[self._next_end][1])
            self._next_end += 1

    def finish(self, root_context) -> list[dict]:
        """Records what is left at the end and every block's final world error (against
        its last put-down); returns the entries (JSON-ready)."""
        self.monitor(root_context)
        context = self._plant.GetMyContextFromRoot(root_context)
        self._check_disturbances(context, "settle")
        last = {}
        for k, (block, _, _, _, _) in enumerate(self._targets):
            last[block] = k
        for block, k in last.items():
            piece = self.entries[k]["piece"]
            self.entries[k]["final"] = _world(self._X_WB(context, block), self._targets[k][2], self._centre(piece))
        return self.entries


def chain_monitors(*monitors: Callable) -> Callable:
    """One Simulator monitor calling each of `monitors` (the first non-DidNothing status
    wins; None counts as DidNothing)."""
    from pydrake.systems.framework import EventStatus

    def _monitor(root_context):
        status = EventStatus.DidNothing()
        for m in monitors:
            s = m(root_context)
            if s is not None and s.severity() != EventStatus.Severity.kDidNothing and \
                    status.severity() == EventStatus.Severity.kDidNothing:
                status = s
        return status

    return _monitor


def summarize(entries: list[dict]) -> list[str]:
    """One line per block-carrying motion: in-hand error at grasp and release, world error at
    release, after opening, after retreat, final, and the moves that disturbed it."""
    lines = []
    for e in entries:
        g, w, r, o, q = (e.get(k, {}) for k in ("grasped", "lowering", "released", "opened", "retreated"))
        f = e.get("final")
        nan = math.nan
        s0, c0 = e.get("start", {}), e.get("closing", {})
        line = (f"{e['label']:<28} pickup {s0.get('pickup_world_mm', nan):5.2f}>{c0.get('pickup_world_mm', nan):5.2f} mm"
                f" | hand {g.get('in_hand_mm', nan):5.2f}>{w.get('in_hand_mm', nan):5.2f}>"
                f"{r.get('in_hand_mm', nan):5.2f} mm {g.get('in_hand_deg', nan):4.2f}>{w.get('in_hand_deg', nan):4.2f}>"
                f"{r.get('in_hand_deg', nan):4.2f} deg | arm {w.get('arm_mm', nan):4.2f}>{r.get('arm_mm', nan):4.2f} mm "
                f"| world "
                f"rel {r.get('world_mm', math.nan):5.2f} open {o.get('world_mm', math.nan):5.2f} "
                f"ret {q.get('world_mm', math.nan):5.2f} mm {q.get('world_deg', math.nan):4.2f} deg "
                f"(dz {q.get('dz_mm', math.nan):+5.2f})")
        if f is not None:
            line += f" | final {f['world_mm']:5.2f} mm {f['world_deg']:4.2f} deg"
        for d in e["disturbances"]:
            line += f"\n{'':<30}{d['label']}: +{d['jump_mm']:.2f} mm {d['jump_deg']:.2f} deg -> {d['world_mm']:.2f} mm"
        lines.append(line)
    return lines


def main(argv=None) -> int:
    """`python -m soma_drake.report.placement_log REPORT.json ...`: the summary lines of the
    placement_errors of each report."""
    import json
    import sys

    for path in (sys.argv[1:] if argv is None else argv):
        report = json.loads(open(path).read())
        print(f"{path}: {report.get('shape')} {report.get('gripper')} seed {report.get('seed')}, "
              f"success {report.get('success')}")
        for line in summarize(report.get("placement_errors", [])):
            print("  " + line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
