"""`python -m soma_drake.hardware` against the emulators: a dry run moves nothing, a run
plays the verified trial trajectory through the real ur_rtde client, bad input is one
line and exit code 2."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rtde_control")

from emulators import fresh_host  # noqa: E402
from emulators.fake_robotiq import FakeRobotiq  # noqa: E402
from emulators.fake_ur import FakeUr  # noqa: E402
from conftest import write_vl_files  # noqa: E402
from soma_drake.station.hardware.cameras import write_replay_folder  # noqa: E402
from soma_drake.station.scenario import load_scenario  # noqa: E402

HARDWARE = "diagrams/hardware.yaml"
Q_START = np.array(load_scenario(HARDWARE, "replay").arm_initial_q())


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    depth = np.full((480, 640), 0.3, np.float32)
    return write_replay_folder(tmp_path_factory.mktemp("cam"), [{"t": 0.0, "depth": depth}], width=640, height=480)


def overrides(ur_host, robotiq_host, folder, robotiq_port=63352):
    """The emulators' addresses and a lenient RTDE watchdog (2 Hz, not the config's 10 Hz): the
    test machine may be loaded (the suite runs on two workers); what is tested is the stream."""
    return (f"{{model_drivers: {{ur5e: !UrRtdeDriver {{host: {ur_host}, frequency: 125.0, connect_timeout: 1.0, "
            "watchdog_frequency: 2.0}, "
            f"gripper: !Robotiq2f85Driver {{host: {robotiq_host}, port: {robotiq_port}, timeout: 0.5}}, "
            f"cam_wrist: !ReplayCamera {{folder: '{folder}'}}}}}}")


def hardware(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "soma_drake.hardware", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_dry_run_connects_reads_and_checks_without_moving(folder):
    ur_host, robotiq_host = fresh_host(), fresh_host()
    with FakeUr(ur_host, q0=Q_START + 0.01) as ur, FakeRobotiq(robotiq_host):
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text",
                          overrides(ur_host, robotiq_host, folder), "--plan", "trial", "--dry-run")
        print(result.stdout)
        assert result.returncode == 0, result.stderr
        assert "ur5e: connected" in result.stdout and "gripper: connected" in result.stdout
        assert "the robot is 0.0100 rad from the start" in result.stdout and "dry run: nothing moved" in result.stdout
        state = ur.call("state")
        assert state["servo_count"] == 0 and np.allclose(state["q"], Q_START + 0.01)
        assert state["events"][-1] == "program stopped: stopScript"


def test_a_run_plays_the_verified_trial_through_the_fake_robot(folder):
    ur_host, robotiq_host = fresh_host(), fresh_host()
    with FakeUr(ur_host, q0=Q_START + 0.02) as ur, FakeRobotiq(robotiq_host):
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text",
                          overrides(ur_host, robotiq_host, folder), "--plan", "trial")
        print(result.stdout[-600:])
        assert result.returncode == 0, result.stderr
        state = ur.call("state")
        print(f"{state['servo_count']} servoJ packages; final error {np.abs(np.array(state['q']) - Q_START).max():.2e}")
        assert state["servo_count"] > 200
        assert np.abs(np.array(state["q"]) - Q_START).max() < 1e-3  # the trial ends at the start joints
        assert state["events"][-1] == "program stopped: stopScript"


def test_a_robot_away_from_the_plan_start_is_refused(folder):
    ur_host, robotiq_host = fresh_host(), fresh_host()
    with FakeUr(ur_host, q0=Q_START + np.array([0, 0.3, 0, 0, 0, 0])) as ur, FakeRobotiq(robotiq_host):
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text",
                          overrides(ur_host, robotiq_host, folder), "--plan", "trial", "--dry-run")
        assert result.returncode == 2
        assert result.stderr.count("\n") == 1
        assert "the robot is 0.300 rad from the plan's start joints (joint 2" in result.stderr
        assert ur.call("state")["servo_count"] == 0


def test_bad_configs_are_one_line_and_exit_2(folder, tmp_path):
    ur_host, robotiq_host = fresh_host(), fresh_host()
    cases = [
        (overrides(ur_host, robotiq_host, folder), "cannot reach the UR at " + ur_host),  # nothing listens
        ("{model_drivers: {ur5e: !UrRtdeDriver {hots: 1.2.3.4}}}", "unknown field 'hots' of UrRtdeDriver"),
        ("{model_drivers: {ur5e: !UrRtdeDriver {host: ''}}}", "model_drivers.ur5e.host: give the robot's address"),
    ]
    for text, expect in cases:
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text", text,
                          "--plan", "trial", "--dry-run")
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
        assert expect in result.stderr, result.stderr
    with FakeUr(ur_host, q0=Q_START):
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text",
                          overrides(ur_host, robotiq_host, folder, robotiq_port=63999), "--plan", "trial",
                          "--dry-run")
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
        assert f"Robotiq at {robotiq_host}:63999: cannot connect" in result.stderr
    missing = tmp_path / "missing.yaml"
    result = hardware("--scenario", str(missing), "--dry-run")
    assert result.returncode == 2 and "no such scenario file" in result.stderr
    result = hardware("--dry-run")
    assert result.returncode == 2 and "--scenario" in result.stderr


def test_a_protective_stop_during_a_run_is_one_line_and_exit_1(folder):
    ur_host, robotiq_host = fresh_host(), fresh_host()
    with FakeUr(ur_host, q0=Q_START) as ur, FakeRobotiq(robotiq_host):
        proc = subprocess.Popen([sys.executable, "-m", "soma_drake.hardware", "--scenario", HARDWARE,
                                 "--scenario_name", "replay", "--scenario_text",
                                 overrides(ur_host, robotiq_host, folder), "--plan", "trial"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            ur.call("wait_servo", n=30, timeout=60.0)  # the trial is streaming
            ur.call("protective_stop")
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        lines = err.strip().splitlines()
        print(lines)
        assert proc.returncode == 1
        # ur_rtde prints its own diagnostics on stderr; ours is the last line, one line
        # The stop is seen in the robot's state or as the refusal of the next servoJ, whichever
        # comes first: "halted: protective stop" or "halted: servoJ refused: protective stop".
        assert lines[-1].startswith("python -m soma_drake.hardware: UR at") and "halted: " in lines[-1]
        assert lines[-1].endswith("protective stop"), lines[-1]
        state = ur.call("state")
        assert state["safety_mode"] == 3 and max(abs(v) for v in state["qd"]) == 0.0



def test_the_assembly_plan_is_made_from_the_scenario_layout_before_anything_moves(folder):
    # --plan assembly is the simulation's open-loop pipeline (plan, trajectories, collision check):
    # the replay scenario's single T block cannot make a cube, which is found before any motion.
    ur_host, robotiq_host = fresh_host(), fresh_host()
    with FakeUr(ur_host, q0=Q_START) as ur, FakeRobotiq(robotiq_host):
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text",
                          overrides(ur_host, robotiq_host, folder), "--plan", "assembly")
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
        assert "layout lacks block(s)" in result.stderr and "needed for shape 'cube'" in result.stderr
        assert "planning the assembly" in result.stdout
        assert ur.call("state")["servo_count"] == 0


def test_a_two_block_assembly_is_built_through_the_fake_ur_and_servos(folder, tmp_path):
    # The whole assembly pipeline on the wire: plan from the scenario's layout, verified
    # trajectories streamed by servoJ to the fake UR, the 2-DOF gripper's servos driven over
    # Dynamixel Protocol 2.0. The emulator's joints must sweep the planned motions' range.
    from emulators.fake_dynamixel import FakeDynamixel
    from soma_drake.core.planner import plan_assembly
    from soma_drake.station.execution import plan_motions

    pieces, target = write_vl_files(tmp_path)
    scene = (f"gripper: 2dof, pieces: {pieces}, target_shape: {target}, blocks: [], random_seed: 3, "
             "random_blocks: {region: [0.20, 0.70, -0.40, 0.40]}")
    scenario = load_scenario(HARDWARE, "replay", "{" + scene + "}")
    plan = plan_assembly(scenario.shape(), scenario.layout(), scenario.gripper_config())
    motions = plan_motions(scenario, plan)
    t = np.linspace(0.0, 1.0, 200)
    planned = np.hstack([m.q.vector_values(m.q.start_time() + t * (m.q.end_time() - m.q.start_time()))
                         for m in motions])
    ur_host = fresh_host()
    with FakeUr(ur_host, q0=Q_START) as ur, FakeDynamixel(ids=(1, 2), positions=(1024, 2048)) as bus:
        # A lenient RTDE watchdog (2 Hz) and tracking limit (0.35 rad): the test machine may be
        # loaded, and a starved emulator lags the commands; the stream is what is tested.
        drivers = (f"model_drivers: {{ur5e: !UrRtdeDriver {{host: {ur_host}, frequency: 125.0, connect_timeout: 1.0, "
                   "watchdog_frequency: 2.0, max_tracking_error: 0.35}, "
                   f"gripper: !DynamixelGripperDriver {{port: {bus.port}, motor_ids: [1, 2]}}, "
                   f"cam_wrist: !ReplayCamera {{folder: '{folder}'}}}}")
        result = hardware("--scenario", HARDWARE, "--scenario_name", "replay", "--scenario_text",
                          "{" + scene + ", " + drivers + "}", "--plan", "assembly", timeout=240)
        print(result.stdout, result.stderr[-2000:])
        assert result.returncode == 0, result.stderr
        assert "plan: 4 verified motions" in result.stdout and "done in" in result.stdout
        state = ur.call("state")
        servo = bus.call("state")
    duration = sum(m.duration for m in motions)
    assert state["servo_count"] > 0.9 * 125 * duration
    # The robot went where the plan goes: its joint range is the planned one (to tracking error).
    assert np.allclose(state["q_min"], planned.min(axis=1), atol=0.02), (state["q_min"], planned.min(axis=1))
    assert np.allclose(state["q_max"], planned.max(axis=1), atol=0.02), (state["q_max"], planned.max(axis=1))
    assert np.allclose(state["q"], Q_START, atol=0.01)  # and came home
    # The finger servo was closed on each block (towards finger_ticks' closed end, 3072) and
    # opened again; the tilt servo turned the pads.
    fingers, tilt = servo["motors"]["1"]["goal_range"], servo["motors"]["2"]["goal_range"]
    assert fingers[1] > 1024 + 0.5 * (3072 - 1024) and servo["motors"]["1"]["goal"] < fingers[1], fingers
    assert tilt and tilt[1] > tilt[0], tilt
