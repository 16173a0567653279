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


# -- hostile files, each one line on stderr and exit 2 (issue 8) ------------------------------

DEEP = "[" * 100_000 + "]" * 100_000
SOMA_JSON = {name: [list(c) for c in cells] for name, cells in [
    ("V", [(0, 0, 0), (1, 0, 0), (0, 1, 0)]), ("L", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0)])]}


def _bytes(value) -> bytes:
    return value if isinstance(value, bytes) else value.encode()


BAD_SHAPE_FILES = {
    "deep.json": (DEEP, ["deep.json", "nested too deeply"]),
    "deep-object.json": ('{"a":' * 50_000 + "1" + "}" * 50_000, ["deep-object.json", "nested too deeply"]),
    "deep-cells.json": ('{"cells": ' + DEEP + "}", ["deep-cells.json", "nested too deeply"]),
    "huge.json": (json.dumps({"cells": [[10**30, 0, 0]] + CUBE[1:]}), ["huge.json", "out of range", "1e+30"]),
    "huge-float.json": (json.dumps({"cells": [[1e30, 0, 0]] + CUBE[1:]}), ["huge-float.json", "out of range"]),
    "overflow.json": ('{"cells": [[1e400, 0, 0]]}', ["overflow.json", "not a finite number"]),
    "nan.json": ('{"cells": [[NaN, 0, 0]]}', ["nan.json", "not a finite number"]),
    "digits.json": ('{"cells": [[' + "7" * 5000 + ", 0, 0]]}", ["digits.json", "too many digits"]),
    "half.json": (json.dumps({"cells": [[0.5, 0, 0]] + CUBE[1:]}), ["half.json", "non-integer"]),
    "bool.json": (json.dumps({"cells": [[True, 0, 0]] + CUBE[1:]}), ["bool.json", "non-integer"]),
    "cells-dict.json": (json.dumps({"cells": {"0": [0, 0, 0]}}), ["cells-dict.json", "list of [x, y, z] cells"]),
    "cells-string.json": (json.dumps({"cells": "###"}), ["cells-string.json", "list of [x, y, z] cells"]),
    "cell-number.json": (json.dumps({"cells": [5]}), ["cell-number.json", "cell 0", "triple"]),
    "top-list.json": (json.dumps([[0, 0, 0]]), ["top-list.json", "must be an object"]),
    "top-null.json": ("null", ["top-null.json", "must be an object"]),
    "name-number.json": (json.dumps({"name": 5, "cells": CUBE}), ["name-number.json", "name must be a string"]),
    "name-newline.json": (json.dumps({"name": "a\nb", "cells": CUBE}), ["name-newline.json", "control character"]),
    "name-long.json": (json.dumps({"name": "n" * 500, "cells": CUBE}), ["name-long.json", "longer than 100"]),
    "misspelt.json": (json.dumps({"cels": CUBE}), ["misspelt.json", "unknown key 'cels'"]),
    "pieces-number.json": (json.dumps({"cells": CUBE, "pieces": 7}), ["pieces-number.json", "pieces"]),
    "dup-key.json": ('{"cells": [[0, 0, 0]], "cells": [[0, 0, 0]]}', ["dup-key.json", "appears twice"]),
    "many-cells.json": (json.dumps({"cells": [[x, 0, 0] for x in range(600)]}), ["many-cells.json", "at most 512"]),
    "latin1.txt": (b"; name: caf\xe9\n###\n", ["latin1.txt", "not a UTF-8", "0xe9"]),
    "binary.txt": (bytes(range(256)) * 4, ["binary.txt", "NUL byte"]),
    "utf16.json": ('{"cells": [[0, 0, 0]]}'.encode("utf-16"), ["utf16.json", "not"]),
    "huge-row.txt": ("#" * 100_000 + "\n", ["huge-row.txt", "longer than 512"]),
    "many-hashes.txt": (("#" * 400 + "\n") * 2, ["many-hashes.txt", "more than 512 cells"]),
    "many-layers.txt": (".\n\n" * 600 + "#\n", ["many-layers.txt", "more than 512 layers"]),
    "control-name.txt": ("; name: a\x07b\n###\n", ["control-name.txt", "control character"]),
    "only-dots.txt": ("...\n" * 1000, ["only-dots.txt", "more than 512 rows"]),
}


