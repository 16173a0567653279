"""Fault injection (soma_drake.station.faults): each kind in a short station simulation, read
back from the plant or the camera port; the `faults:` field's bad entries; `--faults` names."""

import copy
import dataclasses as dc

import numpy as np
import pytest
from pydrake.multibody.tree import ModelInstanceIndex

from soma_drake.errors import ConfigError
from soma_drake.models.blocks import block_body
from soma_drake.station.faults import (CAMERA_FAULTS, KINDS, PLANT_FAULTS, KnockOver, Nudge, Slip, faults_from_names,
                                       injected_faults, random_fault)
from soma_drake.station.scenario import load_scenario
from soma_drake.station.sim_station import make_simulator, make_station, station_plant

TWO_BLOCKS = "random_seed: 3, random_blocks: {pieces: [V, L]}"


def _station(faults: str, camera: bool = False):
    scenario = load_scenario(None, "default", "{%s, faults: [%s]}" % (TWO_BLOCKS, faults))
    cameras = {}
    if camera:  # a small wrist depth camera: the fault logic does not depend on the size
        cam = copy.deepcopy(scenario.cameras["cam_wrist"])
        cam.width, cam.height, cam.rgb, cam.label = 80, 60, False, False
        cameras = {"cam_wrist": cam}
    # ideal images: the faults are measured against the rendered frame
    scenario = dc.replace(scenario, cameras=cameras, camera_noise={}).validate()
    station = make_station(scenario)
    simulator = make_simulator(station, scenario)
    root = simulator.get_mutable_context()
    station.GetInputPort("ur5e.position").FixValue(root, scenario.arm_initial_q())
    station.GetInputPort("gripper.position").FixValue(root, [0.08])
    station.GetInputPort("gripper.tilt").FixValue(root, [0.0])
    return scenario, station, simulator, root


def _blocks(station, root) -> dict:
    """Pose (4x4) and centre of mass (world) of every block, by model name, from the plant."""
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(root)
    out = {}
    for i in range(plant.num_model_instances()):
        name = plant.GetModelInstanceName(ModelInstanceIndex(i))
        if name.startswith("block_"):
            body = block_body(plant, ModelInstanceIndex(i))
            X = body.EvalPoseInWorld(pc)
            out[name] = (X.GetAsMatrix4(), X @ body.CalcCenterOfMassInBodyFrame(pc))
    return out


def test_nudge_moves_the_block_by_dx_dy_and_turns_it_by_dyaw():
    _, station, simulator, root = _station("!Nudge {after_release: 0, block: L, dx: 0.012, dy: -0.006, dyaw: 0.2}")
    before = _blocks(station, root)
    simulator.AdvanceTo(1.0)
    after = _blocks(station, root)
    X0, c0 = before["block_L"]
    X1, c1 = after["block_L"]
    np.testing.assert_allclose(c1[:2] - c0[:2], [0.012, -0.006], atol=1.5e-3)
    assert abs(c1[2] - c0[2]) < 1e-3  # back on the table
    R = X1[:3, :3] @ X0[:3, :3].T
    assert np.arctan2(R[1, 0], R[0, 0]) == pytest.approx(0.2, abs=np.radians(2))
    assert R[2, 2] > 0.999  # turned about z only
    other = np.linalg.norm(after["block_V"][1] - before["block_V"][1])
    assert other < 1.5e-3  # the other block only settles
    (record,) = injected_faults(station, root)
    assert record["kind"] == "nudge" and record["block"] == "block_L" and record["time"] == 0.0
    np.testing.assert_allclose(record["block_moved_mm"][:2], [12, -6], atol=1.5)


def test_knock_over_tips_the_block_onto_a_side():
    _, station, simulator, root = _station("!KnockOver {after_release: 0, block: V, axis_yaw: 0.5}")
    before = _blocks(station, root)
    simulator.AdvanceTo(1.2)
    after = _blocks(station, root)
    z0, z1 = before["block_V"][0][:3, 2], after["block_V"][0][:3, 2]
    assert abs(z0 @ z1) < 0.1  # the block's z axis turned by about 90 deg: it lies on a side
    assert after["block_V"][1][2] < 0.03  # down on the table again (centre of mass under 30 mm)
    np.testing.assert_allclose(after["block_L"][0], before["block_L"][0], atol=1.5e-3)
    (record,) = injected_faults(station, root)
    assert record["kind"] == "knock_over" and record["block"] == "block_V"
    assert record["block_turned_deg"] > 60 and abs(record["block_moved_mm"][2]) < 15  # recorded once landed


def test_knock_over_without_a_block_picks_a_loose_one_by_seed():
    _, station, simulator, root = _station("!KnockOver {after_release: 0}")
    simulator.AdvanceTo(0.2)
    (record,) = injected_faults(station, root)
    assert record["block"] in ("block_V", "block_L")
    _, station2, simulator2, root2 = _station("!KnockOver {after_release: 0}")
    simulator2.AdvanceTo(0.2)
    assert injected_faults(station2, root2)[0]["block"] == record["block"]  # seeded: the same again


