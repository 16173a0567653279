"""Tests of soma_drake.core.rotations: the 24 labelled cube rotations and the 48-element group."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import signed_permutations
from hypothesis import given
from hypothesis import strategies as st

from soma_drake.core.rotations import (
    COMPOSE,
    INVERSE,
    LABELS,
    NUM_ROTATIONS,
    OCTAHEDRAL_GROUP,
    ROTATIONS,
    compose,
    inverse,
    label_of,
    rotation,
    up_face,
    yaw_quarter_turns,
)

labels = st.integers(min_value=1, max_value=24)


def _rot(axis: int, quarter_turns: int) -> np.ndarray:
    """Right-handed rotation about coordinate axis `axis` by quarter_turns * 90 deg (test's own)."""
    theta = quarter_turns * np.pi / 2
    c, s = int(round(np.cos(theta))), int(round(np.sin(theta)))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3, dtype=np.int64)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R




# -- the 24 rotations -----------------------------------------------------------------


def test_there_are_24_labels_from_1():
    assert NUM_ROTATIONS == 24
    assert LABELS == tuple(range(1, 25))
    assert ROTATIONS.shape == (24, 3, 3)


def test_rotations_are_distinct_integer_orthogonal_with_det_plus_one():
    keys = {R.tobytes() for R in ROTATIONS}
    assert len(keys) == 24
    for label in LABELS:
        R = rotation(label)
        assert R.dtype.kind == "i"
        np.testing.assert_array_equal(R @ R.T, np.eye(3, dtype=np.int64))
        assert round(np.linalg.det(R)) == 1


def test_rotations_are_exactly_the_proper_signed_permutations():
    proper = {M.tobytes() for M in signed_permutations() if round(np.linalg.det(M)) == 1}
    assert {R.tobytes() for R in ROTATIONS} == proper


def test_identity_is_label_1():
    np.testing.assert_array_equal(rotation(1), np.eye(3, dtype=np.int64))
    for a in LABELS:
        assert compose(1, a) == a
        assert compose(a, 1) == a


def test_closure_and_compose_table_matches_matrix_product():
    for a, b in itertools.product(LABELS, repeat=2):
        c = compose(a, b)
        assert c in LABELS
        np.testing.assert_array_equal(rotation(c), rotation(a) @ rotation(b))
        assert COMPOSE[a - 1, b - 1] == c


def test_inverses():
    for a in LABELS:
        b = inverse(a)
        assert INVERSE[a - 1] == b
        assert compose(a, b) == 1 and compose(b, a) == 1
        np.testing.assert_array_equal(rotation(b), rotation(a).T)
        assert inverse(b) == a


def test_associativity_via_compose_table_exhaustive():
    C = COMPOSE - 1  # 0-based
    left = C[C[:, :, None], np.arange(24)[None, None, :]]  # (a b) c
    right = C[np.arange(24)[:, None, None], C[None, :, :]]  # a (b c)
    np.testing.assert_array_equal(left, right)


@given(labels, labels, labels)
def test_associativity_property(a, b, c):
    assert compose(compose(a, b), c) == compose(a, compose(b, c))


def test_each_row_of_compose_is_a_permutation():
    # Latin square: left and right multiplication are bijections.
    for i in range(24):
        assert sorted(COMPOSE[i]) == list(LABELS)
        assert sorted(COMPOSE[:, i]) == list(LABELS)


def test_the_group_is_not_abelian():
    assert any(compose(a, b) != compose(b, a) for a, b in itertools.product(LABELS, repeat=2))


def test_tables_are_read_only():
    for table in (ROTATIONS, COMPOSE, INVERSE, OCTAHEDRAL_GROUP):
        with pytest.raises(ValueError):
            table.flat[0] = 0


# -- label_of ---------------------------------------------------------------------------


def test_label_of_round_trips():
    for label in LABELS:
        assert label_of(rotation(label)) == label
        assert label_of(rotation(label).astype(float)) == label


@given(labels, st.floats(min_value=-9e-7, max_value=9e-7))
def test_label_of_accepts_float_noise_within_tolerance(label, eps):
    R = rotation(label).astype(float) + eps
    assert label_of(R) == label


def test_label_of_accepts_a_pose_computed_with_trigonometry():
    c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
    Rz90 = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert label_of(Rz90) == 2  # label 1 + 4*0 + 1