@pytest.mark.parametrize("name", list(BAD_SHAPE_FILES))
def test_hostile_shape_files_are_one_line(capsys, tmp_path, name):
    content, fragments = BAD_SHAPE_FILES[name]
    path = tmp_path / name
    path.write_bytes(_bytes(content))
    code, out, err = run_main(capsys, str(path))
    assert out == ""
    assert_one_line_error(code, err, *fragments)


BAD_PIECE_FILES = {
    "deep.json": (DEEP, ["deep.json", "nested too deeply"]),
    "deep-cells.json": ('{"D": ' + DEEP + "}", ["deep-cells.json", "nested too deeply"]),
    "huge.json": (json.dumps({"D": [[0, 0, 0], [10**30, 0, 0]]}), ["huge.json", "'D'", "out of range"]),
    "overflow.json": ('{"D": [[0, 0, 0], [1e400, 0, 0]]}', ["overflow.json", "'D'", "not a finite number"]),
    "digits.json": ('{"D": [[0, 0, ' + "1" * 5000 + "]]}", ["digits.json", "too many digits"]),
    "top-list.json": ("[1, 2, 3]", ["top-list.json", "expected a JSON object"]),
    "top-string.json": ('"V"', ["top-string.json", "expected a JSON object"]),
    "cells-string.json": (json.dumps({"D": "cells"}), ["cells-string.json", "'D'", "list of [x, y, z] cells"]),
    "name-number.json": (json.dumps({"pieces": [{"name": 3, "cells": [[0, 0, 0]]}]}), ["name-number.json", "name must be a string"]),
    "set-name.json": (json.dumps({"name": ["x"], "pieces": [{"name": "a", "cells": [[0, 0, 0]]}]}), ["set-name.json", "name must be a string"]),
    "entry-key.json": (json.dumps({"pieces": [{"name": "a", "cells": [[0, 0, 0]], "colour": [1, 0, 0]}]}), ["entry-key.json", "unknown key 'colour'"]),
    "colour-huge.json": (json.dumps({"pieces": [{"name": "a", "cells": [[0, 0, 0]], "color": [10**400, 0, 0]}]}), ["colour-huge.json", "color"]),
    "colour-nan.json": ('{"pieces": [{"name": "a", "cells": [[0, 0, 0]], "color": [NaN, 0, 0]}]}', ["colour-nan.json", "color"]),
    "too-many.json": (json.dumps({f"p{i}": [[0, 0, 0]] for i in range(100_000)}), ["too-many.json", "100000 pieces", "at most 32"]),
    "big-piece.json": (json.dumps({"D": [[x, 0, 0] for x in range(513)]}), ["big-piece.json", "at most 512"]),
    "latin1.json": (b'{"caf\xe9": [[0, 0, 0]]}', ["latin1.json", "not a UTF-8"]),
    "binary.json": (b"\x7fELF\x02\x01\x01\x00" + bytes(500), ["binary.json", "NUL byte"]),
}


@pytest.mark.parametrize("name", list(BAD_PIECE_FILES))
def test_hostile_piece_files_are_one_line(capsys, tmp_path, name):
    content, fragments = BAD_PIECE_FILES[name]
    path = tmp_path / name
    path.write_bytes(_bytes(content))
    code, out, err = run_main(capsys, "cube", "--pieces", str(path))
    assert out == ""
    assert_one_line_error(code, err, *fragments)


def test_deep_json_via_the_module_is_one_line(tmp_path):
    """The command of issue 8, word for word: JSON nested 100 000 deep as the shape and
    as --pieces (a RecursionError traceback before)."""
    deep = tmp_path / "deep.json"
    deep.write_text(DEEP)
    p = run_module(str(deep))
    assert p.stdout == ""
    assert_one_line_error(p.returncode, p.stderr, "deep.json", "nested too deeply")
    p = run_module("cube", "--pieces", str(deep))
    assert_one_line_error(p.returncode, p.stderr, "deep.json", "nested too deeply")


