"""`report.json` of a simulated assembly, and the run's output directory.

Keys (SI units unless the name says otherwise; null where a figure was not measured):

    success                    bool: every planned block within 2 mm and 2 deg of its pose
    simulated_assembly_time_s  simulation time from the start to the end of the last motion
    wall_time_s                real time of the run
    planning_time_ms           the planner's total time
    path_length_m              grasp-frame path length of all motions
    min_clearance_m            the smallest clearance the verification measured
    tolerance                  {"position_mm", "angle_deg"}
    final_blocks               [{"model", "piece", "X_WB": 4x4}] as the plant has them at the end
    per_block                  [{"model", "piece", "position_error_mm", "angle_error_deg", "ok"}]
    time_split                 {"categories", "per_block": [{"piece", "grasp_s", "move_s", "return_s",
                               "regrasp_s"}], "average_per_block", "total", "assembly_time_s"}; the
                               closed loop's also "perception_s" and "recovery_s" per block and in
                               "total" (no "survey_s": survey motions are perception) and
                               "block_categories" (see report.loop_split)
    motions                    [{"label", "kind", "piece", "move_index", "t_start_s", "t_end_s",
                               "path_length_m", "phases": [{"name", "t0_s", "t1_s"}]}]
    placement_errors           (when the run was monitored by a PlacementLog) per block-carrying
                               motion: the block's in-hand error at grasp and release, its world
                               error after release, opening, retreat and at the end, and the later
                               moves that disturbed it (see report.placement_log)
  plus whatever the caller passes in `extra` (scenario name, shape, gripper, seed, ...); the closed
  loop (`soma_drake.closed_loop`) passes:
    perception, planner_state, planner_error, state_timeline [{"t", "state", "note"}]
    recoveries                 [{"t", "detected", "action", "replaced", "taken_out", "moved_first", "moves",
                               "planning_ms", "piece", "where", "moves_made", "back_in_place_t_s", "duration_s",
                               "restored_t_s", "restored_duration_s", "extra_motion_s"}]
                               (report.loop_split.recovery_entries)
    captures                   the wrist captures (depth): [{"serial", "name", "t_capture_s", "t_done_s",
                               "blocks": [{"piece", "label", "x", "y", "yaw", ...}], "issues"}]
    replay_detections          the outlines drawn into the replay: [{"path", "capture", "piece",
                               "t_show_s", "t_hide_s"}]
    perception_time_s, planning_wall_time_s, motion_wall_time_s   wall time of the planner's parts
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from soma_drake.report.block_errors import (ANGLE_TOLERANCE, POSITION_TOLERANCE, FinalBlock, block_errors)
from soma_drake.report.records import MotionRecord, TimeSplit, time_split

REPORT_NAME = "report.json"
PLOT_NAME = "time_split.png"
REPLAY_NAME = "replay.html"


def build_report(records: Sequence[MotionRecord], final_blocks: Iterable[FinalBlock],
                 planned: Mapping[str, np.ndarray], *, wall_time_s: float, planning_time_ms: float | None,
                 min_clearance_m: float | None, centres: Mapping[str, np.ndarray] | None = None,
                 simulated_assembly_time_s: float | None = None, path_length_m: float | None = None,
                 split: TimeSplit | None = None, extra: Mapping | None = None) -> dict:
    """The report as a JSON-ready dict (see the module docstring)."""
    final_blocks = list(final_blocks)
    errors = block_errors(final_blocks, planned, centres=centres)
    t_end = max([r.t_end for r in records], default=0.0)
    sim_time = t_end if simulated_assembly_time_s is None else simulated_assembly_time_s
    split = split or time_split(records, 0.0, sim_time)
    report = dict(extra or {})
    report.update({
        "success": bool(errors) and all(e.ok for e in errors),
        "simulated_assembly_time_s": float(sim_time),
        "wall_time_s": float(wall_time_s),
        "planning_time_ms": None if planning_time_ms is None else float(planning_time_ms),
        "path_length_m": float(sum(r.path_length for r in records) if path_length_m is None else path_length_m),
        "min_clearance_m": None if min_clearance_m is None else float(min_clearance_m),
        "tolerance": {"position_mm": POSITION_TOLERANCE * 1e3, "angle_deg": math.degrees(ANGLE_TOLERANCE)},
        "final_blocks": [b.to_json() for b in final_blocks],
        "per_block": [e.to_json() for e in errors],
        "time_split": split.to_json(),
        "motions": [r.to_json() for r in records],
    })
    return report


def _json_safe(value):
    """inf / nan -> None (JSON has neither), numpy scalars and arrays -> Python."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_report(out_dir: Path | str, report: Mapping) -> Path:
    """Writes `report.json` into out_dir (made if missing); returns its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / REPORT_NAME
    path.write_text(json.dumps(_json_safe(dict(report)), indent=2, allow_nan=False) + "\n")
    return path


def write_outputs(out_dir: Path | str, report: Mapping, split: TimeSplit | None = None, *, replay=None,
                  title: str = "") -> dict[str, Path]:
    """Writes report.json, time_split.png and (given a MeshcatReplay) replay.html into
    out_dir; returns {"report", "plot"[, "replay"]: path}. `split` defaults to the one the
    report holds."""
    from soma_drake.report.time_split_plot import plot_time_split, split_from_json

    out = Path(out_dir)
    paths = {"report": write_report(out, report)}
    paths["plot"] = plot_time_split(split if split is not None else split_from_json(report["time_split"]),
                                    out / PLOT_NAME, title=title)
    if replay is not None:
        paths["replay"] = replay.save(out / REPLAY_NAME)
    return paths


def write_run(out_dir: Path | str, *, controller, root_context, plant, planned: Mapping[str, np.ndarray],
              wall_time_s: float, planning_time_ms: float | None, min_clearance_m: float | None,
              pieces: Iterable | None = None, unit: float | None = None, replay=None, extra: Mapping | None = None,
              title: str = "", placements=None, split: TimeSplit | None = None) -> tuple[dict, dict[str, Path]]:
    """The whole output stage of a run, from the live simulation objects: the controller's
    schedule (up to the context's time) as records, the blocks read from `plant`, errors at
    the blocks' centres (given `pieces` and `unit`), then report.json, the PNG and the
    replay. `placements` (a PlacementLog that monitored the run) adds "placement_errors";
    `split` replaces the time split of the records (the closed loop's, `report.loop_split`).
    Returns (report, paths)."""
    from soma_drake.report.block_errors import piece_centres, read_final_blocks
    from soma_drake.report.records import records_from_schedule

    records = records_from_schedule(controller.schedule(root_context), until=root_context.get_time())
    final = read_final_blocks(plant, plant.GetMyContextFromRoot(root_context))
    centres = piece_centres(pieces, unit) if pieces is not None and unit is not None else None
    report = build_report(records, final, planned, centres=centres, wall_time_s=wall_time_s,
                          planning_time_ms=planning_time_ms, min_clearance_m=min_clearance_m, extra=extra,
                          split=split)
    if placements is not None:
        report["placement_errors"] = placements.finish(root_context)
    return report, write_outputs(out_dir, report, replay=replay, title=title)
