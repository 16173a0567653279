"""`python -m soma_drake.sim`: plan an assembly, verify it, and build it in the physics simulation.

The open loop (`--perception none`, ground truth): the station is built from a
scenario (default: the cube from the seven Soma pieces at a seeded random layout, UR5e,
2-DOF gripper); the planner plans from the scenario's true block poses; every move becomes a
Toppra-timed trajectory, all of which Drake's collision checker verifies before anything
moves; the MotionController then plays them into the simulated station. At the end the
blocks' poses are read from the plant and compared with the plan.

By default (`--perception depth`) it runs the closed loop (`soma_drake.closed_loop`): the
PlannerSystem inside the simulation sees the blocks through the wrist camera's noisy depth
images (`ground_truth`: the plant's poses; `rgb+depth`: colour as a cross-check), plans,
times and verifies one move at a time, confirms every placement from a wrist view and
re-plans from the partial build when a block is off; report.json then also holds the
planner's state timeline, its build checks and recoveries. `--perception none` is the open
loop described first.

`--target observe` puts an example assembly of the scenario's shape (--shape, or the
scenario's `target_shape`) on the table beside the loose blocks (the scenario's
`target_model`, or `scenario.example_spot`) and makes the closed loop perceive it first
(OBSERVE_TARGET: wrist-camera target views with depth, the mock-up's blocks read from the
plant with ground_truth) and build what it saw; `--target NAME|FILE` is the same as
`--shape NAME|FILE` (the shape given).

Writes into --out DIR: report.json, time_split.png and (unless --no-replay) replay.html, a
Meshcat static-HTML replay. Exit 0 only when every block ends within 2 mm and 2 deg of its
planned pose; 1 when the assembly failed; 2 on bad input or an unexecutable plan (one line
naming the move).
"""

from __future__ import annotations

import dataclasses as dc
import logging
import sys
import time
from pathlib import Path

from soma_drake.cli import OneLineErrorParser, int_at_least, make_output_dir, output_dir, run_command

log = logging.getLogger(__name__)

PROG = "python -m soma_drake.sim"
#: Simulated time after the last motion, for the blocks to settle, s.
SETTLE_TIME = 0.5


def build_parser() -> OneLineErrorParser:
    p = OneLineErrorParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=None, metavar="NAME", help="scenario name (default: default)")
    p.add_argument("--scenario_file", default=None, metavar="FILE", help="scenario YAML (default: diagrams/sim.yaml)")
    p.add_argument("--scenario_text", default="{}", metavar="YAML", help="overrides, e.g. '{gripper: 1dof}'")
    p.add_argument("--shape", default=None, metavar="NAME|FILE", help="target shape (default: the scenario's)")
    p.add_argument("--target", default=None, metavar="observe|NAME|FILE",
                   help="observe: perceive the target from an example assembly of the shape (--shape or the "
                        "scenario's) standing on the table, then build it (needs --perception ground_truth, "
                        "depth or rgb+depth); NAME|FILE: the same as --shape")
    p.add_argument("--seed", type=int_at_least(0), default=None, help="random layout seed (default: the scenario's)")
    p.add_argument("--gripper", choices=("2dof", "1dof"), default=None, help="gripper (default: the scenario's)")
    p.add_argument("--strategy", choices=("first", "best"), default="first", help="planner strategy (default: first)")
    p.add_argument("--out", type=output_dir, default=Path("out/sim"), metavar="DIR",
                   help="output directory (default: out/sim; made if missing)")
    p.add_argument("--faults", default=None, metavar="none|random|NAME,...",
                   help="inject faults (soma_drake.station.faults): nudge, knock_over, slip, noise_burst, "
                        "dropped_depth, late_frame, or random (one seeded by the scenario's seed)")
    p.add_argument("--meshcat", action="store_true", help="serve a live Meshcat view while it runs")
    p.add_argument("--no-replay", dest="replay", action="store_false", help="skip the Meshcat HTML replay")
    p.add_argument("--perception", choices=("none", "ground_truth", "depth", "rgb+depth"), default="depth",
                   help="depth (the default) / rgb+depth / ground_truth: the closed loop (PlannerSystem) seeing "
                        "the blocks through the wrist camera (with its sensor noise) or the plant, checking "
                        "every placement and recovering; none: plan once from the scenario's layout and play "
                        "it (the open loop)")
    p.add_argument("--no-relook", dest="relook", action="store_false",
                   help="with depth perception: skip the look at each block from above it before its pickup "
                        "(on by default: a block moved or knocked over since the survey is re-planned from "
                        "where it is seen, righted first when it lies tilted)")
    p.add_argument("--record_wrist", type=output_dir, default=None, metavar="FOLDER",
                   help="with depth perception: record the wrist camera's frames at every capture into FOLDER, "
                        "a replay folder for `!ReplayCamera {folder: FOLDER, play: pose}` on the hardware station")
    return p


