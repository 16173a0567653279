"""The wrist-view build check (soma_drake.perception.build_check), on rendered, noisy depth
of a partial cube build: the plan's first four blocks at their planned poses, seen from
above and obliquely as the closed loop sees them. The truth here is the rendered scene,
independent of the expected scene the check ray-casts."""

import dataclasses as dc
import math

import numpy as np
import pytest

from soma_drake.core.partial_build import planned_placements
from soma_drake.core.pieces import DEFAULT_UNIT, SOMA
from soma_drake.core.planner import plan_assembly
from soma_drake.perception.build_check import check_build
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.sensor_noise import DepthNoiseConfig, apply_depth_noise
from soma_drake.perception.views import look_at_pose
from soma_drake.station.scenario import load_scenario

U = DEFAULT_UNIT


@pytest.fixture(scope="module")
def build():
    scenario = load_scenario(None, "default")
    plan = plan_assembly(scenario.shape(), scenario.layout(), "2dof")
    place = planned_placements(plan)
    order = list(plan.sequence)[:4]
    placed = {p: np.asarray(place[p].release_X_TB, float) for p in order}
    lay = scenario.layout()
    c = [lay.target_x, lay.target_y, 0.0]
    poses = {"above": look_at_pose(c, 0.30), "oblique": look_at_pose(c, 0.25, tilt=math.radians(30)),
             "oblique, turned": look_at_pose(c, 0.25, yaw=1.5, tilt=math.radians(30))}
    return placed, order[-1], poses


def _view(blocks, X_TC, seed=0):
    v = RenderScene([SceneBlock(SOMA[p], X) for p, X in blocks.items()]).render(wrist_camera_config(), X_TC)
    return dc.replace(v, depth=apply_depth_noise(v.depth, v.intrinsics, DepthNoiseConfig(seed=seed)))


