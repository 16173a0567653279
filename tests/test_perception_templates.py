"""Top-down piece models, matching, yaw/label wrapping and the planar pose fit."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import block_pose, cell_centres
from soma_drake.core.rotations import LABELS
from soma_drake.perception.depth_detector import align_yaw, wrap_pose
from soma_drake.perception.refine import fit_planar_pose
from soma_drake.perception.templates import (drop_edges, height_array, match_heights, template_edges,
                                             template_library)


def test_height_array_of_overhang_counts_the_top_cube():
    # T standing on its stem: the two arms hang over empty cells.
    H = height_array(np.array([[0, 0, 1], [1, 0, 1], [2, 0, 1], [1, 0, 0]]))
    assert H.tolist() == [[2], [2], [2]]


def test_every_stable_orientation_is_found_by_its_heights():
    lib = template_library(SOMA)
    for piece in SOMA:
        for label in piece.stable_labels():
            H = height_array(piece.oriented_cells(label))
            m = match_heights(H, lib)
            assert m.mismatches == 0
            keys = {(t.piece.name, t.label) for t in m.best}
            assert (piece.name, piece.canonical_label(label)) in keys


def test_top_view_ambiguity_is_reported_as_several_classes():
    # V standing with its single cube up: which column holds the lower cube is hidden.
    lib = template_library(SOMA)
    m = match_heights(height_array(SOMA["V"].oriented_cells(9)), lib)
    assert {(t.piece.name, t.label) for t in m.best} == {("V", 9), ("V", 11)}


def test_unobserved_cells_do_not_count_against_a_match():
    lib = template_library(SOMA)
    H = height_array(SOMA["L"].oriented_cells(1)).copy()
    H[0, 0] = -1
    m = match_heights(H, lib)
    assert m.mismatches == 0 and any(t.piece.name == "L" for t in m.best)
    assert m.confidence < 1.0


def test_drop_edges_outline_a_flat_piece():
    e = drop_edges(height_array(SOMA["L"].oriented_cells(1)), 0.025)
    # An L tetromino's outline is 10 unit edges, all at level 1 down to the table.
    assert len(e.mid) == 10 and set(e.level.tolist()) == {1} and set(e.lower.tolist()) == {0}
    assert np.allclose(np.linalg.norm(e.normal, axis=1), 1.0)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(SOMA.names), st.sampled_from(LABELS), st.floats(-7.0, 7.0))
def test_wrap_pose_keeps_the_physical_pose(name, label, yaw):
    piece = SOMA[name]
    lab, yw = wrap_pose(piece, label, yaw)
    assert 0.0 <= yw < math.pi / 2
    a = cell_centres(piece, block_pose(piece, label, 0.3, 0.1, yaw))
    b = cell_centres(piece, block_pose(piece, lab, 0.3, 0.1, yw))
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    assert np.all(d.min(axis=1) < 1e-9)
    back = align_yaw(piece, lab, yw, label, yaw)
    assert back is not None and abs(back - yaw) < 1e-9


def test_planar_fit_recovers_an_offset_pose_from_outline_points():
    piece = SOMA["T"]
    edges = template_edges(piece, 1, 0.025)
    rng = np.random.default_rng(3)
    x, y, yaw = 0.4, -0.1, 0.3
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    pts, normals = [], []
    for m, n, h in zip(edges.mid, edges.normal, edges.half):
        t = np.array([-n[1], n[0]])
        s = rng.uniform(-h, h, 30)
        p = m[None] + s[:, None] * t[None] + rng.normal(0, 0.0002, (30, 1)) * n[None]
        pts.append(np.array([x, y]) + p @ R.T)
        normals.append(np.tile(R @ n, (30, 1)))
    xy, nrm = np.concatenate(pts), np.concatenate(normals)
    fit = fit_planar_pose(edges, xy, np.ones(len(xy), dtype=int), nrm, x + 0.0015, y - 0.001, yaw + 0.02)
    assert fit.ok
    assert math.hypot(fit.x - x, fit.y - y) < 1e-4
    assert abs(fit.yaw - yaw) < math.radians(0.05)
