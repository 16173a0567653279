"""Writes the system diagram (Graphviz SVG) of every scenario in `diagrams/*.yaml`.

    python -m soma_drake.diagrams [--out DIR] [--max_depth N] [--dot_only]

One file `{file}_{scenario}.svg` (or `.dot` with --dot_only) per named scenario;
the diagrams show the station's subsystems and its exported port names.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import subprocess
import sys
from pathlib import Path

from soma_drake.errors import ConfigError, SomaError

log = logging.getLogger(__name__)


def scenario_files(directory: Path) -> list[Path]:
    return sorted(directory.glob("*.yaml"))


def write_diagrams(directory: Path, out: Path, *, max_depth: int = 1, svg: bool = True) -> list[Path]:
    """Builds each scenario's station and writes its Graphviz diagram; returns the files."""
    from soma_drake.station.scenario import load_scenario, scenario_names
    from soma_drake.station.sim_station import make_station

    dot = shutil.which("dot") if svg else None
    if svg and dot is None:
        raise ConfigError("Graphviz `dot` is not installed; use --dot_only")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in scenario_files(directory):
        for name in scenario_names(path):
            scenario = load_scenario(path, name)
            station = make_station(scenario)
            text = station.GetGraphvizString(max_depth=max_depth)
            stem = out / f"{path.stem}_{name}"
            if dot is None:
                target = stem.with_suffix(".dot")
                target.write_text(text)
            else:
                target = stem.with_suffix(".svg")
                subprocess.run([dot, "-Tsvg", "-o", str(target)], input=text, text=True, check=True)
            written.append(target)
            log.info("%s:%s -> %s", path.name, name, stem)
    return written


def main(argv: list[str] | None = None) -> int:
    from soma_drake.station.scenario import DIAGRAMS_DIR

    parser = argparse.ArgumentParser(prog="python -m soma_drake.diagrams", description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=Path, default=DIAGRAMS_DIR, help="directory of scenario YAML files")
    parser.add_argument("--out", type=Path, default=DIAGRAMS_DIR, help="output directory (default: diagrams/)")
    parser.add_argument("--max_depth", type=int, default=1, help="Graphviz nesting depth (default 1)")
    parser.add_argument("--dot_only", action="store_true", help="write .dot files, skip the SVG")
    args = parser.parse_args(argv)
    try:
        for path in write_diagrams(args.scenarios, args.out, max_depth=args.max_depth, svg=not args.dot_only):
            print(f"wrote {path}")
    except SomaError as e:
        print(f"diagrams: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
