"""`python -m soma_drake.bench sim`: campaigns of whole assemblies in the physics simulation, through Dask.

For every shape, gripper and seeded random layout (and, with `--faults`, the faults of each
trial: none, one seeded `random` fault, or named kinds) one trial: a scenario YAML text is
made here, and a Dask worker (`dask.distributed.LocalCluster` on this machine, processes of
one thread each, or the cluster at `--scheduler ADDRESS`) parses it and runs
`soma_drake.sim.run_assembly` on it: plan from ground truth, time and verify every move,
simulate the assembly (with the faults injected into the station) and read the blocks back
from the plant. A trial that raises (no plan, a move refused by the verification, a bad
scenario) is a failed trial with its one-line reason. `--workers 0` runs the same trial
function in this process, one after the other.

Prints a progress bar over the trials (stderr), then one row per trial (success, worst block
error, simulated assembly time, wall time of the trial, planning and trajectory-building time,
verification time, path length, minimum clearance, faults injected, recoveries) and a summary
per shape and gripper; `--json OUT` writes `{"trials": [...], "campaign": {...}}`.
"""

from __future__ import annotations

import dataclasses as dc
import json
import logging
import os
import statistics
import sys
import time
from pathlib import Path

from soma_drake.cli import check_output_file, int_at_least
from soma_drake.core.shapes import library_names
from soma_drake.errors import ConfigError, SomaError

HELP = "simulate campaigns of whole assemblies through Dask: success, assembly and wall time per shape and gripper"

#: Worker processes of the default LocalCluster: the machine's cores, at most 2.
DEFAULT_WORKERS = max(1, min(2, os.cpu_count() or 1))
#: Seconds to wait for the connection to a --scheduler.
SCHEDULER_TIMEOUT = 10


def add_arguments(p) -> None:
    p.add_argument("--shapes", nargs="*", default=None,
                   help="library shapes or shape files, or 'all' (default: the scenario's target_shape, cube)")
    p.add_argument("--grippers", nargs="*", default=["2dof", "1dof"], choices=("2dof", "1dof"))
    p.add_argument("--seeds", type=int_at_least(1), default=1, help="layouts per shape (default: 1)")
    p.add_argument("--seed0", type=int_at_least(0), default=0, help="first seed (default: 0)")
    p.add_argument("--strategy", choices=("first", "best"), default="first")
    p.add_argument("--faults", default="none", metavar="none|random|NAME,...",
                   help="faults per trial: none (default), random (one seeded fault), or kinds "
                        "(nudge, knock_over, slip; the camera faults noise_burst, dropped_depth, late_frame need "
                        "a camera, and the open-loop trials run without)")
    p.add_argument("--perception", choices=("none", "ground_truth", "depth", "rgb+depth"), default="none",
                   help="none (default): the open loop from ground truth; ground_truth / depth / rgb+depth: the "
                        "closed loop (PlannerSystem) seeing the blocks that way, recovering from what it sees")
    p.add_argument("--target", choices=("given", "observe"), default="given",
                   help="given (default): the shape is the trial's; observe: an example assembly of it stands "
                        "beside the blocks and the closed loop perceives it first (needs --perception "
                        "ground_truth, depth or rgb+depth)")
    p.add_argument("--scenario_text", default="{}", metavar="YAML",
                   help="overrides of the default scenario for every trial, e.g. '{pieces: my_pieces.json}'")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://host:8786); default: a LocalCluster here")
    p.add_argument("--workers", type=int_at_least(0), default=DEFAULT_WORKERS,
                   help=f"worker processes of the LocalCluster (default: {DEFAULT_WORKERS}); 0: run in this process")
    p.add_argument("--json", type=check_output_file, default=None, metavar="OUT", help="write every trial as JSON")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="keep each trial's report.json and time_split.png under DIR/<shape>_<gripper>_<seed>")


@dc.dataclass(frozen=True)
class TrialSpec:
    """One trial: what the table shows of it, and the scenario YAML text the worker runs."""

    shape: str
    gripper: str
    seed: int
    faults: tuple[str, ...]
    scenario_text: str
    strategy: str = "first"
    out: str | None = None
    perception: str = "none"
    target: str = "given"

    @property
    def key(self) -> str:
        return f"{self.shape}/{self.gripper}/{self.seed}"


