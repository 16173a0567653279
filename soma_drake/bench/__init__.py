"""Benchmarks: `python -m soma_drake.bench NAME` (one module per benchmark)."""
