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

The same builder runs on the hardware station (`station.sim_station.make_station`
dispatches on the scenario's drivers): the same planner, perception and controller, the
wrist camera's images from its driver (a RealSense, or a `!ReplayCamera` playing recorded
frames), the robot's pixels masked with the hardware station's `cam_wrist.label_image`
(rendered from the measured joints). On hardware only depth perception exists (ground
truth would read the plant's block poses: a ConfigError), the planner gets no
`body_poses` (an empty list: it reads none in depth mode), its controller status passes
an `ArrivalGate` (a motion is done when the robot has arrived), the simulator runs at real
time and a `RealtimeGuard` cuts the planner's pauses out of the pacing (the arm driver
holds the arm through them), and the report has what a hardware run can know: the
planner's states, build checks and captures, the motions played, no plant block errors
(`success` is the planner reaching DONE with every placement confirmed by a wrist view).

`record_wrist=FOLDER` records the wrist camera's frames at every capture
(`station.hardware.wrist_recorder.WristRecorder`) and writes them as a replay folder that
a `!ReplayCamera {play: pose}` plays back in a closed loop on the hardware station.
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
#: On hardware, the planner's wait after a move before its wrist view (the planner's
#: `settle`): the real arm trails its commands by the servo's lookahead (~0.1 s), and the
#: view must be taken where the arm stands, s.
HARDWARE_SETTLE = 0.3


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
    hardware: bool = False  # the hardware station (drivers), not the simulated one
    recorder: object | None = None  # station.hardware.WristRecorder (record_wrist)
    robot_plant: object | None = None  # the plant with the arm: the station's, or the hardware display plant

    def planner_state(self, root_context=None):
        root = root_context or self.simulator.get_context()
        return self.planner.state(self.planner.GetMyContextFromRoot(root))

    def status(self, root_context=None):
        root = root_context or self.simulator.get_context()
        return self.planner.GetOutputPort("status").Eval(self.planner.GetMyContextFromRoot(root))


def _camera_offset(station, plant, hardware: bool):
    """X_GC: the wrist camera in the grasp frame, read from the station at its default
    context (`plant`: the one with the gripper, the station's or the hardware display plant,
    which is no subsystem of the station and is read at its own default positions)."""
    from soma_drake.station.sim_station import GRIPPER

    context = station.CreateDefaultContext()
    pc = plant.CreateDefaultContext() if hardware else plant.GetMyContextFromRoot(context)
    grasp = plant.GetFrameByName("grasp", plant.GetModelInstanceByName(GRIPPER))
    X_WG = grasp.CalcPoseInWorld(pc)
    return X_WG.inverse() @ station.GetOutputPort("cam_wrist.X_WC").Eval(context)


def _wrist_intrinsics(scenario, station, hardware: bool):
    """What perception takes the wrist camera's images through: on hardware the driver's own
    (a RealSense's calibration, a replay folder's recorded ones) once it has connected, else
    the scenario's camera as rendered (`station.wrist_capture.wrist_intrinsics`)."""
    from soma_drake.station.wrist_capture import wrist_intrinsics

    if hardware:
        from soma_drake.station.hardware.hardware_station import station_drivers

        driver = station_drivers(station).get("cam_wrist")
        intr = driver.intrinsics() if driver is not None and hasattr(driver, "intrinsics") else None
        if intr is not None:
            return intr
    return wrist_intrinsics(scenario)


def _robot_plant(station, hardware: bool):
    if hardware:
        from soma_drake.station.hardware.hardware_station import display_plant

        return display_plant(station)
    from soma_drake.station.sim_station import station_plant

    return station_plant(station)


def check_closed_loop_mode(scenario, perception: str) -> bool:
    """ConfigError for a perception mode the loop cannot run; True on hardware."""
    from soma_drake.station.hardware import is_hardware_scenario

    if perception not in CLOSED_LOOP_MODES:
        raise ConfigError(f"closed loop: perception {perception!r} is not one of {', '.join(CLOSED_LOOP_MODES)}")
    hardware = is_hardware_scenario(scenario)
    if hardware and perception == "ground_truth":
        raise ConfigError("closed loop on hardware: perception ground_truth reads the blocks' poses from the "
                          "simulated plant, which the hardware station has not; use depth or rgb+depth")
    if perception != "ground_truth" and "cam_wrist" not in scenario.cameras:
        raise ConfigError(f"closed loop: --perception {perception} needs the scenario's wrist camera 'cam_wrist'")
    return hardware