def _shapes(names: list[str]) -> list[str]:
    known = library_names()
    names = known if names == ["all"] else names
    bad = [n for n in names if n not in known and not Path(n).is_file()]
    if bad:
        raise ConfigError(f"--shapes: unknown library shape(s) {', '.join(bad)}; known: {', '.join(known)}, all "
                          "(or a shape file)")
    return names


def trial_specs(args) -> list[TrialSpec]:
    """The campaign's trials, each with its whole scenario as YAML text (cameras off unless
    the closed loop sees through them). Every scenario is validated here, so a bad shape,
    scenario text or fault name is one ConfigError before any worker starts."""
    from soma_drake.station.faults import fault_name, faults_from_names
    from soma_drake.station.scenario import DEFAULT_NAME, load_scenario, scenario_to_yaml

    base = load_scenario(None, DEFAULT_NAME, args.scenario_text)
    target = getattr(args, "target", "given")
    if target == "observe" and args.perception == "none":
        raise ConfigError("--target observe needs the closed loop: --perception ground_truth, depth or rgb+depth")
    specs = []
    for name in [base.target_shape] if args.shapes is None else _shapes(args.shapes):
        for gripper in args.grippers:
            for seed in range(args.seed0, args.seed0 + args.seeds):
                cameras = base.cameras if args.perception in ("depth", "rgb+depth") else {}
                scenario = dc.replace(base, target_shape=name, gripper=gripper, random_seed=seed, cameras=cameras,
                                      camera_noise={c: n for c, n in base.camera_noise.items() if c in cameras}
                                      ).validate()
                if args.faults.strip() != "none":  # else the scenario text's own `faults:` list
                    faults = faults_from_names(args.faults, seed=seed, n_blocks=len(scenario.layout().blocks),
                                               cameras=[c for c, cfg in cameras.items() if cfg.depth])
                    scenario = dc.replace(scenario, faults=faults).validate()
                if target == "observe" and not scenario.target_model:
                    from soma_drake.station.scenario import example_spot

                    scenario = dc.replace(scenario, target_model=example_spot(scenario)).validate()
                faults = scenario.faults
                label = scenario.shape().name
                out = str(Path(args.out) / f"{label}_{gripper}_{seed}") if args.out else None
                specs.append(TrialSpec(label, gripper, seed, tuple(fault_name(f) for f in faults),
                                       scenario_to_yaml(scenario), args.strategy, out, args.perception,
                                       target))
    return specs


def run_trial(spec: TrialSpec) -> dict:
    """Runs one trial (in a Dask worker, or here): parses the scenario text, runs the
    assembly, and returns its row. A SomaError (no plan, a refused move, a bad scenario) is
    a failed trial with the error's one line, not an exception."""
    import io
    import tempfile

    from soma_drake.report import Progress
    from soma_drake.sim import run_assembly
    from soma_drake.station.scenario import load_scenario

    for name in ("soma_drake", "drake"):
        logging.getLogger(name).setLevel(logging.WARNING)
    row = {"shape": spec.shape, "gripper": spec.gripper, "seed": spec.seed, "faults": list(spec.faults),
           "perception": spec.perception}
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="soma_trial_") as tmp:
        try:
            scenario = load_scenario(None, None, spec.scenario_text)
            out = Path(spec.out) if spec.out else Path(tmp)
            quiet = Progress(io.StringIO(), tty=False, plain_interval=1e9)
            if spec.perception == "none":
                result = run_assembly(scenario, out, strategy=spec.strategy, replay=False, progress=quiet)
            else:
                from soma_drake.closed_loop import run_closed_loop

                result = run_closed_loop(scenario, out, perception=spec.perception, strategy=spec.strategy,
                                         replay=False, progress=quiet, planner_options={"target": spec.target})
        except SomaError as e:
            row.update(success=False, error=" ".join(str(e).split()), wall_time_s=time.perf_counter() - wall0,
                       injected_faults=[], recoveries=[])
            return row
    r = result.report
    worst = max((b["position_error_mm"] for b in r["per_block"]), default=0.0)
    row.update(success=result.success, worst_block_mm=worst,
               simulated_assembly_time_s=r["simulated_assembly_time_s"], wall_time_s=time.perf_counter() - wall0,
               realtime_factor=r["realtime_factor"], planning_time_ms=r.get("planning_time_ms"),
               trajectory_build_ms_per_move=r.get("trajectory_build_ms_per_move"),
               verify_time_s=r.get("verify_time_s"), path_length_m=r["path_length_m"],
               min_clearance_m=r["min_clearance_m"], moves=r["moves"], regrasps=r["regrasps"],
               injected_faults=r.get("faults", []), recoveries=r.get("recoveries", []))
    seen = r.get("target") or {}
    if seen.get("source") == "observed":
        row.update(target_matched=bool(seen.get("matches_true_shape")),
                   target_observe_s=seen.get("observe_sim_time_s"), target_views=seen.get("views"))
    return row