def load(args):
    """The scenario of the command line, with --shape/--seed/--gripper applied, validated."""
    from soma_drake.station.scenario import DEFAULT_NAME, load_scenario

    scenario = load_scenario(args.scenario_file, args.scenario or DEFAULT_NAME, args.scenario_text)
    changes = {}
    shape = given_shape(args)
    if shape is not None:
        changes["target_shape"] = shape
    if args.seed is not None:
        changes["random_seed"] = args.seed
    if args.gripper is not None:
        changes["gripper"] = args.gripper
    scenario = dc.replace(scenario, **changes).validate() if changes else scenario
    if args.faults is not None:
        from soma_drake.station.faults import faults_from_names

        faults = faults_from_names(args.faults, seed=scenario.random_seed, n_blocks=len(scenario.layout().blocks),
                                   cameras=[n for n, c in scenario.cameras.items() if c.depth])
        scenario = dc.replace(scenario, faults=faults).validate()
    if args.target == "observe" and not scenario.target_model:
        from soma_drake.station.scenario import example_spot

        scenario = dc.replace(scenario, target_model=example_spot(scenario)).validate()
    return scenario


def given_shape(args) -> str | None:
    """The shape of --shape, or of --target NAME|FILE (its alias); ConfigError when the two
    name different shapes or --target observe lacks a closed-loop perception mode."""
    from soma_drake.errors import ConfigError

    target = getattr(args, "target", None)
    if target == "observe":
        if getattr(args, "perception", "none") == "none":
            raise ConfigError("--target observe needs the closed loop: --perception ground_truth, depth or "
                              "rgb+depth (the open loop has nothing that looks at the example)")
        return args.shape
    if target is not None and args.shape is not None and target != args.shape:
        raise ConfigError(f"--target {target} and --shape {args.shape} name different shapes; give one")
    return target if target is not None else args.shape


@dc.dataclass
class SimRun:
    """What `run_assembly` measured: the report dict and the files it wrote."""

    report: dict
    paths: dict

    @property
    def success(self) -> bool:
        return bool(self.report.get("success"))


def run_assembly(scenario, out: Path, *, strategy: str = "first", replay: bool = True, live: bool = False,
                 progress=None, extra: dict | None = None, on_stage=None) -> SimRun:
    """Plans, verifies and simulates the scenario's assembly; writes the outputs into `out`.

    `on_stage(text)` hears a one-line summary of each stage before the simulation (plan,
    trajectories, verification); the progress line (stderr) covers the simulation itself.
    A PlanningError (no plan, a move out of reach, a collision) is raised before anything moves.
    `replay` records a Meshcat static-HTML replay; `live` serves Meshcat while it runs (the
    Meshcat is made only once the plan is verified)."""
    say = on_stage or (lambda text: log.info("%s", text))
    from soma_drake.core.planner import plan_assembly
    from soma_drake.report import MeshcatReplay, Progress, describe_controller, planned_poses_from_moves, write_run
    from soma_drake.report.block_errors import piece_centres
    from soma_drake.report.placement_log import PlacementLog, chain_monitors
    from soma_drake.station.execution import make_checker, plan_motions, station_arm
    from soma_drake.station.faults import injected_faults
    from soma_drake.station.sim_station import plan_up_axes, station_plant
    from soma_drake.systems.controller import make_controlled_station

    wall0 = time.perf_counter()
    t = time.perf_counter()
    plan = plan_assembly(scenario.shape(), scenario.layout(), scenario.gripper_config(), strategy=strategy)
    planning_ms = (time.perf_counter() - t) * 1e3
    say(f"plan: {scenario.shape().name} from {len(plan.sequence)} blocks, {len(plan.moves)} moves "
        f"({plan.regrasps} re-grasps), {planning_ms:.0f} ms")

    build_seconds: list[float] = []
    motions = plan_motions(scenario, plan, arm=station_arm(scenario), build_seconds=build_seconds)
    say(f"trajectories: {sum(m.duration for m in motions):.1f} s, {sum(m.path_length for m in motions):.2f} m, "
        f"{1e3 * sum(build_seconds) / len(build_seconds):.0f} ms per move to build")

    t = time.perf_counter()
    verification = make_checker(scenario).verify(motions)  # raises CollisionError naming the move
    verify_s = time.perf_counter() - t
    c = verification.min_clearance
    say(f"verified: no collision, min clearance {'-' if c is None else f'{1e3 * c.distance:.1f} mm'} "
        f"({verify_s:.1f} s)")

    meshcat = None
    if replay or live:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        if live:
            say(f"Meshcat: {meshcat.web_url()}")
    progress = progress or Progress()
    progress.update("build", force=True)
    planned = planned_poses_from_moves(plan.moves)
    simulator, station, controller = make_controlled_station(scenario, meshcat, block_up_axes=plan_up_axes(planned))
    root = simulator.get_mutable_context()
    controller.enqueue(root, motions)
    n_blocks = len(plan.sequence)
    plant = station_plant(station)
    placements = PlacementLog(plant, plant.GetFrameByName("grasp", plant.GetModelInstanceByName("gripper")),
                              controller.schedule(root), controller.player.forward_kinematics,
                              planned, piece_centres(scenario.piece_set(), scenario.unit),
                              scenario.gripper_config().finger_offset)
    simulator.set_monitor(chain_monitors(progress.monitor(describe_controller(controller, n_blocks)),
                                         placements.monitor))
    recorder = MeshcatReplay(meshcat, live=live) if replay else None
    if recorder is not None:
        recorder.start()
    simulator.Initialize()
    end = sum(m.duration for m in motions) + SETTLE_TIME
    sim_wall0 = time.perf_counter()
    simulator.AdvanceTo(end)
    sim_wall = time.perf_counter() - sim_wall0
    progress.update("report", sim_time=root.get_time(), force=True)

    info = dict(extra or {})
    info.update({
        "faults": injected_faults(station, root),
        "shape": scenario.shape().name, "arm": scenario.arm, "gripper": scenario.gripper, "seed": scenario.random_seed,
        "strategy": strategy, "moves": len(plan.moves), "blocks": n_blocks, "regrasps": plan.regrasps,
        "verified": verification.ok, "verify_time_s": verify_s,
        "min_clearance_at": None if verification.min_clearance is None else verification.min_clearance.describe(),
        "trajectory_build_ms_per_move": 1e3 * sum(build_seconds) / max(1, len(build_seconds)),
        "simulation_wall_time_s": sim_wall,
        "realtime_factor": root.get_time() / sim_wall if sim_wall > 0 else None,
    })
    report, paths = write_run(
        out, controller=controller, root_context=root, plant=plant, placements=placements,
        planned=planned, wall_time_s=time.perf_counter() - wall0,
        planning_time_ms=planning_ms,
        min_clearance_m=None if verification.min_clearance is None else verification.min_clearance.distance,
        pieces=scenario.piece_set(), unit=scenario.unit, replay=recorder, extra=info,
        title=f"{scenario.shape().name}, {scenario.gripper} gripper, seed {scenario.random_seed}")
    progress.finish()
    return SimRun(report, paths)


