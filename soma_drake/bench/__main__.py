"""`python -m soma_drake.bench NAME [options]`: run one benchmark and print its table.

Each benchmark module defines `HELP`, `add_arguments(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import importlib
import sys

from soma_drake.cli import OneLineErrorParser
from soma_drake.errors import SomaError

BENCHMARKS = {
    "solve": "soma_drake.bench.solve",
    "plan": "soma_drake.bench.plan",
    "perception": "soma_drake.bench.perception",
}


def main(argv=None) -> int:
    parser = OneLineErrorParser(prog="python -m soma_drake.bench")
    sub = parser.add_subparsers(dest="bench", metavar="NAME", parser_class=OneLineErrorParser)
    sub.required = True
    for name, module_name in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except SomaError as e:
        print(f"soma_drake.bench {args.bench}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