def test_a_huge_coordinate_is_out_of_range_not_non_integer(capsys, tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps({"cells": [[10**30 + x, y, z] for x, y, z in CUBE]}))
    code, _, err = run_main(capsys, str(path))
    assert_one_line_error(code, err, "far.json", "out of range", "|coordinate| <= 1000000")
    assert "non-integer" not in err
    # Within the bound, far-away cells are fine: they are moved to the origin.
    path.write_text(json.dumps({"cells": [[10**6 - x, y, -(10**6) + z] for x, y, z in CUBE]}))
    code, out, err = run_main(capsys, str(path), "--first")
    assert code == 0 and err == "" and out.startswith("far: first solution")


@pytest.mark.parametrize("special", ["/dev/zero", "/dev/null"])
def test_device_files_are_one_line(capsys, special):
    code, _, err = run_main(capsys, special)
    assert_one_line_error(code, err, special)
    code, _, err = run_main(capsys, "cube", "--pieces", special)
    assert_one_line_error(code, err, special)


def test_oversized_file_is_one_line(capsys, tmp_path):
    path = tmp_path / "big.txt"
    path.write_bytes(b"." * (16 * 1024 * 1024 + 1))
    code, _, err = run_main(capsys, str(path))
    assert_one_line_error(code, err, "big.txt", "larger than 16 MB")


def test_a_name_too_long_for_the_file_system_is_one_line(capsys):
    code, _, err = run_main(capsys, "x" * 5000)
    assert_one_line_error(code, err, "not a file and not a library shape")
    assert len(err) < 400
    code, _, err = run_main(capsys, "cube", "--pieces", "y" * 5000 + ".json")
    assert_one_line_error(code, err, "cannot read pieces file")


def test_unreadable_file_is_one_line(capsys, tmp_path):
    import os

    if os.geteuid() == 0:
        pytest.skip("root reads any file")
    path = tmp_path / "locked.txt"
    path.write_text("###\n")
    path.chmod(0)
    code, _, err = run_main(capsys, str(path))
    assert_one_line_error(code, err, "locked.txt", "cannot read shape file")


@pytest.mark.parametrize("args,fragment", [
    (["--limit", "0"], "--limit"), (["--limit", "-3"], "--limit"), (["--limit", "x"], "--limit"),
    (["--limit", "1" * 5000], "--limit"),
    (["--timeout", "0"], "--timeout"), (["--timeout", "-1"], "--timeout"), (["--timeout", "nan"], "--timeout"),
    (["--timeout", "inf"], "--timeout"), (["--timeout", "soon"], "--timeout"), (["--timeout", "1e400"], "--timeout"),
    (["--show", "x"], "--show"),
])
def test_bad_bounds_are_one_line(capsys, args, fragment):
    with pytest.raises(SystemExit) as info:
        cli.main(["solve", "cube", *args])
    assert_one_line_error(info.value.code, capsys.readouterr().err, fragment)


# -- bounded solves from the command line ----------------------------------------------------------


def test_limit_is_labelled_incomplete(capsys):
    code, out, err = run_main(capsys, "cube", "--limit", "10")
    assert code == 0 and err == ""
    assert out.startswith("cube: 10 distinct solutions, 480 raw (incomplete: stopped at --limit 10")
    code, out, _ = run_main(capsys, "cube", "--limit", "10", "--json")
    data = json.loads(out)
    assert (data["solutions"], data["complete"], data["stopped"], data["stored"]) == (10, False, "limit", 0)
    code, out, _ = run_main(capsys, "cube", "--limit", "1000")  # more than there are: complete
    assert out.startswith("cube: 240 distinct solutions, 11520 raw; symmetry")


def test_show_stores_only_what_it_prints(capsys):
    code, out, _ = run_main(capsys, "tower", "--json", "--show", "2")
    data = json.loads(out)
    assert (data["solutions"], data["stored"], len(data["solution_list"])) == (1400, 2, 2)
    code, out, _ = run_main(capsys, "tower", "--json")
    assert json.loads(out)["stored"] == 0 and json.loads(out)["solutions"] == 1400


def _domino_files(tmp_path, n=32):
    pieces = tmp_path / "dominoes.json"
    pieces.write_text(json.dumps({f"d{i}": [[0, 0, 0], [1, 0, 0]] for i in range(n)}))
    shape = tmp_path / "cube4.json"
    shape.write_text(json.dumps({"cells": [[x, y, z] for x in range(4) for y in range(4) for z in range(4)]}))
    return shape, pieces


