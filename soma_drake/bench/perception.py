"""`python -m soma_drake.bench perception`: accuracy and speed of both perception pipelines.

Renders seeded random scenes (all seven Soma pieces in random stable orientations and
yaws, `soma_drake.core.layout.random_layout`) with the simulated sensor faults of
`soma_drake.perception.sensor_noise`, and example target assemblies (every library
shape, built from a solver solution at a random pose), then runs

  * the depth pipeline (§4.2): wrist-camera overview at 0.62 m, a close-up at 0.25 m
    above every block, four 35-degree tilted views around ambiguous blocks, fused;
  * the RGB pipeline (§4.1): one 1600 x 1200 ceiling image from 1.2 m, colour
    segmentation calibrated once on a separate clean scene;
  * target-shape detection: a top view and eight tilted views of each assembly,

and prints type and orientation accuracy, position error (mean and worst, mm) and yaw
error (mean and worst, degrees), for all blocks and split into flat ones (the paper's
targets are for those) and upright ones (`core.layout.is_upright`), target-shape cell
accuracy, and the detection time per view. The paper's figures are printed next to ours.

Timing: each scene's renderer is torn down, and Python's garbage collector run,
between scenes, outside every timed call -- otherwise the collector, triggered by the
detector's allocations, frees the previous scene's Drake diagram inside a timed
detection (measured: 30-140 ms pauses). The time the collector still spends inside
detections is printed (`gc inside detection`), and the three slowest views are re-run
at the end (`again`): slow again is the view's work, fast again was the machine.
"""

from __future__ import annotations

import argparse
import gc
import math
import platform
import statistics
import sys
import time

import numpy as np

from soma_drake.cli import int_at_least
from soma_drake.core.layout import is_upright, random_layout
from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import block_pose, cell_centres, make_transform, placement_pose, rot_z
from soma_drake.core.shapes import library_names, library_shape
from soma_drake.core.solver import solve

HELP = "accuracy and speed of the depth and RGB block detectors and of target-shape detection"


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _shape_names(text: str) -> str:
    """An argparse `type`: 'all', 'none' or comma-separated library shape names, checked."""
    if text in ("all", "none"):
        return text
    names = [n.strip() for n in text.split(",")]
    unknown = [n for n in names if n not in library_names()]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown library shape {unknown[0]!r}; known: {', '.join(library_names())}")
    return text


#: Named target view sets: indices into `views.target_poses` (top, 4 at 40 deg, 4 at 60 deg).
VIEW_SETS = {"survey": tuple(range(9)), "top": (0,), "top3": (0, 1, 7), "top5": (0, 1, 2, 3, 4)}


def _view_set(text: str) -> tuple[int, ...]:
    """An argparse `type`: a named view set or N (the first N of the survey's nine)."""
    if text in VIEW_SETS:
        return VIEW_SETS[text]
    try:
        n = int(text)
    except ValueError:
        n = None
    if n is None or not 1 <= n <= 9:
        raise argparse.ArgumentTypeError(f"expected 1..9 or one of {', '.join(VIEW_SETS)}, got {text!r}")
    return tuple(range(n))


def _palette(text: str):
    """An argparse `type`: 'default', 'random' or a YAML file of block colours
    (`piece: [r, g, b]`, sRGB 0..1, every piece of the set), checked here."""
    if text in ("default", "random"):
        return text
    from soma_drake.errors import SomaError
    try:
        return load_paint(text)
    except SomaError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def load_paint(path) -> dict:
    """Block colours (sRGB 0..1 per piece) from a YAML mapping; ConfigError naming the
    file and the bad entry."""
    import yaml

    from soma_drake.errors import ConfigError
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"palette file {str(path)!r}: {exc}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise ConfigError(f"palette file {str(path)!r}: expected a mapping piece: [r, g, b]")
    missing = [n for n in SOMA.names if n not in data]
    unknown = [n for n in data if n not in SOMA.names]
    if missing or unknown:
        raise ConfigError(f"palette file {str(path)!r}: " + (f"no colour for piece {missing[0]!r}" if missing
                                                            else f"unknown piece {unknown[0]!r}"))
    out = {}
    for name, c in data.items():
        ok = isinstance(c, list) and len(c) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        and 0 <= v <= 1 for v in c)
        if not ok:
            raise ConfigError(f"palette file {str(path)!r}: colour of {name!r} must be 3 numbers in 0..1, got {c!r}")
        out[name] = tuple(float(v) for v in c)
    return out


