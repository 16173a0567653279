"""The `python -m soma_drake` command line: one subcommand per module in soma_drake.commands.

Each command module defines `HELP` (one line), `add_arguments(parser)` and
`run(args) -> int`. Bad input ends with one line on stderr and exit code 2; a
`SomaError` from the library is such bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from soma_drake.errors import SomaError

#: Subcommand name -> module implementing it.
COMMANDS = {
    "solve": "soma_drake.commands.solve",
    "plan": "soma_drake.commands.plan",
}

EXIT_BAD_INPUT = 2


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit code 2 (no usage dump)."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(prog="python -m soma_drake", description="Plan and build polycube assemblies.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineErrorParser)
    sub.required = True
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except SomaError as e:
        print(f"soma_drake {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
