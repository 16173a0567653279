"""The depth block detector on small rendered scenes, clean and with sensor faults."""

import math

import numpy as np
import pytest

from soma_drake.core.pieces import SOMA, Piece
from soma_drake.core.poses import block_pose
from soma_drake.perception.depth_detector import DepthBlockDetector, align_yaw, wrap_pose
from soma_drake.perception.heightmap import HeightmapConfig, remove_spikes
from soma_drake.perception.render_scene import RenderScene, SceneBlock, wrist_camera_config
from soma_drake.perception.sensor_noise import DepthNoiseConfig, noisy_view
from soma_drake.perception.views import closeup_poses, look_at_pose

CAM = wrist_camera_config()


def _scene(*blocks):
    return RenderScene([SceneBlock(SOMA[p] if isinstance(p, str) else p,
                                   block_pose(SOMA[p] if isinstance(p, str) else p, l, x, y, yaw))
                        for p, l, x, y, yaw in blocks])


def _check(det, name, label, x, y, yaw, pos_tol=0.0005, yaw_tol=math.radians(0.5)):
    b = det.by_piece()[name]
    piece = SOMA[name]
    lt, yt = wrap_pose(piece, label, yaw)
    assert b.label == lt, f"{name}: label {b.label}, want {lt}"
    ya = align_yaw(piece, b.label, b.yaw, lt, yt)
    assert ya is not None and abs(ya - yt) < yaw_tol, f"{name}: yaw {b.yaw} vs {yt}"
    assert math.hypot(b.x - x, b.y - y) < pos_tol, f"{name}: position off by {math.hypot(b.x - x, b.y - y)}"
    return b


@pytest.fixture(scope="module")
def three_blocks():
    blocks = [("L", 1, 0.42, -0.03, 0.3), ("T", 10, 0.50, 0.04, 1.1), ("A", 4, 0.40, 0.06, 0.05)]
    return blocks, _scene(*blocks)


def test_clean_closeups_give_submillimetre_poses(three_blocks):
    blocks, scene = three_blocks
    det = DepthBlockDetector()
    views = [scene.render(CAM, look_at_pose((x, y), 0.25)) for _, _, x, y, _ in blocks]
    result = det.detect(views, expected=[b[0] for b in blocks])
    assert not result.issues
    for name, label, x, y, yaw in blocks:
        b = _check(result, name, label, x, y, yaw, pos_tol=0.0003, yaw_tol=math.radians(0.3))
        assert not b.ambiguous and b.edge_points > 50


def _noisy_overview(three_blocks):
    """(detector, noise generator, the overview view, its detections) of the three blocks."""
    blocks, scene = three_blocks
    det = DepthBlockDetector()
    rng = np.random.default_rng(5)
    ov = noisy_view(scene.render(CAM, look_at_pose((0.45, 0.0), 0.5, yaw=math.pi / 2)), rng, DepthNoiseConfig())
    return det, rng, ov, det.detect(ov, expected=[b[0] for b in blocks])


def test_noisy_overview_then_closeups_fuse(three_blocks):
    blocks, scene = three_blocks
    det, rng, _, first = _noisy_overview(three_blocks)
    assert {b.piece for b in first.blocks} == {"L", "T", "A"}
    views = [noisy_view(scene.render(CAM, X), rng, DepthNoiseConfig())
             for n, X in closeup_poses(first) if "_side" not in n]
    fused = det.detect(views, expected=[b[0] for b in blocks])
    for name, label, x, y, yaw in blocks:
        b = _check(fused, name, label, x, y, yaw)
        assert b.views >= 1 and b.position_sigma < 0.0005


def test_unsure_only_closeups_go_where_the_overview_is_unsure():
    """`unsure_only` (the closed loop, which looks at each block again before its pickup):
    no close-up above a block seen whole and unambiguous; one above a block seen in part or
    ambiguous, and above every issue with a position."""
    from soma_drake.perception.results import BlockDetection, Detections, PerceptionIssue

    det = Detections(blocks=(BlockDetection("L", 1, 0.4, 0.0, 0.1),
                             BlockDetection("T", 2, 0.5, 0.1, 0.2, confidence=0.75),
                             BlockDetection("A", 3, 0.3, 0.1, 0.3, ambiguous=True)),
                     issues=(PerceptionIssue("truncated", "partly hidden", 0.6, -0.1),
                             PerceptionIssue("missing_piece", "no B")))
    assert [n for n, _ in closeup_poses(det, side_views_for_ambiguous=False)] == \
        ["closeup_L", "closeup_T", "closeup_A", "closeup_truncated_0"]
    names = [n for n, _ in closeup_poses(det, side_views_for_ambiguous=False, unsure_only=True)]
    assert names == ["closeup_T", "closeup_A", "closeup_truncated_0"]


