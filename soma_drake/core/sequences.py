"""Assembly sequences of a solution (paper §5.2, Algorithm 2), with static stability.

A single arm without fixtures can only lower each block vertically into place, so a
block can go in once no already placed block sits in the columns above its cells.
The paper finds the orders by taking removable ("top") blocks off the finished
assembly; we build up from the empty table instead, which gives the same orders and
lets us prune at once every partial build that would not stand on its own:
every placed piece, together with everything resting on it (directly or through
other pieces), must have its centre of mass strictly inside the convex hull of the
faces on which that group rests -- on the table or on placed pieces outside the
group. That matters for overhangs (the bridge's deck, the apartment's roof).

Pieces are numbered as in the shape's piece set; a build is a bitmask of placed
pieces, and cell sets are bitmasks of shape cells, so the tests are integer ANDs.
"""

from __future__ import annotations

from typing import Iterator, Sequence

from soma_drake.core.pieces import cross_2d, monotone_chain
from soma_drake.core.shapes import Shape

class CellGrid:
    """Bit indexing of the cells of a shape's bounding box: bit x + ex * (y + ey * z).

    With this order the cell below bit i is bit i - ex * ey, so "what rests on what"
    is a shift.
    """

    def __init__(self, extent: Sequence[int]):
        self.ex, self.ey, self.ez = (int(v) for v in extent)
        self.layer = self.ex * self.ey
        self.ground = (1 << self.layer) - 1

    def index(self, c) -> int:
        x, y, z = c
        return int(x) + self.ex * (int(y) + self.ey * int(z))

    def contains(self, c) -> bool:
        x, y, z = c
        return 0 <= x < self.ex and 0 <= y < self.ey and 0 <= z < self.ez

    def cell(self, i: int) -> tuple[int, int, int]:
        z, r = divmod(i, self.layer)
        y, x = divmod(r, self.ex)
        return x, y, z

    def mask(self, cells) -> int:
        m = 0
        for c in cells:
            m |= 1 << self.index(c)
        return m

    def column_below(self, cells) -> int:
        """Mask of the grid cells strictly below any of `cells`, down to the table."""
        m = 0
        for x, y, z in cells:
            for zz in range(int(z)):
                m |= 1 << self.index((x, y, zz))
        return m

    def column_above(self, cells) -> int:
        """Mask of the grid cells strictly above any of `cells`, up to the top."""
        m = 0
        for x, y, z in cells:
            for zz in range(int(z) + 1, self.ez):
                m |= 1 << self.index((x, y, zz))
        return m


def _bits(m: int) -> Iterator[int]:
    while m:
        low = m & -m
        yield low.bit_length() - 1
        m ^= low


#: Stability of builds, keyed by grid extent and the placed pieces' cell masks: a pure
#: function of geometry, shared by every graph (and every plan) of the process.
_STABILITY_CACHE: dict[tuple, bool] = {}


class AssemblyGraph:
    """The lowering and stability relations of one solution's placements.

    `placements` are the solver's `Placement`s (or anything with `.cells`) in the
    shape's piece order; `stability_cache` may be shared between solutions of the same
    shape (keys are the placed pieces' cell masks).
    """

    def __init__(self, shape: Shape, placements: Sequence, stability_cache: dict | None = None):
        self.shape = shape
        self.grid = CellGrid(shape.extent)
        self.n = len(placements)
        self.cell_mask = [self.grid.mask(p.cells) for p in placements]
        self.above_mask = [self.grid.column_above(p.cells) & ~m
                           for p, m in zip(placements, self.cell_mask)]
        self.full = (1 << self.n) - 1
        # Precedence: a piece with a cell under a cell of piece i in the same column must
        # be placed before i (it could not be lowered past i afterwards), transitively.
        below = [self.grid.column_below(p.cells) & ~m for p, m in zip(placements, self.cell_mask)]
        direct_before = [sum(1 << j for j in range(self.n) if j != i and self.cell_mask[j] & below[i])
                         for i in range(self.n)]
        self.before = []
        for i in range(self.n):
            closure, todo = 0, direct_before[i]
            while todo:
                low = todo & -todo
                todo ^= low
                if not closure & low:
                    closure |= low
                    todo |= direct_before[low.bit_length() - 1] & ~closure
            self.before.append(closure)
        self.after = [sum(1 << j for j in range(self.n) if self.before[j] >> i & 1) for i in range(self.n)]
        self._occ = {0: 0}
        self._stable: dict[int, bool] = {0: True}
        self._shared = stability_cache if stability_cache is not None else _STABILITY_CACHE
        self._finish: dict[int, bool] = {}
        self._next: dict[int, tuple[int, ...]] = {}
        self._viable: dict[int, tuple[int, ...]] = {}

    def occupied(self, build: int) -> int:
        """Cell mask of the pieces in `build`."""
        occ = self._occ.get(build)
        if occ is None:
            low = build & -build
            occ = self.occupied(build ^ low) | self.cell_mask[low.bit_length() - 1]
            self._occ[build] = occ
        return occ

    def can_lower(self, piece: int, build: int) -> bool:
        """True when `piece` can be lowered vertically into place with `build` placed."""
        return not (self.above_mask[piece] & self.occupied(build))

    def is_stable(self, build: int) -> bool:
        """True when every placed piece with what rests on it is over its support."""
        s = self._stable.get(build)
        if s is None:
            occ = self.occupied(build)
            g = self.grid
            if not (occ & ~(occ << g.layer) & ~g.ground):
                s = True  # every placed cell stands on the table or on a placed cell
            else:
                key = (g.ex, g.ey, g.ez) + tuple(sorted(self.cell_mask[i] for i in range(self.n) if build >> i & 1))
                s = self._shared.get(key)
                if s is None:
                    s = groups_stable(self.grid, key[3:])
                    if len(self._shared) > 500000:
                        self._shared.clear()
                    self._shared[key] = s
            self._stable[build] = s
        return s

    def next_pieces(self, build: int) -> tuple[int, ...]:
        """Pieces that can be added to `build` next: lowerable, and the result stable."""
        r = self._next.get(build)
        if r is None:
            occ = self.occupied(build)
            r = tuple(i for i in range(self.n)
                      if not build >> i & 1 and not self.above_mask[i] & occ and self.is_stable(build | 1 << i))
            self._next[build] = r
        return r

    def viable_next(self, build: int) -> tuple[int, ...]:
        """The `next_pieces` of `build` after which the shape can still be completed."""
        r = self._viable.get(build)
        if r is None:
            r = self._viable[build] = tuple(i for i in self.next_pieces(build)
                                            if self.can_finish(build | 1 << i))
        return r

    def can_finish(self, build: int) -> bool:
        """True when some order of the remaining pieces completes the shape from `build`."""
        if build == self.full:
            return True
        r = self._finish.get(build)
        if r is None:
            r = any(self.can_finish(build | 1 << i) for i in self.next_pieces(build))
            self._finish[build] = r
        return r

    def tabulate(self) -> None:
        """Fills the tables of every build reachable from the empty one (layout
        independent: the planner's `prepare` calls it so that plans only look up)."""
        todo, seen = [0], {0}
        while todo:
            b = todo.pop()
            self.viable_next(b)
            for i in self.next_pieces(b):
                nb = b | 1 << i
                if nb not in seen:
                    seen.add(nb)
                    todo.append(nb)

    def sequences(self, limit: int | None = None) -> Iterator[tuple[int, ...]]:
        """Every feasible assembly order (piece indices), depth first, at most `limit`."""
        count = 0
        stack: list[int] = []

        def rec(build: int):
            nonlocal count
            if build == self.full:
                count += 1
                yield tuple(stack)
                return
            for i in self.next_pieces(build):
                nb = build | 1 << i
                if not self.can_finish(nb):
                    continue
                stack.append(i)
                yield from rec(nb)
                stack.pop()
                if limit is not None and count >= limit:
                    return

        if self.can_finish(0):
            yield from rec(0)


