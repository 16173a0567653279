"""`python -m soma_drake.hardware --scenario FILE [--dry-run]`: run the hardware station.

Loads a hardware scenario (e.g. diagrams/hardware.yaml), builds the hardware station
(the same port names as the simulated one), connects every driver, reads the robot (its
measured joints must be within the arm driver's `max_start_distance` of the plan's start
joints, the scenario's `default_joint_positions`) and runs in real time one of:

* `--plan closed_loop` (the default): the simulation's closed loop (`closed_loop.py`) on
  the hardware station -- the same PlannerSystem, TriggeredPerception (wrist depth, or
  `--perception rgb+depth`) and MotionController: survey with the wrist camera, plan,
  execute each move, confirm it from a wrist view, recover. The loop starts from the
  measured joints. Writes report.json and the time split into `--out`. Exit 0 when the
  planner reaches DONE, 1 when it FAILED (one line saying why) or a driver halted;
* `--plan assembly`: the open loop, the simulation's pipeline planned from the scenario's
  layout, timed and collision-checked, after a lead-in from the measured joints;
* `--plan trial`: a short commissioning trial of the base and wrist joints.

Every open-loop motion is checked against the arm driver's limits before anything moves.
`--dry-run` connects, reads state and checks against the measured pose the plan (open
loop) or the closed loop's first planned trajectories (the planner's first update, from
the measured joints: the survey's first verified move), and moves nothing. Bad input (a
missing or malformed file or field, an unreachable host, a wrong port, a bad replay
folder, the robot away from the plan's start) is one line on stderr and exit code 2; a
halt while running (protective or emergency stop, lost connection, gripper fault) is one
line and exit code 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from soma_drake.cli import OneLineErrorParser, float_in, make_output_dir, one_line, output_dir, run_guarded
from soma_drake.errors import ConfigError, DriverError

PROG = "python -m soma_drake.hardware"
EXIT_HALTED = 1


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(prog=PROG, description=__doc__.split("\n")[0].split(": ", 1)[1])
    p.add_argument("--scenario", required=True, metavar="FILE", help="scenario file (e.g. diagrams/hardware.yaml)")
    p.add_argument("--scenario_name", default="default", help="scenario in the file (default: default)")
    p.add_argument("--scenario_text", default="{}", help="YAML overrides of Scenario fields")
    p.add_argument("--plan", choices=("closed_loop", "assembly", "trial"), default="closed_loop",
                   help="closed_loop: the simulation's closed loop (wrist-camera survey, plan, execute, verify, "
                        "recover; the default); assembly: the open loop, planned from the scenario's layout; "
                        "trial: a short verified commissioning move of the base and wrist joints")
    p.add_argument("--perception", choices=("depth", "rgb+depth"), default="depth",
                   help="the closed loop's perception (default: depth)")
    p.add_argument("--out", type=output_dir, default=Path("out/hardware"), metavar="DIR",
                   help="the closed loop's report directory (default: out/hardware; made if missing)")
    p.add_argument("--max_time", type=float_in(0.0, 86400.0, low_open=True), default=900.0, metavar="S",
                   help="end the closed loop after this many seconds (default: 900)")
    p.add_argument("--dry-run", action="store_true", help="connect, read and check; move nothing")
    p.add_argument("--meshcat", action="store_true", help="show the measured robot in Meshcat")
    p.add_argument("--verbose", action="store_true", help="log the drivers' messages (INFO) on stderr")
    return p


def run(args) -> int:
    from soma_drake.station.hardware import is_hardware_scenario
    from soma_drake.station.hardware.hardware_station import close_station, station_drivers
    from soma_drake.station.hardware.trial_motion import assembly_motions, trial_motions, verify_motions
    from soma_drake.station.scenario import load_scenario
    from soma_drake.station.sim_station import make_station

    scenario = load_scenario(args.scenario, args.scenario_name, args.scenario_text)
    if not is_hardware_scenario(scenario):
        raise ConfigError(f"{args.scenario}:{args.scenario_name}: no hardware drivers (!UrRtdeDriver ...); "
                          f"simulated scenarios run in the simulation")
    closed = args.plan == "closed_loop"
    if closed:
        from soma_drake.closed_loop import check_closed_loop_mode

        check_closed_loop_mode(scenario, args.perception)
        if "cam_wrist" not in scenario.model_drivers:
            raise ConfigError(f"{args.scenario}:{args.scenario_name}: the closed loop needs a camera driver for "
                              f"the wrist camera (model_drivers.cam_wrist: !RealSenseCamera or !ReplayCamera)")
        out = make_output_dir(args.out, "--out") if not args.dry_run else None
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    station = make_station(scenario, meshcat)
    drivers = station_drivers(station)
    arm = drivers["ur5e"]
    try:
        for name, driver in drivers.items():
            driver.connect()
            print(f"{name}: connected ({type(driver).__name__})", flush=True)
        q = arm.read_joints()
        print("ur5e: measured joints " + " ".join(f"{v:+.4f}" for v in q) + " rad", flush=True)
        q_start = np.array(scenario.arm_initial_q())
        distance = np.abs(q - q_start)
        limit = arm.config.max_start_distance
        j = int(distance.argmax())
        if distance[j] > limit:
            raise ConfigError(f"the robot is {distance[j]:.3f} rad from the plan's start joints (joint {j + 1}: "
                              f"measured {q[j]:+.4f}, planned {q_start[j]:+.4f}; limit {limit} rad): move it to the "
                              f"start or set the ur5e default_joint_positions")
        if closed:
            return _closed_loop(args, scenario.with_arm_initial_q(q), station, arm, q, out)
        if args.plan == "trial":
            motions = trial_motions(scenario, q)
            verify_motions(scenario, motions, arm.config)
        else:
            print("planning the assembly (plan, trajectories, collision check)...", flush=True)
            motions = assembly_motions(scenario, q)
            verify_motions(scenario, motions, arm.config, collisions=False)
        total = sum(m.duration for m in motions)
        print(f"plan: {len(motions)} verified motions, {total:.2f} s; the robot is {distance[j]:.4f} rad from the "
              f"start (limit {limit})", flush=True)
        if args.dry_run:
            print("dry run: nothing moved", flush=True)
            return 0
        return _play(scenario, station, q, motions, total)
    finally:
        close_station(station)


def _closed_loop(args, scenario, station, arm, q, out) -> int:
    """The closed loop on the connected station, from the measured joints q (the start of
    `scenario`); --dry-run: the planner's first trajectories checked, nothing moved."""
    from soma_drake.closed_loop import first_planned_motions, make_planner, run_closed_loop
    from soma_drake.report import Progress
    from soma_drake.station.hardware.hardware_station import display_plant
    from soma_drake.station.hardware.trial_motion import verify_motions

    if args.dry_run:
        print("closed loop: the planner's first update (from the measured joints)...", flush=True)
        planner = make_planner(scenario, args.perception, station, display_plant(station), hardware=True)
        motions = first_planned_motions(planner)
        start = motions[0].q.value(motions[0].q.start_time()).ravel()
        gap = float(np.abs(start - q).max())
        if gap > arm.config.max_start_distance:
            raise ConfigError(f"closed loop: the first trajectory starts {gap:.3f} rad from the measured joints "
                              f"(limit {arm.config.max_start_distance} rad)")
        verify_motions(scenario, motions, arm.config, collisions=False)
        for m in motions:
            print(f"first trajectory: {m.label}, {m.duration:.2f} s, starts {gap:.1e} rad from the measured "
                  f"joints; within the ur5e driver's limits", flush=True)
        print("dry run: nothing moved", flush=True)
        return 0
    print(f"closed loop ({args.perception}): survey, plan, execute, verify; report in {out}", flush=True)
    from soma_drake.errors import DriverError

    try:
        run = run_closed_loop(scenario, out, perception=args.perception, station=station, replay=False,
                              max_time=args.max_time, progress=Progress(sys.stdout),
                              on_stage=lambda text: print(text, flush=True))
    except DriverError as e:
        print(f"{PROG}: {one_line(e)}", file=sys.stderr)
        return EXIT_HALTED
    r = run.report
    for entry in r["state_timeline"]:
        print(f"t = {entry['t']:7.2f} s  {entry['state']:<14} {entry['note']}", flush=True)
    arm_info = r["hardware"]["arm"]
    print(f"ur5e: {arm_info['commands_sent']} servoJ commands, held through {arm_info['holds']} pauses "
          f"({arm_info['held_s']:.1f} s)", flush=True)
    if r["planner_state"] != "DONE":
        reason = r["planner_error"] or ("timed out" if r["timed_out"] else "stopped")
        print(f"{PROG}: planner {r['planner_state']}: {one_line(reason)}", file=sys.stderr)
        return EXIT_HALTED
    print(f"done: {r['shape']} built in {r['simulated_assembly_time_s']:.1f} s ({r['moves']} moves, "
          f"{len(r['build_checks'])} build checks); wrote {run.paths['report']}", flush=True)
    return 0


