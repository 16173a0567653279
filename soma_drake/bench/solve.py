"""`python -m soma_drake.bench solve`: time the exact-cover solver on every library shape.

Reports, per shape, the median and minimum wall time of `solve(shape)` (all distinct
solutions) over repeated runs in one process after a warm-up run, the distinct and raw
counts, and the paper's time to find all solutions (Tables 1-2, a Core i7 laptop) next
to it, plus the median of the pure-Python backend. Warm means the per-piece orientation
tables and the shape's symmetry group are cached, as they are in a running planner.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time

from soma_drake.cli import int_at_least
from soma_drake.core.shapes import library_names, library_shape, paper_solution_count
from soma_drake.core.solver import BACKENDS, compiled_kernel_available, solve

HELP = "time the exact-cover solver on the library shapes against the paper's Tables 1-2"

#: Paper Tables 1-2, "time to find all the solutions", milliseconds.
PAPER_MS = {
    "cube": 3.5,
    "pyramid": 1.0,
    "bridge": 0.47,
    "bathtub": 1.58,
    "apartment": 1.86,
    "stair": 2.4,
    "tower": 14.74,
}


def add_arguments(p) -> None:
    p.add_argument("--repeat", type=int_at_least(1), default=50, metavar="N",
                   help="timed runs per shape after one warm-up run (default: 50)")
    p.add_argument("--backend", choices=BACKENDS, default="auto",
                   help="backend of the main columns (default: auto, the C kernel when built)")
    p.add_argument("--python-repeat", type=int_at_least(0), default=None, metavar="N",
                   help="timed runs of the pure-Python backend (default: min(repeat, 5); 0 skips it)")
    p.add_argument("--shapes", nargs="+", choices=library_names(), metavar="NAME",
                   help=f"library shapes to time (default: all of {', '.join(library_names())})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")


def time_solve(shape, backend: str, repeat: int) -> tuple[list[float], object]:
    """Seconds of `repeat` runs of solve(shape) after one warm-up run, and the last result."""
    result = solve(shape, backend=backend)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = solve(shape, backend=backend)
        times.append(time.perf_counter() - t0)
    return times, result


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}; Python {platform.python_version()}"


def run(args) -> int:
    names = args.shapes or list(library_names())
    py_repeat = min(args.repeat, 5) if args.python_repeat is None else args.python_repeat
    rows = []
    if not args.json:
        kernel = "built" if compiled_kernel_available() else "NOT built (auto = pure Python)"
        print(f"solve benchmark: {args.repeat} warm runs per shape ({args.backend} backend, C kernel "
              f"{kernel}), {py_repeat} pure-Python runs; {_machine()}")
        header = (f"{'shape':<10} {'distinct':>8} {'raw':>6} {'|G|':>4} {'paper':>6} "
                  f"{'median ms':>10} {'min ms':>8} {'paper ms':>9} {'python ms':>10} {'backend':>8}")
        print(header)
        print("-" * len(header))
        sys.stdout.flush()
    for name in names:
        shape = library_shape(name)
        times, result = time_solve(shape, args.backend, args.repeat)
        py_times = time_solve(shape, "python", py_repeat)[0] if py_repeat else []
        paper_count = paper_solution_count(name)
        row = {
            "shape": name,
            "solutions": result.count,
            "raw_solutions": result.raw_count,
            "symmetry_order": result.symmetry_order,
            "paper_solutions": paper_count,
            "median_ms": 1e3 * statistics.median(times),
            "min_ms": 1e3 * min(times),
            "paper_ms": PAPER_MS.get(name),
            "python_median_ms": 1e3 * statistics.median(py_times) if py_times else None,
            "backend": result.backend,
            "runs": len(times),
        }
        rows.append(row)
        if not args.json:
            mark = "" if paper_count in (None, result.count) else "  (count differs from the paper)"
            paper_ms = "-" if row["paper_ms"] is None else f"{row['paper_ms']:.2f}"
            py = "-" if row["python_median_ms"] is None else f"{row['python_median_ms']:.1f}"
            print(f"{name:<10} {row['solutions']:>8} {row['raw_solutions']:>6} {row['symmetry_order']:>4} "
                  f"{paper_count if paper_count is not None else '-':>6} {row['median_ms']:>10.2f} "
                  f"{row['min_ms']:>8.2f} {paper_ms:>9} {py:>10} {row['backend']:>8}{mark}")
            sys.stdout.flush()
    if args.json:
        print(json.dumps({"benchmark": "solve", "machine": _machine(), "repeat": args.repeat,
                          "python_repeat": py_repeat, "rows": rows}))
    else:
        total = sum(r["median_ms"] for r in rows)
        paper_total = sum(r["paper_ms"] for r in rows if r["paper_ms"] is not None)
        print("-" * 10)
        print(f"{'total':<10} median {total:.2f} ms over {len(rows)} shapes (paper: {paper_total:.2f} ms)")
    return 0
