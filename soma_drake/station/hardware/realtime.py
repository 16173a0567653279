"""Real-time pacing of a Simulator that drives hardware, across pauses of the diagram.

Drake's Simulator paces a run at `target_realtime_rate` by sleeping when it is ahead of
wall time; when it falls behind (an update that plans or perceives for seconds) it runs
as fast as it can until it has caught up. On hardware that would play the next seconds of
a trajectory at full speed. `realtime_monitor` wraps a simulator monitor so that, once
the simulation is more than `max_lag` s behind wall time, the simulator's real-time
reference is reset (`Simulator.ResetStatistics`): the pause is cut out of the schedule
and the run goes on at real time from where it was. (The arm driver holds the arm
during the pause: see ur_rtde_driver.)
"""

from __future__ import annotations

import logging
import time

from pydrake.systems.framework import EventStatus

log = logging.getLogger(__name__)

#: How far behind wall time a hardware run may fall before the pause is cut out, s.
MAX_LAG = 0.05


class RealtimeGuard:
    """A simulator monitor (`simulator.set_monitor(guard)`); `inner` is called first and
    its status returned. `pauses` counts the pauses cut out, `paused_s` their total."""

    def __init__(self, simulator, inner=None, max_lag: float = MAX_LAG):
        self._simulator = simulator
        self._inner = inner
        self._max_lag = float(max_lag)
        self._ref = (time.monotonic(), simulator.get_context().get_time())  # (wall, sim) pacing counts from
        self.pauses = 0
        self.paused_s = 0.0

    def __call__(self, context):
        status = self._inner(context) if self._inner is not None else EventStatus.DidNothing()
        now, t = time.monotonic(), context.get_time()
        rate = self._simulator.get_target_realtime_rate() or 1.0
        lag = (now - self._ref[0]) - (t - self._ref[1]) / rate
        if lag > self._max_lag:
            self.pauses += 1
            self.paused_s += lag
            log.info("simulation %.2f s behind real time at t = %.3f s (a pause): pacing restarts", lag, t)
            self._simulator.ResetStatistics()
            self._ref = (now, t)
        return status


def realtime_monitor(simulator, inner=None, max_lag: float = MAX_LAG) -> RealtimeGuard:
    """Installs a RealtimeGuard around `inner` (e.g. a progress monitor) on `simulator`
    and returns it."""
    guard = RealtimeGuard(simulator, inner, max_lag)
    simulator.set_monitor(guard)
    return guard


__all__ = ["RealtimeGuard", "realtime_monitor", "MAX_LAG"]