def _failed(spec: TrialSpec, error: BaseException) -> dict:
    """The row of a trial whose worker raised something other than a SomaError (a bug, a
    killed worker): failed, with the exception's type and first line."""
    text = " ".join(str(error).split()) or "(no message)"
    return {"shape": spec.shape, "gripper": spec.gripper, "seed": spec.seed, "faults": list(spec.faults),
            "success": False, "error": f"{type(error).__name__}: {text}", "injected_faults": [], "recoveries": []}


def run_campaign(specs: list[TrialSpec], *, workers: int = DEFAULT_WORKERS, scheduler: str | None = None,
                 progress: bool = True) -> tuple[list[dict], dict]:
    """Runs every trial through Dask (a LocalCluster of `workers` single-threaded processes, or
    the scheduler at `scheduler`; workers=0: in this process) with a progress bar over the
    trials; returns the rows in the order of `specs` and a description of the run."""
    wall0 = time.perf_counter()
    if scheduler is None and workers == 0:
        rows = _gather("in process", specs, ((s, lambda s=s: run_trial(s)) for s in specs), progress)
        return rows, _describe("in process", rows, wall0)
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
            where = f"LocalCluster, {workers} worker process{'es' if workers > 1 else ''}"
        else:
            try:
                client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as e:
                raise ConfigError(f"--scheduler {scheduler}: cannot connect ({' '.join(str(e).split())})") from None
            where = f"scheduler {scheduler}, {len(client.scheduler_info()['workers'])} workers"
        with client:
            futures = client.map(run_trial, specs, key=[f"trial-{s.key}" for s in specs], pure=False)
            spec_of = {f.key: s for f, s in zip(futures, specs)}
            rows = _gather(where, specs, ((spec_of[f.key], f.result) for f in as_completed(futures)), progress)
    finally:
        if cluster is not None:
            cluster.close()
    return rows, _describe(where, rows, wall0)


def _gather(where: str, specs: list[TrialSpec], results, progress: bool) -> list[dict]:
    """The rows of `results` ((spec, get_row) as the trials finish), in the order of `specs`,
    with a progress bar over the trials. A trial whose get_row raises (a bug, a killed
    worker; SomaErrors are rows already) is a failed row, and the campaign goes on."""
    from tqdm import tqdm

    rows: dict[str, dict] = {}
    with tqdm(total=len(specs), desc="trials", unit="trial", file=sys.stderr, disable=not progress,
              mininterval=0.5, dynamic_ncols=True) as bar:
        for spec, get_row in results:
            try:
                row = get_row()
            except Exception as e:  # noqa: BLE001 - fails this trial only
                row = _failed(spec, e)
            rows[spec.key] = row
            bar.set_postfix_str(f"{spec.key} {'ok' if row['success'] else 'FAILED'}", refresh=False)
            bar.update(1)
    return [rows[s.key] for s in specs]


def _describe(where: str, rows: list[dict], wall0: float) -> dict:
    return {"where": where, "trials": len(rows), "succeeded": sum(r["success"] for r in rows),
            "wall_time_s": time.perf_counter() - wall0}


