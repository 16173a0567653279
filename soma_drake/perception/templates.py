"""Top-down models of the pieces: height arrays and drop edges per orientation (§4.2).

Seen from above, an oriented piece is a small integer array: column (i, j) of its
bounding box holds the height, in cells, of its highest cube there (0: empty). The
depth pipeline discretises each segmented block into such an array and looks it up
here. A height array can belong to more than one orientation class (a cube hidden
under an overhang); those are reported as ambiguous unless another view separates them.

The drop edges -- where a column's top face ends above a lower neighbour or the table
-- are the outline features the sub-millimetre pose fit aligns to the depth image.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from soma_drake.core.pieces import Piece, PieceSet
from soma_drake.core.rotations import LABELS


def height_array(cells: np.ndarray) -> np.ndarray:
    """(nx, ny) column heights (top cube z + 1, 0 if empty) of cells starting at 0."""
    cells = np.asarray(cells, dtype=np.int64)
    nx, ny = cells[:, 0].max() + 1, cells[:, 1].max() + 1
    H = np.zeros((nx, ny), dtype=np.int64)
    np.maximum.at(H, (cells[:, 0], cells[:, 1]), cells[:, 2] + 1)
    return H


@dataclass(frozen=True)
class Template:
    """One orientation class of one piece as seen from above."""

    piece: Piece
    label: int                # canonical label of the class
    labels: tuple[int, ...]   # every label of the class
    heights: np.ndarray       # (nx, ny)
    cells: np.ndarray         # oriented cells (k, 3)
    stable: bool


@dataclass(frozen=True)
class DropEdges:
    """Outline segments of a height array, centred on its bounding box, metres.

    Segment s runs through `mid[s]` along the tangent perpendicular to its outward
    unit normal `normal[s]`, half length `half[s]`, at height level `level[s]` (cells),
    with `lower[s]` the level of the neighbour it drops to (0: the table).
    """

    mid: np.ndarray
    normal: np.ndarray
    half: np.ndarray
    level: np.ndarray
    lower: np.ndarray


def drop_edges(heights: np.ndarray, unit: float) -> DropEdges:
    """Unit-length outline segments where a column is higher than its neighbour."""
    nx, ny = heights.shape
    padded = np.zeros((nx + 2, ny + 2), dtype=np.int64)
    padded[1:-1, 1:-1] = heights
    mids, normals, levels, lowers = [], [], [], []
    for i in range(nx):
        for j in range(ny):
            h = heights[i, j]
            if h == 0:
                continue
            for (di, dj) in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                hn = padded[i + 1 + di, j + 1 + dj]
                if hn >= h:
                    continue
                mids.append((i + 0.5 + 0.5 * di, j + 0.5 + 0.5 * dj))
                normals.append((di, dj))
                levels.append(h)
                lowers.append(hn)
    centre = np.array([nx / 2.0, ny / 2.0])
    mid = (np.array(mids, dtype=float) - centre) * unit
    return DropEdges(mid, np.array(normals, dtype=float), np.full(len(mids), unit / 2.0),
                     np.array(levels, dtype=np.int64), np.array(lowers, dtype=np.int64))


class TemplateLibrary:
    """Every orientation class of every piece of a set, indexed by footprint size."""

    def __init__(self, pieces: PieceSet, stable_only: bool = False):
        self.pieces = pieces
        self.templates: list[Template] = []
        for piece in pieces:
            for cls in piece.orientation_classes():
                stable = piece.is_stable(cls[0])
                if stable_only and not stable:
                    continue
                cells = piece.oriented_cells(cls[0])
                self.templates.append(Template(piece, cls[0], cls, height_array(cells), cells, stable))
        self._by_size: dict[tuple[int, int], list[Template]] = {}
        for t in self.templates:
            self._by_size.setdefault(t.heights.shape, []).append(t)
        self.max_extent = max(max(t.heights.shape) for t in self.templates)
        self.max_height = max(int(t.heights.max()) for t in self.templates)

    def of_size(self, nx: int, ny: int) -> list[Template]:
        return self._by_size.get((nx, ny), [])


@lru_cache(maxsize=8)
def template_library(pieces: PieceSet) -> TemplateLibrary:
    """The (cached) template library of a piece set."""
    return TemplateLibrary(pieces)


@lru_cache(maxsize=4096)
def template_edges(piece: Piece, label: int, unit: float) -> DropEdges:
    """Drop edges of `piece` in orientation `label` (cached)."""
    return drop_edges(height_array(piece.oriented_cells(label)), unit)


@dataclass(frozen=True)
class Match:
    """The result of looking up an observed height array."""

    best: tuple[Template, ...]      # templates with the lowest mismatch (distinct classes)
    mismatches: int                  # observed cells disagreeing with the best
    observed: int                    # cells with a height reading
    total: int                       # cells in the array

    @property
    def confidence(self) -> float:
        if not self.best or self.total == 0:
            return 0.0
        return (1.0 - self.mismatches / max(self.observed, 1)) * self.observed / self.total


def match_heights(observed: np.ndarray, library: TemplateLibrary,
                  pieces: tuple[str, ...] | None = None) -> Match:
    """Templates whose height array agrees best with `observed` (-1 = not observed).

    `pieces` restricts the candidates to those piece names (e.g. from colour).
    """
    nx, ny = observed.shape
    known = observed >= 0
    cands = [t for t in library.of_size(nx, ny) if pieces is None or t.piece.name in pieces]
    if not cands:
        return Match((), int(known.sum()), int(known.sum()), observed.size)
    stack = np.stack([t.heights for t in cands])
    miss = ((stack != observed[None]) & known[None]).sum(axis=(1, 2))
    # Prefer stable templates on a tie: a block lying on the table rests stably.
    stable = np.array([t.stable for t in cands])
    key = miss * 2 + (~stable)
    best_key = key.min()
    best = tuple(t for t, k in zip(cands, key) if k == best_key)
    return Match(best, int(miss.min()), int(known.sum()), observed.size)


__all__ = ["height_array", "Template", "DropEdges", "drop_edges", "TemplateLibrary",
           "template_library", "template_edges", "Match", "match_heights", "LABELS"]
