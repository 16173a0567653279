"""Shared fixtures: solved library shapes, small piece sets, and the V-on-L scene files."""

from __future__ import annotations

import itertools
import json

import os

import numpy as np
import pytest
from hypothesis import settings

from soma_drake.core.pieces import SOMA, PieceSet
from soma_drake.core.shapes import library_names, library_shape
from soma_drake.core.solver import solve

# The property tests draw the same examples on every run (`ci`, the default), so a run's
# verdict does not depend on luck; `HYPOTHESIS_PROFILE=explore` draws fresh ones each run (a
# counterexample it finds is printed with its seed). One such run found layout seed 1716, 1-DOF,
# upright blocks with no plan (the L's first spot refused every put-down); the planner now tries
# other spots, and `tests/test_planner.py` keeps that layout as a fixed case.
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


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


#: The two-block target of the closed-loop and simulation tests: an L and a V standing on it.
VL_TARGET = "; name: vl\n###\n###\n\n#..\n...\n"


def write_vl_files(folder) -> tuple:
    """Writes the V-on-L scene into `folder`: the piece set (the Soma V and L, their colours)
    and the target; returns (pieces path, target path)."""
    pieces = folder / "vl_pieces.json"
    pieces.write_text(json.dumps({"name": "vl", "pieces": [
        {"name": n, "cells": [list(c) for c in SOMA[n].cells], "color": list(SOMA[n].color)[:3]} for n in "VL"]}))
    target = folder / "vl.txt"
    target.write_text(VL_TARGET)
    return pieces, target


@pytest.fixture(scope="session")
def vl_files(tmp_path_factory):
    """(pieces path, target path) of the V-on-L scene, written once per session."""
    return write_vl_files(tmp_path_factory.mktemp("vl"))
