"""The closed loop as one Diagram: station -> perception -> PlannerSystem -> controller -> station.

`make_closed_loop(scenario, perception)` wires the simulated station, the perception for
the chosen mode (ground truth: the plant's `body_poses`; depth: the wrist camera through
`TriggeredPerception`), the `PlannerSystem` state machine and the `MotionController`, and
returns a `ClosedLoop` with the diagram, its simulator and the systems whose ports matter.
`run_closed_loop` simulates it until the planner is done (or failed) and the arm is home,
then writes the same outputs as the open loop (`report.json`, the time-split PNG, the
Meshcat replay) plus the planner's state timeline, its recoveries (what was detected, what
was done, how long it took: `report.loop_split.recovery_entries`), the wrist captures, a time
split with perception and recovery (`report.loop_split`) and, with depth perception, the
detected blocks' outlines in the replay (`report.detection_overlay`).
"""

from __future__ import annotations

import dataclasses as dc
import logging
import time
from pathlib import Path

from pydrake.systems.framework import DiagramBuilder

from soma_drake.errors import ConfigError

log = logging.getLogger(__name__)

#: The loop's perception modes (`python -m soma_drake.sim --perception`); "none" is the open loop.
CLOSED_LOOP_MODES = ("ground_truth", "depth", "rgb+depth")
#: Simulated time after the planner finished and the arm is home, for the blocks to settle, s.
SETTLE_TIME = 0.5


@dc.dataclass
class ClosedLoop:
    """The built loop: diagram, simulator and the systems a run reads."""

    diagram: object
    simulator: object
    station: object
    controller: object
    planner: object
    perception: object | None
    mode: str
    detection_log: object | None = None  # report.DetectionLog of the wrist captures (depth)

    def planner_state(self, root_context=None):
        root = root_context or self.simulator.get_context()
        return self.planner.state(self.planner.GetMyContextFromRoot(root))

    def status(self, root_context=None):
        root = root_context or self.simulator.get_context()
        return self.planner.GetOutputPort("status").Eval(self.planner.GetMyContextFromRoot(root))


def _camera_offset(station, scenario):
    """X_GC: the wrist camera in the grasp frame, read from the station at its default context."""
    from soma_drake.station.sim_station import GRIPPER, station_plant

    context = station.CreateDefaultContext()
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(context)
    grasp = plant.GetFrameByName("grasp", plant.GetModelInstanceByName(GRIPPER))
    X_WG = grasp.CalcPoseInWorld(pc)
    return X_WG.inverse() @ station.GetOutputPort("cam_wrist.X_WC").Eval(context)


