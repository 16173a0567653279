"""The Robotiq 2F-85 driver system against the URCap socket emulator (its own process)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from emulators import fresh_host
from emulators.fake_robotiq import FakeRobotiq
from soma_drake.core.grippers import gripper_config
from soma_drake.errors import ConfigError, DriverError
from soma_drake.station.hardware.configs import Robotiq2f85Driver
from soma_drake.station.hardware.robotiq_driver import RobotiqSystem

GRIPPER = gripper_config("1dof")


def gripper_loop(host, port, opening_traj, **config):
    builder = DiagramBuilder()
    driver = builder.AddSystem(RobotiqSystem(Robotiq2f85Driver(host=host, port=port, **config), GRIPPER))
    source = builder.AddSystem(TrajectorySource(opening_traj))
    builder.Connect(source.get_output_port(), driver.GetInputPort("position"))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    return simulator, driver


def step(t_switch, before, after):
    return PiecewisePolynomial.ZeroOrderHold([0.0, t_switch, t_switch + 100.0], np.array([[before, after, after]]))


def test_fingers_move_at_a_finite_speed_and_stop_on_the_object():
    with FakeRobotiq(fresh_host(), 63352, object_width=0.050) as fake:
        simulator, driver = gripper_loop(fake.host, fake.port, step(0.1, 0.085, 0.0), speed=0)  # 20 mm/s
        try:
            simulator.Initialize()
            assert fake.call("state")["STA"] == 3  # activated at initialization
            simulator.AdvanceTo(0.6)
            context = driver.GetMyContextFromRoot(simulator.get_context())
            opening, rate = driver.GetOutputPort("state_measured").Eval(context)
            # 0.5 s at 20 mm/s: about 10 mm closed, closing at about 20 mm/s. The emulator runs on
            # the wall clock and the rate is a difference of two readings, so a loaded machine
            # widens both: the test is that the fingers move at a finite speed, not at once.
            assert 0.065 < opening < 0.082 and -0.05 < rate < -0.005
            simulator.AdvanceTo(2.3)
            opening, rate = driver.GetOutputPort("state_measured").Eval(context)
            status = driver.GetOutputPort("status").Eval(context)
            print(f"stopped at {opening * 1e3:.1f} mm on the 50 mm object; status {status}")
            assert abs(opening - 0.050) < 0.0005 and rate == 0.0
            assert status.object_detected and not status.halted
            assert driver.GetOutputPort("force_measured").Eval(context)[0] > 0.0
        finally:
            driver.close()


@pytest.mark.parametrize("fault, expect", [
    ("fault", "gripper fault 0x0E: overcurrent"),
    ("mute", "no answer in 0.2 s"),
    ("drop", "connection|closed"),
])
def test_a_gripper_fault_is_a_clean_halt(fault, expect):
    with FakeRobotiq(fresh_host(), 63352) as fake:
        simulator, driver = gripper_loop(fake.host, fake.port, step(0.1, 0.085, 0.0), timeout=0.2)
        try:
            simulator.Initialize()
            simulator.AdvanceTo(0.3)
            fake.call(fault)
            t0 = time.monotonic()
            with pytest.raises(DriverError, match=expect):
                simulator.AdvanceTo(3.0)
            context = driver.GetMyContextFromRoot(simulator.get_context())
            status = driver.GetOutputPort("status").Eval(context)
            print(f"{fault}: halted in {time.monotonic() - t0:.2f} s at t = {context.get_time():.2f}: {status.error}")
            assert status.halted and context.get_time() < 1.0
        finally:
            driver.close()


def test_a_wrong_port_is_one_clear_error():
    with FakeRobotiq(fresh_host(), 63352) as fake:
        driver = RobotiqSystem(Robotiq2f85Driver(host=fake.host, port=63353, timeout=0.5), GRIPPER)
        with pytest.raises(DriverError, match=r"Robotiq at 127\.0\.0\.\d+:63353: cannot connect .* port right"):
            driver.connect()


def test_bad_config_values_name_the_field():
    with pytest.raises(ConfigError, match=r"model_drivers.gripper.speed must be 0..255, got 300"):
        RobotiqSystem(Robotiq2f85Driver(host="127.0.0.3", speed=300), GRIPPER)