def make_planner(scenario, perception: str, station, plant, *, strategy: str = "first",
                 planner_options: dict | None = None, hardware: bool = False):
    """The loop's PlannerSystem for `station` (its robot `plant`): the options the loop
    derives (X_GC, the target's centre or bodies, the blocks' bodies; none on hardware)."""
    from soma_drake.systems.planner_system import PlannerSystem, block_body_indices

    depth = perception != "ground_truth"
    options = dict(planner_options or {})
    if hardware:
        options.setdefault("settle", HARDWARE_SETTLE)
    if options.get("target", "given") == "observe":
        if not scenario.target_model:
            raise ConfigError("closed loop: observing the target needs the example assembly on the table "
                              "(the scenario's target_model [x, y, yaw])")
        if depth:
            options.setdefault("target_centre", tuple(scenario.target_model[:2]))
        else:
            options.setdefault("target_bodies", block_body_indices(plant, scenario.piece_set(), prefix="target"))
    if depth:
        options.setdefault("X_GC", _camera_offset(station, plant, hardware))
    bodies = {} if hardware else block_body_indices(plant, scenario.piece_set())
    return PlannerSystem(scenario, bodies, perception="depth" if depth else "ground_truth", strategy=strategy,
                         **options)


def first_planned_motions(planner) -> list:
    """The motions `planner` hands the controller at its first update (the loop's first
    trajectories: with depth, the survey's verified move from the start joints), run on
    the planner alone with its inputs at their defaults (an idle controller, no capture):
    nothing connects, nothing moves. PlanningError if the planner fails there."""
    from pydrake.systems.analysis import Simulator

    from soma_drake.errors import PlanningError

    context = planner.CreateDefaultContext()
    for i in range(planner.num_input_ports()):
        port = planner.get_input_port(i)
        port.FixValue(context, port.Allocate())
    Simulator(planner, context).AdvanceTo(1e-3)  # the periodic update at t = 0
    state = planner.state(context)
    if state.mode == "FAILED":
        raise PlanningError(f"closed loop: the planner's first update failed: {state.error}")
    motions = list(planner.GetOutputPort("motions").Eval(context).motions)
    if not motions:
        raise PlanningError(f"closed loop: the planner's first update ({state.mode}) planned no motion")
    return motions


