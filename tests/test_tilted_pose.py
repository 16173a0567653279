"""6-DoF poses of tilted blocks (leaning on another, knocked over) from rendered depth.

Scenes are rendered by Drake (`perception.render_scene`) from the wrist camera with the
project's sensor noise; the poses come from contact geometry (`perception.tilted_scenes`)
and are checked not to interpenetrate. Errors are measured modulo each piece's symmetry.
"""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import cell_centres
from soma_drake.perception.depth_detector import DepthBlockDetector, DepthDetectorConfig
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.sensor_noise import DepthNoiseConfig, noisy_view
from soma_drake.perception.tilted_pose import pose_error, symmetries
from soma_drake.perception.tilted_scenes import (knocked_scene, leaning_pair_scene, leaning_scene,
                                                 overlap_depth)
from soma_drake.perception.views import look_at_pose

CAM = wrist_camera_config()
UNIT = 0.025
POS_TOL = 0.003
ROT_TOL = math.radians(3.0)

#: (piece, label, support, support label, angle deg, yaw rad)
LEANING = [("L", 1, "T", 1, 21, 0.3), ("L", 1, "Z", 1, 35, 1.0), ("T", 1, "L", 1, 45, -0.4),
           ("Z", 1, "T", 1, 40, 2.0), ("P", 1, "T", 1, 40, 0.2), ("A", 1, "L", 1, 40, 0.5),
           ("B", 1, "L", 1, 40, 0.2)]
KNOCKED = [("V", 13, "L", 1, 60, 0.3), ("L", 13, "T", 1, 50, 0.7), ("A", 8, "L", 1, 60, 0.2),
           ("P", 10, "T", 1, 50, 1.2)]


@pytest.fixture(scope="module")
def detector():
    return DepthBlockDetector()


def _scene(make, case):
    p, l, s, sl, a, yaw = case
    sc = make(SOMA[p], l, SOMA[s], sl, math.radians(a), yaw=yaw)
    # The scene is one a table can hold: the blocks touch, nothing interpenetrates.
    assert overlap_depth(sc.tilted, sc.support) < 1e-4 and overlap_depth(sc.support, sc.tilted) < 1e-4
    corners = cell_centres(sc.tilted.piece, sc.tilted.X_TB)
    assert corners[:, 2].min() < UNIT           # it rests on the table
    return sc


def _fit_of(result):
    tilted = result.tilted()
    assert len(tilted) == 1, [i.message for i in result.issues]
    return tilted[0]


def _check(fit, sc):
    assert fit.status == "ok", fit.summary()
    assert fit.piece == sc.tilted.piece.name, fit.summary()
    dp, da = pose_error(sc.tilted.piece, fit.X_TB, sc.tilted.X_TB, UNIT)
    assert dp <= POS_TOL and da <= ROT_TOL, f"{fit.piece}: {dp * 1000:.2f} mm, {math.degrees(da):.2f} deg"
    return dp, da


@pytest.mark.parametrize("case", LEANING, ids=lambda c: f"{c[0]}_on_{c[2]}_{c[4]}deg")
def test_leaning_block_gets_its_6dof_pose_from_a_noisy_closeup(detector, case):
    sc = _scene(leaning_scene, case)
    scene = RenderScene(sc.blocks)
    view = noisy_view(scene.render(CAM, look_at_pose(sc.tilted.X_TB[:2, 3], 0.25)),
                      np.random.default_rng(1), DepthNoiseConfig())
    result = detector.detect(view)
    fit = _fit_of(result)
    _check(fit, sc)
    assert fit.fit_rmse < 0.001 and fit.coverage > 0.9 and fit.see_through < 0.03
    # The tilted block is never passed off as a flat one.
    assert sc.tilted.piece.name not in {b.piece for b in result.blocks}
    np.testing.assert_allclose(fit.X_WB(np.eye(4)), fit.X_TB)


@pytest.mark.parametrize("case", KNOCKED, ids=lambda c: f"{c[0]}_against_{c[2]}_{c[4]}deg")
def test_knocked_over_block_on_an_edge_against_another(detector, case):
    sc = _scene(knocked_scene, case)
    scene = RenderScene(sc.blocks)
    xy = sc.tilted.X_TB[:2, 3]
    # A close-up from above and a 35-degree view from the side the block leans away from.
    views = [noisy_view(scene.render(CAM, look_at_pose(xy, 0.25)), np.random.default_rng(2), DepthNoiseConfig()),
             noisy_view(scene.render(CAM, look_at_pose(xy, 0.25, tilt=math.radians(35),
                                                       azimuth=case[5] + math.pi / 2)),
                        np.random.default_rng(3), DepthNoiseConfig())]
    for view in views:
        fit = _fit_of(detector.detect(view))
        if fit.status == "ambiguous":
            # A cube hidden from this view: the truth must be among the candidates.
            cands = [(fit.piece, fit.X_TB)] + list(fit.alternatives)
            assert any(p == sc.tilted.piece.name and pose_error(SOMA[p], X, sc.tilted.X_TB, UNIT)[0] < POS_TOL
                       for p, X in cands), fit.summary()
        else:
            _check(fit, sc)
    _check(_fit_of(detector.detect(views)), sc)


