"""Where is a block that the build check saw out of place? A model-based fit in one wrist view.

`build_check` says *that* a placed block is off; to take it out again and re-place it, the
loop must know *where* it is, and the loose-block detector cannot isolate a block that
touches its neighbours. Here the block's planar pose (x, y and yaw on its layer; a block
in a build rests on the layer below) is searched near its believed pose so that the
ray-cast scene -- the table, the other believed blocks where they are believed, and this
block at the candidate pose -- explains the measured depth best:

  cost(pose) = sum over the window's measured pixels of min((measured - expected)^2, cap^2)

(truncated: a pixel the model cannot explain -- a finger, a flying pixel -- costs at most
`cap^2`), minimised by a coarse-to-fine grid (the cost is a sum of steps at the block's
outline, not smooth enough for a gradient). The result says which of x, y and yaw the view
constrains: a block flush against a neighbour along a face changes no depth when it slides
along that face, so there the estimate stays at the believed value and `observable` says
so, rather than reporting a position the view did not measure.
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Mapping

import numpy as np

from soma_drake.core.pieces import Piece
from soma_drake.perception.build_check import expected_depth, scene_window, window_rays
from soma_drake.perception.camera import View


@dc.dataclass(frozen=True)
class LocateConfig:
    """The search (SI units, pixels)."""

    search: float = 0.008               # m each way in x and y around the believed pose
    yaw_search: float = math.radians(4.0)  # rad each way
    cap: float = 0.004                  # m, truncation of a pixel's depth residual
    coarse_step: float = 0.002          # m, first grid; then 0.5 and 0.2 mm
    coarse_yaw_step: float = math.radians(2.0)
    stride: int = 3                     # px, pixel subsampling of the coarse grid
    margin: float = 0.02                # m around the block that the window covers
    probe: float = 0.0015               # m (and probe / unit rad) moved to test observability
    min_probe_gain: float = 8.0         # px-equivalents of cap^2 a probe must cost to count as seen


#: The search for a block moved farther than the default's 8 mm / 4 deg (a nudge of up to
#: 2 cm and 0.3 rad, `station.faults.random_fault`): 25 mm and 20 deg each way, from a 4 mm /
#: 4 deg grid. The closed loop tries it when the default fit does not explain the view.
WIDE_LOCATE = LocateConfig(search=0.025, yaw_search=math.radians(20.0), coarse_step=0.004,
                           coarse_yaw_step=math.radians(4.0), margin=0.03)


@dc.dataclass(frozen=True)
class LocatedBlock:
    """The fit of one block: its pose in T, the move from the believed pose (about the
    block's centre), and how well the view constrains it."""

    piece: str
    X_TB: np.ndarray
    offset: tuple[float, float, float]  # (dx m, dy m, dyaw rad) from the believed pose
    observable: tuple[bool, bool, bool]  # x, y, yaw constrained by the view
    cost_believed: float                 # in cap^2 px-equivalents
    cost: float
    pixels: int                          # measured pixels in the window

    @property
    def improved(self) -> bool:
        """The fit explains the view better than the believed pose."""
        return self.cost < self.cost_believed

    def describe(self) -> str:
        dx, dy, dyaw = self.offset
        seen = "".join(a for a, o in zip("xyθ", self.observable) if o) or "nothing"
        return (f"{self.piece} found {1e3 * dx:+.1f} / {1e3 * dy:+.1f} mm, {math.degrees(dyaw):+.1f} deg from its "
                f"believed pose (view constrains {seen}; cost {self.cost_believed:.0f} -> {self.cost:.0f})")


def _moved(X: np.ndarray, centre_T: np.ndarray, dx: float, dy: float, dyaw: float) -> np.ndarray:
    """X turned by dyaw about the vertical through centre_T, then moved by (dx, dy)."""
    c, s = math.cos(dyaw), math.sin(dyaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = X.copy()
    out[:3, :3] = R @ X[:3, :3]
    out[:3, 3] = R @ (X[:3, 3] - centre_T) + centre_T + np.array([dx, dy, 0.0])
    return out


def locate_block(view: View, pieces: Mapping[str, Piece], scene: Mapping[str, np.ndarray], piece: str, unit: float,
                 config: LocateConfig | None = None) -> LocatedBlock:
    """Fits `piece`'s planar pose in `view` near `scene[piece]`, the other blocks of `scene`
    (piece -> X_TB: the build and the loose blocks as believed) fixed (module docstring)."""
    cfg = config or LocateConfig()
    if view.depth is None:
        raise ValueError(f"view {view.name!r} has no depth image")
    X0 = np.asarray(scene[piece], float)
    p = pieces[piece]
    centre_T = X0[:3, :3] @ ((p.cells_array + 0.5).mean(axis=0) * unit) + X0[:3, 3]
    window = scene_window(view, {piece: p}, {piece: X0}, unit, cfg.margin + cfg.search)
    if window is None:
        return LocatedBlock(piece, X0, (0.0, 0.0, 0.0), (False, False, False), 0.0, 0.0, 0)
    u0, u1, v0, v1 = window
    others = {q: X for q, X in scene.items() if q != piece}
    D = view.depth[v0:v1, u0:u1].astype(np.float64)
    cap2 = cfg.cap ** 2
    by_stride = {}
    for stride in {1, cfg.stride}:
        rays = window_rays(view, window, stride)
        E_rest = expected_depth(view, pieces, others, unit, window, stride=stride, rays=rays)[0]
        d = D[::stride, ::stride]
        by_stride[stride] = (rays, E_rest, d, d > 0)

    def cost(dx, dy, dyaw, stride=1):
        rays, E_rest, d, measured = by_stride[stride]
        E = np.minimum(E_rest, expected_depth(view, pieces, {piece: _moved(X0, centre_T, dx, dy, dyaw)}, unit,
                                              window, stride=stride, rays=rays)[0])
        r = np.where(measured, d - E, 0.0)
        r = np.where(np.isfinite(r), r, cfg.cap)
        return float(np.minimum(r * r, cap2).sum() / cap2) * stride * stride

    def grid(centre, half, step, half_yaw, step_yaw, stride):
        n, m = int(round(half / step)), int(round(half_yaw / step_yaw)) if step_yaw > 0 else 0
        best = None
        for i in range(-n, n + 1):
            for j in range(-n, n + 1):
                for k in range(-m, m + 1):
                    x = (centre[0] + i * step, centre[1] + j * step, centre[2] + k * step_yaw)
                    if abs(x[0]) > cfg.search + 1e-9 or abs(x[1]) > cfg.search + 1e-9 or abs(x[2]) > cfg.yaw_search + 1e-9:
                        continue
                    # Ties (a direction the view does not constrain) go to the smaller move.
                    c = cost(*x, stride=stride) + 1e-3 * (x[0] ** 2 + x[1] ** 2) / step ** 2
                    if best is None or c < best[0]:
                        best = (c, x)
        return best[1]

    x = grid((0.0, 0.0, 0.0), cfg.search, cfg.coarse_step, cfg.yaw_search, cfg.coarse_yaw_step, cfg.stride)
    step, yaw_step = cfg.coarse_step, cfg.coarse_yaw_step
    while step > 0.0021:  # a wide search (`WIDE_LOCATE`): halve the grid about the best to 2 mm
        x = grid(x, step, step / 2, yaw_step, yaw_step / 2, cfg.stride)
        step, yaw_step = step / 2, yaw_step / 2
    x = grid(x, step, 0.0005, yaw_step / 2, math.radians(0.5), 1)
    x = grid(x, 0.0004, 0.0002, math.radians(0.25), math.radians(0.25), 1)
    c_best = cost(*x)
    c_believed = cost(0.0, 0.0, 0.0)
    observable = []
    for axis, delta in enumerate((cfg.probe, cfg.probe, cfg.probe / unit)):
        gains = []
        for sign in (-1.0, 1.0):
            y = list(x)
            y[axis] += sign * delta
            gains.append(cost(*y) - c_best)
        observable.append(min(gains) >= cfg.min_probe_gain)
    # What the view does not constrain stays as believed.
    x = tuple(v if o else 0.0 for v, o in zip(x, observable))
    c_best = cost(*x)
    return LocatedBlock(piece, _moved(X0, centre_T, *x), tuple(float(v) for v in x), tuple(observable),
                        c_believed, c_best, int(np.count_nonzero(by_stride[1][3])))


__all__ = ["LocateConfig", "LocatedBlock", "WIDE_LOCATE", "locate_block"]
