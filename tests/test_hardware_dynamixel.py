"""The 2-DOF gripper's Dynamixel driver through dynamixel_sdk against a Protocol 2.0 emulator on a pty."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("dynamixel_sdk")

from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource  # noqa: E402
from pydrake.trajectories import PiecewisePolynomial  # noqa: E402

from emulators.fake_dynamixel import FakeDynamixel, crc16  # noqa: E402
from soma_drake.core.grippers import gripper_config  # noqa: E402
from soma_drake.errors import ConfigError, DriverError  # noqa: E402
from soma_drake.station.hardware.configs import DynamixelGripperDriver  # noqa: E402
from soma_drake.station.hardware.dynamixel_driver import DynamixelGripperSystem  # noqa: E402

GRIPPER = gripper_config("2dof")


def test_the_emulator_crc_matches_the_protocol_reference():
    # ROBOTIS e-Manual, Protocol 2.0: PING to id 1 is FF FF FD 00 01 03 00 01 19 4E
    assert crc16(bytes([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01])) == 0x4E19


def gripper_loop(port, opening_traj, tilt, **config):
    builder = DiagramBuilder()
    driver = builder.AddSystem(DynamixelGripperSystem(DynamixelGripperDriver(port=port, **config), GRIPPER))
    opening = builder.AddSystem(TrajectorySource(opening_traj))
    builder.Connect(opening.get_output_port(), driver.GetInputPort("position"))
    builder.Connect(builder.AddSystem(ConstantVectorSource([tilt])).get_output_port(), driver.GetInputPort("tilt"))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    return simulator, driver


def test_fingers_and_tilt_follow_through_dynamixel_sdk():
    with FakeDynamixel(ids=(1, 2), positions=(1024, 2048), object_tick=2500) as bus:
        closed = GRIPPER.min_opening
        traj = PiecewisePolynomial.ZeroOrderHold([0.0, 0.2, 100.0], np.array([[GRIPPER.max_opening, closed, closed]]))
        simulator, driver = gripper_loop(bus.port, traj, 0.5, profile_velocity=400)
        try:
            simulator.Initialize()
            simulator.AdvanceTo(2.0)
            context = driver.GetMyContextFromRoot(simulator.get_context())
            opening = driver.GetOutputPort("state_measured").Eval(context)[0]
            tilt = driver.GetOutputPort("tilt_state_measured").Eval(context)[0]
            status = driver.GetOutputPort("status").Eval(context)
            state = bus.call("state")
            expect_open = driver.opening_of(2500)
            print(f"fingers stopped at {opening * 1e3:.1f} mm (object at {expect_open * 1e3:.1f} mm), tilt {tilt:.3f} "
                  f"rad; {state['packets']} packets, {state['crc_errors']} CRC errors")
            assert state["motors"]["1"]["position"] == 2500 and state["motors"]["1"]["torque"] == 1
            assert abs(opening - expect_open) < 1e-6 and status.object_detected
            assert abs(tilt - 0.5) < 2 * math.pi / 4096 and state["motors"]["2"]["goal"] == driver.tilt_tick(0.5)
            assert state["crc_errors"] == 0 and state["motors"]["1"]["profile_velocity"] == 400
            assert driver.GetOutputPort("force_measured").Eval(context)[0] > 0
        finally:
            driver.close()


@pytest.mark.parametrize("fault, expect", [("overload", "servo id 1 hardware error: overload"),
                                           ("mute", "no status packet|There is no status packet")])
def test_a_servo_fault_is_a_clean_halt(fault, expect):
    with FakeDynamixel() as bus:
        traj = PiecewisePolynomial.ZeroOrderHold([0.0, 100.0], np.array([[0.05, 0.05]]))
        simulator, driver = gripper_loop(bus.port, traj, 0.0)
        try:
            simulator.Initialize()
            simulator.AdvanceTo(0.2)
            bus.call(fault)
            with pytest.raises(DriverError, match=expect):
                simulator.AdvanceTo(2.0)
            context = driver.GetMyContextFromRoot(simulator.get_context())
            status = driver.GetOutputPort("status").Eval(context)
            print(f"{fault}: halted at t = {context.get_time():.2f}: {status.error}")
            assert status.halted and context.get_time() < 0.5
        finally:
            driver.close()


def test_a_few_lost_answers_are_ridden_out_and_a_mute_bus_halts(caplog):
    # A serial bus loses a status packet now and then: up to max_missed_reads updates in a
    # row keep the last reading; the driver goes on, and halts only when the servos stay mute.
    with FakeDynamixel() as bus:
        traj = PiecewisePolynomial.ZeroOrderHold([0.0, 100.0], np.array([[0.05, 0.05]]))
        simulator, driver = gripper_loop(bus.port, traj, 0.0)
        try:
            simulator.Initialize()
            simulator.AdvanceTo(0.2)
            bus.call("drop", count=2)
            simulator.AdvanceTo(0.6)
            context = driver.GetMyContextFromRoot(simulator.get_context())
            status = driver.GetOutputPort("status").Eval(context)
            assert not status.halted and status.missed_reads == 0 and status.error == ""
            assert "missed 1 of 3 allowed" in caplog.text  # the lost answers were noticed
            bus.call("drop", count=1000)
            with pytest.raises(DriverError, match=r"sync read: .*\(4 updates in a row\)"):
                simulator.AdvanceTo(2.0)
        finally:
            driver.close()


def test_a_missing_servo_or_port_is_one_clear_error():
    with FakeDynamixel(ids=(1,)) as bus:
        driver = DynamixelGripperSystem(DynamixelGripperDriver(port=bus.port, motor_ids=[1, 7]), GRIPPER)
        with pytest.raises(DriverError, match=r"no tilt servo with id 7 answers"):
            driver.connect()
    driver = DynamixelGripperSystem(DynamixelGripperDriver(port="/dev/does-not-exist"), GRIPPER)
    with pytest.raises(DriverError, match=r"Dynamixel servos on /dev/does-not-exist .* cannot open the port"):
        driver.connect()
    with pytest.raises(ConfigError, match="motor_ids must be two different ids"):
        DynamixelGripperSystem(DynamixelGripperDriver(motor_ids=[1, 1]), GRIPPER)
