"""Tests of assembly sequences (Algorithm 2) and the static stability of builds."""

from types import SimpleNamespace

import pytest

from soma_drake.core.pieces import Piece, PieceSet
from soma_drake.core.sequences import AssemblyGraph, CellGrid, assembly_sequences, groups_stable
from soma_drake.core.shapes import Shape, library_shape
from soma_drake.core.solver import solve


def _lowerable(order, placements):
    """Brute force: each piece's columns above it are free of earlier pieces."""
    filled = set()
    for i in order:
        for x, y, z in placements[i].cells:
            if any((x, y, zz) in filled for zz in range(z + 1, 10)):
                return False
        filled |= set(placements[i].cells)
    return True


@pytest.mark.parametrize("name", ["cube", "bridge", "pyramid"])
def test_every_sequence_lowers_each_piece_into_free_columns(name):
    shape = library_shape(name)
    for sol in solve(shape).solutions[:5]:
        graph = AssemblyGraph(shape, sol.placements)
        seqs = list(graph.sequences())
        assert len(set(seqs)) == len(seqs)
        for seq in seqs:
            assert sorted(seq) == list(range(len(shape.pieces)))
            assert _lowerable(seq, sol.placements)
            build = 0
            for i in seq:
                build |= 1 << i
                assert graph.is_stable(build)


def test_names_api_and_limit():
    shape = library_shape("cube")
    sol = solve(shape, first=True).solutions[0]
    seqs = assembly_sequences(shape, sol, limit=3)
    assert len(seqs) == 3 and all(sorted(s) == sorted(shape.pieces.names) for s in seqs)


def _p(*cells):
    return SimpleNamespace(cells=tuple(cells))


def test_a_deck_on_two_pillars_stands_but_not_on_one():
    grid = CellGrid((3, 1, 2))
    left, right = grid.mask([(0, 0, 0)]), grid.mask([(2, 0, 0)])
    deck = grid.mask([(0, 0, 1), (1, 0, 1), (2, 0, 1)])
    assert groups_stable(grid, [left, right, deck])
    assert not groups_stable(grid, [left, deck])
    # An overhang whose centre of mass is over its support stands.
    grid2 = CellGrid((3, 1, 2))
    base = grid2.mask([(0, 0, 0), (1, 0, 0)])
    top = grid2.mask([(0, 0, 1), (1, 0, 1), (2, 0, 1)])
    assert groups_stable(grid2, [base, top])
    # Centre of mass exactly over the support edge does not count as stable.
    base1 = grid2.mask([(0, 0, 0)])
    top2 = grid2.mask([(0, 0, 1), (1, 0, 1)])
    assert not groups_stable(grid2, [base1, top2])


def test_stability_prunes_orders_of_an_overhang():
    # Two-piece set: a 1x1x1 post and a 1x3 bar on top, its middle over the post...
    post = Piece("post", ((0, 0, 0),))
    bar = Piece("bar", ((0, 0, 0), (1, 0, 0), (2, 0, 0)))
    pieces = PieceSet((post, bar), name="test")
    shape = Shape("t", ((1, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1)), pieces)
    sol = solve(shape).solutions[0]
    graph = AssemblyGraph(shape, sol.placements)
    assert [tuple(shape.pieces.names[i] for i in s) for s in graph.sequences()] == [("post", "bar")]
    # ... and with the post at the end of the bar, no order stands.
    shape2 = Shape("t2", ((0, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1)), pieces)
    sol2 = solve(shape2).solutions[0]
    assert list(AssemblyGraph(shape2, sol2.placements).sequences()) == []
    assert not AssemblyGraph(shape2, sol2.placements).can_finish(0)


def test_bridge_has_solutions_without_any_stable_order():
    shape = library_shape("bridge")
    feasible = [AssemblyGraph(shape, s.placements).can_finish(0) for s in solve(shape).solutions]
    assert any(feasible) and not all(feasible)


@pytest.mark.parametrize("name", ["bridge", "apartment"])
def test_tabulated_tables_match_the_definitions(name):
    shape = library_shape(name)
    for sol in solve(shape).solutions[:6]:
        fresh = AssemblyGraph(shape, sol.placements, stability_cache={})
        graph = AssemblyGraph(shape, sol.placements)
        graph.tabulate()
        builds = [0]
        seen = {0}
        while builds:
            b = builds.pop()
            # next_pieces: not placed, nothing placed above it, and the result stands.
            want = tuple(i for i in range(fresh.n) if not b >> i & 1 and fresh.can_lower(i, b)
                         and fresh.is_stable(b | 1 << i))
            assert graph.next_pieces(b) == want
            assert graph.viable_next(b) == tuple(i for i in want if fresh.can_finish(b | 1 << i))
            for i in want:
                if b | 1 << i not in seen:
                    seen.add(b | 1 << i)
                    builds.append(b | 1 << i)