def test_noisy_overview_fused_with_its_unsure_closeups_is_within_a_millimetre(three_blocks):
    blocks, scene = three_blocks
    det, rng, ov, first = _noisy_overview(three_blocks)
    views = [ov] + [noisy_view(scene.render(CAM, X), rng, DepthNoiseConfig())
                    for _, X in closeup_poses(first, side_views_for_ambiguous=False, unsure_only=True)]
    fused = det.detect(views, expected=[b[0] for b in blocks])
    for name, label, x, y, yaw in blocks:
        _check(fused, name, label, x, y, yaw, pos_tol=0.001, yaw_tol=math.radians(1.0))


def test_spike_filter_removes_isolated_spikes_and_flying_pixels():
    d = np.full((40, 40), 0.30, dtype=np.float32)
    d[10:30, 10:30] = 0.25                  # a box top
    d[5, 5] = 0.20                          # a spike towards the camera
    d[20, 30] = 0.275                       # a flying pixel on the box edge
    bad = remove_spikes(d, HeightmapConfig())
    assert bad[5, 5] and bad[20, 30]
    assert bad.sum() == 2


def test_empty_table_reports_every_piece_missing_when_asked():
    scene = RenderScene([])
    view = scene.render(CAM, look_at_pose((0.45, 0.0), 0.4))
    result = DepthBlockDetector().detect(view, expected=SOMA.names)
    assert result.blocks == ()
    assert sorted(i.kind for i in result.issues) == ["missing_piece"] * 7
    # A single view need not see the whole table: unasked, nothing is "missing".
    assert DepthBlockDetector().detect(view).issues == ()


def test_block_partly_out_of_view_is_flagged_not_guessed():
    scene = _scene(("Z", 1, 0.45, 0.0, 0.2))
    # The camera looks 9 cm beside the block: part of it is outside the image.
    view = scene.render(CAM, look_at_pose((0.45, 0.09), 0.2))
    result = DepthBlockDetector().detect(view, expected=["Z"])
    assert result.blocks == ()
    assert "truncated" in result.issue_kinds()


def test_touching_blocks_are_flagged():
    # An L and a T side by side with no gap: one region that is no piece.
    scene = _scene(("L", 1, 0.45, 0.0, 0.0), ("T", 1, 0.45, 0.05, 0.0))
    result = DepthBlockDetector().detect(scene.render(CAM, look_at_pose((0.45, 0.025), 0.3)), expected=["L", "T"])
    assert result.blocks == ()
    assert "touching_blocks" in result.issue_kinds()
    assert {i.message for i in result.issues if i.kind == "missing_piece"} == {
        "piece 'L' was not found on the table", "piece 'T' was not found on the table"}


def test_unknown_object_is_flagged():
    domino = Piece("domino", ((0, 0, 0), (1, 0, 0)))
    scene = _scene((domino, 1, 0.45, 0.0, 0.4))
    result = DepthBlockDetector().detect(scene.render(CAM, look_at_pose((0.45, 0.0), 0.25)))
    assert result.blocks == ()
    assert "unknown_object" in result.issue_kinds()


def test_hidden_cube_is_ambiguous_from_above_and_settled_by_tilted_views():
    # V standing with its single cube on top: from above, which column holds the
    # lower cube cannot be seen.
    scene = _scene(("V", 9, 0.45, 0.0, 0.4))
    det = DepthBlockDetector()
    top = scene.render(CAM, look_at_pose((0.45, 0.0), 0.25))
    alone = det.detect(top, expected=["V"]).by_piece()["V"]
    assert alone.ambiguous and alone.alternatives
    sides = [scene.render(CAM, look_at_pose((0.45, 0.0), 0.25, tilt=math.radians(35), azimuth=a))
             for a in (0.4, 0.4 + math.pi / 2, 0.4 + math.pi, 0.4 + 3 * math.pi / 2)]
    settled = det.detect([top], expected=["V"], carve_views=sides)
    b = _check(settled, "V", 9, 0.45, 0.0, 0.4)
    assert not b.ambiguous


def test_detector_rejects_a_colour_only_view():
    from soma_drake.errors import PerceptionError
    from soma_drake.perception.camera import View
    v = View(RenderScene([]).render(CAM, look_at_pose((0.45, 0.0), 0.3)).intrinsics, np.eye(4),
             rgb=np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(PerceptionError, match="needs a depth image"):
        DepthBlockDetector().detect(v)


def test_tilted_block_is_flagged_not_flat():
    from soma_drake.core.poses import make_transform
    piece = SOMA["L"]
    c, s = math.cos(0.35), math.sin(0.35)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])        # leaning 20 degrees about x
    X_TB = make_transform(R, np.array([0.43, -0.02, 0.012]))
    scene = RenderScene([SceneBlock(piece, X_TB)])
    result = DepthBlockDetector().detect(scene.render(CAM, look_at_pose((0.45, 0.0), 0.25)), expected=["L"])
    assert result.blocks == ()
    assert "not_flat" in result.issue_kinds()


