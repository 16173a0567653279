"""`python -m soma_drake.bench tilted`: accuracy and time of the tilted-block 6-DoF fit.

Renders blocks leaning on another block's top edge (every piece that can, at several
angles) and blocks knocked over against another's side (`perception.tilted_scenes`),
seen by the wrist camera 0.25 m above with the simulated sensor faults, runs the depth
detector (whose `not_flat` segments get `perception.tilted_pose` fits) and prints, per
status, how many fits and how far off they are (modulo the piece's symmetry), and the
time per fit. The first fit, which imports Open3D, is timed apart.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from soma_drake.cli import int_at_least
from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import cell_centres

HELP = "accuracy and time of the 6-DoF fit of tilted (leaning, knocked-over) blocks"

#: (piece, label, support, support label, angle deg): blocks leaning on a support's edge.
LEANING = [(p, 1, s, 1, a) for p, s in (("L", "T"), ("T", "L"), ("Z", "T"), ("P", "T"), ("A", "L"), ("B", "L"))
           for a in (21, 30, 40, 45)]
#: Blocks knocked over against a support's side.
KNOCKED = [("V", 13, "L", 1, 50), ("V", 13, "L", 1, 60), ("L", 13, "T", 1, 50), ("L", 13, "T", 1, 60),
           ("A", 8, "L", 1, 60), ("P", 10, "T", 1, 50), ("P", 10, "T", 1, 60)]


def _height(text: str) -> float:
    """An argparse `type`: a camera height in 0.1..0.8 m."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.1 <= value <= 0.8:
        raise argparse.ArgumentTypeError(f"expected a height in 0.1..0.8 m, got {text!r}")
    return value


def add_arguments(p) -> None:
    p.add_argument("--seeds", type=int_at_least(1), default=2, metavar="K",
                   help="random yaws and noise seeds per case (default: 2)")
    p.add_argument("--seed0", type=int_at_least(0), default=0, help="first seed (default: 0)")
    p.add_argument("--height", type=_height, default=0.25, help="camera height above the block, m (default: 0.25)")
    p.add_argument("--no-noise", action="store_true", help="clean depth images")
    p.add_argument("--verbose", action="store_true", help="print every fit")


def run(args) -> int:
    from soma_drake.perception.depth_detector import DepthBlockDetector
    from soma_drake.perception.render_scene import RenderScene, wrist_camera_config
    from soma_drake.perception.sensor_noise import DepthNoiseConfig, noisy_view
    from soma_drake.perception.tilted_pose import pose_error
    from soma_drake.perception.tilted_scenes import knocked_scene, leaning_scene
    from soma_drake.perception.views import look_at_pose

    cam = wrist_camera_config()
    det = DepthBlockDetector()
    unit = det.config.unit
    rows = {"ok": [], "ambiguous": [], "poor_fit": []}
    wrong, missed, times, cpus, first = 0, 0, [], [], None
    cases = [(leaning_scene, c) for c in LEANING] + [(knocked_scene, c) for c in KNOCKED]
    n = 0
    for make, (p, l, s, sl, a) in cases:
        for seed in range(args.seed0, args.seed0 + args.seeds):
            rng = np.random.default_rng(seed)
            yaw = float(rng.uniform(-math.pi, math.pi))
            try:
                sc = make(SOMA[p], l, SOMA[s], sl, math.radians(a), yaw=yaw)
            except ValueError:
                continue
            scene = RenderScene(sc.blocks)
            aim = cell_centres(sc.tilted.piece, sc.tilted.X_TB).mean(axis=0)[:2]
            view = scene.render(cam, look_at_pose(aim, args.height))
            if not args.no_noise:
                view = noisy_view(view, rng, DepthNoiseConfig(seed=seed))
            del scene
            t0, c0 = time.perf_counter(), time.process_time()
            result = det.detect(view)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            n += 1
            fits = result.tilted()
            tag = f"{sc.kind} {p} on {s} {a} deg yaw {yaw:+.2f}"
            if not fits:
                missed += 1
                print(f"  no not_flat fit: {tag}: {[i.kind for i in result.issues]}")
                continue
            fit = fits[0]
            if first is None:
                first = fit.time_s
            else:
                times.append(fit.time_s)
                cpus.append(cpu)
            err = None
            cands = [(fit.piece, fit.X_TB)] + list(fit.alternatives) if fit.X_TB is not None else []
            for name, X in cands:
                if name == p:
                    e = pose_error(SOMA[p], X, sc.tilted.X_TB, unit)
                    if err is None or e[0] < err[0]:
                        err = e
            right = fit.status == "ok" and fit.piece == p and err is not None \
                and err[0] <= 0.003 and err[1] <= math.radians(3)
            if fit.status == "ok" and not right:
                wrong += 1
            rows[fit.status].append((err, fit.piece == p, fit.time_s))
            if args.verbose or (fit.status == "ok" and not right):
                e = "-" if err is None else f"{err[0] * 1000:.2f} mm {math.degrees(err[1]):.2f} deg"
                print(f"  {tag}: {fit.summary()} [{e}] fit {fit.time_s * 1000:.0f} ms, view {wall * 1000:.0f} ms")
    print(f"tilted blocks: {n} views ({len(LEANING)} leaning and {len(KNOCKED)} knocked-over cases x "
          f"{args.seeds} seeds, infeasible ones skipped), camera {args.height:.2f} m above, "
          f"{'clean' if args.no_noise else 'sensor noise'}")
    ok = rows["ok"]
    errs = [e for e, same, _ in ok if e is not None and same]
    print(f"  ok: {len(ok)}  ambiguous: {len(rows['ambiguous'])} (truth among the candidates: "
          f"{sum(e is not None for e, _, _ in rows['ambiguous'])})  poor fit: {len(rows['poor_fit'])}  "
          f"no fit: {missed}  confident and wrong (piece, or > 3 mm / 3 deg): {wrong}")
    if errs:
        pos = [e[0] * 1000 for e in errs]
        rot = [math.degrees(e[1]) for e in errs]
        print(f"  ok fits: position error mean {statistics.fmean(pos):.2f} / max {max(pos):.2f} mm, "
              f"rotation error mean {statistics.fmean(rot):.2f} / max {max(rot):.2f} deg")
    if times:
        ts = sorted(t * 1000 for t in times)
        print(f"  time per tilted block fit: median {statistics.median(ts):.0f}, "
              f"90th percentile {ts[int(0.9 * (len(ts) - 1))]:.0f}, max {ts[-1]:.0f} ms "
              f"wall (first fit, with the Open3D import: {first * 1000:.0f} ms); CPU time of the "
              f"whole view (all threads): median {statistics.median(cpus) * 1000:.0f}, max {max(cpus) * 1000:.0f} ms")
    return 0