def test_overview_and_closeup_fuse_into_one_pose(detector):
    sc = _scene(leaning_scene, LEANING[1])
    scene = RenderScene(sc.blocks)
    rng = np.random.default_rng(4)
    ov = noisy_view(scene.render(CAM, look_at_pose((0.45, 0.0), 0.45)), rng, DepthNoiseConfig())
    close = noisy_view(scene.render(CAM, look_at_pose(sc.tilted.X_TB[:2, 3], 0.25)), rng, DepthNoiseConfig())
    result = detector.detect([ov, close])
    assert [i.kind for i in result.issues].count("not_flat") == 1
    fit = _fit_of(result)
    _check(fit, sc)
    assert fit.points > 300


@pytest.mark.parametrize("noise", [False, True])
def test_two_touching_tilted_blocks_are_a_poor_fit_not_a_pose(detector, noise):
    blocks = leaning_pair_scene((SOMA["L"], 1), (SOMA["T"], 1), SOMA["L"], 4, math.radians(30))
    for a in blocks:
        for b in blocks:
            if a is not b:
                assert overlap_depth(a, b) < 1e-4
    view = RenderScene(blocks).render(CAM, look_at_pose((0.47, 0.03), 0.25))
    if noise:
        view = noisy_view(view, np.random.default_rng(5), DepthNoiseConfig())
    fit = _fit_of(detector.detect(view))
    assert fit.status == "poor_fit", fit.summary()
    assert fit.X_TB is None and fit.piece is None and fit.X_WB(np.eye(4)) is None
    assert fit.best_guess is not None and fit.coverage < 0.9
    assert "poor_fit" in fit.summary()


def test_pose_error_is_modulo_the_pieces_symmetry():
    rng = np.random.default_rng(0)
    for piece in SOMA:
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = rng.uniform(-0.1, 0.1, 3)
        syms = symmetries(piece, UNIT)
        assert len(syms) == len(piece.equivalent_labels(1))
        for S in syms:
            # Independent check: the symmetric pose occupies the same cubes.
            a, b = cell_centres(piece, X), cell_centres(piece, X @ S)
            assert np.abs(a[:, None, :] - b[None]).max(axis=2).min(axis=1).max() < 1e-9
            dp, da = pose_error(piece, X, X @ S, UNIT)
            assert dp < 1e-9 and da < 1e-6
        turn = np.eye(4)
        turn[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        dp, da = pose_error(piece, X, X @ turn, UNIT)
        is_sym = any(np.allclose(S[:3, :3], turn[:3, :3]) for S in syms)
        assert (da < 1e-6) == is_sym
        if not is_sym:
            assert abs(da - math.pi / 2) < 1e-6


def test_disabled_fit_leaves_only_the_flag():
    from pydrake.common.yaml import yaml_load_typed
    cfg = yaml_load_typed(schema=DepthDetectorConfig, data="tilted: {enabled: false, max_rmse: 0.002}")
    assert not cfg.tilted.enabled and cfg.tilted.max_rmse == 0.002
    sc = _scene(leaning_scene, LEANING[2])
    view = RenderScene(sc.blocks).render(CAM, look_at_pose(sc.tilted.X_TB[:2, 3], 0.25))
    result = DepthBlockDetector(config=cfg).detect(view)
    assert "not_flat" in result.issue_kinds() and result.tilted() == ()


def test_flat_blocks_never_import_open3d():
    """The flat pipeline does not pay Open3D's import; the first not_flat block does."""
    code = """
import sys
from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import block_pose
from soma_drake.perception.depth_detector import DepthBlockDetector
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.views import look_at_pose
scene = RenderScene([SceneBlock(SOMA["T"], block_pose(SOMA["T"], 1, 0.45, 0.0, 0.3))])
r = DepthBlockDetector().detect(scene.render(wrist_camera_config(), look_at_pose((0.45, 0.0), 0.25)))
assert [b.piece for b in r.blocks] == ["T"], r
print("open3d" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_bench_tilted_rejects_a_bad_height(capsys):
    from soma_drake.bench.__main__ import main
    with pytest.raises(SystemExit) as e:
        main(["tilted", "--height", "2"])
    out, err = capsys.readouterr()
    assert e.value.code == 2 and out == "" and len(err.splitlines()) == 1
    assert "argument --height: expected a height in 0.1..0.8 m, got '2'" in err
