"""The simulated station feeds perception: wrist views rendered by the station's own
camera ports (arm moved by IK) give the scene's blocks, through the paper's
overview -> close-ups survey (§4.2)."""

import dataclasses as dc

import numpy as np
import pytest

from soma_drake.core.poses import block_pose, cell_centres
from soma_drake.models.grippers import finger_joint_names
from soma_drake.perception.camera import robot_pixels
from soma_drake.perception.depth_detector import DepthBlockDetector
from soma_drake.perception.pipeline import survey_blocks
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


@pytest.mark.parametrize("gripper, seed, noisy", [
    ("2dof", 4, False), ("2dof", 11, True), ("1dof", 3, False),
    # Known failure, open: with the station's own sensor noise (before the robot self-filter)
    # the close-up of the Z reports an unknown object 1.67 x 0.86 units beside it.
    pytest.param("1dof", 3, True, marks=pytest.mark.xfail(strict=True, reason="issue 10: unknown object in the "
                                                          "noisy close-up of the Z (1-DOF, seed 3)"))])
def test_station_views_find_every_block(gripper, seed, noisy):
    scenario = load_scenario(None, "default", f"{{gripper: {gripper}, random_seed: {seed}}}")
    if not noisy:  # the station's wrist images carry its camera_noise (diagrams/sim.yaml), or are ideal
        scenario = dc.replace(scenario, camera_noise={})
    station = make_station(scenario)
    capture = StationWristCapture(station, scenario)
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


def test_capture_turns_the_camera_about_its_axis_when_the_pose_is_out_of_reach():
    scenario = load_scenario(None, "default")
    capture = StationWristCapture(make_station(scenario), scenario)
    X_TC = look_at_pose((0.73, 0.22), 0.20)   # the wrist would have to reach beyond the camera
    view = capture("far", X_TC)
    # Same optical centre and axis; the image is turned about the axis (half a turn here).
    np.testing.assert_allclose(view.X_TC[:3, 3], X_TC[:3, 3], atol=5e-4)
    np.testing.assert_allclose(view.X_TC[:3, 2], X_TC[:3, 2], atol=5e-4)
    assert not np.allclose(view.X_TC[:3, 0], X_TC[:3, 0], atol=1e-2)


@pytest.mark.parametrize("gripper", ["2dof", "1dof"])
def test_capture_removes_the_robots_own_pixels_from_the_depth(gripper):
    scenario = load_scenario(None, "default", f"{{gripper: {gripper}}}")
    station = make_station(scenario)
    capture = StationWristCapture(station, scenario)
    unfiltered = StationWristCapture(station, scenario, station.CreateDefaultContext(), self_filter=False)
    plant = station.GetSubsystemByName("plant")
    gripper_model = plant.GetModelInstanceByName("gripper")
    for c in (capture, unfiltered):  # fingers half closed: the pads come into the image
        for name in finger_joint_names(scenario.gripper_config()):
            plant.GetJointByName(name, gripper_model).set_translation(plant.GetMyMutableContextFromRoot(c.context), 0.02)
    X_TC = look_at_pose((0.40, 0.10), 0.30)
    view, raw = capture("probe", X_TC), unfiltered("probe", X_TC)
    gripper_bodies = [int(b) for b in plant.GetBodyIndices(gripper_model)]
    labels = station.GetOutputPort("cam_wrist.label_image").Eval(capture.context).data[:, :, 0]
    finger_pixels = np.isin(labels, gripper_bodies)
    # The fingers are in the image (at its edge, towards the pads) ...
    assert finger_pixels.sum() > 500 and finger_pixels[:, : 320].sum() == 0
    # ... nearer than any block could be (but for the sensor's flying pixels and dropouts at
    # their outline); the capture drops them, with a margin for those flying pixels, and keeps
    # the rest.
    assert np.mean(raw.depth[finger_pixels] < 0.15) > 0.95  # 0: nearer than the camera measures
    grown = robot_pixels(labels, gripper_bodies)
    assert grown.sum() > finger_pixels.sum()
    assert np.all(view.depth[grown] == 0)
    np.testing.assert_array_equal(view.depth[~grown], raw.depth[~grown])
