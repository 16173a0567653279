"""Shared fixtures for the foundation tests: solved library shapes and small piece sets."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from soma_drake.core.pieces import PieceSet
from soma_drake.core.shapes import library_names, library_shape
from soma_drake.core.solver import solve


@pytest.fixture(scope="session")
def library_results():
    """name -> SolveResult of every library shape (auto backend), solved once per session."""
    return {name: solve(library_shape(name)) for name in library_names()}


def solo_set(cells, name="solo") -> PieceSet:
    """A piece set of one piece with exactly these cells, so any connected cell set is a
    valid Shape (used to test formats independently of the Soma cell count)."""
    return PieceSet.from_json({name: [list(c) for c in cells]}, name=name)


def signed_permutations() -> list[np.ndarray]:
    """All 48 signed 3x3 permutation matrices, built independently of the library."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            M = np.zeros((3, 3), dtype=np.int64)
            M[range(3), perm] = signs
            out.append(M)
    return out
