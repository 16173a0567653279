"""pytest-benchmark timings of the solver (cube, tower) and a smoke test of the bench CLI.

The suite runs with --benchmark-disable (pyproject), so each benchmark runs once there;
`python -m pytest tests/test_bench_solve.py --benchmark-enable` gives the timings.
"""

from __future__ import annotations

import json

import pytest

from soma_drake.bench import __main__ as bench_main
from soma_drake.bench import solve as bench_solve
from soma_drake.core.shapes import library_names, library_shape
from soma_drake.core.solver import solve


@pytest.mark.parametrize("name,count", [("cube", 240), ("tower", 1400)])
def test_benchmark_solve(benchmark, name, count):
    shape = library_shape(name)
    solve(shape)  # warm the per-piece and per-shape caches, as the bench CLI does
    result = benchmark(solve, shape)
    assert result.count == count


def test_benchmark_solve_python_backend(benchmark):
    shape = library_shape("cube")
    result = benchmark(solve, shape, backend="python")
    assert (result.count, result.raw_count) == (240, 11520)


def test_bench_cli_table(capsys):
    assert bench_main.main(["solve", "--repeat", "1", "--python-repeat", "1"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for name in library_names():
        row = next(l for l in lines if l.startswith(name + " "))
        fields = row.split()
        assert int(fields[1]) == solve(library_shape(name)).count
        assert float(fields[7]) == pytest.approx(bench_solve.PAPER_MS[name])
        assert "differs" not in row
    assert "total" in lines[-1]


def test_bench_cli_json(capsys):
    assert bench_main.main(["solve", "--repeat", "2", "--python-repeat", "0", "--shapes", "bridge", "tower", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [r["shape"] for r in data["rows"]] == ["bridge", "tower"]
    bridge = data["rows"][0]
    assert (bridge["solutions"], bridge["raw_solutions"], bridge["symmetry_order"]) == (13, 52, 4)
    assert bridge["runs"] == 2 and 0 < bridge["min_ms"] <= bridge["median_ms"]
    assert bridge["python_median_ms"] is None
    assert bridge["paper_ms"] == 0.47


@pytest.mark.parametrize("args", [["--repeat", "0"], ["--repeat", "x"], ["--shapes", "nope"], ["--python-repeat", "-1"]])
def test_bench_cli_bad_arguments(capsys, args):
    with pytest.raises(SystemExit) as info:
        bench_main.main(["solve", *args])
    assert info.value.code == 2
    assert "error:" in capsys.readouterr().err