def make_closed_loop(scenario, perception: str = "ground_truth", *, meshcat=None, strategy: str = "first",
                     planner_options: dict | None = None) -> ClosedLoop:
    """The whole loop in one Diagram (see the module doc). `perception`: ground_truth, depth
    or rgb+depth (depth with the colour image as a cross-check of each block's type).
    `planner_options` go to the PlannerSystem; with `target="observe"` the planner observes
    the target from the scenario's example assembly (`target_model`, which must be set):
    from the plant's mock-up bodies (ground truth) or with the wrist camera, the
    perception's `target` output wired to the planner."""
    from soma_drake.station.sim_station import make_simulator, make_station, scenario_up_axes, station_plant
    from soma_drake.systems.controller import connect_to_station, make_motion_controller
    from soma_drake.systems.planner_system import PlannerSystem, block_body_indices

    if perception not in CLOSED_LOOP_MODES:
        raise ConfigError(f"closed loop: perception {perception!r} is not one of {', '.join(CLOSED_LOOP_MODES)}")
    depth = perception != "ground_truth"
    if not depth:
        scenario = dc.replace(scenario, cameras={})  # nothing renders
    elif "cam_wrist" not in scenario.cameras:
        raise ConfigError(f"closed loop: --perception {perception} needs the scenario's wrist camera 'cam_wrist'")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(scenario, meshcat=meshcat,
                                                             block_up_axes=scenario_up_axes(scenario, strategy)))
    controller = builder.AddNamedSystem("controller", make_motion_controller(scenario, limits=scenario.arm_limits))
    connect_to_station(builder, controller, station)
    plant = station_plant(station)
    options = dict(planner_options or {})
    if options.get("target", "given") == "observe":
        if not scenario.target_model:
            raise ConfigError("closed loop: observing the target needs the example assembly on the table "
                              "(the scenario's target_model [x, y, yaw])")
        if depth:
            options.setdefault("target_centre", tuple(scenario.target_model[:2]))
        else:
            options.setdefault("target_bodies", block_body_indices(plant, scenario.piece_set(), prefix="target"))
    percept = detection_log = None
    if depth:
        from soma_drake.perception.target_shape import TargetDetectorConfig
        from soma_drake.station.wrist_capture import wrist_intrinsics
        from soma_drake.systems.triggered_perception import TriggeredPerception

        options.setdefault("X_GC", _camera_offset(station, scenario))
        robot = [plant.GetModelInstanceByName(n) for n in (scenario.arm, "gripper")]
        labels = sorted(int(b) for m in robot for b in plant.GetBodyIndices(m))
        percept = builder.AddNamedSystem("perception", TriggeredPerception(
            wrist_intrinsics(scenario), pieces=scenario.piece_set(), use_color=perception == "rgb+depth",
            robot_labels=labels, target_config=TargetDetectorConfig(unit=scenario.unit)))
        for port in ("depth_image", "rgb_image", "label_image", "X_WC"):
            name = f"cam_wrist.{port}"
            if station.HasOutputPort(name) and (port != "rgb_image" or perception == "rgb+depth"):
                builder.Connect(station.GetOutputPort(name), percept.GetInputPort(port))
    planner = builder.AddNamedSystem("planner", PlannerSystem(
        scenario, block_body_indices(plant, scenario.piece_set()), perception="depth" if depth else "ground_truth",
        strategy=strategy, **options))
    builder.Connect(station.GetOutputPort("body_poses"), planner.GetInputPort("body_poses"))
    builder.Connect(controller.GetOutputPort("status"), planner.GetInputPort("controller_status"))
    builder.Connect(planner.GetOutputPort("motions"), controller.GetInputPort("motions"))
    if percept is not None:
        builder.Connect(planner.GetOutputPort("capture"), percept.GetInputPort("capture"))
        builder.Connect(percept.GetOutputPort("detections"), planner.GetInputPort("detections"))
        builder.Connect(percept.GetOutputPort("capture_done"), planner.GetInputPort("capture_done"))
        builder.Connect(percept.GetOutputPort("views"), planner.GetInputPort("views"))
        builder.Connect(percept.GetOutputPort("target"), planner.GetInputPort("target"))
        from soma_drake.report.detection_log import DetectionLog

        detection_log = builder.AddNamedSystem("detection_log", DetectionLog())
        builder.Connect(planner.GetOutputPort("capture"), detection_log.GetInputPort("capture"))
        for port in ("capture_done", "detections"):
            builder.Connect(percept.GetOutputPort(port), detection_log.GetInputPort(port))
    builder.ExportOutput(planner.GetOutputPort("status"), "planner.status")
    builder.ExportOutput(planner.GetOutputPort("move"), "planner.move")
    builder.ExportOutput(controller.GetOutputPort("status"), "controller.status")
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    simulator = make_simulator(diagram, scenario)
    return ClosedLoop(diagram, simulator, station, controller, planner, percept, perception, detection_log)


