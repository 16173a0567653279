"""The closed loop on the hardware station, end to end against the emulators.

A short simulated closed loop (the two-block V-on-L target of tests/test_closed_loop.py,
wrist depth) records its wrist captures (`--record_wrist`, one module fixture); then
`python -m soma_drake.hardware --scenario diagrams/hardware.yaml` runs the same closed loop
-- the same PlannerSystem, TriggeredPerception and MotionController -- on the hardware
station: the real ur_rtde client streaming servoJ to the fake UR controller, the 2-DOF
gripper's servos over Dynamixel Protocol 2.0 on a pty, and a `!ReplayCamera {play: pose}`
feeding perception the recorded frame nearest the camera's pose (from the measured joints),
the robot masked by the station's label render. Every wait is bounded."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

pytest.importorskip("rtde_control")

from emulators import fresh_host  # noqa: E402
from emulators.fake_dynamixel import FakeDynamixel  # noqa: E402
from emulators.fake_ur import FakeUr  # noqa: E402
from conftest import write_vl_files  # noqa: E402
from soma_drake.station.scenario import load_scenario  # noqa: E402

HARDWARE = "diagrams/hardware.yaml"
Q_START = np.array(load_scenario(HARDWARE, "replay").arm_initial_q())


@pytest.fixture(scope="module")
def vl(tmp_path_factory):
    """The V-on-L scene (piece set and target files) and its simulated closed loop's recording."""
    folder = tmp_path_factory.mktemp("vl")
    pieces, target = write_vl_files(folder)
    scene = f"pieces: {pieces}, target_shape: {target}, random_seed: 3"
    recording = folder / "recording"
    result = subprocess.run([sys.executable, "-m", "soma_drake.sim", "--scenario_text", "{" + scene + "}",
                             "--no-replay", "--out", str(folder / "sim"), "--record_wrist", str(recording)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    return scene, recording, json.loads((folder / "sim" / "report.json").read_text())


def overrides(scene: str, ur_host: str, servo_port: str, folder, **camera) -> str:
    """The hardware scenario's changes for the test: the V-on-L scene, faster arm limits than
    diagrams/hardware.yaml's, the emulators' addresses, the replay camera playing by pose; a
    lenient watchdog (5 Hz) and tracking limit (0.35 rad), as the machine may be loaded."""
    cam = ", ".join(f"{k}: {v}" for k, v in {"folder": f"'{folder}'", "play": "pose", "fps": 50.0, **camera}.items())
    return ("{" + scene + ", gripper: 2dof, blocks: [], random_blocks: {region: [0.20, 0.70, -0.40, 0.40]}, "
            "arm_limits: {joint_velocity: [1.5, 1.5, 1.5, 1.5, 1.5, 1.5], "
            "joint_acceleration: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0], tool_speed: 0.5, contact_speed: 0.25}, "
            f"model_drivers: {{ur5e: !UrRtdeDriver {{host: {ur_host}, frequency: 125.0, connect_timeout: 1.0, "
            "joint_velocity: [3.2, 3.2, 3.2, 3.2, 3.2, 3.2], joint_acceleration: [40.0, 40.0, 40.0, 40.0, 40.0, 40.0], "
            "watchdog_frequency: 5.0, lookahead_time: 0.05, max_tracking_error: 0.35}, "
            f"gripper: !DynamixelGripperDriver {{port: {servo_port}, motor_ids: [1, 2]}}, "
            f"cam_wrist: !ReplayCamera {{{cam}}}}}}}")


def hardware(*args, timeout=150):
    return subprocess.run([sys.executable, "-m", "soma_drake.hardware", "--scenario", HARDWARE, "--scenario_name",
                           "replay", *args], capture_output=True, text=True, timeout=timeout)


def test_the_hardware_closed_loop_builds_the_target_from_replayed_frames(vl, tmp_path):
    scene, recording, sim = vl
    frames = yaml.safe_load((recording / "index.yaml").read_text())["frames"]
    assert len(frames) == sim["wrist_recording"]["frames"] == len(sim["captures"]) >= 3  # survey and checks
    assert all(len(f["X_TC"]) == 16 and f.get("depth") for f in frames)
    ur_host = fresh_host()
    with FakeUr(ur_host, q0=Q_START + 0.005) as ur, FakeDynamixel(ids=(1, 2), positions=(1024, 2048)) as bus:
        dry = hardware("--scenario_text", overrides(scene, ur_host, bus.port, recording), "--dry-run", timeout=90)
        print(dry.stdout[-1500:], dry.stderr[-1500:])
        assert dry.returncode == 0, dry.stderr
        assert "first trajectory: survey overview" in dry.stdout and "dry run: nothing moved" in dry.stdout
        assert ur.call("state")["servo_count"] == 0
        result = hardware("--scenario_text", overrides(scene, ur_host, bus.port, recording), "--out",
                          str(tmp_path / "hw"))
        print(result.stdout[-4000:], result.stderr[-2000:])
        assert result.returncode == 0, result.stderr
        state = ur.call("state")
        servo = bus.call("state")
    report = json.loads((tmp_path / "hw" / "report.json").read_text())
    # The planner went through its states, as in the simulation, to DONE.
    states = [e["state"] for e in report["state_timeline"]]
    assert states[-1] == "DONE" and report["success"] and report["station"] == "hardware"
    for name in ("SURVEY_BLOCKS", "PLAN", "EXECUTE", "VERIFY"):
        assert name in states, states
    assert [e["state"] for e in sim["state_timeline"]] == states  # the same storyline as the recording
    assert report["moves"] == sim["moves"] == 2 and len(report["build_checks"]) == len(sim["build_checks"])
    assert len(report["captures"]) == len(sim["captures"])
    for seen, recorded in zip(report["captures"], sim["captures"]):  # the same blocks detected from the frames
        assert [b["piece"] for b in seen["blocks"]] == [b["piece"] for b in recorded["blocks"]]
    # The arm followed the streamed trajectories: the emulator's joints swept the range of the
    # planned motions (as the report has them) and came back to the start.
    arm = report["hardware"]["arm"]
    assert state["servo_count"] >= arm["commands_sent"] > 0.5 * 125 * report["simulated_assembly_time_s"]
    print(f"held through {arm['holds']} pauses ({arm['held_s']:.2f} s); "
          f"{report['hardware']['pauses_cut_from_pacing']} cut from the pacing")
    assert not any("watchdog" in e for e in state["events"]), state["events"]
    assert state["events"][-1] == "program stopped: stopScript"
    assert np.abs(np.array(state["q"]) - (Q_START + 0.005)).max() < 0.01
    span = np.array(state["q_max"]) - np.array(state["q_min"])
    assert span.max() > 0.5, span  # it went out to the blocks and the build
    fingers = servo["motors"]["1"]["goal_range"]
    assert fingers[1] > 1024 + 0.5 * (3072 - 1024), fingers  # the fingers closed on the blocks


def test_no_matching_frames_is_a_clean_halt_and_a_bad_folder_one_line(vl, tmp_path):
    from soma_drake.station.hardware.cameras import write_replay_folder

    scene, _, _ = vl
    # Frames recorded somewhere else: the survey sees blank images, the planner fails, the arm goes home.
    far = np.eye(4)
    far[:3, 3] = [2.0, 2.0, 2.0]
    elsewhere = write_replay_folder(tmp_path / "elsewhere", [{"t": 0.0, "depth": np.full((480, 640), 0.3, np.float32),
                                                              "X_TC": far}], width=640, height=480)
    ur_host = fresh_host()
    with FakeUr(ur_host, q0=Q_START) as ur, FakeDynamixel(ids=(1, 2), positions=(1024, 2048)) as bus:
        result = hardware("--scenario_text", overrides(scene, ur_host, bus.port, elsewhere), "--out",
                          str(tmp_path / "hw"), "--max_time", "60", timeout=120)
        print(result.stdout[-2000:], result.stderr[-2000:])
        assert result.returncode == 1
        last = result.stderr.strip().splitlines()[-1]
        assert last.startswith("python -m soma_drake.hardware: planner FAILED: survey: blocks") and \
            "not detected" in last, last
        state = ur.call("state")
        assert state["servo_count"] > 0 and np.abs(np.array(state["q"]) - Q_START).max() < 0.01  # home again
        assert state["events"][-1] == "program stopped: stopScript"
        # A folder that is not a replay folder: one line, exit 2, before anything moves.
        result = hardware("--scenario_text", overrides(scene, ur_host, bus.port, tmp_path / "missing"),
                          "--out", str(tmp_path / "hw2"), timeout=60)
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
        assert "model_drivers.cam_wrist.folder" in result.stderr and "no such folder" in result.stderr
        n = ur.call("state")["servo_count"]
        assert n == state["servo_count"]  # nothing more was sent
    report = json.loads((tmp_path / "hw" / "report.json").read_text())
    assert report["planner_state"] == "FAILED" and not report["success"]


def test_a_protective_stop_during_the_closed_loop_is_one_line_and_exit_1(vl, tmp_path):
    scene, recording, _ = vl
    ur_host = fresh_host()
    with FakeUr(ur_host, q0=Q_START) as ur, FakeDynamixel(ids=(1, 2), positions=(1024, 2048)) as bus:
        proc = subprocess.Popen([sys.executable, "-m", "soma_drake.hardware", "--scenario", HARDWARE,
                                 "--scenario_name", "replay", "--scenario_text",
                                 overrides(scene, ur_host, bus.port, recording), "--out", str(tmp_path / "hw")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            ur.call("wait_servo", n=150, timeout=60.0)  # the survey's first move is streaming
            ur.call("protective_stop")
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        lines = err.strip().splitlines()
        print(lines[-3:])
        assert proc.returncode == 1
        assert lines[-1].startswith("python -m soma_drake.hardware: UR at") and lines[-1].endswith("protective stop")
        state = ur.call("state")
        assert state["safety_mode"] == 3 and max(abs(v) for v in state["qd"]) == 0.0
    report = json.loads((tmp_path / "hw" / "report.json").read_text())
    assert report["halted"].endswith("protective stop") and not report["success"]