def add_arguments(p) -> None:
    p.add_argument("--scenes", type=_positive_int, default=50, metavar="N",
                   help="random block scenes (default: 50)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the first scene, >= 0 (default: 0)")
    p.add_argument("--shapes", default="all", type=_shape_names,
                   help="comma-separated library shapes for target detection, 'all' or 'none'")
    p.add_argument("--no-noise", action="store_true", help="clean images (no simulated sensor faults)")
    p.add_argument("--no-rgb", action="store_true", help="skip the ceiling-camera RGB pipeline")
    p.add_argument("--verbose", action="store_true", help="print every wrong or ambiguous block")
    p.add_argument("--palette", type=_palette, default="default", metavar="default|random|FILE",
                   help="block colours: the piece set's ('default'), one random palette ('random'), or a YAML "
                        "file 'piece: [r, g, b]'; other than default, the RGB pipeline is run with the stale "
                        "default calibration and with a palette learned from a depth+colour survey")
    p.add_argument("--save-palette", metavar="FILE", default=None,
                   help="where to save the learned palette (YAML; default: a temporary file)")
    p.add_argument("--views", type=_view_set, default=VIEW_SETS["survey"], metavar="N|" + "|".join(VIEW_SETS),
                   help="target views before planned ones: the first N of the survey's nine, or a named set "
                        "(default: survey)")
    p.add_argument("--extra-views", type=int_at_least(0), default=4, metavar="K",
                   help="planned target views at most, while a shape is undecided (default: 4)")
    p.add_argument("--assemblies", type=int_at_least(0), default=6, metavar="N",
                   help="random polycube assemblies of the pieces as held-out targets (default: 6)")
    p.add_argument("--no-oblique", action="store_true", help="skip the single 20-degree oblique views")
    p.add_argument("--repeat", type=_positive_int, default=1, metavar="N",
                   help="time every view's detection N times and also report the best of N per view: the "
                        "view's own cost, without the pauses other processes cause on a shared machine "
                        "(default: 1)")


def _pose_errors(piece, truth, det):
    """(orientation ok, position error m, yaw error rad) of a detection against the truth."""
    X_t = truth.X_TB(piece)
    X_e = det.X_TB(SOMA)
    a = cell_centres(piece, X_t)
    b = cell_centres(piece, X_e)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    # Same cells (up to the pose error) <=> same physical orientation class.
    ok = bool(np.all(d.min(axis=1) < 0.3 * 0.025) and np.all(d.min(axis=0) < 0.3 * 0.025))
    pos = math.hypot(det.x - truth.x, det.y - truth.y)
    q = math.pi / 2
    dyaw = (det.yaw - truth.yaw + q / 2) % q - q / 2
    return ok, pos, abs(dyaw)


