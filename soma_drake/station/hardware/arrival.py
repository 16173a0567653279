"""ArrivalGate: on hardware a motion is done when the robot has arrived, not when it was sent.

The MotionController reports `done` once the last command of its schedule has been sent;
the real arm trails its commands (the servo's lookahead, ~0.1 s at speed). The planner
captures a wrist view as soon as the controller is done, so on hardware it would see (and
locate) the camera before the arm stood still. This gate passes the controller's status
on to the planner with `done` held False until the measured joints are within
`position_tolerance` of the command and slower than `speed_tolerance`, or until
`max_wait` s have passed since the controller was done (a robot that never arrives must
not hang the loop: the planner goes on and its checks see what is there).

inputs   controller_status (ControllerStatus), commanded (n,) the controller's arm command,
         measured (n,) and velocity (n,) the station's measured arm joints and speeds
output   status (ControllerStatus)
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from soma_drake.systems.controller import _idle_status


class ArrivalGate(LeafSystem):
    """See the module docstring."""

    def __init__(self, n: int = 6, *, position_tolerance: float = 0.002, speed_tolerance: float = 0.01,
                 max_wait: float = 2.0, period: float = 0.01):
        super().__init__()
        self.tolerance = (float(position_tolerance), float(speed_tolerance))
        self.max_wait = float(max_wait)
        self._status = self.DeclareAbstractInputPort("controller_status", AbstractValue.Make(_idle_status()))
        self._commanded = self.DeclareVectorInputPort("commanded", n)
        self._measured = self.DeclareVectorInputPort("measured", n)
        self._velocity = self.DeclareVectorInputPort("velocity", n)
        self._since = self.DeclareDiscreteState([-1.0])  # when the controller became done (-1: not done)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(_idle_status()), self._calc)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        since = context.get_discrete_state(self._since).get_value()[0]
        done = self._status.Eval(context).done
        value = (since if since >= 0 else context.get_time()) if done else -1.0
        discrete_state.get_mutable_vector(self._since).SetFromVector([value])
        return EventStatus.Succeeded()

    def arrived(self, context) -> bool:
        """The measured joints are at the command and (nearly) still."""
        error = np.abs(self._commanded.Eval(context) - self._measured.Eval(context)).max()
        return bool(error <= self.tolerance[0] and np.abs(self._velocity.Eval(context)).max() <= self.tolerance[1])

    def _calc(self, context, output):
        status = self._status.Eval(context)
        if status.done and not self.arrived(context):
            since = context.get_discrete_state(self._since).get_value()[0]
            if since < 0 or context.get_time() - since < self.max_wait:
                status = dc.replace(status, done=False)
        output.set_value(status)


__all__ = ["ArrivalGate"]
