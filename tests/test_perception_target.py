"""Target-shape detection from rendered example assemblies."""

import math

import numpy as np
import pytest

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import make_transform, placement_pose, rot_z
from soma_drake.core.shapes import library_shape
from soma_drake.core.solver import solve
from soma_drake.errors import PerceptionError
from soma_drake.perception.pipeline import survey_target
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.sensor_noise import DepthNoiseConfig, noisy_view
from soma_drake.perception.target_shape import detect_target_shape
from soma_drake.perception.views import look_at_pose, target_poses

CAM = wrist_camera_config()


def _assembly(name, centre=(0.45, -0.15), yaw=0.35):
    shape = library_shape(name)
    sol = solve(shape, first=True).solutions[0]
    ext = np.array(shape.extent[:2]) * 0.025 / 2
    X_TS = make_transform(rot_z(yaw), np.append(np.array(centre) - rot_z(yaw)[:2, :2] @ ext, 0.0))
    scene = RenderScene([SceneBlock(SOMA[p.piece], X_TS @ placement_pose(SOMA[p.piece], p.label, p.offset))
                         for p in sol.placements])
    return shape, scene


def _same_up_to_quarter_turns(cells, shape):
    A = np.array(cells)
    for k in range(4):
        c = A @ np.rint(rot_z(k * math.pi / 2)).astype(int).T
        c -= c.min(axis=0)
        if {tuple(x) for x in c} == set(shape.cells):
            return True
    return False


@pytest.fixture(scope="module")
def bridge():
    return _assembly("bridge")


def test_bridge_arch_is_recovered_exactly_with_tilted_views(bridge):
    shape, scene = bridge
    rng = np.random.default_rng(2)
    obs = survey_target(lambda n, X: noisy_view(scene.render(CAM, X, name=n), rng, DepthNoiseConfig()),
                        (0.45, -0.15), SOMA, name="copy")
    assert obs.shape is not None and _same_up_to_quarter_turns(obs.cells, shape)
    assert obs.unobservable == ()          # the arch was seen through
    assert obs.exact


def test_top_view_alone_says_what_it_cannot_see(bridge):
    shape, scene = bridge
    obs = detect_target_shape([scene.render(CAM, look_at_pose((0.45, -0.15), 0.3))], SOMA)
    # The six cells under the arch are hidden from above: they are listed, and the
    # 33 cells that result are not passed off as a valid Soma shape.
    assert len(obs.unobservable) >= 6
    assert obs.shape is None and "could not be seen" in obs.message and "33 cells" in obs.message


def test_solid_shape_is_valid_with_its_interior_listed():
    shape, scene = _assembly("tower", yaw=1.2)
    views = [scene.render(CAM, X) for _, X in target_poses((0.45, -0.15), 1.2)]
    obs = detect_target_shape(views, SOMA)
    assert obs.shape is not None and _same_up_to_quarter_turns(obs.cells, shape)
    # The middle column's lower cells are inside the tower: nobody can see them.
    assert 0 < len(obs.unobservable) <= 4 and not obs.exact


def test_empty_table_is_an_error():
    with pytest.raises(PerceptionError, match="no target assembly"):
        detect_target_shape([RenderScene([]).render(CAM, look_at_pose((0.45, 0.0), 0.3))], SOMA)