@pytest.mark.parametrize(
    "bad",
    [
        np.eye(2),  # wrong shape
        np.eye(4),
        np.ones(9),
        -np.eye(3),  # point reflection: det -1
        np.diag([1, 1, -1]),  # mirror
        np.ones((3, 3)),  # integer but not a permutation
        np.zeros((3, 3)),
        2 * np.eye(3),  # scaled
        np.eye(3) + 1e-3,  # too far from an integer matrix
        np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]]),
    ],
    ids=["2x2", "4x4", "flat9", "minus-I", "mirror", "ones", "zeros", "scaled", "noisy", "yaw-0.3"],
)
def test_label_of_rejects_bad_matrices(bad):
    with pytest.raises(ValueError):
        label_of(bad)


@pytest.mark.parametrize("bad", [0, 25, -1, 1.0, "1", True, None])
def test_bad_labels_are_rejected(bad):
    for fn in (rotation, up_face, yaw_quarter_turns, inverse):
        with pytest.raises(ValueError):
            fn(bad)
    with pytest.raises(ValueError):
        compose(bad, 1)
    with pytest.raises(ValueError):
        compose(1, bad)


def test_numpy_integer_labels_are_accepted():
    np.testing.assert_array_equal(rotation(np.int64(7)), rotation(7))


# -- the documented enumeration order ----------------------------------------------------

# Where the body's +z axis points for each face family f (module docstring).
_UP_DIRECTION = {
    0: (0, 0, 1),
    1: (0, -1, 0),
    2: (0, 1, 0),
    3: (1, 0, 0),
    4: (-1, 0, 0),
    5: (0, 0, -1),
}
# F[f] as documented: I, Rx(+90), Rx(-90), Ry(+90), Ry(-90), Rx(180).
_FACE_MATRIX = {
    0: np.eye(3, dtype=np.int64),
    1: _rot(0, 1),
    2: _rot(0, -1),
    3: _rot(1, 1),
    4: _rot(1, -1),
    5: _rot(0, 2),
}


def test_label_formula_and_accessors():
    for f, k in itertools.product(range(6), range(4)):
        label = 1 + 4 * f + k
        assert up_face(label) == f
        assert yaw_quarter_turns(label) == k
        np.testing.assert_array_equal(rotation(label), _rot(2, k) @ _FACE_MATRIX[f])


def test_face_families_say_where_body_z_points():
    ez = np.array([0, 0, 1])
    for f, direction in _UP_DIRECTION.items():
        for k in range(4):
            label = 1 + 4 * f + k
            np.testing.assert_array_equal(rotation(label) @ ez, _rot(2, k) @ np.array(direction))
        # Yaw does not change whether body z is vertical or which way it points vertically.
        assert {tuple(rotation(1 + 4 * f + k) @ ez)[2] for k in range(4)} == {direction[2]}


def test_labels_in_a_family_differ_by_world_yaw_quarter_turns():
    Rz90 = _rot(2, 1)
    for f in range(6):
        base = rotation(1 + 4 * f)
        for k in range(4):
            np.testing.assert_array_equal(rotation(1 + 4 * f + k), np.linalg.matrix_power(Rz90, k) @ base)
            assert compose(1 + k, 1 + 4 * f) == 1 + 4 * f + k


def test_up_face_labels_group_the_24_into_six_families_of_four():
    families = {}
    for label in LABELS:
        families.setdefault(up_face(label), []).append(label)
    assert families == {f: [1 + 4 * f + k for k in range(4)] for f in range(6)}


# -- the full octahedral group ------------------------------------------------------------


def test_octahedral_group_has_48_distinct_signed_permutation_matrices():
    assert OCTAHEDRAL_GROUP.shape == (48, 3, 3)
    assert len({M.tobytes() for M in OCTAHEDRAL_GROUP}) == 48
    assert {M.tobytes() for M in OCTAHEDRAL_GROUP} == {M.tobytes() for M in signed_permutations()}
    for M in OCTAHEDRAL_GROUP:
        assert (np.abs(M).sum(axis=0) == 1).all() and (np.abs(M).sum(axis=1) == 1).all()
        assert set(np.unique(M)) <= {-1, 0, 1}


def test_octahedral_group_lists_rotations_first_then_reflections():
    np.testing.assert_array_equal(OCTAHEDRAL_GROUP[:24], ROTATIONS)
    np.testing.assert_array_equal(OCTAHEDRAL_GROUP[24:], -ROTATIONS)
    dets = np.rint(np.linalg.det(OCTAHEDRAL_GROUP.astype(float)))
    assert (dets[:24] == 1).all() and (dets[24:] == -1).all()


def test_octahedral_group_is_closed():
    keys = {M.tobytes() for M in OCTAHEDRAL_GROUP}
    for A, B in itertools.product(OCTAHEDRAL_GROUP, repeat=2):
        assert (A @ B).tobytes() in keys