def _moved(blocks, piece, dx=0.0, dy=0.0, dz=0.0, dyaw=0.0):
    """The block turned by dyaw about its centre and moved by (dx, dy, dz)."""
    out = dict(blocks)
    X = out[piece].copy()
    centre = X[:3, :3] @ np.full(3, U / 2) + X[:3, 3]
    c, s = math.cos(dyaw), math.sin(dyaw)
    X[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ X[:3, :3]
    X[:3, 3] = centre - X[:3, :3] @ np.full(3, U / 2) + [dx, dy, dz]
    out[piece] = X
    return out


@pytest.mark.parametrize("pose", ["above", "oblique", "oblique, turned"])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_build_as_planned_is_never_called_wrong(build, pose, seed):
    placed, last, poses = build
    chk = check_build(_view(placed, poses[pose], seed), SOMA, placed, U)
    assert chk.ok, chk.describe()
    assert chk.verdict(last) == "ok"  # the block just placed is on top: seen and confirmed
    assert all(b.verdict in ("ok", "unseen") for b in chk.blocks)


@pytest.mark.parametrize("pose", ["above", "oblique"])
def test_within_the_tolerance_is_in_place(build, pose):
    placed, last, poses = build
    for dx, dy in ((0.001, 0.0), (0.0, -0.001), (-0.001, 0.001)):
        chk = check_build(_view(_moved(placed, last, dx, dy), poses[pose], 3), SOMA, placed, U)
        assert chk.verdict(last) == "ok", (dx, dy, chk.describe())


@pytest.mark.parametrize("pose, change", [(p, c) for p in ("above", "oblique", "oblique, turned")
                                           for c in ("y+4", "y-4", "x-4", "missing", "lifted 3", "turned 6")
                                           # one view is blind to moves it sees no face of:
                                           # from here the V's +y face and its turn
                                           if (p, c) not in (("oblique, turned", "y+4"), ("oblique, turned", "turned 6"))])
def test_a_block_off_its_place_is_wrong_and_only_it(build, pose, change):
    placed, last, poses = build
    truth = {"y+4": _moved(placed, last, dy=0.004), "y-4": _moved(placed, last, dy=-0.004),
             "x-4": _moved(placed, last, dx=-0.004), "lifted 3": _moved(placed, last, dz=0.003),
             "turned 6": _moved(placed, last, dyaw=math.radians(6)),
             "missing": {p: X for p, X in placed.items() if p != last}}[change]
    chk = check_build(_view(truth, poses[pose], 5), SOMA, placed, U)
    assert chk.verdict(last) == "wrong", chk.describe()
    assert [b.piece for b in chk.blocks if b.verdict == "wrong"] == [last], chk.describe()


def test_no_believed_blocks_and_a_view_that_misses_the_build(build):
    placed, _, poses = build
    assert check_build(_view(placed, poses["above"]), SOMA, {}, U).blocks == ()
    away = look_at_pose([0.1, 0.35, 0.0], 0.25)  # the other side of the table
    chk = check_build(_view(placed, away), SOMA, placed, U)
    assert chk.ok and all(b.verdict == "unseen" for b in chk.blocks)


def test_a_loose_block_beside_the_build_is_context_not_a_fault(build):
    """A loose block lying 3 mm from the build's outline, given as context (the planner's
    loose blocks), is part of the expected scene: no placed block is accused."""
    placed, last, poses = build
    X = placed[last].copy()
    loose_piece = next(p.name for p in SOMA if p.name not in placed)
    cells = SOMA[loose_piece].cells_array
    X_loose = np.eye(4)
    # beside the build's -y side, on the table, 3 mm clear of the nearest placed cube
    ys = [float((cell_centres_of(p, Xp)[:, 1]).min()) for p, Xp in placed.items()]
    X_loose[:3, 3] = [X[0, 3], min(ys) - U / 2 - 0.003 - (cells[:, 1].max() + 1) * U, 0.0]
    truth = dict(placed, **{loose_piece: X_loose})
    view = _view(truth, poses["above"], 2)
    with_context = check_build(view, SOMA, placed, U, context={loose_piece: X_loose})
    assert with_context.ok, with_context.describe()


def cell_centres_of(piece, X):
    from soma_drake.core.poses import cell_centres

    return cell_centres(SOMA[piece], X, U)


# ---- locating a block the check saw out of place (perception.build_locate) ------------------
@pytest.mark.parametrize("pose, move", [("above", (0.0, -0.003, 0.0)), ("above", (0.002, 0.002, 0.0)),
                                        ("above", (0.0, 0.0, 3.0)), ("oblique", (0.0, -0.003, 0.0)),
                                        ("oblique", (-0.0025, 0.0015, 0.0)), ("oblique", (0.0, 0.0, -3.0))])
def test_a_block_off_its_place_is_located_from_the_view(build, pose, move):
    """The fit finds the block where the rendered scene has it, to well inside the
    placement tolerance, and with it the check finds the block in place."""
    from soma_drake.core.partial_build import pose_error
    from soma_drake.perception.build_locate import locate_block

    placed, last, poses = build
    dx, dy, dyaw = move
    truth = _moved(placed, last, dx=dx, dy=dy, dyaw=math.radians(dyaw))
    view = _view(truth, poses[pose], 4)
    fit = locate_block(view, SOMA, placed, last, U)
    assert fit.improved and all(fit.observable), fit.describe()
    centre = (SOMA[last].cells_array + 0.5).mean(axis=0) * U
    dist, angle = pose_error(truth[last], fit.X_TB, centre)
    assert dist < 0.0006 and angle < math.radians(1.0), (fit.describe(), dist, math.degrees(angle))
    assert check_build(view, SOMA, {**placed, last: fit.X_TB}, U).verdict(last) == "ok"


def test_a_block_in_place_is_located_where_it_is(build):
    from soma_drake.perception.build_locate import locate_block

    placed, last, poses = build
    fit = locate_block(_view(placed, poses["oblique"], 6), SOMA, placed, last, U)
    assert math.hypot(*fit.offset[:2]) < 0.0005 and abs(fit.offset[2]) < math.radians(0.5), fit.describe()


@pytest.mark.parametrize("pose", ["above", "oblique"])
def test_a_block_nudged_past_the_default_search_is_located_by_the_wide_one(build, pose):
    """A nudge of the random faults' size (here 13 mm and 12 deg, the campaign's seed 4, which
    failed two trials: the default search reaches 8 mm / 4 deg) is outside the default fit's
    reach, and the wide search finds it, to inside the placement tolerance."""
    from soma_drake.core.partial_build import pose_error
    from soma_drake.perception.build_locate import WIDE_LOCATE, locate_block

    placed, last, poses = build
    truth = _moved(placed, last, dx=-0.0035, dy=0.0128, dyaw=0.208)
    view = _view(truth, poses[pose], 5)
    centre = (SOMA[last].cells_array + 0.5).mean(axis=0) * U
    near = locate_block(view, SOMA, placed, last, U)
    assert check_build(view, SOMA, {**placed, last: near.X_TB}, U).verdict(last) != "ok"
    fit = locate_block(view, SOMA, placed, last, U, WIDE_LOCATE)
    dist, angle = pose_error(truth[last], fit.X_TB, centre)
    assert dist < 0.0008 and angle < math.radians(1.0), (fit.describe(), dist, math.degrees(angle))
    assert check_build(view, SOMA, {**placed, last: fit.X_TB}, U).verdict(last) == "ok"