def groups_stable(grid: CellGrid, masks: Sequence[int]) -> bool:
    """True when each piece (cell mask) with everything it carries, directly or through
    other pieces, has its centre of mass strictly inside the hull of its support."""
    occ = 0
    for m in masks:
        occ |= m
    L = grid.layer
    n = len(masks)
    # carries[i]: pieces resting directly on piece i.
    carries = [[j for j in range(n) if j != i and (masks[i] << L) & masks[j]] for i in range(n)]
    for i in range(n):
        group = {i}
        stack = [i]
        while stack:
            for k in carries[stack.pop()]:
                if k not in group:
                    group.add(k)
                    stack.append(k)
        gmask = 0
        for j in group:
            gmask |= masks[j]
        # Support: cells of the group on the table or on a placed cell outside it.
        outside = occ & ~gmask
        if not (gmask & ~(occ << L) & ~grid.ground):
            continue  # every cell of the group stands on something: its COM is inside
        contacts = (gmask & grid.ground) | (gmask & (outside << L))
        if not _support_holds(grid, gmask, contacts):
            return False
    return True


_SUPPORT_CACHE: dict[tuple, bool] = {}


def _support_holds(grid: CellGrid, gmask: int, contacts: int) -> bool:
    """True when the centre of mass of cells `gmask` is strictly inside the convex hull
    of the unit squares under the cells `contacts`."""
    key = (grid.ex, grid.ey, gmask, contacts)
    r = _SUPPORT_CACHE.get(key)
    if r is not None:
        return r
    if not contacts:
        r = False
    else:
        cells = [grid.cell(b) for b in _bits(gmask)]
        k = len(cells)
        # Scaled by 2k, the centre of mass is an integer point: exact arithmetic.
        com = (sum(2 * x + 1 for x, _, _ in cells), sum(2 * y + 1 for _, y, _ in cells))
        pts = set()
        for b in _bits(contacts):
            x, y, _ = grid.cell(b)
            for dx in (0, 1):
                for dy in (0, 1):
                    pts.add((2 * k * (x + dx), 2 * k * (y + dy)))
        r = _strictly_inside(monotone_chain(sorted(pts)), com)
    if len(_SUPPORT_CACHE) > 200000:
        _SUPPORT_CACHE.clear()
    _SUPPORT_CACHE[key] = r
    return r


def _strictly_inside(hull: list, p) -> bool:
    if len(hull) < 3:
        return False
    return all(cross_2d(hull[i], hull[(i + 1) % len(hull)], p) > 0 for i in range(len(hull)))


def assembly_sequences(shape: Shape, solution, limit: int | None = None) -> list[tuple[str, ...]]:
    """All feasible assembly orders of `solution` as tuples of piece names (Algorithm 2)."""
    graph = AssemblyGraph(shape, solution.placements)
    names = shape.pieces.names
    return [tuple(names[i] for i in seq) for seq in graph.sequences(limit)]
