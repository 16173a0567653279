"""Target figures with overhangs and tunnels (furniture, animals, arches in the manner of
the published Soma catalogues; tests/data/figures.json), each built from a solver solution
and rendered from the survey's views with sensor noise: no empty cell is ever claimed as
seen, and the shape comes back exactly or with its unknown cells named."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import cell_centres, make_transform, placement_pose, rot_z
from soma_drake.core.shapes import Shape
from soma_drake.core.solver import solve
from soma_drake.perception.pipeline import survey_target
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.sensor_noise import DepthNoiseConfig, noisy_view

from test_perception_target_random import _check

CAM = wrist_camera_config()
FIGURES = json.loads((Path(__file__).parent / "data" / "figures.json").read_text())["figures"]


def _figure_scene(name: str, yaw: float):
    shape = Shape(name, FIGURES[name])
    solution = solve(shape, first=True).solutions[0]
    centre = np.array([0.45, -0.15])
    ext = np.array(shape.extent[:2]) * 0.025 / 2
    X_TS = make_transform(rot_z(yaw), np.append(centre - rot_z(yaw)[:2, :2] @ ext, 0.0))
    blocks = [SceneBlock(SOMA[p.piece], X_TS @ placement_pose(SOMA[p.piece], p.label, p.offset))
              for p in solution.placements]
    truth = np.concatenate([cell_centres(b.piece, b.X_TB) for b in blocks])
    return shape, RenderScene(blocks), truth, centre


def test_figures_have_overhangs_or_tunnels_and_are_buildable():
    for name, cells in FIGURES.items():
        c = {tuple(x) for x in cells}
        # An overhang or a tunnel: a filled cell above an empty one.
        assert any((x, y, z - 1) not in c for x, y, z in c if z > 0), name
        assert solve(Shape(name, cells), first=True).solvable, name


@pytest.mark.parametrize("k,name", list(enumerate(FIGURES)))
def test_survey_of_a_figure_never_claims_empty_cells(k, name):
    shape, scene, truth, centre = _figure_scene(name, yaw=math.radians(17 * k))
    rng = np.random.default_rng(k)
    obs = survey_target(lambda n, X: noisy_view(scene.render(CAM, X, name=n), rng, DepthNoiseConfig()),
                        centre, SOMA, name=name)
    _check(obs, truth)
