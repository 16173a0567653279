"""Every assembly solution of a shape with a piece set (paper §5.1, Algorithm 1).

An assembly solution assigns each piece one *placement* -- an orientation class and an
offset -- so that the placements cover the shape's cells exactly once. Solutions that
differ only by a symmetry of the shape are one solution: the group G holds the
rotations that map the shape onto itself and, when the piece set is closed under
mirroring (Soma is: A <-> B), the reflections too, a reflection swapping each chiral
piece with its partner. That is how the 3x3x3 cube has 240 solutions (11520 raw, |G|
= 48).

Symmetry breaking (the paper fixes the L piece): one piece p is placed first and only
at one representative of each orbit of its placements under K, the part of G that
maps p to itself. If K = G and the representative P has a trivial stabilizer, every
solution found through P is the only one of its G-orbit; otherwise the solutions
found are reduced under the stabilizer of P (or, if K != G, under all of G). The raw
count follows from orbit-stabilizer: raw = sum over distinct solutions of |G| /
|Stab(S)|, so it needs no second search.

The search (fill the lowest empty cell; candidates are the placements whose own
lowest cell it is) runs in a C kernel when the extension is built and the shape has
at most 64 cells, and in pure Python otherwise; both give the same solutions in the
same order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from collections.abc import Iterator, Sequence

import numpy as np

from soma_drake.core.pieces import Cell, PieceSet
from soma_drake.core.rotations import OCTAHEDRAL_GROUP
from soma_drake.core.shapes import Shape
from soma_drake.errors import ShapeError

try:  # The compiled kernel is optional (built by pip when a C compiler is present).
    from soma_drake.core import _exact_cover
except ImportError:  # pragma: no cover - exercised on machines without a compiler
    _exact_cover = None

BACKENDS = ("auto", "c", "python")


def compiled_kernel_available() -> bool:
    """True when the C exact-cover kernel was built and imports."""
    return _exact_cover is not None


@dataclass(frozen=True)
class Placement:
    """One piece in one orientation class at one offset inside the shape."""

    piece: str
    label: int  # the smallest rotation label of the orientation class (1..24)
    offset: Cell  # shape cell at which the oriented cells' bounding box starts
    cells: tuple[Cell, ...]  # shape cells covered, sorted

    def to_json(self) -> dict:
        return {
            "piece": self.piece,
            "orientation": self.label,
            "offset": list(self.offset),
            "cells": [list(c) for c in self.cells],
        }


class Solution:
    """An assembly solution: one placement per piece, in the piece set's order."""

    __slots__ = ("_table", "_ids")

    def __init__(self, table: "PlacementTable", ids: Sequence[int]):
        self._table = table
        self._ids = tuple(ids.tolist() if isinstance(ids, np.ndarray) else map(int, ids))

    @property
    def placements(self) -> tuple[Placement, ...]:
        return tuple(self._table.placement(i) for i in self._ids)

    @property
    def placement_ids(self) -> tuple[int, ...]:
        """Indices of the placements (one per piece, in piece-set order) in `table`:
        equal ids mean equal placements among the solutions of one solve."""
        return self._ids

    @property
    def table(self) -> "PlacementTable":
        """The placement table this solution indexes (shared by one solve's solutions)."""
        return self._table

    @property
    def shape(self) -> Shape:
        return self._table.shape

    def placement_of(self, piece: str) -> Placement:
        return self._table.placement(self._ids[self._table.shape.pieces.index(piece)])

    def labeling(self) -> np.ndarray:
        """For each shape cell (in `shape.cells` order) the index of the piece covering it."""
        return self._table.labelings(np.array([self._ids]))[0]

    def to_json(self) -> dict:
        return {"placements": [p.to_json() for p in self.placements]}

    def to_text(self) -> str:
        """The shape's layers (bottom first, as in the shape text format) with each cell
        shown by the symbol of the piece covering it (see `piece_symbols`)."""
        nx, ny, nz = self.shape.extent
        grid = np.full((nx, ny, nz), ".", dtype="<U1")
        symbols = piece_symbols(self.shape.pieces.names)
        for p in self.placements:
            for x, y, z in p.cells:
                grid[x, y, z] = symbols[p.piece]
        return "\n\n".join(
            "\n".join("".join(grid[x, y, z] for x in range(nx)) for y in reversed(range(ny)))
            for z in range(nz)
        )

    def __eq__(self, other):
        return isinstance(other, Solution) and self._table is other._table and self._ids == other._ids

    def __hash__(self):
        return hash(self._ids)

    def __repr__(self):
        body = ", ".join(f"{p.piece}@{p.offset}/o{p.label}" for p in self.placements)
        return f"Solution({body})"