def _slab_files(tmp_path):
    pieces = tmp_path / "cubes.json"
    pieces.write_text(json.dumps({f"c{i}": [[x, y, z] for x in range(2) for y in range(2) for z in range(2)]
                                  for i in range(25)}))
    shape = tmp_path / "slab.json"
    shape.write_text(json.dumps({"cells": [[x, y, z] for x in range(10) for y in range(10) for z in range(2)]}))
    return shape, pieces


def test_timeout_is_labelled_incomplete(capsys, tmp_path):
    shape, pieces = _domino_files(tmp_path)
    code, out, err = run_main(capsys, str(shape), "--pieces", str(pieces), "--timeout", "0.2")
    assert code == 0 and err == ""  # bounded: no warning
    assert out.startswith("cube4: ") and "(incomplete: stopped by --timeout after" in out
    code, out, err = run_main(capsys, str(shape), "--pieces", str(pieces), "--timeout", "0.2", "--json", "--show", "1")
    data = json.loads(out)
    assert (data["complete"], data["stopped"], data["stored"]) == (False, "timeout", 1)
    assert data["solutions"] > 1 and len(data["solution_list"]) == 1


def test_first_on_a_hopeless_problem_is_quick_and_quiet(capsys, tmp_path):
    shape, pieces = _slab_files(tmp_path)
    code, out, err = run_main(capsys, str(shape), "--pieces", str(pieces), "--first", "--show", "1")
    assert code == 0 and err == ""
    assert out.startswith("slab: first solution;") and "python kernel" in out


@pytest.mark.parametrize("problem", ["dominoes", "cubes"])
def test_ctrl_c_stops_a_hopeless_solve_with_exit_130(tmp_path, problem):
    """Issue 8: 64 cells of 32 dominoes (C kernel) and 200 cells of 25 identical 2x2x2
    cubes (Python search). The solve warns first, in one line, then runs; SIGINT after
    a second ends it promptly with exit code 130 and no traceback."""
    import signal
    import time

    if problem == "dominoes" and not compiled_kernel_available():
        pytest.skip("C exact-cover kernel not built")
    shape, pieces = _domino_files(tmp_path) if problem == "dominoes" else _slab_files(tmp_path)
    def as_from_a_terminal():
        # Ctrl-C in a fresh terminal: SIGINT neither ignored nor blocked, whatever an earlier
        # test in this process left behind (ignored and blocked signals are inherited by exec).
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    p = subprocess.Popen([sys.executable, "-m", "soma_drake", "solve", str(shape), "--pieces", str(pieces)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=as_from_a_terminal)
    try:
        warning = p.stderr.readline()  # printed just before the search starts
        assert warning.startswith("python -m soma_drake solve: warning: shape "), warning
        assert "identical pieces" in warning and "hopeless" in warning
        time.sleep(1.0)
        assert p.poll() is None  # still searching
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130
    assert out == "" and "Traceback" not in err and err.strip() == ""


def compiled_kernel_available():
    from soma_drake.core.solver import compiled_kernel_available as available

    return available()


def test_progress_line_on_a_terminal(tmp_path):
    """With stderr a terminal, a long search redraws one status line about once a second
    and clears it at the end; the result still goes to stdout."""
    import os

    shape, pieces = _domino_files(tmp_path)
    master, slave = os.openpty()
    try:
        p = subprocess.Popen([sys.executable, "-m", "soma_drake", "solve", str(shape), "--pieces", str(pieces),
                              "--timeout", "2.5"], stdout=subprocess.PIPE, stderr=slave, text=True)
        os.close(slave)
        out, _ = p.communicate(timeout=60)
        seen = b""
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # the terminal closed with the process
                break
            if not chunk:
                break
            seen += chunk
    finally:
        os.close(master)
    assert p.returncode == 0 and "incomplete: stopped by --timeout" in out
    text = seen.decode()
    assert text.count("searching: ") >= 1 and "distinct solutions so far" in text
    assert text.endswith("\r\x1b[K")  # the status line is cleared
