"""Tests of `python -m soma_drake solve`: output formats, files, and one-line errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from soma_drake import cli
from soma_drake.core.shapes import library_shape

CUBE = [[x, y, z] for x in range(3) for y in range(3) for z in range(3)]
BOX2 = [[x, y, z] for x in range(2) for y in range(2) for z in range(2)]
MINI_PIECES = {"D": [[0, 0, 0], [1, 0, 0]], "L1": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
               "L2": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}


def run_module(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "soma_drake", "solve", *args],
        capture_output=True, text=True, timeout=120, cwd=cwd,
    )


def run_main(capsys, *args):
    code = cli.main(["solve", *args])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, *fragments):
    assert code == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for f in fragments:
        assert f in lines[0], (f, lines[0])


# -- via a subprocess -----------------------------------------------------------------------


def test_module_text_output():
    p = run_module("bridge")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    line = p.stdout.strip()
    assert line.startswith("bridge: 13 distinct solutions, 52 raw; symmetry group of order 4;")
    assert " ms (" in line


def test_module_json_output():
    p = run_module("cube", "--json")
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert {"shape", "solutions", "raw_solutions", "symmetry_order", "seconds"} <= set(data)
    assert (data["shape"], data["solutions"], data["raw_solutions"], data["symmetry_order"]) == ("cube", 240, 11520, 48)
    assert isinstance(data["seconds"], float) and data["seconds"] >= 0


@pytest.mark.parametrize(
    "args,fragments",
    [
        (["nosuchshape"], ["nosuchshape", "library"]),
        (["cube", "--bogus"], ["unrecognized arguments: --bogus"]),
        (["cube", "--backend", "gpu"], ["--backend", "gpu"]),
        ([], ["NAME|FILE"]),
    ],
    ids=["unknown-shape", "unknown-option", "bad-choice", "missing-argument"],
)
def test_module_bad_input_is_one_line_exit_2(args, fragments):
    p = run_module(*args)
    assert p.stdout == ""
    assert_one_line_error(p.returncode, p.stderr, *fragments)


# -- via cli.main ----------------------------------------------------------------------------


def test_main_text(capsys):
    code, out, err = run_main(capsys, "tower")
    assert code == 0 and err == ""
    assert out.startswith("tower: 1400 distinct solutions, 2800 raw; symmetry group of order 2;")


def test_main_first(capsys):
    code, out, _ = run_main(capsys, "cube", "--first")
    assert code == 0
    assert out.startswith("cube: first solution;")
    code, out, _ = run_main(capsys, "cube", "--first", "--json")
    data = json.loads(out)
    assert data["solutions"] == 1 and data["raw_solutions"] is None and data["complete"] is False


def test_main_show_prints_solutions(capsys):
    code, out, _ = run_main(capsys, "bridge", "--show", "2")
    assert code == 0
    assert "solution 1:" in out and "solution 2:" in out and "solution 3:" not in out
    code, out, _ = run_main(capsys, "bridge", "--json", "--show", "3")
    data = json.loads(out)
    assert len(data["solution_list"]) == 3
    assert {p["piece"] for p in data["solution_list"][0]["placements"]} == set("VLTZABP")


@pytest.mark.parametrize("backend", ["auto", "c", "python"])
def test_main_backends_agree(capsys, backend):
    from soma_drake.core.solver import compiled_kernel_available

    if backend == "c" and not compiled_kernel_available():
        pytest.skip("C exact-cover kernel not built")
    code, out, _ = run_main(capsys, "bathtub", "--json", "--backend", backend)
    data = json.loads(out)
    assert (data["solutions"], data["raw_solutions"]) == (79, 316)
    assert data["backend"] == ("python" if backend == "python" else "c")


def test_text_and_json_shape_files(capsys, tmp_path):
    text = tmp_path / "mybridge.txt"
    text.write_text(library_shape("bridge").to_text())
    js = tmp_path / "mybathtub.json"
    js.write_text(json.dumps({"name": "tub", "cells": [list(c) for c in library_shape("bathtub").cells]}))
    _, out, _ = run_main(capsys, str(text), "--json")
    assert json.loads(out)["solutions"] == 13
    assert json.loads(out)["shape"] == "bridge"  # the '; name:' line
    _, out, _ = run_main(capsys, str(js), "--json")
    assert (json.loads(out)["shape"], json.loads(out)["solutions"]) == ("tub", 79)


def test_pieces_file(capsys, tmp_path):
    pieces = tmp_path / "mini.json"
    pieces.write_text(json.dumps(MINI_PIECES))
    shape = tmp_path / "box2.txt"
    shape.write_text("##\n##\n\n##\n##\n")
    code, out, err = run_main(capsys, str(shape), "--pieces", str(pieces), "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["pieces"] == ["D", "L1", "L2"]
    assert data["symmetry_order"] == 48
    from soma_drake.core.pieces import PieceSet
    from soma_drake.core.shapes import Shape
    from soma_drake.core.solver import solve

    expected = solve(Shape.load(shape, pieces=PieceSet.load(pieces)))
    assert (data["solutions"], data["raw_solutions"]) == (expected.count, expected.raw_count)
    assert data["solutions"] > 0


def test_shape_without_solution_is_not_an_error(capsys, tmp_path):
    slab = tmp_path / "slab.txt"
    slab.write_text("#########\n#########\n#########\n")
    code, out, err = run_main(capsys, str(slab))
    assert code == 0 and err == ""
    assert out.strip() == "slab: no solution (27 cells, pieces V, L, T, Z, A, B, P)"
    code, out, _ = run_main(capsys, str(slab), "--json")
    assert json.loads(out)["solutions"] == 0


# -- bad input via cli.main --------------------------------------------------------------------


def test_unknown_shape(capsys):
    code, out, err = run_main(capsys, "cubee")
    assert out == ""
    assert_one_line_error(code, err, "soma_drake solve: error:", "cubee", "cube, pyramid")


def test_unknown_option_exits_2_with_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["solve", "cube", "--frist"])
    _, err = capsys.readouterr()
    assert_one_line_error(info.value.code, err, "--frist")


@pytest.mark.parametrize(
    "name,content,fragments",
    [
        ("bad.txt", "###\n#x#\n", ["bad.txt", "line 2"]),
        ("bad.json", '{"cells": [[0, 0, 0]', ["bad.json", "not valid JSON"]),
        ("short.json", json.dumps({"cells": CUBE[:26]}), ["short.json", "26 cells", "27"]),
        ("long.txt", "###\n###\n###\n\n###\n###\n###\n\n###\n###\n###\n\n#..\n...\n...\n", ["long.txt", "28 cells"]),
        ("ragged.txt", "###\n###\n###\n\n###\n", ["ragged.txt", "layer 2", "same rows"]),
        ("gap.json", json.dumps({"cells": CUBE[:26] + [[5, 5, 5]]}), ["gap.json", "not face-connected"]),
        ("empty.txt", "", ["empty.txt", "no layers"]),
    ],
)
def test_bad_shape_files(capsys, tmp_path, name, content, fragments):
    path = tmp_path / name
    path.write_text(content)
    code, out, err = run_main(capsys, str(path))
    assert out == ""
    assert_one_line_error(code, err, *fragments)


@pytest.mark.parametrize(
    "content,fragments",
    [
        (None, ["nopieces.json", "no such pieces file"]),
        ('{"D": [[0, 0, 0]', ["nopieces.json", "not valid JSON"]),
        (json.dumps({"D": [[0, 0, 0], [3, 0, 0]]}), ["nopieces.json", "'D'", "not face-connected"]),
        (json.dumps({}), ["nopieces.json", "empty"]),
    ],
    ids=["missing", "bad-json", "disconnected", "empty"],
)
def test_bad_pieces_files(capsys, tmp_path, content, fragments):
    pieces = tmp_path / "nopieces.json"
    if content is not None:
        pieces.write_text(content)
    code, out, err = run_main(capsys, "cube", "--pieces", str(pieces))
    assert out == ""
    assert_one_line_error(code, err, *fragments)


def test_pieces_that_do_not_match_the_shape(capsys, tmp_path):
    pieces = tmp_path / "mini.json"
    pieces.write_text(json.dumps(MINI_PIECES))
    code, out, err = run_main(capsys, "cube", "--pieces", str(pieces))
    assert_one_line_error(code, err, "'cube'", "27 cells", "8")


def test_c_backend_on_a_big_shape_is_bad_input(capsys, tmp_path):
    slab = [[x, y, 0] for x in range(11) for y in range(3)]
    pieces = tmp_path / "halves.json"
    pieces.write_text(json.dumps({"top": slab, "bottom": slab}))
    shape = tmp_path / "sandwich.json"
    shape.write_text(json.dumps({"cells": [[x, y, z] for x in range(11) for y in range(3) for z in range(2)]}))
    code, out, err = run_main(capsys, str(shape), "--pieces", str(pieces), "--backend", "c")
    assert_one_line_error(code, err, "more than 64 cells")
    code, out, err = run_main(capsys, str(shape), "--pieces", str(pieces), "--json")
    assert code == 0 and json.loads(out)["raw_solutions"] == 2


def test_nan_in_a_pieces_file_is_one_line(tmp_path):
    pieces = tmp_path / "nan.json"
    pieces.write_text('{"D": [[0, 0, 0], [NaN, 0, 0]]}')
    p = run_module("cube", "--pieces", str(pieces))
    assert_one_line_error(p.returncode, p.stderr, "nan.json", "'D'")


def test_colour_name_in_a_pieces_file_is_one_line(capsys, tmp_path):
    pieces = tmp_path / "colour.json"
    pieces.write_text(json.dumps({"pieces": [{"name": "D", "cells": [[0, 0, 0]], "color": "red"}]}))
    code, _, err = run_main(capsys, "cube", "--pieces", str(pieces))
    assert_one_line_error(code, err, "colour.json", "'D'")


def test_directories_are_bad_input(capsys, tmp_path):
    code, _, err = run_main(capsys, str(tmp_path))
    assert_one_line_error(code, err, str(tmp_path), "cannot read shape file")
    code, _, err = run_main(capsys, "cube", "--pieces", str(tmp_path))
    assert_one_line_error(code, err, str(tmp_path), "cannot read pieces file")


def test_negative_show_is_bad_input(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["solve", "bridge", "--show", "-1"])
    assert_one_line_error(info.value.code, capsys.readouterr().err, "--show")