def make_closed_loop(scenario, perception: str = "ground_truth", *, meshcat=None, strategy: str = "first",
                     planner_options: dict | None = None, station=None, record_wrist: bool = False) -> ClosedLoop:
    """The whole loop in one Diagram (see the module doc). `perception`: ground_truth, depth
    or rgb+depth (depth with the colour image as a cross-check of each block's type).
    `planner_options` go to the PlannerSystem; with `target="observe"` the planner observes
    the target from the scenario's example assembly (`target_model`, which must be set):
    from the plant's mock-up bodies (ground truth) or with the wrist camera, the
    perception's `target` output wired to the planner. `station`: a station built already
    from `scenario` (the hardware command connects its drivers first); `record_wrist` adds
    a WristRecorder of the wrist captures (`ClosedLoop.recorder`)."""
    from pydrake.systems.primitives import ConstantValueSource

    from soma_drake.station.sim_station import make_simulator, make_station, scenario_up_axes
    from soma_drake.systems.controller import connect_to_station, make_motion_controller

    hardware = check_closed_loop_mode(scenario, perception)
    depth = perception != "ground_truth"
    if not depth:
        scenario = dc.replace(scenario, cameras={})  # nothing renders
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", station or make_station(
        scenario, meshcat=meshcat, block_up_axes=scenario_up_axes(scenario, strategy, as_seen=depth)))
    controller = builder.AddNamedSystem("controller", make_motion_controller(scenario, limits=scenario.arm_limits))
    connect_to_station(builder, controller, station)
    plant = _robot_plant(station, hardware)
    percept = detection_log = recorder = None
    if depth:
        from soma_drake.perception.target_shape import TargetDetectorConfig
        from soma_drake.systems.triggered_perception import TriggeredPerception

        robot = [plant.GetModelInstanceByName(n) for n in (scenario.arm, "gripper")]
        labels = sorted(int(b) for m in robot for b in plant.GetBodyIndices(m))
        percept = builder.AddNamedSystem("perception", TriggeredPerception(
            _wrist_intrinsics(scenario, station, hardware), pieces=scenario.piece_set(), use_color=perception == "rgb+depth",
            robot_labels=labels, target_config=TargetDetectorConfig(unit=scenario.unit)))
        # (On hardware the frame's age is the camera driver's `status`: `depth_time` is not checked.)
        for port in ("depth_image", "depth_time", "rgb_image", "label_image", "X_WC"):
            name = f"cam_wrist.{port}"
            if port == "depth_time" and hardware:
                continue
            if station.HasOutputPort(name) and (port != "rgb_image" or perception == "rgb+depth"):
                builder.Connect(station.GetOutputPort(name), percept.GetInputPort(port))
    planner = builder.AddNamedSystem("planner", make_planner(
        scenario, perception, station, plant, strategy=strategy, planner_options=planner_options, hardware=hardware))
    if hardware:  # no plant poses: the planner reads none in depth mode (an empty list if it asks)
        value = planner.GetInputPort("body_poses").Allocate()
        value.set_value([])
        poses = builder.AddNamedSystem("no_body_poses", ConstantValueSource(value))
        builder.Connect(poses.get_output_port(), planner.GetInputPort("body_poses"))
    else:
        builder.Connect(station.GetOutputPort("body_poses"), planner.GetInputPort("body_poses"))
    if hardware:  # the planner's "done": the robot has arrived, not only the last command sent
        from soma_drake.station.hardware.arrival import ArrivalGate

        gate = builder.AddNamedSystem("arrival_gate", ArrivalGate())
        arm = scenario.arm
        builder.Connect(controller.GetOutputPort("status"), gate.GetInputPort("controller_status"))
        builder.Connect(controller.GetOutputPort(f"{arm}.position"), gate.GetInputPort("commanded"))
        builder.Connect(station.GetOutputPort(f"{arm}.position_measured"), gate.GetInputPort("measured"))
        builder.Connect(station.GetOutputPort(f"{arm}.velocity_estimated"), gate.GetInputPort("velocity"))
        builder.Connect(gate.GetOutputPort("status"), planner.GetInputPort("controller_status"))
    else:
        builder.Connect(controller.GetOutputPort("status"), planner.GetInputPort("controller_status"))
    builder.Connect(planner.GetOutputPort("motions"), controller.GetInputPort("motions"))
    if percept is not None:
        builder.Connect(planner.GetOutputPort("capture"), percept.GetInputPort("capture"))
        from soma_drake.station.faults import FAULTS_CAPTURE_PORT

        if station.HasInputPort(FAULTS_CAPTURE_PORT):  # a camera fault hits the capture after its trigger
            builder.Connect(planner.GetOutputPort("capture"), station.GetInputPort(FAULTS_CAPTURE_PORT))
        builder.Connect(percept.GetOutputPort("detections"), planner.GetInputPort("detections"))
        builder.Connect(percept.GetOutputPort("capture_done"), planner.GetInputPort("capture_done"))
        builder.Connect(percept.GetOutputPort("views"), planner.GetInputPort("views"))
        builder.Connect(percept.GetOutputPort("target"), planner.GetInputPort("target"))
        from soma_drake.report.detection_log import DetectionLog

        detection_log = builder.AddNamedSystem("detection_log", DetectionLog())
        builder.Connect(planner.GetOutputPort("capture"), detection_log.GetInputPort("capture"))
        for port in ("capture_done", "detections"):
            builder.Connect(percept.GetOutputPort(port), detection_log.GetInputPort(port))
        if record_wrist:
            from soma_drake.station.hardware.wrist_recorder import WristRecorder

            camera = scenario.cameras["cam_wrist"]
            recorder = builder.AddNamedSystem("wrist_recorder", WristRecorder(camera.width, camera.height))
            builder.Connect(planner.GetOutputPort("capture"), recorder.GetInputPort("capture"))
            for port in ("depth_image", "rgb_image", "X_WC"):
                if station.HasOutputPort(f"cam_wrist.{port}"):
                    builder.Connect(station.GetOutputPort(f"cam_wrist.{port}"), recorder.GetInputPort(port))
    elif record_wrist:
        raise ConfigError("closed loop: recording the wrist camera needs depth perception (the captures)")
    builder.ExportOutput(planner.GetOutputPort("status"), "planner.status")
    builder.ExportOutput(planner.GetOutputPort("move"), "planner.move")
    builder.ExportOutput(controller.GetOutputPort("status"), "controller.status")
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    simulator = make_simulator(diagram, scenario)
    if hardware:
        simulator.set_target_realtime_rate(1.0)
    return ClosedLoop(diagram, simulator, station, controller, planner, percept, perception, detection_log,
                      hardware=hardware, recorder=recorder, robot_plant=plant)


