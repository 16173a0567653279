"""`python -m soma_drake.bench verify`: collision-checked verification, its cost and a sweep.

One plan (default): plans an assembly on a scenario's layout (or reads a plan), builds its timed
motions with the project's trajectory builder (`station.execution.plan_motions`) and checks them
with `MotionChecker`, reporting the checking time per second of trajectory and per sample.

A sweep (`--shapes ...`): the same plan -> trajectories -> whole-robot check for every shape,
gripper and seeded layout of the default scenario, without the physics simulation: one line per
case (ok, moves, re-grasps, joint-space wrist turns, least clearance, or the first failure), then
the count; exit code 1 when a case fails.
"""

from __future__ import annotations

import dataclasses as dc
import time

from soma_drake.cli import int_at_least

HELP = ("time the collision check of a plan's moves (s of checking per s of trajectory), or verify every "
        "shape x gripper x seed on the whole robot (--shapes)")


def add_arguments(p) -> None:
    p.add_argument("--shape", default="cube", help="target shape (default: cube)")
    p.add_argument("--scenario", default="default", help="scenario name in diagrams/sim.yaml (default: default)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="random layout seed (default: 0)")
    p.add_argument("--moves", type=int_at_least(1), default=None, help="check only the first N moves")
    p.add_argument("--plan", metavar="PLAN.json", help="check this plan (its layout and gripper) instead of planning")
    p.add_argument("--shapes", nargs="+", default=None, metavar="NAME|all",
                   help="sweep: verify these library shapes (or all) over --grippers and --seeds")
    p.add_argument("--grippers", nargs="+", default=["1dof", "2dof"], choices=("1dof", "2dof"),
                   help="sweep: grippers (default: both)")
    p.add_argument("--seeds", type=int_at_least(1), default=1, help="sweep: layouts per shape (default: 1)")
    p.add_argument("--seed0", type=int_at_least(0), default=0, help="sweep: first seed (default: 0)")
    p.add_argument("--strategy", default="first", choices=("first", "best"), help="sweep: planner strategy")


def sweep(args) -> int:
    from soma_drake.core.planner import plan_assembly
    from soma_drake.core.shapes import library_names
    from soma_drake.errors import ConfigError, SomaError
    from soma_drake.station.execution import make_checker, plan_motions, station_arm
    from soma_drake.station.scenario import load_scenario

    known = library_names()
    shapes = known if args.shapes == ["all"] else tuple(args.shapes)
    bad = [n for n in shapes if n not in known]
    if bad:
        raise ConfigError(f"--shapes: unknown library shape(s) {', '.join(bad)}; known: {', '.join(known)}, all")
    base = load_scenario(None, args.scenario, "{}")
    ok = total = 0
    for gripper in args.grippers:
        for shape in shapes:
            for seed in range(args.seed0, args.seed0 + args.seeds):
                total += 1
                head = f"{shape:9s} {gripper} seed {seed}:"
                try:
                    sc = dc.replace(base, target_shape=shape, gripper=gripper, random_seed=seed).validate()
                    t0 = time.perf_counter()
                    plan = plan_assembly(sc.shape(), sc.layout(), sc.gripper_config(), strategy=args.strategy)
                    plan_ms = (time.perf_counter() - t0) * 1e3
                    motions = plan_motions(sc, plan, arm=station_arm(sc))
                    report = make_checker(sc).check(motions)
                except SomaError as e:
                    print(f"{head} ERROR {' '.join(str(e).split())}", flush=True)
                    continue
                joint_turns = sum(p.name == "turn_joint" for m in motions for p in m.phases)
                if report.ok:
                    ok += 1
                    c = report.min_clearance
                    print(f"{head} ok, {len(plan.moves)} moves ({plan.regrasps} re-grasps), plan {plan_ms:.0f} ms, "
                          f"{joint_turns} joint-space turns, least clearance "
                          f"{'-' if c is None else f'{c.distance * 1e3:.1f} mm'}", flush=True)
                else:
                    print(f"{head} FAIL ({len(report.failures)}): {report.failures[0].message}", flush=True)
    print(f"{ok}/{total} verified")
    return 0 if ok == total else 1


def run(args) -> int:
    if args.shapes is not None:
        return sweep(args)
    from soma_drake.core.planner import plan_assembly
    from soma_drake.station.execution import make_checker, plan_motions, scenario_for_plan
    from soma_drake.station.scenario import load_scenario

    scenario = load_scenario(None, args.scenario, "{random_seed: %d, target_shape: %s}" % (args.seed, args.shape))
    if args.plan:
        from soma_drake.core.plan import AssemblyPlan

        plan = AssemblyPlan.load(args.plan)
    else:
        plan = plan_assembly(scenario.shape(), scenario.layout(), scenario.gripper)
    if args.moves is not None:
        plan = dc.replace(plan, moves=plan.moves[: args.moves])
    scenario = scenario_for_plan(scenario, plan)
    t0 = time.perf_counter()
    motions = plan_motions(scenario, plan)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    checker = make_checker(scenario)
    t_setup = time.perf_counter() - t0
    report = checker.check(motions)
    source = args.plan or f"{args.shape}, scenario {args.scenario}, seed {args.seed}"
    print(f"verify bench: {source}, gripper {plan.gripper}: "
          f"{len(motions)} motions, built in {t_build:.2f} s (Toppra, analytic IK), checker set up in {t_setup:.2f} s")
    print(f"  {'motion':<22} {'ok':<4} {'traj s':>7} {'samples':>8} {'check s':>8} {'s/s':>7} {'min clear mm':>12}")
    for m in report.motions:
        c = "-" if m.min_clearance is None else f"{m.min_clearance.distance * 1e3:.2f}"
        print(f"  {m.label:<22} {'ok' if m.ok else 'FAIL':<4} {m.duration:7.2f} {m.samples:8d} {m.check_time:8.3f} "
              f"{m.check_time / m.duration:7.4f} {c:>12}")
    rate = report.check_time / report.duration
    print(f"  total: {report.duration:.2f} s of trajectory, {report.samples} samples, checked in "
          f"{report.check_time:.3f} s = {rate:.4f} s per s of trajectory "
          f"({1e6 * report.check_time / max(1, report.samples):.0f} us per sample)")
    print(report.summary())
    return 0
