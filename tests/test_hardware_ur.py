"""The UR5e driver system against the fake UR controller, with the real ur_rtde client on the wire.

Each test starts `tests/emulators/fake_ur.py` in a process of its own on a fresh 127.0.0.x
address (ur_rtde's ports are fixed: 29999, 30003, 30004), runs a Drake simulation at real
time that streams servoJ through `UrRtdeSystem`, and checks what the robot did.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rtde_control")

from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import TrajectorySource  # noqa: E402
from pydrake.trajectories import PiecewisePolynomial  # noqa: E402

from emulators import fresh_host  # noqa: E402
from emulators.fake_ur import FakeUr  # noqa: E402
from soma_drake.errors import DriverError  # noqa: E402
from soma_drake.station.hardware.configs import UrRtdeDriver  # noqa: E402
from soma_drake.station.hardware.ur_rtde_driver import UrRtdeSystem  # noqa: E402

Q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
DQ = np.array([0.4, -0.2, 0.2, 0.1, 0.3, -0.3])


@pytest.fixture
def fake_ur():
    ur = FakeUr(fresh_host(), q0=Q0)
    yield ur
    ur.close()


def rest_to_rest(q0, q1, duration):
    zero = np.zeros((6, 1))
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives([0.0, duration], np.c_[q0, q1], zero, zero)


def arm_loop(host: str, traj, **config):
    """A diagram: trajectory source -> UrRtdeSystem; returns (simulator, driver)."""
    builder = DiagramBuilder()
    driver = builder.AddSystem(UrRtdeSystem(UrRtdeDriver(host=host, frequency=125.0, **config), Q0))
    source = builder.AddSystem(TrajectorySource(traj))
    builder.Connect(source.get_output_port(), driver.GetInputPort("position"))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    return simulator, driver


def test_streams_a_trajectory_and_reads_the_joints_back(fake_ur):
    q1 = Q0 + DQ
    simulator, driver = arm_loop(fake_ur.host, rest_to_rest(Q0, q1, 1.5))
    try:
        simulator.Initialize()
        simulator.AdvanceTo(0.75)
        context = driver.GetMyContextFromRoot(simulator.get_context())
        robot = fake_ur.call("state")
        measured = driver.GetOutputPort("position_measured").Eval(context)
        # mid-way the robot is moving and the driver's reading is at most a few ticks old
        assert np.abs(np.array(robot["q"]) - Q0).max() > 0.1
        assert np.abs(measured - np.array(robot["q"])).max() < 0.05
        assert robot["watchdog_freq"] == 10.0  # strict while the command moves
        simulator.AdvanceTo(2.0)
        status = driver.status(context)
        assert not status.halted and status.error == ""
        assert status.commands_sent >= 0.9 * 2.0 * 125
        robot = fake_ur.call("state")
        print(f"final joint error {np.abs(np.array(robot['q']) - q1).max():.2e} rad after "
              f"{status.commands_sent} servoJ commands")
        assert np.abs(np.array(robot["q"]) - q1).max() < 1e-3
        assert np.abs(driver.GetOutputPort("position_measured").Eval(context) - q1).max() < 1e-3
        assert robot["watchdog_freq"] == 0.2 and robot["payload"] == 1.0  # relaxed once the command rests
    finally:
        driver.close()
    events = fake_ur.call("state")["events"]
    assert events[0].startswith("script started") and events[-1] == "program stopped: stopScript"


@pytest.mark.parametrize("fault, expect", [
    ("protective_stop", "protective stop"),
    ("emergency_stop", "emergency stop"),
    ("drop", "lost the connection"),
    ("stall", "no new data from the robot"),
])
def test_a_fault_mid_trajectory_is_a_clean_halt(fake_ur, fault, expect):
    simulator, driver = arm_loop(fake_ur.host, rest_to_rest(Q0, Q0 + DQ, 2.0))
    try:
        simulator.Initialize()
        simulator.AdvanceTo(0.5)
        fake_ur.call(fault, seconds=1.0)  # a stall shorter than ur_rtde's own 2.5 s timeout
        t0 = time.monotonic()
        with pytest.raises(DriverError, match=expect) as error:
            simulator.AdvanceTo(3.0)
        took = time.monotonic() - t0
        context = driver.GetMyContextFromRoot(simulator.get_context())
        status = driver.status(context)
        print(f"{fault}: halted {took:.2f} s after the fault at t = {context.get_time():.3f}: {error.value}")
        assert status.halted and expect in status.error
        assert context.get_time() < 1.5  # halted, not played on
        assert "\n" not in str(error.value)
    finally:
        driver.close()
    if fault != "drop":
        robot = fake_ur.call("state")
        assert np.abs(robot["qd"]).max() < 1e-9  # the arm stands still


def test_a_command_over_the_speed_limit_is_refused_before_it_is_sent(fake_ur):
    slow = [0.2] * 6  # rad/s: the 0.4 rad base move in 1 s needs 0.6 rad/s at its peak
    simulator, driver = arm_loop(fake_ur.host, rest_to_rest(Q0, Q0 + DQ, 1.0), joint_velocity=slow)
    try:
        simulator.Initialize()
        with pytest.raises(DriverError, match="refused: command joint 1 moves at .* above its limit 0.200"):
            simulator.AdvanceTo(1.0)
        sent = driver.status(driver.GetMyContextFromRoot(simulator.get_context())).commands_sent
    finally:
        driver.close()
    robot = fake_ur.call("state")
    assert robot["servo_count"] == sent  # nothing was sent after the refusal


def test_the_robot_watchdog_stops_the_script_when_commands_stop(fake_ur):
    # max_hold 0.01 s: the driver's hold ends at once, as for a process hung for longer than max_hold
    simulator, driver = arm_loop(fake_ur.host, rest_to_rest(Q0, Q0 + DQ, 2.0), watchdog_frequency=20.0,
                                 max_hold=0.01)
    try:
        simulator.Initialize()
        simulator.AdvanceTo(0.3)
        time.sleep(0.3)  # the application stalls mid-motion: no servoJ for 0.3 s > 1 / 20 Hz
        assert fake_ur.call("state")["runtime_state"] == 1  # STOPPED by the watchdog
        with pytest.raises(DriverError, match="control script is not running"):
            simulator.AdvanceTo(1.0)
    finally:
        driver.close()
    assert any("RTDE watchdog" in e for e in fake_ur.call("state")["events"])


def _pause(simulator, driver, fake_ur, seconds: float):
    """The diagram pauses for `seconds` of wall time (an update that plans), then goes on
    at real time (the closed loop's RealtimeGuard cuts the pause out of the pacing)."""
    from soma_drake.station.hardware.realtime import realtime_monitor

    guard = realtime_monitor(simulator)
    before = fake_ur.call("state")
    time.sleep(seconds)
    during = fake_ur.call("state")
    return guard, before, during


def test_a_pause_at_rest_is_held_through_and_the_stream_resumes(fake_ur):
    q1 = Q0 + DQ
    simulator, driver = arm_loop(fake_ur.host, rest_to_rest(Q0, q1, 1.0), watchdog_frequency=10.0)
    try:
        simulator.Initialize()
        simulator.AdvanceTo(1.2)  # the arm has arrived; the command stands still
        guard, before, during = _pause(simulator, driver, fake_ur, 1.5)  # 15 watchdog periods
        print(f"during the pause: runtime state {during['runtime_state']}, watchdog {during['watchdog_freq']} Hz, "
              f"{during['servo_count'] - before['servo_count']} servoJ held")
        assert during["runtime_state"] == 2 and during["watchdog_freq"] == 0.2  # PLAYING, relaxed at rest
        assert during["servo_count"] - before["servo_count"] > 0.5 * 125 * 1.5  # the hold thread streamed
        assert np.abs(np.array(during["q"]) - q1).max() < 1e-3  # standing at the command
        simulator.AdvanceTo(2.0)
        assert guard.pauses == 1  # the pause was cut out of the pacing: no catch-up sprint after it
        status = driver.status(driver.GetMyContextFromRoot(simulator.get_context()))
        assert not status.halted and status.holds == 1 and status.held_s > 0
    finally:
        driver.close()
    assert not any("watchdog" in e for e in fake_ur.call("state")["events"])


def test_a_pause_mid_motion_is_held_and_a_protective_stop_in_a_pause_halts_at_resume(fake_ur):
    simulator, driver = arm_loop(fake_ur.host, rest_to_rest(Q0, Q0 + DQ, 2.0), watchdog_frequency=10.0)
    try:
        simulator.Initialize()
        simulator.AdvanceTo(0.6)  # moving: the strict watchdog, only the hold thread keeps the script
        before = fake_ur.call("state")
        time.sleep(0.6)
        during = fake_ur.call("state")
        assert before["watchdog_freq"] == 10.0 and during["runtime_state"] == 2, during["events"]
        fake_ur.call("protective_stop")
        time.sleep(0.2)
        with pytest.raises(DriverError, match="protective stop"):
            simulator.AdvanceTo(2.5)
        t = driver.GetMyContextFromRoot(simulator.get_context()).get_time()
        assert t < 0.65  # halted at the first updates after the pause, not played on
    finally:
        driver.close()
    assert np.abs(np.array(fake_ur.call("state")["qd"])).max() < 1e-9


def test_an_unreachable_host_is_one_clear_error():
    builder = DiagramBuilder()
    driver = UrRtdeSystem(UrRtdeDriver(host=fresh_host(), connect_timeout=1.0), Q0)
    t0 = time.monotonic()
    with pytest.raises(DriverError, match=r"cannot reach the UR at 127\.0\.0\.\d+ \(dashboard port 29999"):
        driver.connect()
    assert time.monotonic() - t0 < 5.0
    del builder