def _run(args) -> int:
    logging.basicConfig(level=logging.WARNING)
    if not args.relook and args.perception not in ("depth", "rgb+depth"):
        from soma_drake.errors import ConfigError

        raise ConfigError(f"--no-relook needs --perception depth or rgb+depth, not {args.perception}")
    if args.record_wrist is not None and args.perception not in ("depth", "rgb+depth"):
        from soma_drake.errors import ConfigError

        raise ConfigError(f"--record_wrist needs --perception depth or rgb+depth, not {args.perception}")
    scenario = load(args)
    observe = args.target == "observe"
    out = make_output_dir(args.out, "--out")
    extra = {"scenario": args.scenario or "default"}
    if args.perception == "none":
        result = run_assembly(scenario, out, strategy=args.strategy, replay=args.replay, live=args.meshcat,
                              extra=extra, on_stage=lambda text: print(text, flush=True))
    else:
        from soma_drake.closed_loop import run_closed_loop

        result = run_closed_loop(scenario, out, perception=args.perception, strategy=args.strategy,
                                 replay=args.replay, live=args.meshcat, extra=dict(extra, relook=args.relook),
                                 on_stage=lambda text: print(text, flush=True),
                                 planner_options={"relook": args.relook,
                                                  "target": "observe" if observe else "given"},
                                 record_wrist=args.record_wrist)
        r = result.report
        seen = r.get("target") or {}
        if seen.get("source") == "observed" and "cells" in seen:
            print(f"target observed in {seen['views']} views ({seen['observe_sim_time_s']:.1f} s simulated): "
                  f"{len(seen['cells'])} cells, {'x'.join(map(str, seen['extent']))}, "
                  f"{'the' if seen['matches_true_shape'] else 'NOT the'} example's shape {seen['true_shape']}")
        for rec in r["recoveries"]:
            print(f"recovery at {rec['t']:.2f} s: {rec['detected']} -> {rec['action']}")
        if r["planner_state"] != "DONE":
            print(f"planner {r['planner_state']}: {r['planner_error']}")
    r = result.report
    worst = max((b["position_error_mm"] for b in r["per_block"]), default=0.0)
    c = r["min_clearance_m"]
    print(f"{'success' if result.success else 'FAILED'}: {r['shape']} with the {r['gripper']} gripper, "
          f"{r['blocks']} blocks in {r['simulated_assembly_time_s']:.1f} s simulated "
          f"({r['wall_time_s']:.1f} s wall), worst block {worst:.2f} mm, "
          f"path {r['path_length_m']:.2f} m, min clearance {'-' if c is None else f'{1e3 * c:.1f} mm'}")
    for name, path in result.paths.items():
        print(f"wrote {path}")
    return 0 if result.success else 1


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser(), _run, argv)


if __name__ == "__main__":
    sys.exit(main())