@pytest.mark.slow
@pytest.mark.parametrize("gripper", ["2dof", "1dof"])
def test_slip_lets_the_held_block_slide_in_the_grasp(gripper):
    """A real grasp (the pick demo's: close on the T block, lift, hold): the slip fires when
    the block is 3 cm up and lets the grip down for 40 ms; the block slides down in the pads.
    On the 1-DOF gripper the pads sit `finger_offset` off G (its grasps once went unseen)."""
    from soma_drake.station.pick_demo import pick_motion
    from soma_drake.systems.controller import make_controlled_station

    scenario = load_scenario(None, "pick", "{gripper: %s, faults: [!Slip {grasp: 1, lift: 0.03, duration: 0.04}]}"
                             % gripper)
    scenario = dc.replace(scenario, cameras={}).validate()
    motion, scenario = pick_motion(scenario, lift=0.10, hold=0.3, start_above=True)
    simulator, station, controller = make_controlled_station(scenario)
    root = simulator.get_mutable_context()
    controller.enqueue(root, motion)
    plant = station_plant(station)
    pc = plant.GetMyContextFromRoot(root)
    body = block_body(plant, plant.GetModelInstanceByName("block_T"))
    grasp = plant.GetFrameByName("grasp", plant.GetModelInstanceByName("gripper"))
    hold = next(p for p in motion.phases if p.name == "hold")
    lift = next(p for p in motion.phases if p.name == "lift")

    def z_GB():  # p_GB: z_G points from the block up to the wrist (a vertical grasp)
        return (grasp.CalcPoseInWorld(pc).inverse() @ body.EvalPoseInWorld(pc)).translation()

    simulator.Initialize()
    simulator.AdvanceTo(lift.t0 + 0.1 * (lift.t1 - lift.t0))
    p_start = z_GB()
    simulator.AdvanceTo(hold.t1)
    p_end = z_GB()
    (record,) = injected_faults(station, root)
    assert record["kind"] == "slip" and record["block"] == "block_T"
    assert lift.t0 < record["time"] < hold.t1
    assert record["slid_in_grasp_mm"][2] < -2.0  # the injector's own account agrees
    slid = p_end - p_start
    assert slid[2] < -2e-3, slid  # slid down, out of the pads along -z_G, by more than 2 mm
    assert np.linalg.norm(slid[:2]) < 3e-3
    assert body.EvalPoseInWorld(pc).translation()[2] > 0.05  # and the grip held it again: still up


def _depth(station, root) -> np.ndarray:
    return np.array(station.GetOutputPort("cam_wrist.depth_image").Eval(station.GetMyContextFromRoot(root)).data[:, :, 0])


def _raw_depth(station, root) -> np.ndarray:
    sensor = station.GetSubsystemByName("rgbd_sensor_cam_wrist")
    return np.array(sensor.depth_image_32F_output_port().Eval(sensor.GetMyContextFromRoot(root)).data[:, :, 0])


def test_noise_burst_scales_depth_noise_for_its_duration():
    _, station, simulator, root = _station("!NoiseBurst {delay: 0.1, duration: 0.2, scale: 10}", camera=True)
    simulator.AdvanceTo(0.05)
    np.testing.assert_array_equal(_depth(station, root), _raw_depth(station, root))
    simulator.AdvanceTo(0.2)
    noisy, raw = _depth(station, root), _raw_depth(station, root)
    valid = np.isfinite(raw) & (raw > 0) & (noisy > 0)
    assert valid.sum() > 100
    assert np.std(noisy[valid] - raw[valid]) > 5e-4  # 10x the D405 model's sub-mm noise at 0.4 m
    assert (noisy == 0).sum() > (raw == 0).sum()  # and more dropouts
    simulator.AdvanceTo(0.4)
    np.testing.assert_array_equal(_depth(station, root), _raw_depth(station, root))
    assert injected_faults(station, root)[0]["kind"] == "noise_burst"


def test_dropped_depth_serves_an_empty_frame():
    _, station, simulator, root = _station("!DroppedDepth {delay: 0.1, frames: 1}", camera=True)
    simulator.AdvanceTo(0.15)
    assert np.all(_depth(station, root) == 0) and np.any(_raw_depth(station, root) > 0)
    simulator.AdvanceTo(0.3)
    np.testing.assert_array_equal(_depth(station, root), _raw_depth(station, root))