def _num(row: dict, key: str, width: int, fmt: str, scale: float = 1.0) -> str:
    """A figure of the row right-aligned in `width`, or '-' where the run has none (the
    closed loop plans and verifies move by move: no whole-plan planning or verify time)."""
    v = row.get(key)
    return f"{'-':>{width}}" if v is None else f"{scale * v:>{width}{fmt}}"


def _print_table(trials: list[dict]) -> None:
    print(f"{'shape':<10}{'gripper':>8}{'seed':>5}{'ok':>4}{'worst mm':>9}{'sim s':>7}{'wall s':>7}"
          f"{'rtf':>6}{'plan ms':>8}{'traj ms/move':>13}{'verify s':>9}{'path m':>7}{'clear mm':>9}"
          f"{'rec':>4}  faults")
    for t in trials:
        fired = ",".join(f"{f['kind']}@{f['time']:.1f}s" for f in t.get("injected_faults", [])) or "-"
        head = f"{t['shape']:<10}{t['gripper']:>8}{t['seed']:>5}"
        if "simulated_assembly_time_s" not in t:
            print(f"{head}  FAILED before simulating: {t['error']}")
            continue
        print(f"{head}{'yes' if t['success'] else 'NO':>4}{t['worst_block_mm']:>9.2f}"
              f"{t['simulated_assembly_time_s']:>7.1f}{t['wall_time_s']:>7.1f}"
              f"{t['realtime_factor'] or 0:>6.2f}{_num(t, 'planning_time_ms', 8, '.1f')}"
              f"{_num(t, 'trajectory_build_ms_per_move', 13, '.0f')}{_num(t, 'verify_time_s', 9, '.1f')}"
              f"{t['path_length_m']:>7.2f}{_num(t, 'min_clearance_m', 9, '.2f', 1e3)}"
              f"{len(t['recoveries']):>4}  {fired}")


def summary(trials: list[dict]) -> list[dict]:
    """Per shape and gripper: trials, successes, simulated assembly time (mean, min, max),
    trial wall time (mean), faults injected and recoveries used."""
    out = []
    for key in dict.fromkeys((t["shape"], t["gripper"]) for t in trials):
        rows = [t for t in trials if (t["shape"], t["gripper"]) == key]
        times = [t["simulated_assembly_time_s"] for t in rows if "simulated_assembly_time_s" in t]
        walls = [t["wall_time_s"] for t in rows if "wall_time_s" in t]
        out.append({"shape": key[0], "gripper": key[1], "trials": len(rows),
                    "succeeded": sum(t["success"] for t in rows),
                    "simulated_assembly_time_s": None if not times else
                    {"mean": statistics.fmean(times), "min": min(times), "max": max(times)},
                    "wall_time_s_mean": statistics.fmean(walls) if walls else None,
                    "faults_injected": sum(len(t.get("injected_faults", [])) for t in rows),
                    "recoveries": sum(len(t.get("recoveries", [])) for t in rows)})
    return out


def run(args) -> int:
    specs = trial_specs(args)
    trials, campaign = run_campaign(specs, workers=args.workers, scheduler=args.scheduler)
    _print_table(trials)
    rows = summary(trials)
    print("\nsummary")
    for s in rows:
        line = f"{s['shape']:<10}{s['gripper']:>8}  success {s['succeeded']}/{s['trials']}"
        if s["simulated_assembly_time_s"]:
            t = s["simulated_assembly_time_s"]
            line += f", simulated {t['mean']:.1f} s mean ({t['min']:.1f}-{t['max']:.1f})"
        if s["faults_injected"]:
            line += f", {s['faults_injected']} faults injected, {s['recoveries']} recoveries"
        print(line)
    print(f"{campaign['trials']} trials ({campaign['where']}) in {campaign['wall_time_s']:.1f} s wall")
    if args.json:
        campaign.update(faults=args.faults, strategy=args.strategy, summary=rows)
        Path(args.json).write_text(json.dumps({"trials": trials, "campaign": campaign}, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0 if all(t["success"] for t in trials) else 1