class _Stats:
    def __init__(self):
        self.blocks = 0
        self.type_ok = 0
        self.orient_ok = 0
        self.ambiguous = 0
        self.ambiguous_right = 0
        self.pos: list[float] = []
        self.yaw: list[float] = []
        self.upright: list[bool] = []    # per entry of pos / yaw: core.layout.is_upright
        self.issues = 0
        self.wrong_unflagged = 0
        self.wrong_flagged = 0
        self.blocks_typed = 0

    def add(self, layout, detections, verbose: bool, tag: str, seed: int, check_poses: bool = True):
        self.blocks_typed += len(detections.blocks)
        for b, truth, flagged in _wrong_types(layout, detections):
            if flagged:
                self.wrong_flagged += 1
            else:
                self.wrong_unflagged += 1
            if verbose:
                print(f"  {tag} scene {seed}: {b.piece} label {b.label} at ({b.x:.3f}, {b.y:.3f}) is a "
                      f"{truth.piece} label {truth.label}, {'flagged' if flagged else 'NOT FLAGGED'}",
                      file=sys.stderr)
        if not check_poses:
            return
        by_piece = detections.by_piece()
        for truth in layout.blocks:
            piece = SOMA[truth.piece]
            self.blocks += 1
            det = by_piece.get(truth.piece)
            if det is None or math.hypot(det.x - truth.x, det.y - truth.y) > 0.025:
                if verbose:
                    print(f"  {tag} scene {seed}: {truth.piece} not found", file=sys.stderr)
                continue
            self.type_ok += 1
            ok, pos, dyaw = _pose_errors(piece, truth, det)
            if det.ambiguous:
                self.ambiguous += 1
                self.ambiguous_right += ok
            elif ok:
                self.orient_ok += 1
                self.pos.append(pos)
                self.yaw.append(dyaw)
                self.upright.append(is_upright(piece, truth.label))
            if verbose and (not ok or det.ambiguous or pos > 0.0005 or dyaw > math.radians(0.5)):
                print(f"  {tag} scene {seed}: {truth.piece} label {truth.label} -> {det.label} "
                      f"ambiguous={det.ambiguous} {det.alternatives} pos {pos * 1e3:.3f} mm "
                      f"yaw {math.degrees(dyaw):.3f} deg", file=sys.stderr)
        for i in detections.issues:
            if i.kind != "missing_piece":
                self.issues += 1
                if verbose:
                    print(f"  {tag} scene {seed}: issue {i.kind}: {i.message}", file=sys.stderr)

    def rows(self):
        n = max(self.blocks, 1)
        unamb = self.blocks - self.ambiguous
        pos = np.array(self.pos) * 1e3
        yaw = np.degrees(np.array(self.yaw))
        up = np.array(self.upright, dtype=bool)

        def split(x):
            out = []
            for name, sel in (("flat", ~up), ("upright", up)):
                out.append(f"{name} ({sel.sum()}) {x[sel].mean():.3f} / {x[sel].max():.3f}" if sel.any()
                           else f"{name} (0) -")
            return ",  ".join(out)

        return [
            ("blocks", f"{self.blocks}"),
            ("type correct", f"{self.type_ok}/{self.blocks} ({100 * self.type_ok / n:.1f} %)"),
            ("orientation correct (unambiguous)", f"{self.orient_ok}/{unamb} ({100 * self.orient_ok / max(unamb, 1):.1f} %)"),
            ("flagged ambiguous", f"{self.ambiguous} (best guess right: {self.ambiguous_right})"),
            ("position error mean / worst (mm)", f"{pos.mean():.3f} / {pos.max():.3f}" if len(pos) else "-"),
            ("yaw error mean / worst (deg)", f"{yaw.mean():.3f} / {yaw.max():.3f}" if len(yaw) else "-"),
            ("  position, flat / upright blocks (mm)", split(pos) if len(pos) else "-"),
            ("  yaw, flat / upright blocks (deg)", split(yaw) if len(yaw) else "-"),
            ("issues reported (not missing)", f"{self.issues}"),
            ("wrong type or orientation, unflagged", f"{self.wrong_unflagged}  (flagged: {self.wrong_flagged})"),
        ]


def _wrong_types(layout, detections):
    """(detection, nearest true block, flagged) for every detection whose cubes are not
    the nearest true block's: a wrong piece, orientation or place. Flagged means
    ambiguous or an issue within 5 cm."""
    out = []
    for b in detections.blocks:
        truth = min(layout.blocks, key=lambda t: math.hypot(t.x - b.x, t.y - b.y))
        a = cell_centres(SOMA[truth.piece], truth.X_TB(SOMA[truth.piece]))
        c = cell_centres(SOMA[b.piece], b.X_TB(SOMA))
        same = (truth.piece == b.piece and len(a) == len(c)
                and np.linalg.norm(a[:, None] - c[None], axis=2).min(axis=1).max() < 0.3 * 0.025)
        if not same:
            flagged = b.ambiguous or any(math.hypot(i.x - b.x, i.y - b.y) < 0.05 for i in detections.issues
                                         if np.isfinite(i.x))
            out.append((b, truth, flagged))
    return out


