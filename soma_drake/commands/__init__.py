"""Subcommands of `python -m soma_drake` (one module each; see soma_drake.cli)."""