#: A played trajectory is done when the measured joints are this close (rad) to its last
#: command, or ARRIVAL_WAIT s after it was sent.
ARRIVAL_TOLERANCE = 2e-4
ARRIVAL_WAIT = 3.0


def _play(scenario, station, q_measured, motions, total: float) -> int:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from soma_drake.systems.controller import connect_to_station, make_motion_controller

    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    controller = builder.AddNamedSystem("controller", make_motion_controller(scenario.with_arm_initial_q(q_measured)))
    connect_to_station(builder, controller, station)
    from soma_drake.station.hardware.realtime import realtime_monitor

    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    realtime_monitor(simulator)  # a pause (a loaded machine) is cut out of the pacing, not sprinted through
    controller.enqueue(simulator.get_context(), motions)
    context = station.GetMyContextFromRoot(simulator.get_context())
    start = time.monotonic()
    try:
        simulator.Initialize()
        t = 0.0
        while t < total + 0.5:
            t = min(t + 0.5, total + 0.5)
            simulator.AdvanceTo(t)
            status = controller.status(simulator.get_context())
            print(f"t = {t:5.2f} s  {status.label or 'idle'}", flush=True)
        # The arm trails its commands (the servo's lookahead, more on a loaded computer): done
        # when it has arrived at the last command, held there, or after ARRIVAL_WAIT s.
        q_end = np.asarray(motions[-1].q.value(motions[-1].q.end_time())).ravel()
        t_done = t
        while (np.abs(station.GetOutputPort("ur5e.position_measured").Eval(context) - q_end).max()
               > ARRIVAL_TOLERANCE and t < t_done + ARRIVAL_WAIT):
            t += 0.05
            simulator.AdvanceTo(t)
    except DriverError as e:
        print(f"{PROG}: {one_line(e)}", file=sys.stderr)
        return EXIT_HALTED
    q = station.GetOutputPort("ur5e.position_measured").Eval(context)
    off = float(np.abs(q - q_end).max())
    print("done in {:.2f} s; final joints {}; {:.1e} rad from the last command{}".format(
        time.monotonic() - start, " ".join(f"{v:+.4f}" for v in q), off,
        "" if off <= ARRIVAL_TOLERANCE else f" (not arrived after {ARRIVAL_WAIT:.0f} s more)"), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    import logging

    args = build_parser().parse_args(argv)
    # The command reports every error itself in one line; the drivers' log lines are for --verbose.
    logging.basicConfig(level=logging.INFO if args.verbose else logging.CRITICAL,
                        format="%(name)s: %(levelname)s: %(message)s")
    if not args.verbose:  # importing pydrake sets its "drake" logger to INFO (its collision checker's lines)
        import pydrake.common  # noqa: F401

        logging.getLogger("drake").setLevel(logging.WARNING)
    return run_guarded(PROG, lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
