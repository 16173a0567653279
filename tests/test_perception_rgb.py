"""Colour segmentation and the ceiling-camera RGB block detector."""

import math

import numpy as np
import pytest

from soma_drake.core.pieces import SOMA
from soma_drake.core.poses import block_pose, cell_centres
from soma_drake.errors import PerceptionError
from soma_drake.perception.color_segmentation import BACKGROUND, LabColorSegmenter, majority_class
from soma_drake.perception.render_scene import RenderScene, SceneBlock, ceiling_camera_config
from soma_drake.perception.rgb_detector import RgbBlockDetector
from soma_drake.perception.sensor_noise import ColorNoiseConfig, noisy_view
from soma_drake.perception.views import look_at_pose

CEILING = ceiling_camera_config()
X_CEIL = look_at_pose((0.45, 0.0), 1.2, yaw=math.pi / 2)
BLOCKS = [("L", 1, 0.35, -0.15, 0.3), ("T", 1, 0.55, 0.1, 1.0), ("Z", 3, 0.40, 0.2, 0.6),
          ("A", 4, 0.60, -0.2, 0.2), ("P", 1, 0.30, 0.05, 1.3)]


@pytest.fixture(scope="module")
def scene_view():
    scene = RenderScene([SceneBlock(SOMA[p], block_pose(SOMA[p], l, x, y, yaw)) for p, l, x, y, yaw in BLOCKS])
    view = scene.render(CEILING, X_CEIL)
    truth = np.full(view.labels.shape, -1)
    for i, (p, *_rest) in enumerate(BLOCKS):
        truth[view.labels == i] = SOMA.index(p)
    return view, truth


def test_calibrated_segmentation_survives_a_lighting_change(scene_view):
    view, truth = scene_view
    seg = LabColorSegmenter.calibrate([view.rgb], [truth], SOMA.names, fallback=LabColorSegmenter.from_pieces(SOMA))
    dim = noisy_view(view, np.random.default_rng(0), color=ColorNoiseConfig(exposure_range=(0.75, 0.75)))
    classes = seg.segment(dim.rgb)
    lit = truth >= 0
    # Block pixels keep their class (shadowed side faces may be unknown, never another piece).
    wrong_piece = lit & (classes >= 0) & (classes != truth)
    assert wrong_piece.sum() < 0.002 * lit.sum()
    assert (classes[lit] == truth[lit]).mean() > 0.75
    assert (classes[~lit] == BACKGROUND).mean() > 0.999


def test_rgb_detector_types_and_poses_flat_blocks(scene_view):
    view, truth = scene_view
    det = RgbBlockDetector(SOMA, LabColorSegmenter.calibrate([view.rgb], [truth], SOMA.names, fallback=LabColorSegmenter.from_pieces(SOMA)))
    noisy = noisy_view(view, np.random.default_rng(1), color=ColorNoiseConfig())
    result = det.detect(noisy, expected=[b[0] for b in BLOCKS])
    assert not result.issues
    by = result.by_piece()
    for p, l, x, y, yaw in BLOCKS:
        b = by[p]
        truth_cells = cell_centres(SOMA[p], block_pose(SOMA[p], l, x, y, yaw))
        est_cells = cell_centres(SOMA[p], b.X_TB(SOMA))
        d = np.linalg.norm(truth_cells[:, None] - est_cells[None], axis=2).min(axis=1)
        assert np.all(d < 0.002), f"{p}: cells off by {d.max()}"
        assert math.hypot(b.x - x, b.y - y) < 0.001, p        # the paper: < 1 mm
        assert not b.ambiguous


def test_missing_piece_is_reported(scene_view):
    view, truth = scene_view
    det = RgbBlockDetector(SOMA, LabColorSegmenter.calibrate([view.rgb], [truth], SOMA.names, fallback=LabColorSegmenter.from_pieces(SOMA)))
    result = det.detect(view)
    missing = {i.message.split("no ")[1].split(" ")[0] for i in result.issues if i.kind == "missing_piece"}
    assert missing == {"V", "B"}


def test_a_learned_segmenter_plugs_in(scene_view):
    """Any object with `names` and `segment(rgb)` drives the detector; here one that
    returns the renderer's own labels (what a perfect learned model would)."""
    view, truth = scene_view

    class OracleSegmenter:
        names = SOMA.names

        def segment(self, rgb):
            return np.where(truth >= 0, truth, BACKGROUND).astype(np.int8)

    result = RgbBlockDetector(SOMA, OracleSegmenter()).detect(view, expected=[b[0] for b in BLOCKS])
    assert {b.piece for b in result.blocks} == {b[0] for b in BLOCKS}


def test_segmenter_rejects_bad_images_and_majority_needs_a_majority():
    seg = LabColorSegmenter.from_pieces(SOMA)
    with pytest.raises(PerceptionError, match="uint8"):
        seg.segment(np.zeros((4, 4, 3), np.float32))
    classes = np.array([[0, 0, 1, -1]], dtype=np.int8)
    assert majority_class(classes, np.arange(4), np.zeros(4, int), SOMA.names) == "V"
    assert majority_class(classes, np.arange(4), np.zeros(4, int), SOMA.names, min_fraction=0.75) is None