def run_closed_loop(scenario, out: Path, *, perception: str = "ground_truth", strategy: str = "first",
                    replay: bool = True, live: bool = False, progress=None, extra: dict | None = None,
                    on_stage=None, max_time: float = 300.0, on_built=None, planner_options: dict | None = None,
                    station=None, record_wrist: Path | None = None):
    """Builds the loop, simulates it until the planner is DONE or FAILED and the arm has
    played everything (at most `max_time` s simulated), and writes the outputs into `out`.
    `on_built(loop)` may change the loop's context before it runs (fault injection in
    tests). `planner_options` go to the PlannerSystem (e.g. `{"closeups": False}`: the depth
    survey takes the overview only). `station`: one built (and connected) already (no
    Meshcat replay then); `record_wrist`: a folder to write the wrist captures into, as a
    replay folder. On hardware a driver's halt (DriverError) ends the run: the report is
    written (with `halted`), then the error is raised. Returns a `sim.SimRun`."""
    from soma_drake.errors import DriverError
    from soma_drake.report import MeshcatReplay, Progress
    from soma_drake.report.loop_split import loop_time_split, recovery_entries

    say = on_stage or (lambda text: log.info("%s", text))
    wall0 = time.perf_counter()
    if station is not None:
        replay = live = False
    meshcat = None
    if replay or live:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        if live:
            say(f"Meshcat: {meshcat.web_url()}")
    progress = progress or Progress()
    progress.update("build", force=True)
    loop = make_closed_loop(scenario, perception, meshcat=meshcat, strategy=strategy, planner_options=planner_options,
                            station=station, record_wrist=record_wrist is not None)
    simulator = loop.simulator
    root = simulator.get_mutable_context()
    n_blocks = len(scenario.piece_set())

    def describe(root_context):
        st = loop.status(root_context)
        return st.state.lower(), st.blocks_placed, n_blocks

    guard = None
    if loop.hardware:
        from soma_drake.station.hardware.realtime import realtime_monitor

        guard = realtime_monitor(simulator, progress.monitor(describe))
    else:
        simulator.set_monitor(progress.monitor(describe))
    recorder = MeshcatReplay(meshcat, live=live) if replay else None
    if recorder is not None:
        recorder.start()
    halted = None
    sim_wall0 = time.perf_counter()
    finished_at = None
    try:
        simulator.Initialize()
        if on_built is not None:
            on_built(loop, root)
        sim_wall0 = time.perf_counter()
        step = 0.25
        while root.get_time() < max_time:
            simulator.AdvanceTo(root.get_time() + step)
            st = loop.status(root)
            played = loop.controller.status(root)  # every motion handed over played (the last: home)
            if st.finished and played.done and (played.error or played.index >= loop.planner_state(root).emitted - 1):
                finished_at = root.get_time()
                break
        if finished_at is not None:
            simulator.AdvanceTo(root.get_time() + SETTLE_TIME)  # the blocks settle; the real arm arrives
    except DriverError as e:
        if not loop.hardware:
            raise
        halted = e
    sim_wall = time.perf_counter() - sim_wall0
    progress.update("report", sim_time=root.get_time(), force=True)

    ps = loop.planner_state(root)
    made = ps.made
    captures = ()
    if loop.detection_log is not None:
        captures = loop.detection_log.captures(loop.detection_log.GetMyContextFromRoot(root))
    plan_moves = ps.plan.moves if ps.plan else ()
    names = list(scenario.piece_set().names)
    from soma_drake.report import records_from_schedule

    records = records_from_schedule(loop.controller.schedule(root), until=root.get_time())
    split = loop_time_split(records, ps.timeline, plan_moves=plan_moves, made=made, pieces=names,
                            captures=captures)
    drawn = []
    if recorder is not None and captures:
        from soma_drake.report.detection_overlay import draw_detections, grasp_times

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
        "timed_out": finished_at is None and halted is None,
        "target": ps.target,  # given, or what OBSERVE_TARGET saw (cells, match, time)
    })
    if loop.recorder is not None:
        from soma_drake.station.wrist_capture import wrist_intrinsics

        rc = loop.recorder.GetMyContextFromRoot(root)
        folder = loop.recorder.write(rc, record_wrist, intrinsics=wrist_intrinsics(scenario))
        info["wrist_recording"] = {"folder": str(folder), "frames": len(loop.recorder.frames(rc))}
        say(f"wrist camera: {info['wrist_recording']['frames']} frames recorded into {folder}")
    title = (f"{scenario.shape().name}, {scenario.gripper} gripper, seed {scenario.random_seed}, "
             f"closed loop ({perception}{', hardware' if loop.hardware else ''})")
    if loop.hardware:
        run = _hardware_report(loop, root, out, info, records, split, ps, guard, halted,
                               wall_time_s=time.perf_counter() - wall0, title=title)
        progress.finish()
        if halted is not None:
            raise halted
        return run
    run = _sim_report(scenario, loop, root, out, info, split, ps, recorder, wall_time_s=time.perf_counter() - wall0,
                      title=title)
    progress.finish()
    return run


