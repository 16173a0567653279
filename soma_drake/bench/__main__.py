"""`python -m soma_drake.bench NAME [options]`: run one benchmark and print its table.

Each benchmark module defines `HELP`, `add_arguments(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import sys

from soma_drake.cli import run_subcommand, subcommand_parser

BENCHMARKS = {
    "solve": "soma_drake.bench.solve",
    "plan": "soma_drake.bench.plan",
    "perception": "soma_drake.bench.perception",
    "tilted": "soma_drake.bench.tilted",
    "motion": "soma_drake.bench.motion",
    "trajectories": "soma_drake.bench.trajectories",
    "verify": "soma_drake.bench.verify",
    "sim": "soma_drake.bench.sim",
}


def main(argv=None) -> int:
    parser = subcommand_parser("python -m soma_drake.bench", "Benchmarks of soma_drake.", BENCHMARKS)
    return run_subcommand(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