def _same_cells_up_to_yaw(a, b) -> tuple[bool, float]:
    """(cells ok: equal, Jaccard cell accuracy) of cell sets a, b, best over the 4 quarter
    turns. Not `TargetObservation.exact`, which says that nothing was assumed."""
    A = np.array(a, dtype=np.int64)
    B = {tuple(c) for c in b}
    best = 0.0
    cells_ok = False
    for k in range(4):
        R = np.rint(rot_z(k * math.pi / 2)).astype(np.int64)
        c = A @ R.T
        c -= c.min(axis=0)
        S = {tuple(x) for x in c}
        j = len(S & B) / max(len(S | B), 1)
        best = max(best, j)
        cells_ok |= S == B
    return cells_ok, best


def run(args) -> int:
    # Imported here: Drake rendering is only needed when the benchmark runs.
    from soma_drake.perception.color_segmentation import LabColorSegmenter
    from soma_drake.perception.depth_detector import DepthBlockDetector
    from soma_drake.perception.pipeline import survey_blocks, survey_target
    from soma_drake.perception.render_scene import (RenderScene, SceneBlock, ceiling_camera_config,
                                                    wrist_camera_config)
    from soma_drake.perception.rgb_detector import RgbBlockDetector
    from soma_drake.perception.sensor_noise import ColorNoiseConfig, DepthNoiseConfig, noisy_view
    from soma_drake.perception.views import look_at_pose

    from dataclasses import replace

    from soma_drake.perception.palette import learn_palette, load_palette, random_palette, save_palette

    if args.palette == "default":
        paint = None
    elif args.palette == "random":
        paint = random_palette(np.random.default_rng(args.seed + 4242), SOMA)
    else:
        paint = args.palette

    def painted(piece):
        return piece if paint is None else replace(piece, color=paint[piece.name])

    depth_noise = None if args.no_noise else DepthNoiseConfig()
    color_noise = None if args.no_noise else ColorNoiseConfig()
    wrist = wrist_camera_config()
    ceiling = ceiling_camera_config()
    X_ceiling = look_at_pose((0.45, 0.0), 1.2, yaw=math.pi / 2)
    detector = DepthBlockDetector(SOMA)

    rgb = None
    if not args.no_rgb:
        # Colour calibration: one clean reference image with known block masks.
        cal = random_layout(SOMA, 10_000)
        scene = RenderScene([SceneBlock(SOMA[b.piece], b.X_TB(SOMA[b.piece])) for b in cal.blocks])
        v = scene.render(ceiling, X_ceiling)
        mask = np.full(v.labels.shape, -1)
        for i, b in enumerate(cal.blocks):
            mask[v.labels == i] = SOMA.index(b.piece)
        rgb = RgbBlockDetector(SOMA, LabColorSegmenter.calibrate([v.rgb], [mask], SOMA.names))
    rgb_learned, palette_path, palette = None, None, None
    if rgb is not None and paint is not None:
        # The palette it was not given: one depth+colour survey of a calibration scene
        # (blocks typed by shape) learns it, with the ceiling image taken then; it is
        # saved and loaded back as a later run would.
        import tempfile
        cal = random_layout(SOMA, 10_001)
        scene = RenderScene([SceneBlock(painted(SOMA[b.piece]), b.X_TB(SOMA[b.piece])) for b in cal.blocks])
        crng = np.random.default_rng(10_001)
        cap = lambda n, X: noisy_view(scene.render(wrist, X, name=n), crng, depth_noise, color_noise)
        cs = survey_blocks(cap, DepthBlockDetector(SOMA))
        ceil = noisy_view(scene.render(ceiling, X_ceiling, name="ceiling"), crng, color=color_noise)
        palette_path = args.save_palette or tempfile.mkstemp(suffix=".yaml", prefix="palette_")[1]
        save_palette(learn_palette(cs.views + [ceil], cs.detections, SOMA), palette_path)
        palette = load_palette(palette_path, SOMA)
        rgb_learned = RgbBlockDetector(SOMA, LabColorSegmenter.from_palette(palette, SOMA))
        del scene, cap, cs

    depth_stats, rgb_stats, learned_stats = _Stats(), _Stats(), _Stats()
    oblique_single, oblique_fused = _Stats(), _Stats()
    oblique_dups = [0, 0]
    view_times, view_cpu, rgb_times, fused_times, ov_times, cl_times = [], [], [], [], [], []
    best_times: list[float] = []   # s, best of --repeat detections of each view
    slow_views: list[tuple[float, float, int, str, object]] = []   # (wall s, cpu s, seed, name, view)
    gc_in_detect = [0.0, 0.0]        # s spent collecting garbage inside detections, max one pass
    gc_mark = [None]

    def on_gc(phase, info):
        if phase == "start":
            gc_mark[0] = time.perf_counter()
        elif gc_mark[0] is not None:
            dt = time.perf_counter() - gc_mark[0]
            if in_detection[0]:
                gc_in_detect[0] += dt
                gc_in_detect[1] = max(gc_in_detect[1], dt)

    in_detection = [False]
    detect = detector.detect

    def timed_detect(*a, **kw):
        in_detection[0] = True
        try:
            return detect(*a, **kw)
        finally:
            in_detection[0] = False

    detector.detect = timed_detect
    gc.callbacks.append(on_gc)
    # Warm-up: first calls build caches (template edges, OpenCV and NumPy kernels).
    warm = RenderScene([SceneBlock(SOMA["L"], block_pose(SOMA["L"], 1, 0.45, 0.0, 0.3))])
    for _ in range(3):
        detector.detect(warm.render(wrist, look_at_pose((0.45, 0.0), 0.3)))
    t_start = time.perf_counter()
    for k in range(args.scenes):
        seed = args.seed + k
        layout = random_layout(SOMA, seed)
        scene = RenderScene([SceneBlock(painted(SOMA[b.piece]), b.X_TB(SOMA[b.piece])) for b in layout.blocks])
        rng = np.random.default_rng(seed)

        def capture(name, X_TC, scene=scene, rng=rng):
            return noisy_view(scene.render(wrist, X_TC, name=name), rng, depth_noise)

        survey = survey_blocks(capture, detector)
        if args.repeat > 1:
            # As survey_blocks detects them: the overview expecting every piece, close-ups none.
            for i, (v, t) in enumerate(zip(survey.views, survey.view_times)):
                runs = [t]
                for _ in range(args.repeat - 1):
                    t0 = time.perf_counter()
                    detector.detect(v, expected=None if i else SOMA.names)
                    runs.append(time.perf_counter() - t0)
                best_times.append(min(runs))
        depth_stats.add(layout, survey.detections, args.verbose, "depth", seed)
        view_times += survey.view_times
        view_cpu += survey.view_cpu_times
        # Keep the slowest few views (with their images) to re-time them at the end.
        slow_views += [(t, c, seed, v.name, v) for t, c, v in zip(survey.view_times, survey.view_cpu_times,
                                                                    survey.views)]
        slow_views = sorted(slow_views, key=lambda r: -r[0])[:3]
        ov_times.append(survey.view_times[0])
        cl_times += survey.view_times[1:]
        fused_times.append(survey.detections.time_s)
        if rgb is not None:
            v = noisy_view(scene.render(ceiling, X_ceiling, name="ceiling"), rng, color=color_noise)
            det = rgb.detect(v)
            rgb_times.append(det.time_s)
            # With a palette it was not given, the stale calibration must flag, not guess.
            rgb_stats.add(layout, det, args.verbose, "rgb", seed)
            if rgb_learned is not None:
                learned_stats.add(layout, rgb_learned.detect(v), args.verbose, "rgb-learned", seed)
        if not args.no_oblique:
            # One view 20 degrees off vertical, alone and fused with the overview, at
            # two noise seeds: it must not invent a block, nor leave a phantom duplicate.
            for ns in range(2):
                orng = np.random.default_rng(1000 * seed + ns)
                X_obl = look_at_pose((0.45, 0.0), 0.55, tilt=math.radians(20), azimuth=(seed + ns) * math.pi / 2)
                obl = noisy_view(scene.render(wrist, X_obl, name="oblique"), orng, depth_noise)
                for views_, st, kk in (([obl], oblique_single, 0), ([survey.views[0], obl], oblique_fused, 1)):
                    d = detect(views_)
                    st.add(layout, d, args.verbose, f"oblique{len(views_)}", seed, check_poses=False)
                    oblique_dups[kk] += "duplicate_piece" in d.issue_kinds()
        # Tear the scene down here, not inside the next scene's timed detections.
        del scene, capture, survey
        gc.collect()
        print(f"scene {k + 1}/{args.scenes} done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    gc.callbacks.remove(on_gc)
    detector.detect = detect

    names = [] if args.shapes == "none" else (list(library_names()) if args.shapes == "all"
                                              else [s.strip() for s in args.shapes.split(",")])
    from soma_drake.perception.random_assembly import random_assembly
    from soma_drake.perception.views import target_poses
    targets = []
    for name in names:
        shape = library_shape(name)
        sol = solve(shape, first=True).solutions[0]
        targets.append((name, shape, [(p.piece, p.label, p.offset) for p in sol.placements]))
    for k in range(args.assemblies):
        shape, placements = random_assembly(np.random.default_rng(args.seed + 50_000 + k), footprint=(4, 4))
        targets.append((f"random{k}", shape, [(p.piece, p.label, p.offset) for p in placements]))
    target_rows = []
    rng = np.random.default_rng(args.seed)
    for name, shape, placements in targets:
        yaw = float(rng.uniform(0, math.pi / 2))
        centre = np.array([float(rng.uniform(0.38, 0.5)), float(rng.uniform(-0.25, -0.15))])
        ext = np.array(shape.extent[:2]) * 0.025 / 2
        X_TS = make_transform(rot_z(yaw), np.append(centre - rot_z(yaw)[:2, :2] @ ext, 0.0))
        blocks = [SceneBlock(painted(SOMA[p]), X_TS @ placement_pose(SOMA[p], label, offset))
                  for p, label, offset in placements]
        truth = np.concatenate([cell_centres(b.piece, b.X_TB) for b in blocks])
        scene = RenderScene(blocks)
        trng = np.random.default_rng(args.seed + 7919)

        def capture(vname, X_TC, scene=scene, trng=trng):
            return noisy_view(scene.render(wrist, X_TC, name=vname), trng, depth_noise)

        guess = centre + rng.normal(0, 0.01, 2)     # where a person says the example is
        taken = []
        t0 = time.perf_counter()
        obs = survey_target(capture, guess, SOMA, name=name, max_extra_views=args.extra_views, taken=taken,
                            views=lambda f: [target_poses((f.x, f.y), f.yaw)[i] for i in args.views])
        dt = time.perf_counter() - t0

        def on_truth(cells):
            if not cells:
                return np.zeros(0, dtype=bool)
            p = obs.cell_centres_T(cells)
            return np.linalg.norm(p[:, None] - truth[None], axis=2).min(axis=1) < 0.004

        false_seen = int(np.count_nonzero(~on_truth(obs.cells)))
        exact_ok = obs.exact and len(obs.filled) == shape.size and bool(on_truth(obs.filled).all())
        listed = list(obs.cells) + list(obs.unobservable)
        d = np.linalg.norm(truth[:, None] - obs.cell_centres_T(listed)[None], axis=2).min(axis=1) if listed \
            else np.full(len(truth), np.inf)
        lost = int(np.count_nonzero(d > 0.004))       # true cubes neither seen nor listed
        target_rows.append((name, len(obs.cells), false_seen, len(obs.unobservable), len(obs.inferred),
                            obs.exact, exact_ok, len(obs.unknown), lost, len(taken), dt))
        del scene, capture

    print(f"# soma_drake perception benchmark ({args.scenes} scenes from seed {args.seed}, "
          f"{'clean' if args.no_noise else 'noisy'} images, palette {args.palette if isinstance(args.palette, str) else 'from file'}; {platform.processor() or platform.machine()}, "
          f"numpy {np.__version__})")
    print()
    print("## Depth pipeline (wrist RGBD 640x480: overview + close-ups, fused)")
    for key, val in depth_stats.rows():
        print(f"  {key:38s} {val}")
    vt = np.array(view_times) * 1e3
    print(f"  {'detection time per view (ms)':38s} median {np.median(vt):.1f}, 90% {np.percentile(vt, 90):.1f}, "
          f"max {vt.max():.1f}  (paper: < 20)")
    ct = np.array(view_cpu) * 1e3
    print(f"  {'  same, CPU time of this process (ms)':38s} median {np.median(ct):.1f}, 90% {np.percentile(ct, 90):.1f}, "
          f"max {ct.max():.1f}  ({len(vt)} views)")
    if best_times:
        bt = np.array(best_times) * 1e3
        print(f"  {f'  best of {args.repeat} per view (ms)':38s} median {np.median(bt):.1f}, "
              f"90% {np.percentile(bt, 90):.1f}, max {bt.max():.1f}")
    print(f"  {'  overview views (7 blocks) (ms)':38s} median {1e3 * np.median(ov_times):.1f}, "
          f"max {1e3 * np.max(ov_times):.1f}")
    if cl_times:
        print(f"  {'  close-up views (ms)':38s} median {1e3 * np.median(cl_times):.1f}, "
              f"max {1e3 * np.max(cl_times):.1f}")
    # Re-run the slowest views: slow every time -> the view's work; fast -> the machine.
    again = []
    for t, c, seed, name, v in slow_views:
        runs = []
        for _ in range(5):
            c0 = time.process_time()
            detector.detect(v, expected=())
            runs.append(time.process_time() - c0)
        again.append(f"scene {seed} {name} {1e3 * t:.1f} / {1e3 * c:.1f}, again {1e3 * min(runs):.1f}-"
                      f"{1e3 * max(runs):.1f}")
    print(f"  {'  slowest views (wall / CPU ms)':38s} " + "; ".join(again))
    print(f"  {'  gc inside detection (ms)':38s} total {1e3 * gc_in_detect[0]:.1f}, "
          f"longest pass {1e3 * gc_in_detect[1]:.1f}")
    print(f"  {'fusion of all close-ups (ms)':38s} median {1e3 * statistics.median(fused_times):.1f}")
    if rgb is not None:
        print()
        print("## RGB pipeline (ceiling 1600x1200 from 1.2 m)" + ("" if paint is None else
              ", calibrated on the default colours: a palette it was not given"))
        for key, val in rgb_stats.rows():
            print(f"  {key:38s} {val}")
        rt = np.array(rgb_times) * 1e3
        print(f"  {'detection time per image (ms)':38s} median {np.median(rt):.1f}, max {rt.max():.1f}  "
              f"(paper: < 200 with a GPU; < 1 mm, < 1.5 deg worst)")
    if rgb_learned is not None:
        print()
        print(f"## RGB pipeline, palette learned from one depth+colour survey ({palette_path})")
        for key, val in learned_stats.rows():
            print(f"  {key:38s} {val}")
    if not args.no_oblique:
        print()
        print("## One 20-degree oblique wrist view (0.55 m), 2 noise seeds per scene")
        for tag, st, k in (("alone", oblique_single, 0), ("fused with the overview", oblique_fused, 1)):
            print(f"  {tag + ': blocks typed':38s} {st.blocks_typed}")
            print(f"  {'  wrong, unflagged':38s} {st.wrong_unflagged}  (flagged: {st.wrong_flagged})")
            print(f"  {'  views with a duplicate piece':38s} {oblique_dups[k]}")
    if target_rows:
        print()
        vs = next((n for n, v in VIEW_SETS.items() if v == args.views), f"first {len(args.views)}")
        print(f"## Target shapes (views: {vs} of the survey's nine, then up to {args.extra_views} planned)")
        print(f"  {'shape':10s} {'seen':>5s} {'false':>6s} {'unobs':>6s} {'infer':>6s} {'exact':>6s} "
              f"{'right':>6s} {'unknown':>8s} {'lost':>5s} {'views':>6s} {'time s':>7s}")
        for name, seen, false_seen, unobs, inferred, exact, ok, unknown, lost, nv, dt in target_rows:
            print(f"  {name:10s} {seen:5d} {false_seen:6d} {unobs:6d} {inferred:6d} {str(exact):>6s} "
                  f"{str(ok):>6s} {unknown:8d} {lost:5d} {nv:6d} {dt:7.2f}")
        n_exact = sum(r[6] for r in target_rows)
        n_named = sum((not r[5]) and r[7] > 0 for r in target_rows)
        print(f"  recovered exactly: {n_exact}/{len(target_rows)}; undecided with the unknown cells named: "
              f"{n_named}; empty cells claimed as seen: {sum(r[2] for r in target_rows)}; true cells "
              f"neither seen nor listed: {sum(r[8] for r in target_rows)}")
        print("  (seen: cells with a face seen; false: of those, empty in truth; unobs: cells no view "
              "settled; infer: filled by the piece count and the solver; right: exact and equal to the truth)")
    return 0
