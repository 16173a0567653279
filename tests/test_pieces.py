"""Tests of soma_drake.core.pieces: the Soma set, orientation classes, stability, chirality, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from soma_drake.core.pieces import (
    DEFAULT_UNIT,
    SOMA,
    Piece,
    PieceSet,
    convex_hull_2d,
    resting_is_stable,
)
from soma_drake.core.rotations import LABELS, ROTATIONS
from soma_drake.errors import PieceError

# The seven Soma pieces (paper Fig. 4, Blocks 1..7), written out independently of the module.
_FIG4 = {
    "V": [(0, 0, 0), (1, 0, 0), (0, 1, 0)],  # bent tricube
    "L": [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0)],
    "T": [(0, 0, 0), (1, 0, 0), (2, 0, 0), (1, 1, 0)],
    "Z": [(0, 1, 0), (1, 1, 0), (1, 0, 0), (2, 0, 0)],  # S/Z tetromino
    "A": [(0, 0, 0), (0, 1, 0), (1, 0, 0), (0, 1, 1)],  # screw
    "B": [(0, 0, 0), (0, 1, 0), (1, 0, 0), (1, 0, 1)],  # the other-handed screw
    "P": [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)],  # branch (tripod)
}
_CLASS_COUNTS = {"V": 12, "L": 24, "T": 12, "Z": 12, "A": 12, "B": 12, "P": 8}


def _norm(cells) -> frozenset:
    a = np.asarray(cells, dtype=np.int64)
    return frozenset(map(tuple, (a - a.min(axis=0)).tolist()))


def _congruent(a, b) -> bool:
    """True when a rotation maps cell set a onto b (up to translation)."""
    target = _norm(b)
    return any(_norm(np.asarray(a) @ R.T) == target for R in ROTATIONS)


def _brute_force_stable(cells: np.ndarray) -> bool:
    """Independent check: centre of mass strictly inside the Qhull hull of the bottom faces."""
    cells = np.asarray(cells)
    bottom = cells[cells[:, 2] == cells[:, 2].min()]
    corners = np.array([(x + dx, y + dy) for x, y, _ in bottom for dx in (0, 1) for dy in (0, 1)], float)
    hull = ConvexHull(corners)
    com = cells[:, :2].mean(axis=0) + 0.5
    # hull.equations: n . p + d <= 0 inside, unit normals.
    return bool(np.max(hull.equations[:, :2] @ com + hull.equations[:, 2]) < -1e-9)


@st.composite
def polycubes(draw, max_cells=9):
    """A random face-connected polycube grown cell by cell."""
    n = draw(st.integers(min_value=1, max_value=max_cells))
    cells = [(0, 0, 0)]
    steps = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
    while len(cells) < n:
        base = cells[draw(st.integers(0, len(cells) - 1))]
        d = steps[draw(st.integers(0, 5))]
        c = (base[0] + d[0], base[1] + d[1], base[2] + d[2])
        if c not in cells:
            cells.append(c)
    return cells


# -- the Soma set ------------------------------------------------------------------------


def test_soma_numbering_follows_paper_figure_4():
    assert SOMA.names == ("V", "L", "T", "Z", "A", "B", "P")
    assert [p.number for p in SOMA] == [1, 2, 3, 4, 5, 6, 7]
    assert [p.size for p in SOMA] == [3, 4, 4, 4, 4, 4, 4]
    assert SOMA.total_cells == 27
    assert len(SOMA) == 7


@pytest.mark.parametrize("name", list(_FIG4))
def test_soma_piece_geometry(name):
    assert _congruent(SOMA[name].cells, _FIG4[name])


def test_soma_pieces_are_pairwise_not_congruent():
    for i, p in enumerate(SOMA):
        for q in list(SOMA)[i + 1:]:
            assert not _congruent(p.cells, q.cells), (p.name, q.name)


def test_soma_colours_are_distinct_and_valid():
    colours = [p.color for p in SOMA]
    assert len(set(colours)) == 7
    assert all(len(c) == 3 and all(0 <= v <= 1 for v in c) for c in colours)


def test_piece_set_lookup():
    assert SOMA["T"].name == "T"
    assert SOMA[2].name == "T"
    assert SOMA.index("P") == 6
    assert "A" in SOMA and "Q" not in SOMA
    with pytest.raises(KeyError):
        SOMA["Q"]
    with pytest.raises(PieceError, match="'Q'"):
        SOMA.index("Q")


def test_default_unit_is_the_papers_25_mm():
    assert DEFAULT_UNIT == pytest.approx(0.025)


def test_piece_cells_are_normalised_and_sorted():
    p = Piece("X", [(5, 3, 2), (4, 3, 2), (4, 4, 2)])
    assert p.cells == ((0, 0, 0), (0, 1, 0), (1, 0, 0))


# -- orientation classes --------------------------------------------------------------------


@pytest.mark.parametrize("name,count", list(_CLASS_COUNTS.items()))
def test_orientation_class_counts(name, count):
    piece = SOMA[name]
    classes = piece.orientation_classes()
    assert len(classes) == count
    # The classes partition the 24 labels into equal parts (the piece's rotation stabilizer).
    assert sorted(l for c in classes for l in c) == list(LABELS)
    assert {len(c) for c in classes} == {24 // count}


@pytest.mark.parametrize("name", list(_FIG4))
def test_class_members_give_identical_cells_and_classes_differ(name):
    piece = SOMA[name]
    seen = set()
    for cls in piece.orientation_classes():
        ref = piece.oriented_cells(cls[0])
        for label in cls:
            np.testing.assert_array_equal(piece.oriented_cells(label), ref)
            assert piece.canonical_label(label) == min(cls)
            assert piece.equivalent_labels(label) == tuple(sorted(cls))
        key = ref.tobytes()
        assert key not in seen
        seen.add(key)


@pytest.mark.parametrize("name", list(_FIG4))
def test_oriented_cells_match_an_independent_rotation(name):
    piece = SOMA[name]
    for label in LABELS:
        cells = piece.oriented_cells(label)
        assert cells.min(axis=0).tolist() == [0, 0, 0]
        assert [tuple(c) for c in cells.tolist()] == sorted(tuple(c) for c in cells.tolist())
        expected = _norm(np.array(piece.cells) @ ROTATIONS[label - 1].T)
        assert frozenset(map(tuple, cells.tolist())) == expected


def test_bad_orientation_label():
    for bad in (0, 25, 1.5, True):
        with pytest.raises(PieceError, match="'L'"):
            SOMA["L"].oriented_cells(bad)


# -- stability --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "what,cells,stable",
    [
        ("Z flat", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (2, 1, 0)], True),
        ("Z on its side, two cells down", [(0, 0, 0), (1, 0, 0), (1, 0, 1), (2, 0, 1)], True),
        ("Z upright on its end cell", [(0, 0, 0), (0, 0, 1), (1, 0, 1), (1, 0, 2)], False),
        ("L flat", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0)], True),
        ("L on short foot, long bar on top", [(0, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1)], False),
        ("L upright on long bar, foot at the bottom", [(0, 0, 0), (1, 0, 0), (0, 0, 1), (0, 0, 2)], True),
        ("L upright on long bar, foot on top", [(0, 0, 0), (0, 0, 1), (0, 0, 2), (1, 0, 2)], True),
        ("T flat", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (1, 1, 0)], True),
        ("T bar down, stem up", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (1, 0, 1)], True),
        ("T balanced on its stem, bar on top", [(1, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1)], True),
        ("one-cell foot under the end of a T-shaped top", [(0, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1), (1, 1, 1)], False),
        ("T on a bar end", [(0, 0, 0), (0, 0, 1), (0, 0, 2), (1, 0, 1)], True),
        ("V on its tip", [(0, 0, 0), (0, 0, 1), (1, 0, 1)], True),
        ("P on its corner", [(0, 0, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1)], True),
        ("single cube", [(0, 0, 0)], True),
        ("two-cell foot, overhang of three on top", [(0, 0, 0), (1, 0, 0), (1, 0, 1), (2, 0, 1), (3, 0, 1)], True),
        ("two-cell foot, overhang of four on top",
         [(0, 0, 0), (1, 0, 0), (1, 0, 1), (2, 0, 1), (3, 0, 1), (4, 0, 1)], False),
    ],
)
def test_hand_checked_stability(what, cells, stable):
    assert resting_is_stable(np.array(cells)) is stable, what
    assert _brute_force_stable(np.array(cells)) is stable, what


def test_v_is_stable_in_every_orientation():
    assert SOMA["V"].stable_labels() == LABELS


@pytest.mark.parametrize("name", list(_FIG4))
def test_piece_stability_matches_brute_force_for_every_label(name):
    piece = SOMA[name]
    for label in LABELS:
        assert piece.is_stable(label) == _brute_force_stable(piece.oriented_cells(label)), label
    assert piece.stable_labels() == tuple(l for l in LABELS if piece.is_stable(l))
    stable_classes = piece.stable_classes()
    assert all(piece.is_stable(c[0]) for c in stable_classes)
    assert {l for c in stable_classes for l in c} == set(piece.stable_labels())
    # Every piece can lie flat on a face (label 1 rests as defined).
    assert piece.is_stable(1)


@settings(max_examples=300, deadline=None)
@given(polycubes(), st.sampled_from(LABELS))
def test_resting_is_stable_matches_brute_force(cells, label):
    rotated = np.array(cells) @ ROTATIONS[label - 1].T
    rotated -= rotated.min(axis=0)
    assert resting_is_stable(rotated) == _brute_force_stable(rotated)


@given(st.lists(st.tuples(st.integers(-20, 20), st.integers(-20, 20)), min_size=3, max_size=40))
def test_convex_hull_2d_matches_qhull(points):
    pts = np.array(points, dtype=float)
    if np.linalg.matrix_rank(pts[1:] - pts[0]) < 2:
        return  # collinear: Qhull has no 2-D hull
    ours = {tuple(p) for p in convex_hull_2d(pts)}
    theirs = {tuple(pts[i]) for i in ConvexHull(pts).vertices}
    assert ours == theirs
    hull = convex_hull_2d(pts)
    area2 = sum(hull[i, 0] * hull[(i + 1) % len(hull), 1] - hull[(i + 1) % len(hull), 0] * hull[i, 1]
                for i in range(len(hull)))
    assert area2 > 0  # counter-clockwise


# -- chirality ----------------------------------------------------------------------------------


def test_only_a_and_b_are_chiral():
    assert {p.name for p in SOMA if p.is_chiral} == {"A", "B"}


def test_a_and_b_are_mirror_images():
    mirrored_a = np.array(SOMA["A"].cells) * np.array([-1, 1, 1])
    assert _congruent(mirrored_a, SOMA["B"].cells)
    assert not _congruent(SOMA["A"].cells, SOMA["B"].cells)


def test_mirror_map_swaps_a_and_b():
    assert SOMA.mirror_map == (0, 1, 2, 3, 5, 4, 6)


def test_mirror_map_is_none_without_a_partner():
    assert SOMA.subset(["V", "L", "A"]).mirror_map is None
    twin = PieceSet((SOMA["A"], Piece("A2", SOMA["A"].cells)))
    assert twin.mirror_map is None
    assert SOMA.subset(["V", "L", "P"]).mirror_map == (0, 1, 2)
    assert SOMA.subset(["A", "B"]).mirror_map == (1, 0)


# -- JSON forms --------------------------------------------------------------------------------


def test_from_json_name_to_cells_form():
    ps = PieceSet.from_json({"I2": [[0, 0, 0], [0, 0, 1]], "L3": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, name="mini")
    assert ps.names == ("I2", "L3")
    assert ps.name == "mini"
    assert [p.number for p in ps] == [1, 2]
    assert ps["I2"].cells == ((0, 0, 0), (0, 0, 1))
    assert len({p.color for p in ps}) == 2  # default palette gives distinct colours


def test_from_json_list_form_with_colours():
    data = {
        "name": "pair",
        "pieces": [
            {"name": "a", "cells": [[0, 0, 0], [1, 0, 0]], "color": [1, 0, 0]},
            {"name": "b", "cells": [[0, 0, 0]]},
        ],
    }
    ps = PieceSet.from_json(data)
    assert ps.name == "pair"
    assert ps.names == ("a", "b")
    assert ps["a"].color == (1.0, 0.0, 0.0)
    assert all(0 <= v <= 1 for v in ps["b"].color)


def test_from_json_pieces_mapping_form():
    ps = PieceSet.from_json({"pieces": {"a": [[0, 0, 0]], "b": [[0, 0, 0], [0, 1, 0]]}})
    assert ps.names == ("a", "b")


def test_a_piece_may_be_called_pieces():
    ps = PieceSet.from_json({"pieces": [[0, 0, 0], [1, 0, 0]], "x": [[0, 0, 0]]})
    assert ps.names == ("pieces", "x")


def test_json_round_trip_of_soma(tmp_path):
    path = tmp_path / "soma.json"
    path.write_text(json.dumps(SOMA.to_json()))
    loaded = PieceSet.load(path)
    assert loaded.names == SOMA.names
    assert [p.cells for p in loaded] == [p.cells for p in SOMA]
    assert [p.color for p in loaded] == [p.color for p in SOMA]
    assert loaded.mirror_map == SOMA.mirror_map


def test_load_both_documented_forms_from_files(tmp_path):
    a = tmp_path / "a.json"
    a.write_text(json.dumps({"I2": [[0, 0, 0], [1, 0, 0]]}))
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"pieces": [{"name": "I2", "cells": [[0, 0, 0], [1, 0, 0]]}]}))
    assert PieceSet.load(a).name == "a"
    assert PieceSet.load(a)["I2"].cells == PieceSet.load(b)["I2"].cells


def test_subset_keeps_set_order_and_rejects_unknown_names():
    assert SOMA.subset(["P", "V"]).names == ("V", "P")
    with pytest.raises(PieceError, match="'Q'"):
        SOMA.subset(["V", "Q"])


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "data,fragment",
    [
        ({}, "empty"),
        ({"X": []}, "'X'"),
        ({"X": [[0, 0, 0], [0, 0, 0]]}, "duplicate cell"),
        ({"X": [[0, 0, 0], [1.5, 0, 0]]}, "non-integer"),
        ({"X": [[0, 0, 0], ["1", 0, 0]]}, "non-integer"),
        ({"X": [[0, 0, 0], [True, 0, 0]]}, "non-integer"),
        ({"X": [[0, 0, 0], [1, 0]]}, "triple"),
        ({"X": [[0, 0, 0], [2, 0, 0]]}, "not face-connected"),
        ({"X": [[0, 0, 0], [1, 1, 0]]}, "not face-connected"),  # edge contact is not enough
        ({"X": "cells"}, "'X'"),
        ({"pieces": [{"name": "a", "cells": [[0, 0, 0]]}, {"name": "a", "cells": [[0, 0, 0]]}]}, "duplicate piece names"),
        ({"pieces": [{"name": "a", "cells": [[0, 0, 0]], "color": [2, 0, 0]}]}, "color"),
        ({"pieces": [{"name": "a", "cells": [[0, 0, 0]], "color": [1, 0]}]}, "color"),
        ({"pieces": [{"name": "a"}]}, "pieces[0]"),
        ({"pieces": ["a"]}, "pieces[0]"),
        ({"pieces": [{"name": "", "cells": [[0, 0, 0]]}]}, "name"),
        ({"pieces": 3}, "pieces"),
        ([["x"]], "JSON object"),
    ],
)
def test_bad_piece_sets_raise_piece_error_naming_the_input(data, fragment):
    with pytest.raises(PieceError) as info:
        PieceSet.from_json(data)
    assert fragment in str(info.value)


def test_piece_errors_name_the_piece():
    with pytest.raises(PieceError, match="'hook'"):
        Piece("hook", [(0, 0, 0), (2, 0, 0)])
    with pytest.raises(PieceError, match="'hook'"):
        Piece("hook", [(0, 0, 0)], color=(0, 0, 5))


@pytest.mark.parametrize("color", ["red", None])
def test_non_numeric_colour_raises_piece_error(color):
    with pytest.raises(PieceError, match="'a'"):
        PieceSet.from_json({"pieces": [{"name": "a", "cells": [[0, 0, 0]], "color": color}]})


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_coordinate_raises_piece_error(value):
    with pytest.raises(PieceError, match="non-integer"):
        Piece("X", [(0, 0, 0), (value, 0, 0)])


def test_piece_set_too_large():
    with pytest.raises(PieceError, match="33 pieces"):
        PieceSet(tuple(Piece(f"p{i}", [(0, 0, 0)]) for i in range(33)))


def test_bad_json_file_names_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"V": [[0, 0, 0],')
    with pytest.raises(PieceError) as info:
        PieceSet.load(path)
    assert str(path) in str(info.value) and "not valid JSON" in str(info.value)


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nowhere.json"
    with pytest.raises(PieceError) as info:
        PieceSet.load(path)
    assert str(path) in str(info.value)


def test_bad_content_in_a_file_names_file_and_piece(tmp_path):
    path = tmp_path / "set.json"
    path.write_text(json.dumps({"hook": [[0, 0, 0], [2, 0, 0]]}))
    with pytest.raises(PieceError) as info:
        PieceSet.load(path)
    assert str(path) in str(info.value) and "'hook'" in str(info.value)


def test_duplicate_piece_names_in_a_file_are_an_error(tmp_path):
    path = tmp_path / "dup.json"
    path.write_text('{"a": [[0, 0, 0]], "a": [[0, 0, 0], [1, 0, 0]]}')
    with pytest.raises(PieceError, match="duplicate"):
        PieceSet.load(path)


def test_non_utf8_file(tmp_path):
    path = tmp_path / "bin.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PieceError) as info:
        PieceSet.load(path)
    assert str(path) in str(info.value)