class SolutionList(Sequence):
    """The solutions of one solve, stored as one (S, n_pieces) array of placement ids;
    `Solution` objects are made on access (a solve of the tower finds 1400)."""

    __slots__ = ("_table", "_ids")

    def __init__(self, table: "PlacementTable | None", ids: np.ndarray):
        self._table = table
        self._ids = ids

    def __len__(self) -> int:
        return len(self._ids)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(Solution(self._table, row) for row in self._ids[index].tolist())
        return Solution(self._table, self._ids[index].tolist())

    def __iter__(self):
        table = self._table
        return (Solution(table, row) for row in self._ids.tolist())

    def __eq__(self, other):
        if isinstance(other, SolutionList):
            return self._table is other._table and np.array_equal(self._ids, other._ids)
        return isinstance(other, Sequence) and tuple(self) == tuple(other)

    __hash__ = None

    def __repr__(self):
        return f"SolutionList({len(self)} solutions of {self._table.shape.name!r})" if self._table else "SolutionList([])"

    @property
    def placement_ids(self) -> np.ndarray:
        """(S, n_pieces) placement ids of every solution, read-only."""
        view = self._ids.view()
        view.setflags(write=False)
        return view


def piece_symbols(names: Sequence[str]) -> dict[str, str]:
    """One character per piece: its name if all names are distinct single characters
    (Soma's V, L, T, ...), else its first letter when those are distinct, else 1-9, a-z."""
    if all(len(n) == 1 for n in names) and len(set(names)) == len(names):
        return {n: n for n in names}
    firsts = [n[0] for n in names]
    if len(set(firsts)) == len(firsts) and "." not in firsts:
        return dict(zip(names, firsts))
    alphabet = "123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
    return {n: alphabet[i % len(alphabet)] for i, n in enumerate(names)}


@dataclass(frozen=True)
class SolveResult:
    """What `solve` found, with the figures the CLI and the benchmark report."""

    shape: Shape
    solutions: SolutionList  # a sequence of Solution
    raw_count: int | None  # solutions counted without symmetry reduction (None in first mode)
    symmetry_order: int  # |G|: symmetries used for the reduction
    seconds: float
    complete: bool  # False when the search stopped early (first mode)
    backend: str
    fixed_piece: str

    @property
    def count(self) -> int:
        return len(self.solutions)

    @property
    def solvable(self) -> bool:
        return bool(self.solutions)

    def to_json(self, include_solutions: bool = False) -> dict:
        data = {
            "shape": self.shape.name,
            "cells": self.shape.size,
            "pieces": list(self.shape.pieces.names),
            "solutions": self.count,
            "raw_solutions": self.raw_count,
            "symmetry_order": self.symmetry_order,
            "complete": self.complete,
            "seconds": self.seconds,
            "backend": self.backend,
            "fixed_piece": self.fixed_piece,
        }
        if include_solutions:
            data["solution_list"] = [s.to_json() for s in self.solutions]
        return data


