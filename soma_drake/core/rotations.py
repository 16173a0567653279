"""The 24 proper rotations of the cube, with fixed labels 1..24 (paper §4).

A block's orientation is one of the 24 rotations that map the unit-cube lattice onto
itself. Perception reports it as a label, the planner reasons with it, so the
enumeration order is fixed and documented here:

    label = 1 + 4 * f + k,    R(label) = Rz(k * 90°) @ F[f],   f in 0..5, k in 0..3

where F[f] says where the block's own +z axis ends up ("which face is up") and k
counts the quarter turns about the world z axis applied afterwards:

    f = 0: F = I          (labels  1..4,  body +z up)
    f = 1: F = Rx(+90°)   (labels  5..8,  body +z along world -y)
    f = 2: F = Rx(-90°)   (labels  9..12, body +z along world +y)
    f = 3: F = Ry(+90°)   (labels 13..16, body +z along world +x)
    f = 4: F = Ry(-90°)   (labels 17..20, body +z along world -x)
    f = 5: F = Rx(180°)   (labels 21..24, body +z down)

These are the orientation families of the paper's Figure 11: each group of four
labels shares its "up" face and differs by yaw. Label 1 is the identity.

The module also holds the 48-element full octahedral group (rotations and
reflections: all signed 3x3 permutation matrices) used for shape symmetries.
"""

from __future__ import annotations

import itertools

import numpy as np

NUM_ROTATIONS = 24


def _rx(quarter_turns: int) -> np.ndarray:
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter_turns % 4]
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.int64)


def _ry(quarter_turns: int) -> np.ndarray:
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter_turns % 4]
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.int64)


def _rz(quarter_turns: int) -> np.ndarray:
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter_turns % 4]
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.int64)


_FACES = (
    np.eye(3, dtype=np.int64),
    _rx(1),
    _rx(-1),
    _ry(1),
    _ry(-1),
    _rx(2),
)

#: ROTATIONS[label - 1] is the integer rotation matrix of `label`.
ROTATIONS: np.ndarray = np.array(
    [_rz(k) @ _FACES[f] for f in range(6) for k in range(4)], dtype=np.int64
)
ROTATIONS.setflags(write=False)

#: All 48 signed permutation matrices: the 24 rotations first (same order), then the
#: 24 improper ones (each rotation composed with the point reflection -I).
OCTAHEDRAL_GROUP: np.ndarray = np.concatenate([ROTATIONS, -ROTATIONS])
OCTAHEDRAL_GROUP.setflags(write=False)

LABELS: tuple[int, ...] = tuple(range(1, NUM_ROTATIONS + 1))

_KEY_TO_LABEL = {ROTATIONS[i].tobytes(): i + 1 for i in range(NUM_ROTATIONS)}


def rotation(label: int) -> np.ndarray:
    """Returns the 3x3 integer matrix of orientation `label` (1..24)."""
    return ROTATIONS[_index(label)]


def label_of(R: np.ndarray) -> int:
    """Returns the label (1..24) of a rotation matrix that is one of the 24.

    Accepts float matrices within 1e-6 of an integer rotation (e.g. from a pose).
    Raises ValueError for anything else.
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got shape {R.shape}")
    Ri = np.rint(R)
    if np.max(np.abs(R - Ri)) > 1e-6:
        raise ValueError("rotation matrix is not a multiple of 90 degrees about the axes")
    key = Ri.astype(np.int64).tobytes()
    if key not in _KEY_TO_LABEL:
        raise ValueError("matrix is not one of the 24 proper cube rotations")
    return _KEY_TO_LABEL[key]


def compose(a: int, b: int) -> int:
    """Label of R(a) @ R(b): first apply b, then a."""
    return int(COMPOSE[_index(a), _index(b)])


def inverse(a: int) -> int:
    """Label of R(a)^-1 = R(a)^T."""
    return int(INVERSE[_index(a)])


def up_face(label: int) -> int:
    """The face index f (0..5) of `label`: which body axis points up (see module doc)."""
    return (_index(label)) // 4


def yaw_quarter_turns(label: int) -> int:
    """The number k (0..3) of quarter turns about world z in `label`."""
    return _index(label) % 4


def _index(label: int) -> int:
    if isinstance(label, bool) or not isinstance(label, (int, np.integer)):
        raise ValueError(f"orientation label must be an integer 1..24, got {label!r}")
    if not 1 <= label <= NUM_ROTATIONS:
        raise ValueError(f"orientation label must be in 1..24, got {label}")
    return int(label) - 1


def _compose_table() -> np.ndarray:
    table = np.zeros((NUM_ROTATIONS, NUM_ROTATIONS), dtype=np.int64)
    for i, j in itertools.product(range(NUM_ROTATIONS), repeat=2):
        table[i, j] = _KEY_TO_LABEL[(ROTATIONS[i] @ ROTATIONS[j]).tobytes()]
    return table


#: COMPOSE[a-1, b-1] = label of R(a) @ R(b).
COMPOSE: np.ndarray = _compose_table()
COMPOSE.setflags(write=False)

#: INVERSE[a-1] = label of R(a)^T.
INVERSE: np.ndarray = np.array(
    [_KEY_TO_LABEL[ROTATIONS[i].T.copy().tobytes()] for i in range(NUM_ROTATIONS)],
    dtype=np.int64,
)
INVERSE.setflags(write=False)