def test_late_frame_serves_the_stale_frame_while_the_camera_moves():
    scenario, station, simulator, root = _station("!LateFrame {delay: 0.1, lag: 0.3}", camera=True)
    simulator.AdvanceTo(0.12)
    stale = _depth(station, root)
    q = np.array(scenario.arm_initial_q())
    q[0] += 0.3  # turn the shoulder: the wrist camera looks elsewhere
    station.GetInputPort("ur5e.position").FixValue(station.GetMyContextFromRoot(root), q)
    simulator.AdvanceTo(0.35)
    raw = _raw_depth(station, root)
    both = np.isfinite(raw) & np.isfinite(stale)
    assert (np.isfinite(raw) != np.isfinite(stale)).any() or np.abs(raw[both] - stale[both]).max() > 1e-3  # moved
    np.testing.assert_array_equal(_depth(station, root), stale)  # the port still serves the old frame
    simulator.AdvanceTo(0.5)
    np.testing.assert_array_equal(_depth(station, root), _raw_depth(station, root))


def test_no_faults_adds_no_injector():
    scenario = dc.replace(load_scenario(None, "default", "{%s}" % TWO_BLOCKS), cameras={}).validate()
    station = make_station(scenario)
    assert not station.HasSubsystemNamed("faults")


@pytest.mark.parametrize("text, needle", [
    ("!Nudge {dx: .nan}", "faults[0] (nudge).dx must be finite"),
    ("!Nudge {dx: 0.0}", "faults[0] (nudge): dx, dy and dyaw are all 0"),
    ("!Nudge {after_release: 0}", "faults[0] (nudge).block"),
    ("!Nudge {block: Z}", "faults[0] (nudge).block: no block 'Z'"),
    ("!Nudge {after_release: -1, block: V}", "after_release must be >= 0"),
    ("!Slip {friction_scale: 1.5}", "faults[0] (slip).friction_scale"),
    ("!Slip {grasp: 0}", "faults[0] (slip).grasp must be >= 1"),
    ("!KnockOver {duration: 0}", "faults[0] (knock_over).duration must be > 0"),
    ("!NoiseBurst {camera: cam_nowhere}", "faults[0] (noise_burst).camera: no depth camera 'cam_nowhere'"),
    ("!NoiseBurst {scale: 0.5}", "(noise_burst).scale must be >= 1"),
    ("!LateFrame {lag: -1}", "(late_frame).lag must be > 0"),
    ("!DroppedDepth {frames: 0}", "(dropped_depth).frames must be >= 1"),
    ("!Slip {}, !Wobble {}", "faults[1]: expected one of !Nudge"),
    ("!Nudge {bogus: 1}", "unknown field 'bogus' of Nudge"),
    ("5", "faults[0]: expected one of"),
])
def test_bad_fault_entries_are_one_line_config_errors(text, needle):
    with pytest.raises(ConfigError) as e:
        load_scenario(None, "default", "{%s, faults: [%s]}" % (TWO_BLOCKS, text))
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_faults_on_a_hardware_scenario_are_refused():
    from soma_drake.station.scenario import DIAGRAMS_DIR

    with pytest.raises(ConfigError, match="^scenario faults: faults are injected into the simulated station only"):
        load_scenario(DIAGRAMS_DIR / "hardware.yaml", "default", "{faults: [!Slip {}]}")


def test_fault_names_from_the_command_line():
    assert faults_from_names("none", seed=0, n_blocks=7) == []
    assert [type(f) for f in faults_from_names("nudge,slip,knock_over", seed=0, n_blocks=7)] == [Nudge, Slip, KnockOver]
    with pytest.raises(ConfigError, match="--faults: unknown fault.*'wobble'.*known: none, random, nudge"):
        faults_from_names("nudge,wobble", seed=0, n_blocks=7)
    # random: one seeded fault, the same for the same seed; camera faults only with a camera
    kinds = {type(random_fault(s, n_blocks=7, cameras=[])).__name__ for s in range(40)}
    assert kinds == {"Nudge", "KnockOver", "Slip"}
    assert random_fault(5, n_blocks=7, cameras=["cam_wrist"]) == random_fault(5, n_blocks=7, cameras=["cam_wrist"])
    with_camera = {type(random_fault(s, n_blocks=7, cameras=["cam_wrist"])) for s in range(60)}
    assert with_camera == set(KINDS.values())
    assert set(KINDS) == set(PLANT_FAULTS) | set(CAMERA_FAULTS)


def test_sim_command_line_faults_go_into_the_scenario(capsys):
    from soma_drake.sim import build_parser, load, main

    args = build_parser().parse_args(["--faults", "nudge,slip", "--seed", "2"])
    assert [type(f) for f in load(args).faults] == [Nudge, Slip]
    args = build_parser().parse_args(["--faults", "random", "--seed", "2"])
    (fault,) = load(args).faults  # the default scenario has a wrist depth camera: any kind
    assert fault == random_fault(2, n_blocks=7, cameras=["cam_wrist"])
    assert load(build_parser().parse_args(["--faults", "none"])).faults == []
    assert main(["--faults", "nudge,wobble", "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--faults: unknown fault(s) 'wobble'" in err
