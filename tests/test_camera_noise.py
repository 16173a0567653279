"""The station's camera noise (scenario `camera_noise`, soma_drake.station.camera_noise):
the wrist camera's depth carries the D405-like noise model, measured here against the
ideal render of the same frame, reproducibly and fresh every frame."""

import dataclasses as dc

import numpy as np
import pytest

from soma_drake.errors import ConfigError
from soma_drake.perception.camera_models import rendered_intrinsics
from soma_drake.perception.sensor_noise import depth_sigma
from soma_drake.station.scenario import load_scenario
from soma_drake.station.sim_station import make_station


@pytest.fixture(scope="module")
def stations():
    noisy = load_scenario(None, "pick")
    ideal = dc.replace(noisy, camera_noise={})
    return noisy, make_station(noisy), make_station(ideal)


def _depth(station, t=0.0):
    context = station.CreateDefaultContext()
    context.SetTime(t)
    return np.array(station.GetOutputPort("cam_wrist.depth_image").Eval(context).data[:, :, 0], copy=True)


def test_wrist_depth_noise_follows_the_stereo_model(stations):
    scenario, noisy_station, ideal_station = stations
    noisy, ideal = _depth(noisy_station), _depth(ideal_station)
    both = (noisy > 0) & np.isfinite(ideal) & (ideal > 0)
    err = (noisy - ideal)[both]
    z = ideal[both]
    # The table and block tops: axial error ~ z^2 s / (f b), quantised to 0.1 mm; flying
    # pixels only at edges, so the robust spread matches the model.
    fx = rendered_intrinsics(scenario.cameras["cam_wrist"]).fx
    config = scenario.camera_noise["cam_wrist"].depth
    sigma = float(np.median(depth_sigma(z, fx, config)))
    mad = 1.4826 * float(np.median(np.abs(err - np.median(err))))
    assert 0.5 * sigma < mad < 2.0 * sigma + config.depth_quantum
    assert abs(float(np.median(err))) < config.depth_quantum
    dropped = float(np.mean((noisy == 0) & np.isfinite(ideal) & (ideal > 0)))
    assert 0.0 < dropped < 0.2  # some dropouts, most pixels measured


def test_noise_is_the_same_within_a_frame_and_new_the_next_frame(stations):
    scenario, noisy_station, _ = stations
    fps = scenario.cameras["cam_wrist"].fps
    a, b, c = _depth(noisy_station, 0.0), _depth(noisy_station, 0.4 / fps), _depth(noisy_station, 1.0 / fps)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_colour_noise_changes_the_image_but_not_alpha(stations):
    _, noisy_station, ideal_station = stations
    n = noisy_station.GetOutputPort("cam_wrist.rgb_image").Eval(noisy_station.CreateDefaultContext()).data
    i = ideal_station.GetOutputPort("cam_wrist.rgb_image").Eval(ideal_station.CreateDefaultContext()).data
    assert np.abs(n[..., :3].astype(int) - i[..., :3]).mean() > 1.0
    assert np.array_equal(n[..., 3], i[..., 3])


@pytest.mark.parametrize("text, message", [
    ("{camera_noise: {cam_nowhere: {depth: {}}}}", "camera_noise.cam_nowhere: no such camera"),
    ("{camera_noise: {cam_ceiling: {depth: {}}}}", "camera_noise.cam_ceiling.depth: camera 'cam_ceiling' renders no depth"),
    ("{camera_noise: {cam_wrist: {depth: {dropout_probability: 1.5}}}}", "dropout_probability must be a probability"),
    ("{camera_noise: {cam_wrist: {depth: {disparity_noise: -1}}}}", "disparity_noise must be a finite number >= 0"),
    ("{camera_noise: {cam_wrist: {color: {exposure_range: [1.2, 0.8]}}}}", "exposure_range must be"),
])
def test_bad_camera_noise_is_named(text, message):
    with pytest.raises(ConfigError, match=message):
        load_scenario(None, "default", text)
