"""DetectionLog: a LeafSystem that keeps every wrist-camera capture of a closed-loop run.

The planner asks `TriggeredPerception` for a capture by a new `CaptureRequest.serial`; the
perception answers on `detections` and says which request they answer on `capture_done`.
Neither keeps a history (the perception holds the last fused views, the planner the
layout it plans with), and the report needs one: when each view was taken and answered
(perception time in the time split) and what it saw (the detected outlines in the Meshcat
replay). This system watches the three signals in a periodic update, the planner's and the
perception's period, and keeps one `Capture` per request in its abstract state; it changes
nothing in the loop.

Timing: all periodic updates of one time see the state before any of them, so the log
sees a new request at the update the perception captures it (`t_capture`, the time the
image was taken) and the answer at the update the planner reads it (`t_done`).
"""

from __future__ import annotations

import dataclasses as dc
import math

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from soma_drake.perception.results import Detections


@dc.dataclass(frozen=True)
class Capture:
    """One wrist-camera capture: the request's serial and name (the planner's: "overview",
    "closeup_V", "look V", ...), the simulation times the image was taken and the
    detections were available (nan while pending), and what they held."""

    serial: int
    name: str
    t_capture: float
    t_done: float = math.nan
    detections: Detections = Detections()

    def __deepcopy__(self, memo):  # a frozen value: shared, not copied, when Drake clones the state
        return self

    @property
    def done(self) -> bool:
        return not math.isnan(self.t_done)

    def to_json(self) -> dict:
        return {"serial": self.serial, "name": self.name, "t_capture_s": self.t_capture,
                "t_done_s": self.t_done if self.done else None,
                "blocks": [{"piece": b.piece, "label": b.label, "x": b.x, "y": b.y, "yaw": b.yaw,
                            "confidence": b.confidence, "ambiguous": b.ambiguous} for b in self.detections.blocks],
                "issues": [{"kind": i.kind, "message": i.message} for i in self.detections.issues]}


class DetectionLog(LeafSystem):
    """Logs the captures of a `TriggeredPerception` (see the module docstring).

    Inputs: `capture` (the planner's CaptureRequest), `capture_done` (int) and `detections`
    (Detections), both from the perception. `captures(context)` returns the log."""

    def __init__(self, period: float = 0.02):
        super().__init__()
        from soma_drake.systems.triggered_perception import CaptureRequest

        self._request = self.DeclareAbstractInputPort("capture", AbstractValue.Make(CaptureRequest()))
        self._done = self.DeclareAbstractInputPort("capture_done", AbstractValue.Make(0))
        self._detections = self.DeclareAbstractInputPort("detections", AbstractValue.Make(Detections()))
        self._log = self.DeclareAbstractState(AbstractValue.Make(()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def captures(self, context) -> tuple[Capture, ...]:
        """Every capture asked for so far, in order (from this system's own context)."""
        return context.get_abstract_state(self._log).get_value()

    def _update(self, context, state):
        log = list(self.captures(context))
        t = context.get_time()
        changed = False
        request = self._request.Eval(context)
        if request.serial > (log[-1].serial if log else 0):
            log.append(Capture(int(request.serial), request.name, t))
            changed = True
        done = self._done.Eval(context)
        for i in range(len(log) - 1, -1, -1):
            if log[i].serial == done and not log[i].done:
                log[i] = dc.replace(log[i], t_done=t, detections=self._detections.Eval(context))
                changed = True
                break
        if changed:
            state.get_mutable_abstract_state(self._log).set_value(tuple(log))
        return EventStatus.Succeeded()


__all__ = ["Capture", "DetectionLog"]
