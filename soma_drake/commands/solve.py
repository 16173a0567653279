"""`solve NAME|FILE`: every distinct assembly solution of a target shape."""

from __future__ import annotations

import json

from soma_drake.cli import int_at_least
from soma_drake.core.pieces import PieceSet
from soma_drake.core.shapes import Shape
from soma_drake.core.solver import BACKENDS, solve

HELP = "find the distinct assembly solutions of a shape (library name or .json/text file)"


def add_arguments(p) -> None:
    p.add_argument("shape", metavar="NAME|FILE", help="library shape name (e.g. cube) or a shape file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--first", action="store_true", help="stop at the first solution")
    p.add_argument("--pieces", metavar="FILE", help="piece-set JSON (default: the seven Soma pieces)")
    p.add_argument("--backend", choices=BACKENDS, default="auto", help="search kernel (default: auto)")
    p.add_argument("--show", type=int_at_least(0), default=0, metavar="N", help="also print the first N solutions")


def run(args) -> int:
    pieces = PieceSet.load(args.pieces) if args.pieces else None
    shape = Shape.load(args.shape, pieces=pieces)
    result = solve(shape, first=args.first, backend=args.backend)
    if args.json:
        data = result.to_json()
        if args.show:
            data["solution_list"] = [s.to_json() for s in result.solutions[: args.show]]
        print(json.dumps(data))
        return 0
    if not result.solvable:
        print(f"{shape.name}: no solution ({shape.size} cells, pieces {', '.join(shape.pieces.names)})")
        return 0
    raw = "" if result.raw_count is None else f", {result.raw_count} raw"
    what = "first solution" if args.first else f"{result.count} distinct solutions{raw}"
    print(
        f"{shape.name}: {what}; symmetry group of order {result.symmetry_order}; "
        f"{result.seconds * 1e3:.2f} ms ({result.backend} kernel, {result.fixed_piece} fixed)"
    )
    for i, sol in enumerate(result.solutions[: args.show]):
        print(f"\nsolution {i + 1}: " + "  ".join(f"{p.piece}@{p.offset}/o{p.label}" for p in sol.placements))
        print(sol.to_text())
    return 0