def test_column_heights_are_the_80th_percentile_level():
    """The histogram read of column heights equals sorting each column's points."""
    rng = np.random.default_rng(4)
    det = DepthBlockDetector(SOMA)
    u = det.config.unit
    n = np.array([3, 2])
    truth = rng.integers(1, 4, size=tuple(n))
    q, z = [], []
    for (i, j), h in np.ndenumerate(truth):
        m = int(rng.integers(5, 60))
        q.append((np.array([i, j]) + rng.uniform(0.25, 0.75, (m, 2))) * u)
        # Mostly the top face, some side-face and flying points below and above it.
        z.append(np.where(rng.random(m) < 0.7, h * u + rng.normal(0, 0.001, m),
                          rng.uniform(-0.2, h + 1.4, m) * u))
    q, z = np.concatenate(q), np.concatenate(z)
    got = det._read_heights((q[:, 0], q[:, 1]), z, n, None, np.zeros(2), 0.0)
    want = np.full(tuple(n), -1)
    ij = np.floor(q / u).astype(int)
    for (i, j) in np.ndindex(*n):
        zc = np.sort(z[(ij[:, 0] == i) & (ij[:, 1] == j)])
        want[i, j] = max(int(np.rint(zc[int(0.8 * (len(zc) - 1))] / u)), 1)
    np.testing.assert_array_equal(got, want)


def test_fast_image_helpers_match_numpy():
    """The OpenCV shortcuts of the heightmap step give NumPy's answers, edge cases included."""
    from soma_drake.perception.heightmap import _nonzero, neighbour_range
    rng = np.random.default_rng(5)
    mask = rng.random((48, 64)) < 0.3
    for m in (mask, mask[5:40, 3:50], np.zeros((4, 4), bool)):
        for a, b in zip(_nonzero(m), np.nonzero(m)):
            np.testing.assert_array_equal(a, b)
    depth = rng.uniform(0.2, 0.6, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    nmin, nmax = neighbour_range(depth)
    far = np.where(depth > 0, depth, np.float32(100.0))
    import cv2
    k = np.ones((3, 3), np.uint8)
    k[1, 1] = 0
    np.testing.assert_array_equal(nmin, cv2.erode(far, k, borderType=cv2.BORDER_REPLICATE))
    assert nmin.min() > 0 and nmax.max() <= 0.6


def _occluded_reference(geom, seg_image):
    """Which segments border, in the image, a nearer pixel of another segment (dense)."""
    flags = set()
    d = geom.depth
    for a, b, da, db in ((seg_image[:, :-1], seg_image[:, 1:], d[:, :-1], d[:, 1:]),
                         (seg_image[:-1, :], seg_image[1:, :], d[:-1, :], d[1:, :])):
        for (i, j) in zip(*np.nonzero((a != b) & (a > 0) & (b > 0))):
            if db[i, j] < da[i, j] - 0.005:
                flags.add(int(a[i, j]))
            if da[i, j] < db[i, j] - 0.005:
                flags.add(int(b[i, j]))
    return flags


def _check_occlusion_flags(geom, seg_image):
    from soma_drake.perception.heightmap import _occluded_segments
    v, u = np.nonzero(seg_image)
    got = _occluded_segments(geom, u, v, seg_image[v, u], int(seg_image.max()))
    want = _occluded_reference(geom, seg_image)
    assert set(np.flatnonzero(got).tolist()) == want
    return want


def test_occlusion_flags_match_a_dense_reference():
    """The sparse neighbour test (segment pixels only) flags what a whole-image scan
    flags: on a rendered view, and where segments reach the image border."""
    from types import SimpleNamespace
    from soma_drake.perception.heightmap import build_heightmap, depth_geometry
    # A V standing two cubes tall beside a flat L, seen obliquely: it hides part of the L.
    scene = _scene(("L", 1, 0.45, -0.03, 0.0), ("V", 5, 0.45, 0.035, 0.0))
    cfg = HeightmapConfig()
    view = scene.render(CAM, look_at_pose((0.45, 0.1), 0.3, tilt=math.radians(30), azimuth=math.pi / 2))
    geom = depth_geometry(view, cfg)
    hm = build_heightmap(geom, cfg)
    seg_image = np.zeros(geom.depth.shape, np.int32)
    for sg in hm.segments:
        seg_image[sg.v, sg.u] = sg.index
    assert _check_occlusion_flags(geom, seg_image) == {1}
    # Random segments up to the last row and column (the crop clipped by the image).
    rng = np.random.default_rng(8)
    for _ in range(20):
        seg_image = rng.integers(0, 4, (30, 40)).astype(np.int32)
        depth = rng.uniform(0.2, 0.3, (30, 40)).astype(np.float32)
        want = _check_occlusion_flags(SimpleNamespace(crop=(0, 30, 0, 40), depth=depth), seg_image)
        assert want


def test_three_by_three_solve_matches_numpy():
    from soma_drake.perception.refine import _solve3
    rng = np.random.default_rng(3)
    for _ in range(50):
        J = rng.normal(size=(40, 3)) * np.array([1.0, 1.0, 0.03])   # metres and radians
        H, g = J.T @ J, rng.normal(size=3)
        np.testing.assert_allclose(_solve3(np.column_stack([H, g])), np.linalg.solve(H, g), rtol=1e-9)
    with pytest.raises(np.linalg.LinAlgError):
        _solve3(np.zeros((3, 4)))
