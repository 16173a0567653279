"""Status values the gripper and camera driver systems put on their `status` ports."""

from __future__ import annotations

import dataclasses as dc
import logging

from soma_drake.errors import DriverError

log = logging.getLogger(__name__)


@dc.dataclass(frozen=True)
class GripperStatus:
    """What a gripper driver knows of its device."""

    connected: bool = False
    object_detected: bool = False  # the fingers stopped on something
    halted: bool = False
    commands_sent: int = 0
    missed_reads: int = 0  # status reads in a row that got no answer (tolerated up to a limit)
    error: str = ""

    def __deepcopy__(self, memo):
        return self


def stop_if_halted(status: GripperStatus, where: str, raise_on_halt: bool) -> bool:
    """True when a gripper driver has halted and its update must do nothing; with
    `raise_on_halt` the halt is a DriverError naming the device instead."""
    if status.halted and raise_on_halt:
        raise DriverError(f"{where}: halted: {status.error}")
    return status.halted


def halted_on(state, fault: str, where: str):
    """A driver's state (a dataclass with a `status` GripperStatus) halted on `fault`, logged;
    unchanged when there is no fault."""
    if not fault:
        return state
    log.error("%s: halted: %s", where, fault)
    return dc.replace(state, status=dc.replace(state.status, halted=True, error=fault))


@dc.dataclass(frozen=True)
class CameraStatus:
    """The camera's latest frame: its number, capture time and age at the last update.

    `late` is True while the newest frame is older than the driver's max_frame_age
    (perception should not trust the images then); `frames` counts frames received."""

    connected: bool = False
    frames: int = 0
    frame_index: int = -1  # the replay camera's index entry on the outputs (-1 live, none or blank)
    cursor: int = -1  # the replay camera's last index entry served (-1 none yet)
    t_frame: float = -1.0  # capture time of the frame on the outputs, s (station clock)
    age: float = float("inf")  # s, at the last update
    late: bool = True
    error: str = ""

    def __deepcopy__(self, memo):
        return self