class PlacementTable:
    """Every placement of every piece inside a shape, plus the shape's symmetry action.

    Cells are numbered in `shape.cells` order (sorted by x, then y, then z), which is
    also the order in which the search fills them. Placements are numbered in the
    order the search wants them: by lowest covered cell, then by piece, then by
    orientation class and offset (x, y, z).
    """

    def __init__(self, shape: Shape, arrays: tuple | None = None):
        self.shape = shape
        pieces = shape.pieces
        self.n_cells = shape.size
        self.n_pieces = len(pieces)
        self._placements: dict[int, Placement] = {}
        if arrays is not None:  # built by the C kernel, in the same order as below
            self.piece, self.label, self.offset, self.rows = arrays
            self.start = self._start_table()
            return
        ext = np.array(shape.extent)
        grid = self._grid
        offsets = np.stack(
            np.meshgrid(*[np.arange(n) for n in ext], indexing="ij"), axis=-1
        ).reshape(-1, 3)
        k_max = max(p.size for p in pieces)
        piece_ids, labels, offs, rows = [], [], [], []
        for i, piece in enumerate(pieces):
            reps = [cls[0] for cls in piece.orientation_classes()]
            oriented = np.stack([piece.oriented_cells(l) for l in reps])  # (O, k, 3)
            pos = offsets[None, :, None, :] + oriented[:, None, :, :]  # (O, M, k, 3)
            idx = grid[pos[..., 0], pos[..., 1], pos[..., 2]]  # (O, M, k)
            o, m = np.nonzero((idx >= 0).all(axis=2))
            if len(o) == 0:
                continue
            r = np.sort(idx[o, m], axis=1)
            padded = np.full((len(o), k_max), self.n_cells, dtype=np.int64)
            padded[:, : piece.size] = r
            piece_ids.append(np.full(len(o), i, dtype=np.int64))
            labels.append(np.asarray(reps, dtype=np.int64)[o])
            offs.append(offsets[m])
            rows.append(padded)
        if rows:
            piece_arr = np.concatenate(piece_ids)
            rows_arr = np.concatenate(rows)
            order = np.lexsort((piece_arr, rows_arr[:, 0]))
            self.piece = piece_arr[order]
            self.label = np.concatenate(labels)[order]
            self.offset = np.concatenate(offs)[order]
            self.rows = rows_arr[order]  # (P, k_max) sorted cell indices, padded with n_cells
        else:
            self.piece = np.zeros(0, dtype=np.int64)
            self.label = np.zeros(0, dtype=np.int64)
            self.offset = np.zeros((0, 3), dtype=np.int64)
            self.rows = np.zeros((0, k_max), dtype=np.int64)
        self.start = self._start_table()

    def __len__(self) -> int:
        return len(self.piece)

    @cached_property
    def _grid(self) -> np.ndarray:
        """Cell index at each lattice point of the bounding box (padded), -1 outside."""
        cells = self.shape.cells_array
        pad = max(int(p.cells_array.max()) for p in self.shape.pieces) + 1
        grid = np.full(np.array(self.shape.extent) + pad, -1, dtype=np.int64)
        grid[cells[:, 0], cells[:, 1], cells[:, 2]] = np.arange(self.n_cells)
        return grid

    def _start_table(self) -> np.ndarray:
        keys = self.rows[:, 0] * self.n_pieces + self.piece if len(self.piece) else self.piece
        return np.searchsorted(keys, np.arange(self.n_cells * self.n_pieces + 1)).astype(np.int32)

    @cached_property
    def masks(self):
        """Bit mask of each placement: uint64 for <= 64 cells, else Python ints (object array)."""
        return self.keys_of(self.rows)

    def keys_of(self, rows: np.ndarray) -> np.ndarray:
        """Bit masks of padded cell-index rows (any leading shape)."""
        if self.n_cells <= 64:
            bits = np.where(
                rows < self.n_cells,
                np.left_shift(np.uint64(1), np.minimum(rows, 63).astype(np.uint64)),
                np.uint64(0),
            )
            return np.bitwise_or.reduce(bits, axis=-1)
        flat = rows.reshape(-1, rows.shape[-1])
        n = self.n_cells
        out = np.array([sum(1 << int(c) for c in r if c < n) for r in flat], dtype=object)
        return out.reshape(rows.shape[:-1])

    def placement(self, i: int) -> Placement:
        p = self._placements.get(i)
        if p is None:
            cells = self.shape.cells
            row = self.rows[i]
            p = Placement(
                piece=self.shape.pieces[int(self.piece[i])].name,
                label=int(self.label[i]),
                offset=tuple(int(v) for v in self.offset[i]),
                cells=tuple(cells[c] for c in row[row < self.n_cells]),
            )
            self._placements[i] = p
        return p

    def labelings(self, ids: np.ndarray) -> np.ndarray:
        """(S, n_pieces) placement ids -> (S, n_cells) piece index per cell."""
        s = len(ids)
        lab = np.zeros((s, self.n_cells + 1), dtype=np.int16)
        rows = self.rows[ids]  # (S, n_pieces, k_max)
        lab[np.arange(s)[:, None, None], rows] = self.piece[ids][:, :, None]
        return lab[:, : self.n_cells]

    # -- symmetry ------------------------------------------------------------------

    @cached_property
    def group(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indices into OCTAHEDRAL_GROUP, cell permutations, piece maps) of G.

        perm[g][i] is the index of the image of cell i; pmap[g][j] the piece that piece
        j becomes (its mirror partner under a reflection).
        """
        mirror = self.shape.pieces.mirror_map
        sym = [g for g in self.shape.symmetries if g < 24 or mirror is not None]
        c = self.shape.cells_array
        perms, pmaps = [], []
        identity = np.arange(self.n_pieces)
        for g in sym:
            img = c @ OCTAHEDRAL_GROUP[g].T
            img -= img.min(axis=0)
            perms.append(self._grid[img[:, 0], img[:, 1], img[:, 2]])
            pmaps.append(identity if g < 24 else np.asarray(mirror))
        return np.asarray(sym), np.asarray(perms), np.asarray(pmaps)

    def piece_subgroup(self, piece: int) -> np.ndarray:
        """Positions in `group` of the symmetries that map `piece` to itself."""
        _, _, pmaps = self.group
        return np.flatnonzero(pmaps[:, piece] == piece)

    def placement_orbits(self, piece: int, subgroup: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Orbit representatives of `piece`'s placements under `subgroup`, and each one's
        stabilizer (positions in `group`)."""
        _, perms, _ = self.group
        ids = np.flatnonzero(self.piece == piece)
        rows = self.rows[ids]
        perm_pad = np.concatenate(
            [perms[subgroup], np.full((len(subgroup), 1), self.n_cells)], axis=1
        )
        images = perm_pad[:, rows]  # (|K|, n_p, k)
        own = self.keys_of(rows)
        img_keys = self.keys_of(images)
        order = np.argsort(own, kind="stable")
        pos = order[np.searchsorted(own[order], img_keys)]  # (|K|, n_p) index into ids
        orbit_min = pos.min(axis=0)
        reps = np.flatnonzero(orbit_min == np.arange(len(ids)))
        stabs = [subgroup[np.flatnonzero(pos[:, r] == r)] for r in reps]
        return ids[reps], stabs

    def reduce(self, ids: np.ndarray, subgroup: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keeps the first solution of each orbit under `subgroup`; returns the kept rows
        and, for each kept one, the number of elements of `subgroup` that fix it."""
        lab = self.labelings(ids)
        _, perms, pmaps = self.group
        canon = None
        fixes = np.zeros(len(ids), dtype=np.int64)
        for g in subgroup:
            inv = np.argsort(perms[g])
            img = pmaps[g][lab[:, inv]]
            fixes += (img == lab).all(axis=1)
            canon = img if canon is None else _lexmin(canon, img)
        rows = np.ascontiguousarray(canon).view(np.dtype((np.void, canon.dtype.itemsize * canon.shape[1])))
        _, first = np.unique(rows.ravel(), return_index=True)
        first.sort()
        return ids[first], fixes[first]


def _lexmin(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise lexicographic minimum of two equally shaped integer arrays."""
    diff = a != b
    first = np.argmax(diff, axis=1)
    rows = np.arange(len(a))
    take_b = diff[rows, first] & (b[rows, first] < a[rows, first])
    return np.where(take_b[:, None], b, a)


@dataclass
class _Plan:
    """How one search is broken by symmetry: the fixed piece and its representatives."""

    fixed: int
    subgroup_is_group: bool
    reps: np.ndarray
    stabs: list


def _choose_fixed_piece(table: PlacementTable) -> _Plan:
    """Picks the piece whose orbit representatives promise the least work.

    Work ~ one search per representative, plus a reduction for each representative
    with a non-trivial stabilizer (its solutions come in several copies). A piece
    that a reflection maps to another piece (a chiral one) forces a reduction over
    all of G, so it is taken only when no other piece remains.
    """
    group_size = len(table.group[0])
    best = None
    for j in range(table.n_pieces):
        if not np.any(table.piece == j):
            continue
        k = table.piece_subgroup(j)
        full = len(k) == group_size
        reps, stabs = table.placement_orbits(j, k)
        work = len(reps) + 2 * sum(len(st) > 1 for st in stabs)
        score = (not full, work, j)
        if best is None or score < best[0]:
            best = (score, _Plan(j, full, reps, stabs))
    if best is None:
        return _Plan(0, True, np.zeros(0, dtype=np.int64), [])
    return best[1]


def _search_python(table: PlacementTable, fixed_piece: int, fixed_id: int, limit: int) -> np.ndarray:
    """Pure-Python twin of the C kernel: same algorithm, same order of solutions."""
    n, n_p = table.n_cells, table.n_pieces
    masks = [int(m) for m in table.masks]
    start = table.start.tolist()
    full = (1 << n) - 1
    out: list[list[int]] = []
    chosen = [0] * n_p
    chosen[fixed_piece] = fixed_id

    def fill(filled: int, used: int) -> bool:
        if filled == full:
            out.append(list(chosen))
            return not (limit > 0 and len(out) >= limit)
        inv = ~filled
        cell = (inv & -inv).bit_length() - 1
        base = cell * n_p
        for j in range(n_p):
            if used >> j & 1:
                continue
            for k in range(start[base + j], start[base + j + 1]):
                m = masks[k]
                if m & filled:
                    continue
                chosen[j] = k
                if not fill(filled | m, used | 1 << j):
                    return False
        return True

    fill(masks[fixed_id], 1 << fixed_piece)
    return np.array(out, dtype=np.int64).reshape(-1, n_p)


def _search_c(table: PlacementTable, fixed_piece: int, fixed_id: int, limit: int) -> np.ndarray:
    masks = table.masks  # uint64 for <= 64 cells, the only case the C kernel takes
    raw = _exact_cover.search(
        masks, table.start, table.n_cells, table.n_pieces,
        int(masks[fixed_id]), fixed_piece, fixed_id, limit,
    )
    return np.frombuffer(raw, dtype=np.int32).reshape(-1, table.n_pieces).astype(np.int64)


def _pick_backend(table: PlacementTable, backend: str) -> tuple[str, callable]:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    can_c = _exact_cover is not None and table.n_cells <= 64
    if backend == "c" and not can_c:
        why = "the extension is not built" if _exact_cover is None else "the shape has more than 64 cells"
        raise ShapeError(f"shape {table.shape.name!r}: the C backend is unavailable ({why})")
    if backend == "python" or not can_c:
        return "python", _search_python
    return "c", _search_c


def _prepare(shape: Shape, backend: str):
    """The placement table, the backend's search function and the symmetry plan."""
    table = PlacementTable(shape)
    name, search = _pick_backend(table, backend)
    return table, name, search, _choose_fixed_piece(table)


def _solution_chunks(table: PlacementTable, search, plan: _Plan, limit_per_rep: int = 0):
    """Yields (ids, fixes) per representative of the fixed piece: the distinct solutions
    found through it and, for each, how many symmetries fix it."""
    group_positions = np.arange(len(table.group[0]))
    seen: set[bytes] = set()
    for rep, stab in zip(plan.reps, plan.stabs):
        ids = search(table, plan.fixed, int(rep), limit_per_rep)
        if len(ids) == 0:
            continue
        if plan.subgroup_is_group and len(stab) == 1:
            yield ids, np.ones(len(ids), dtype=np.int64)
            continue
        subgroup = stab if plan.subgroup_is_group else group_positions
        ids, fixes = table.reduce(ids, subgroup)
        if not plan.subgroup_is_group:
            # Orbits under all of G may span several representatives: drop repeats.
            keep = []
            for r, row in enumerate(ids):
                key = _canonical_key(table, row)
                if key not in seen:
                    seen.add(key)
                    keep.append(r)
            ids, fixes = ids[keep], fixes[keep]
        yield ids, fixes


def _canonical_key(table: PlacementTable, row: np.ndarray) -> bytes:
    lab = table.labelings(row[None, :])
    _, perms, pmaps = table.group
    best = None
    for g in range(len(perms)):
        img = pmaps[g][lab[:, np.argsort(perms[g])]][0].tobytes()
        best = img if best is None or img < best else best
    return best


def iter_solutions(shape: Shape, *, backend: str = "auto") -> Iterator[Solution]:
    """Yields the distinct solutions lazily, one representative placement of the fixed
    piece at a time."""
    table, _, search, plan = _prepare(shape, backend)
    for ids, _ in _solution_chunks(table, search, plan):
        for row in ids.tolist():
            yield Solution(table, row)


def solve(shape: Shape, *, first: bool = False, backend: str = "auto") -> SolveResult:
    """Finds every distinct assembly solution of `shape` (or only the first).

    A shape with no solution gives a result with no solutions (`solvable` False),
    not an error. With the C kernel and at most 64 cells the whole solve runs in one
    compiled call (`_exact_cover.solve_all`); otherwise the same steps run in NumPy
    and Python. Both give the same solutions in the same order.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend != "python" and _exact_cover is not None and shape.size <= 64:
        return _solve_compiled(shape, first)
    t0 = time.perf_counter()
    table, name, search, plan = _prepare(shape, backend)
    rows, raw = [], 0
    for ids, fixes in _solution_chunks(table, search, plan, 1 if first else 0):
        rows.append(ids)
        raw += int(np.sum(len(table.group[0]) // fixes))
        if first:
            break
    seconds = time.perf_counter() - t0
    n_pieces = len(shape.pieces)
    ids = np.concatenate(rows)[: 1 if first else None] if rows else np.zeros((0, n_pieces), dtype=np.int64)
    return SolveResult(
        shape=shape,
        solutions=SolutionList(table, ids),
        raw_count=None if first else raw,
        symmetry_order=len(table.group[0]),
        seconds=seconds,
        complete=not first,
        backend=name,
        fixed_piece=shape.pieces[plan.fixed].name,
    )


def _kernel_inputs(pieces: PieceSet) -> tuple:
    """The shape-independent inputs of `solve_all` for a piece set (cached on it)."""
    cached = pieces.__dict__.get("_solver_kernel_inputs")
    if cached is None:
        reps = [[cls[0] for cls in p.orientation_classes()] for p in pieces]
        cells = np.concatenate(
            [np.stack([p.oriented_cells(l) for l in r]).ravel() for p, r in zip(pieces, reps)]
        )
        mirror = pieces.mirror_map
        cached = (
            np.array([p.size for p in pieces], dtype=np.int32).tobytes(),
            np.array([len(r) for r in reps], dtype=np.int32).tobytes(),
            np.array([l for r in reps for l in r], dtype=np.int32).tobytes(),
            cells.astype(np.int32).tobytes(),
            b"" if mirror is None else np.array(mirror, dtype=np.int32).tobytes(),
            OCTAHEDRAL_GROUP.astype(np.int32).tobytes(),
        )
        pieces.__dict__["_solver_kernel_inputs"] = cached
    return cached


def _solve_compiled(shape: Shape, first: bool) -> SolveResult:
    t0 = time.perf_counter()
    sizes, n_orients, labels, cells, mirror, mats = _kernel_inputs(shape.pieces)
    ext = shape.extent
    piece, label, offset, rows, sols, fixes, group, fixed = _exact_cover.solve_all(
        _cells_bytes(shape), ext,
        sizes, n_orients, labels, cells, mirror, mats, 1 if first else 0,
    )
    n_pieces = len(shape.pieces)
    sol_ids = np.frombuffer(sols or b"", dtype=np.int32).reshape(-1, n_pieces)
    fix = np.frombuffer(fixes or b"", dtype=np.int32)
    group_size = len(group) // 4
    raw = int(np.sum(group_size // fix)) if not first else None
    seconds = time.perf_counter() - t0
    k_max = max(p.size for p in shape.pieces)
    table = PlacementTable(
        shape,
        arrays=(
            np.frombuffer(piece, dtype=np.int32).astype(np.int64),
            np.frombuffer(label, dtype=np.int32).astype(np.int64),
            np.frombuffer(offset, dtype=np.int32).reshape(-1, 3).astype(np.int64),
            np.frombuffer(rows, dtype=np.int32).reshape(-1, k_max).astype(np.int64),
        ),
    )
    return SolveResult(
        shape=shape,
        solutions=SolutionList(table, sol_ids),
        raw_count=raw,
        symmetry_order=group_size,
        seconds=seconds,
        complete=not first,
        backend="c",
        fixed_piece=shape.pieces[fixed].name,
    )


def _cells_bytes(shape: Shape) -> bytes:
    """The shape's cells as int32 bytes for the kernel, computed once per shape."""
    data = shape.__dict__.get("_cells_int32")
    if data is None:
        data = shape.__dict__["_cells_int32"] = np.ascontiguousarray(shape.cells_array, dtype=np.int32).tobytes()
    return data


def verify_solution(shape: Shape, solution: Solution) -> None:
    """Raises ShapeError unless `solution` covers `shape` exactly once with each piece once.

    Independent of the search: recomputes each placement's cells from its piece,
    orientation label and offset.
    """
    pieces: PieceSet = shape.pieces
    seen: dict[Cell, str] = {}
    names = [p.piece for p in solution.placements]
    if sorted(names) != sorted(pieces.names):
        raise ShapeError(f"solution uses pieces {names}, expected {list(pieces.names)}")
    for p in solution.placements:
        cells = pieces[p.piece].oriented_cells(p.label) + np.asarray(p.offset)
        for c in map(tuple, cells.tolist()):
            if c in seen:
                raise ShapeError(f"cell {c} covered by both {seen[c]} and {p.piece}")
            seen[c] = p.piece
    if set(seen) != set(shape.cells):
        raise ShapeError("solution cells differ from the shape's cells")