def _sim_report(scenario, loop, root, out, info, split, ps, recorder, *, wall_time_s, title):
    """The simulated loop's outputs: the blocks read from the plant against the plan."""
    from soma_drake.core.partial_build import equivalent_pose
    from soma_drake.models.blocks import block_body
    from soma_drake.report import planned_poses_from_moves, write_report, write_run
    from soma_drake.sim import SimRun
    from soma_drake.station.faults import injected_faults
    from soma_drake.station.sim_station import station_plant

    info["faults"] = injected_faults(loop.station, root)
    made, n_blocks = ps.made, len(scenario.piece_set())
    planned = planned_poses_from_moves(made if made else (ps.plan.moves if ps.plan else ()))
    # A symmetric block's detected label may differ from the plant's by a symmetry: the same
    # place, so the planned pose is compared in the body-frame convention of the final one.
    plant = station_plant(loop.station)
    pc = plant.GetMyContextFromRoot(root)
    pieces = scenario.piece_set()
    for model, X_plan in list(planned.items()):
        piece = model.removeprefix("block_")
        if piece in pieces and plant.HasModelInstanceNamed(model):
            X_final = block_body(plant, plant.GetModelInstanceByName(model)).EvalPoseInWorld(pc).GetAsMatrix4()
            planned[model] = equivalent_pose(pieces[piece], X_final, X_plan, scenario.unit)
    report, paths = write_run(
        out, controller=loop.controller, root_context=root, plant=plant, planned=planned,
        wall_time_s=wall_time_s, planning_time_ms=1e3 * ps.planning_s,
        min_clearance_m=None if ps.min_clearance == float("inf") else ps.min_clearance,
        pieces=scenario.piece_set(), unit=scenario.unit, replay=recorder, extra=info, split=split, title=title)
    if ps.mode != "DONE" or len(planned) < n_blocks:
        report["success"] = False
        write_report(out, report)
    return SimRun(report, paths)


def _hardware_report(loop, root, out, info, records, split, ps, guard, halted, *, wall_time_s, title):
    """A hardware loop's outputs: what it can know without a plant -- the planner's states,
    build checks and captures, the motions played, the drivers' holds and halts. `success`
    is the planner reaching DONE (each placement confirmed by a wrist view) with no halt."""
    from soma_drake.report.report_file import build_report, write_outputs
    from soma_drake.sim import SimRun

    context = loop.station.GetMyContextFromRoot(root)
    arm = loop.station.GetOutputPort("ur5e.status").Eval(context)
    info.update({
        "station": "hardware",
        "block_errors": "not measured: the hardware station has no plant (see build_checks)",
        "halted": None if halted is None else " ".join(str(halted).split()),
        "hardware": {"arm": {"commands_sent": arm.commands_sent, "holds": arm.holds, "held_s": arm.held_s,
                             "halted": arm.halted, "error": arm.error or None},
                     "pauses_cut_from_pacing": guard.pauses if guard else 0,
                     "paused_s": guard.paused_s if guard else 0.0},
    })
    report = build_report(records, (), {}, wall_time_s=wall_time_s, planning_time_ms=1e3 * ps.planning_s,
                          min_clearance_m=None if ps.min_clearance == float("inf") else ps.min_clearance,
                          extra=info, split=split)
    report["success"] = ps.mode == "DONE" and halted is None
    return SimRun(report, write_outputs(out, report, title=title))


__all__ = ["CLOSED_LOOP_MODES", "ClosedLoop", "check_closed_loop_mode", "first_planned_motions", "make_closed_loop",
           "make_planner", "run_closed_loop"]
