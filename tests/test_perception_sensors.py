"""Simulated sensor faults: seeded, growing with distance, configurable."""

import math

import numpy as np

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import block_pose
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.sensor_noise import (NO_DEPTH_NOISE, ColorNoiseConfig, DepthNoiseConfig,
                                                apply_color_noise, apply_depth_noise, depth_sigma)
from soma_drake.perception.views import look_at_pose

CAM = wrist_camera_config()


def test_depth_noise_is_seeded_and_grows_with_distance():
    scene = RenderScene([])
    cfg = DepthNoiseConfig(flying_pixel_probability=0, dropout_probability=0, edge_dropout_probability=0,
                           stereo_occlusion=False, depth_quantum=0)
    stds = []
    for h in (0.2, 0.5):
        v = scene.render(CAM, look_at_pose((0.45, 0.0), h))
        a = apply_depth_noise(v.depth, v.intrinsics, cfg, np.random.default_rng(1))
        b = apply_depth_noise(v.depth, v.intrinsics, cfg, np.random.default_rng(1))
        assert np.array_equal(a, b)
        stds.append(float(np.std((a - v.depth)[200:280, 280:360])))
        assert abs(stds[-1] - depth_sigma(h, v.intrinsics.fx, cfg)) < 0.2 * depth_sigma(h, v.intrinsics.fx, cfg)
    assert stds[1] / stds[0] > 5.0          # ~ (0.5 / 0.2)^2 = 6.25


def test_flying_pixels_and_dropouts_appear_at_edges():
    scene = RenderScene([SceneBlock(SOMA["L"], block_pose(SOMA["L"], 1, 0.45, 0.0, 0.3))])
    v = scene.render(CAM, look_at_pose((0.45, 0.0), 0.3))
    noisy = apply_depth_noise(v.depth, v.intrinsics, DepthNoiseConfig(disparity_noise=0.0, depth_quantum=0.0),
                              np.random.default_rng(0))
    clean = v.depth
    top, table = clean.min(), clean.max()
    between = (noisy > top + 0.003) & (noisy < table - 0.003) & (clean > 0)
    assert between.sum() > 20               # flying pixels between block and table
    assert (noisy == 0).sum() > 50          # stereo occlusion band and edge dropouts
    same = apply_depth_noise(v.depth, v.intrinsics, NO_DEPTH_NOISE, np.random.default_rng(0))
    assert np.array_equal(same, clean)


def test_color_noise_changes_exposure_and_is_seeded():
    img = np.full((60, 80, 3), 128, np.uint8)
    cfg = ColorNoiseConfig(exposure_range=(1.3, 1.3), white_balance_jitter=0.0, offset_range=(0, 0),
                           vignetting=0.0, pixel_noise=2.0)
    a = apply_color_noise(img, cfg, np.random.default_rng(4))
    assert abs(a.mean() - 128 * 1.3) < 1.0 and a.std() > 1.0
    assert np.array_equal(a, apply_color_noise(img, cfg, np.random.default_rng(4)))


def test_configs_load_from_yaml():
    from pydrake.common.yaml import yaml_load_typed

    from soma_drake.perception.depth_detector import DepthDetectorConfig
    from soma_drake.perception.rgb_detector import RgbDetectorConfig

    noise = yaml_load_typed(schema=DepthNoiseConfig, data="seed: 7\ndisparity_noise: 0.1")
    assert noise.seed == 7 and noise.disparity_noise == 0.1 and noise.baseline == DepthNoiseConfig().baseline
    color = yaml_load_typed(schema=ColorNoiseConfig, data="exposure_range: [0.5, 1.5]")
    assert color.exposure_range == [0.5, 1.5]
    det = yaml_load_typed(schema=DepthDetectorConfig, data="heightmap: {grid: 0.001}\nmax_mismatch: 0.1")
    assert det.heightmap.grid == 0.001 and det.max_mismatch == 0.1
    assert yaml_load_typed(schema=RgbDetectorConfig, data="min_iou: 0.9").min_iou == 0.9
