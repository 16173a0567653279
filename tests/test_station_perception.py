"""The simulated station feeds perception: wrist views rendered by the station's own
camera ports (arm moved by IK) give the scene's blocks, through the paper's
overview -> close-ups survey (§4.2)."""

import numpy as np
import pytest

from soma_drake.core.poses import block_pose, cell_centres
from soma_drake.perception.depth_detector import DepthBlockDetector
from soma_drake.perception.pipeline import survey_blocks
from soma_drake.perception.sensor_noise import DepthNoiseConfig, noisy_view
from soma_drake.perception.views import look_at_pose
from soma_drake.station.scenario import load_scenario
from soma_drake.station.sim_station import make_station
from soma_drake.station.wrist_capture import StationWristCapture, wrist_intrinsics


def _cube_errors(scenario, detections) -> dict[str, float]:
    """Per piece: the worst distance (m) from a true cube centre to the nearest detected one;
    inf for a piece not detected. Label conventions cancel out: cubes are compared."""
    pieces = scenario.piece_set()
    found = detections.by_piece()
    errors = {}
    for b in scenario.layout().blocks:
        p = pieces[b.piece]
        d = found.get(b.piece)
        if d is None:
            errors[b.piece] = np.inf
            continue
        true = cell_centres(p, block_pose(p, b.label, b.x, b.y, b.yaw))
        seen = cell_centres(p, block_pose(p, d.label, d.x, d.y, d.yaw))
        errors[b.piece] = max(np.min(np.linalg.norm(seen - c, axis=1)) for c in true)
    return errors


@pytest.mark.parametrize("seed, noisy", [(4, False), (11, True)])
def test_station_views_find_every_block(seed, noisy):
    scenario = load_scenario(None, "default", f"{{random_seed: {seed}}}")
    station = make_station(scenario)
    capture = StationWristCapture(station, scenario)
    if noisy:
        rng = np.random.default_rng(seed)
        clean = capture
        capture = lambda name, X_TC: noisy_view(clean(name, X_TC), rng, depth=DepthNoiseConfig(seed=seed))
    survey = survey_blocks(capture, DepthBlockDetector())
    detections = survey.detections
    assert len(survey.views) >= 1 + len(scenario.layout().blocks)  # overview + a close-up each
    assert not detections.issues, [i.message for i in detections.issues]
    errors = _cube_errors(scenario, detections)
    # Every block found, with every cube where it truly is (sub-millimetre).
    assert max(errors.values()) < 0.5e-3, errors


def test_capture_puts_the_camera_where_asked():
    scenario = load_scenario(None, "default")
    capture = StationWristCapture(make_station(scenario), scenario)

    X_TC = look_at_pose((0.40, 0.10), 0.30, yaw=0.4)
    view = capture("probe", X_TC)
    # Within the IK's tolerance (1e-4 rad); the view carries the pose it was rendered at.
    np.testing.assert_allclose(view.X_TC, X_TC, atol=5e-4)
    assert view.depth.shape == (480, 640) and view.intrinsics == wrist_intrinsics(scenario)
    # Straight down from 0.30 m over bare table: the image centre sees the table top.
    assert view.depth[240, 320] == pytest.approx(0.30, abs=2e-3)
