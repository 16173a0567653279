"""Tests of soma_drake.core.shapes: validation, the text and JSON formats, the library, symmetries."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from conftest import signed_permutations, solo_set
from hypothesis import given, settings
from hypothesis import strategies as st

from soma_drake.core.pieces import SOMA
from soma_drake.core.rotations import OCTAHEDRAL_GROUP
from soma_drake.core.shapes import Shape, library_names, library_shape, paper_solution_count
from soma_drake.errors import ShapeError

LIBRARY = ("cube", "pyramid", "bridge", "bathtub", "apartment", "stair", "tower")
SYMMETRY_ORDERS = {"cube": 48, "pyramid": 8, "bridge": 4, "bathtub": 4, "apartment": 4, "stair": 4, "tower": 2}
PAPER_COUNTS = {"cube": 240, "pyramid": 39, "bridge": 13, "bathtub": 79, "apartment": 82, "stair": 122, "tower": 1400}

CUBE = [(x, y, z) for x in range(3) for y in range(3) for z in range(3)]




def _norm(cells) -> frozenset:
    a = np.asarray(cells, dtype=np.int64)
    return frozenset(map(tuple, (a - a.min(axis=0)).tolist()))


def _symmetry_matrices(cells) -> set[bytes]:
    """The test's own symmetry computation: every signed permutation mapping the cells onto
    themselves up to translation."""
    target = _norm(cells)
    return {M.tobytes() for M in signed_permutations() if _norm(np.asarray(cells) @ M.T) == target}


@st.composite
def connected_cells(draw, max_cells=12):
    n = draw(st.integers(min_value=1, max_value=max_cells))
    cells = [(0, 0, 0)]
    steps = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
    while len(cells) < n:
        base = cells[draw(st.integers(0, len(cells) - 1))]
        d = steps[draw(st.integers(0, 5))]
        c = tuple(b + e for b, e in zip(base, d))
        if c not in cells:
            cells.append(c)
    return cells


# -- the text format ------------------------------------------------------------------------


def test_text_orientation_character_j_of_row_i():
    # Row 0 is the top of the page (largest y); +x runs to the right.
    text = "#..\n##.\n"
    cells = [(0, 1, 0), (0, 0, 0), (1, 0, 0)]
    shape = Shape.from_text(text, pieces=solo_set(cells))
    assert set(shape.cells) == {(0, 1, 0), (0, 0, 0), (1, 0, 0)}


def test_text_bottom_layer_first():
    cells = [(0, 0, 0), (1, 0, 0), (0, 0, 1)]
    shape = Shape.from_text("##\n\n#.\n", pieces=solo_set(cells))
    assert set(shape.cells) == set(cells)
    assert shape.extent == (2, 1, 2)


def test_text_with_comments_blank_lines_and_name():
    cells = [(0, 0, 0), (0, 0, 1), (0, 0, 2)]
    text = "; name: chimney\n; a comment\n\n\n#\n; between rows of the same layer is fine\n\n\n#\n\n#\n\n"
    shape = Shape.from_text(text, name="ignored", pieces=solo_set(cells))
    assert shape.name == "chimney"
    assert set(shape.cells) == set(cells)


def test_text_name_argument_when_no_name_comment():
    shape = Shape.from_text("##\n", name="domino", pieces=solo_set([(0, 0, 0), (1, 0, 0)]))
    assert shape.name == "domino"


def test_text_cells_are_translated_to_the_origin():
    cells = [(2, 0, 0), (3, 0, 0)]
    shape = Shape.from_text("..##\n....\n", pieces=solo_set(cells))
    assert shape.cells == ((0, 0, 0), (1, 0, 0))


@pytest.mark.parametrize("name", LIBRARY)
def test_text_round_trip_of_library(name):
    shape = library_shape(name)
    back = Shape.from_text(shape.to_text())
    assert back.name == name
    assert back.cells == shape.cells


def test_to_text_of_a_known_shape():
    cells = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
    shape = Shape("tripod", cells, solo_set(cells))
    assert shape.to_text() == "; name: tripod\n#.\n##\n\n..\n#.\n"


@settings(max_examples=150, deadline=None)
@given(connected_cells())
def test_text_round_trip_property(cells):
    shape = Shape("random", cells, solo_set(cells))
    back = Shape.from_text(shape.to_text(), pieces=shape.pieces)
    assert back.cells == shape.cells
    assert back.name == "random"
    assert set(back.cells) == _norm(cells)


@settings(max_examples=100, deadline=None)
@given(connected_cells())
def test_json_round_trip_property(cells):
    shape = Shape("random", cells, solo_set(cells))
    data = json.loads(json.dumps(shape.to_json()))
    back = Shape.from_json(data)
    assert back.cells == shape.cells
    assert back.pieces.names == shape.pieces.names


# -- the JSON format ------------------------------------------------------------------------


def test_json_without_pieces_uses_soma():
    shape = Shape.from_json({"name": "c", "cells": CUBE})
    assert shape.pieces is SOMA
    assert shape.size == 27
    assert "pieces" not in shape.to_json()


def test_json_with_a_subset_of_soma_piece_names():
    cells = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 0), (2, 1, 0), (0, 2, 0)]
    shape = Shape.from_json({"name": "vl", "cells": cells, "pieces": ["V", "L"]})
    assert shape.pieces.names == ("V", "L")
    assert shape.size == 7


def test_json_with_a_custom_piece_set_in_both_forms():
    cells = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    by_map = Shape.from_json({"cells": cells, "pieces": {"a": [[0, 0, 0], [1, 0, 0]], "b": [[0, 0, 0], [0, 1, 0]]}})
    by_list = Shape.from_json({"cells": cells, "pieces": [
        {"name": "a", "cells": [[0, 0, 0], [1, 0, 0]]}, {"name": "b", "cells": [[0, 0, 0], [0, 1, 0]]}]})
    assert by_map.pieces.names == by_list.pieces.names == ("a", "b")
    assert by_map.name == "shape"
    data = json.loads(json.dumps(by_map.to_json()))
    assert Shape.from_json(data).pieces.names == ("a", "b")


def test_pieces_argument_overrides_the_file(tmp_path):
    cells = [[0, 0, 0], [1, 0, 0]]
    path = tmp_path / "two.json"
    path.write_text(json.dumps({"cells": cells, "pieces": {"a": [[0, 0, 0]], "b": [[0, 0, 0]]}}))
    override = solo_set(cells, name="domino")
    assert Shape.load(path).pieces.names == ("a", "b")
    assert Shape.load(path, pieces=override).pieces.names == ("domino",)


def test_load_text_and_json_files(tmp_path):
    text = tmp_path / "cube3.txt"
    text.write_text(library_shape("cube").to_text().replace("; name: cube", "; name: mycube"))
    js = tmp_path / "cube3.json"
    js.write_text(json.dumps({"cells": CUBE}))
    assert Shape.load(text).name == "mycube"
    assert Shape.load(js).name == "cube3"  # no name in the file: the file stem
    assert Shape.load(str(js)).cells == library_shape("cube").cells


def test_a_file_named_like_a_library_shape_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tower").write_text(library_shape("cube").to_text())
    assert Shape.load("tower").cells == library_shape("cube").cells


# -- the library ----------------------------------------------------------------------------


def test_library_names():
    assert library_names() == LIBRARY


@pytest.mark.parametrize("name", LIBRARY)
def test_library_shapes_load(name):
    shape = Shape.load(name)
    assert shape is library_shape(name)
    assert shape.name == name
    assert shape.size == 27 and len(set(shape.cells)) == 27
    assert shape.pieces is SOMA
    assert min(c[2] for c in shape.cells) == 0
    assert paper_solution_count(name) == PAPER_COUNTS[name]


def test_library_cube_is_the_3x3x3_cube():
    assert set(library_shape("cube").cells) == set(CUBE)
    assert library_shape("cube").extent == (3, 3, 3)


def test_library_shape_with_other_pieces_is_checked():
    with pytest.raises(ShapeError, match="27 cells"):
        Shape.load("cube", pieces=SOMA.subset(["V", "L"]))


@pytest.mark.parametrize("name,order", list(SYMMETRY_ORDERS.items()))
def test_symmetry_orders(name, order):
    shape = library_shape(name)
    assert len(shape.symmetries) == order
    found = {OCTAHEDRAL_GROUP[g].tobytes() for g in shape.symmetries}
    assert found == _symmetry_matrices(shape.cells)


@settings(max_examples=100, deadline=None)
@given(connected_cells(max_cells=10))
def test_symmetries_match_an_independent_computation(cells):
    shape = Shape("random", cells, solo_set(cells))
    found = {OCTAHEDRAL_GROUP[g].tobytes() for g in shape.symmetries}
    assert found == _symmetry_matrices(cells)
    assert 0 in shape.symmetries  # the identity
    assert 48 % len(shape.symmetries) == 0  # Lagrange


def test_paper_count_of_unknown_shape_is_none():
    assert paper_solution_count("no-such-shape") is None


# -- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "cells,fragment",
    [
        ([], "non-empty"),
        (CUBE[:26] + [CUBE[0]], "duplicate cell"),
        (CUBE[:26] + [(0.5, 0, 0)], "non-integer"),
        (CUBE[:26] + [("a", 0, 0)], "non-integer"),
        (CUBE[:26] + [(0, 0)], "triple"),
        (CUBE[:26] + [(9, 9, 9)], "not face-connected"),
        (CUBE[:26], "26 cells"),
        (CUBE + [(3, 0, 0)], "28 cells"),
    ],
    ids=["empty", "duplicate", "half", "string", "pair", "disconnected", "too-few", "too-many"],
)
def test_bad_cells_raise_shape_error_naming_the_shape(cells, fragment):
    with pytest.raises(ShapeError) as info:
        Shape("blob", cells)
    assert fragment in str(info.value)
    assert "'blob'" in str(info.value)


def test_cell_count_error_names_the_piece_set():
    with pytest.raises(ShapeError) as info:
        Shape("blob", CUBE[:26])
    assert "soma" in str(info.value) and "27" in str(info.value)


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("###\n#x#\n###\n", "line 2"),
        ("###\n# #\n", "line 2"),
        ("#\t#\n", "line 1"),
        ("", "no layers"),
        ("; only a comment\n", "no layers"),
        ("...\n...\n", "no '#' cells"),
    ],
    ids=["letter", "space", "tab", "empty", "comment-only", "no-cells"],
)
def test_bad_text_raises_shape_error(text, fragment):
    with pytest.raises(ShapeError) as info:
        Shape.from_text(text, name="sketch")
    assert fragment in str(info.value)
    assert "'sketch'" in str(info.value)


@pytest.mark.parametrize(
    "data,fragment",
    [
        ([[0, 0, 0]], "JSON must be an object"),
        ({"name": "n"}, "no 'cells'"),
        ({"cells": CUBE, "pieces": ["V", "Q"]}, "'Q'"),
        ({"cells": CUBE, "pieces": {"a": [[0, 0, 0], [5, 0, 0]]}}, "not face-connected"),
        ({"cells": CUBE, "pieces": ["V", "L"]}, "27 cells"),
    ],
    ids=["list", "no-cells", "unknown-piece", "bad-custom-piece", "count"],
)
def test_bad_json_raises_shape_error(data, fragment):
    with pytest.raises(ShapeError) as info:
        Shape.from_json(data)
    assert fragment in str(info.value)


def test_bad_json_file_names_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"cells": [[0, 0, 0]')
    with pytest.raises(ShapeError) as info:
        Shape.load(path)
    assert str(path) in str(info.value) and "not valid JSON" in str(info.value)


def test_bad_text_file_names_the_file_and_line(tmp_path):
    path = tmp_path / "sketch.txt"
    path.write_text("###\n###\n#?#\n")
    with pytest.raises(ShapeError) as info:
        Shape.load(path)
    assert str(path) in str(info.value) and "line 3" in str(info.value)


def test_wrong_cell_count_in_a_file_names_the_file(tmp_path):
    path = tmp_path / "small.json"
    path.write_text(json.dumps({"cells": CUBE[:26]}))
    with pytest.raises(ShapeError) as info:
        Shape.load(path)
    assert str(path) in str(info.value) and "26 cells" in str(info.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ShapeError) as info:
        Shape.load(tmp_path / "nowhere.json")
    assert "nowhere.json" in str(info.value) and "not a file and not a library shape" in str(info.value)
    with pytest.raises(ShapeError) as info:
        Shape.load("cubee")
    assert "'cubee'" in str(info.value) or "cubee:" in str(info.value)
    assert "cube" in str(info.value)  # lists the library names
    with pytest.raises(ShapeError, match="no library shape 'cubee'"):
        library_shape("cubee")


def test_non_utf8_file_names_the_file(tmp_path):
    path = tmp_path / "bin.txt"
    path.write_bytes(b"\xff\xfe#\n")
    with pytest.raises(ShapeError) as info:
        Shape.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_coordinate_raises_shape_error(value):
    with pytest.raises(ShapeError, match="non-integer"):
        Shape("blob", CUBE[:26] + [(value, 0, 0)])


def test_shapes_are_values():
    a = Shape("c", CUBE)
    b = Shape("c", list(reversed(CUBE)))
    assert a == b and hash(a) == hash(b)
    assert Shape("c", np.array(CUBE) + 5).cells == a.cells
