"""Plan, build the trajectories and verify them on the whole robot, over shapes and seeds.

    python -m soma_drake.station.verify_sweep [--shapes all|NAME ...] [--grippers 1dof 2dof]
        [--seeds N] [--seed0 S] [--strategy first|best]

For each case the default scenario's seeded layout is planned (`plan_assembly`), turned
into timed motions (`plan_motions`) and checked by Drake's collision checker
(`make_checker(scenario).check`), without the physics simulation: one line per case
(ok, moves, re-grasps, joint-space wrist turns, the least clearance, or the first
failure), then the count. Exit code 1 when a case fails.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
import time

SHAPES = ("cube", "pyramid", "bridge", "bathtub", "apartment", "stair", "tower")


def main(argv=None) -> int:
    from soma_drake.core.planner import plan_assembly
    from soma_drake.errors import SomaError
    from soma_drake.station.execution import make_checker, plan_motions, station_arm
    from soma_drake.station.scenario import load_scenario

    ap = argparse.ArgumentParser(prog="python -m soma_drake.station.verify_sweep", description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", nargs="+", default=["all"])
    ap.add_argument("--grippers", nargs="+", default=["1dof", "2dof"], choices=("1dof", "2dof"))
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--strategy", default="first", choices=("first", "best"))
    args = ap.parse_args(argv)
    shapes = SHAPES if args.shapes == ["all"] else tuple(args.shapes)
    base = load_scenario(None, "default", "{}")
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
                    print(f"{head} ERROR {e}", flush=True)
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


if __name__ == "__main__":
    sys.exit(main())