def run_closed_loop(scenario, out: Path, *, perception: str = "ground_truth", strategy: str = "first",
                    replay: bool = True, live: bool = False, progress=None, extra: dict | None = None,
                    on_stage=None, max_time: float = 300.0, on_built=None, planner_options: dict | None = None):
    """Builds the loop, simulates it until the planner is DONE or FAILED and the arm has
    played everything (at most `max_time` s simulated), and writes the outputs into `out`.
    `on_built(loop)` may change the loop's context before it runs (fault injection in
    tests). `planner_options` go to the PlannerSystem (e.g. `{"closeups": False}`: the depth
    survey takes the overview only). Returns a `sim.SimRun`."""
    from soma_drake.core.partial_build import equivalent_pose
    from soma_drake.report import MeshcatReplay, Progress, planned_poses_from_moves, records_from_schedule, write_run
    from soma_drake.report.detection_overlay import draw_detections, grasp_times
    from soma_drake.report.loop_split import loop_time_split, recovery_entries
    from soma_drake.sim import SimRun
    from soma_drake.station.faults import injected_faults
    from soma_drake.station.sim_station import station_plant

    say = on_stage or (lambda text: log.info("%s", text))
    wall0 = time.perf_counter()
    meshcat = None
    if replay or live:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        if live:
            say(f"Meshcat: {meshcat.web_url()}")
    progress = progress or Progress()
    progress.update("build", force=True)
    loop = make_closed_loop(scenario, perception, meshcat=meshcat, strategy=strategy, planner_options=planner_options)
    simulator = loop.simulator
    root = simulator.get_mutable_context()
    n_blocks = len(scenario.piece_set())

    def describe(root_context):
        st = loop.status(root_context)
        return st.state.lower(), st.blocks_placed, n_blocks

    simulator.set_monitor(progress.monitor(describe))
    recorder = MeshcatReplay(meshcat, live=live) if replay else None
    if recorder is not None:
        recorder.start()
    simulator.Initialize()
    if on_built is not None:
        on_built(loop, root)
    sim_wall0 = time.perf_counter()
    step = 0.25
    finished_at = None
    while root.get_time() < max_time:
        simulator.AdvanceTo(root.get_time() + step)
        st = loop.status(root)
        if st.finished and loop.controller.status(root).done:
            finished_at = root.get_time()
            break
    if finished_at is not None:
        simulator.AdvanceTo(root.get_time() + SETTLE_TIME)
    sim_wall = time.perf_counter() - sim_wall0
    progress.update("report", sim_time=root.get_time(), force=True)

    ps = loop.planner_state(root)
    made = ps.made
    records = records_from_schedule(loop.controller.schedule(root), until=root.get_time())
    captures = ()
    if loop.detection_log is not None:
        captures = loop.detection_log.captures(loop.detection_log.GetMyContextFromRoot(root))
    plan_moves = ps.plan.moves if ps.plan else ()
    names = list(scenario.piece_set().names)
    split = loop_time_split(records, ps.timeline, plan_moves=plan_moves, made=made, pieces=names,
                            captures=captures)
    drawn = []
    if recorder is not None and captures:
        drawn = draw_detections(meshcat, captures, scenario.piece_set(), scenario.unit,
                                grasped=grasp_times(loop.controller.schedule(root)))
    info = dict(extra or {})
    info.update({
        "perception": perception, "shape": scenario.shape().name, "arm": scenario.arm, "gripper": scenario.gripper,
        "seed": scenario.random_seed, "strategy": strategy, "moves": len(made), "blocks": n_blocks,
        "regrasps": sum(m.kind == "regrasp" for m in made), "verified": True,
        "planner_state": ps.mode, "planner_error": ps.error or None,
        "state_timeline": [{"t": t, "state": s, "note": n} for t, s, n in ps.timeline],
        "build_checks": list(ps.checks),
        "recoveries": recovery_entries(ps.recoveries, records, ps.timeline, plan_moves=plan_moves, made=made),
        "captures": [c.to_json() for c in captures],
        "replay_detections": drawn,
        "perception_time_s": ps.perception_s, "planning_wall_time_s": ps.planning_s,
        "motion_wall_time_s": ps.motion_s, "simulation_wall_time_s": sim_wall,
        "realtime_factor": root.get_time() / sim_wall if sim_wall > 0 else None,
        "timed_out": finished_at is None,
        "faults": injected_faults(loop.station, root),
        "target": ps.target,  # given, or what OBSERVE_TARGET saw (cells, match, time)
    })
    planned = planned_poses_from_moves(made if made else (ps.plan.moves if ps.plan else ()))
    # A symmetric block's detected label may differ from the plant's by a symmetry: the same
    # place, so the planned pose is compared in the body-frame convention of the final one.
    plant = station_plant(loop.station)
    pc = plant.GetMyContextFromRoot(root)
    pieces = scenario.piece_set()
    for model, X_plan in list(planned.items()):
        piece = model.removeprefix("block_")
        if piece in pieces and plant.HasModelInstanceNamed(model):
            from soma_drake.models.blocks import block_body
            X_final = block_body(plant, plant.GetModelInstanceByName(model)).EvalPoseInWorld(pc).GetAsMatrix4()
            planned[model] = equivalent_pose(pieces[piece], X_final, X_plan, scenario.unit)
    report, paths = write_run(
        out, controller=loop.controller, root_context=root, plant=plant, planned=planned,
        wall_time_s=time.perf_counter() - wall0, planning_time_ms=1e3 * ps.planning_s,
        min_clearance_m=None if ps.min_clearance == float("inf") else ps.min_clearance,
        pieces=scenario.piece_set(), unit=scenario.unit, replay=recorder, extra=info, split=split,
        title=f"{scenario.shape().name}, {scenario.gripper} gripper, seed {scenario.random_seed}, "
              f"closed loop ({perception})")
    if ps.mode != "DONE" or len(planned) < n_blocks:
        report["success"] = False
        from soma_drake.report import write_report
        write_report(out, report)
    progress.finish()
    return SimRun(report, paths)


__all__ = ["CLOSED_LOOP_MODES", "ClosedLoop", "make_closed_loop", "run_closed_loop"]
