"""The real-time mode (``mpc.realtime: true``): a step that overruns the sampling period is late.

The simulation waits for every solve; a vehicle does not.  :class:`Realtime` wraps the outermost
controller (the supervisor, or the route guidance around it) and times each of its steps.  When a
step's controller time exceeds Ts, its input would not have been ready at the start of the
period, so the stored plan's next input is applied instead (the input the previous plan held for
this time: plan.U[j] after j steps since that plan was made), as a vehicle would, and the step is
marked ``late`` in its :class:`~vk.control.info.StepInfo`.  The late step's plan is still stored:
it is ready before the next period (an overrun shorter than Ts), so the next on-time step, or the
next late one, plays from it.  Without a stored plan (a first step that is late), the late input
itself is applied (nothing else exists) and the step is still marked late.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from vk.control.info import StepInfo
from vk.geometry.boxes import ObstacleSet

__all__ = ["Realtime"]

_clock = time.perf_counter  # the default clock (a module attribute: a test may script it)


class Realtime:
    """``step(x, obstacles) -> (u, StepInfo)`` of ``inner`` with the sampling period ``ts`` (s) as its deadline.

    ``clock``: seconds, monotonic (default :func:`time.perf_counter`; a test's scripted clock).
    """

    def __init__(self, inner, ts: float, clock=None):
        self.inner, self.ts_ms, self.clock = inner, ts * 1e3, clock or _clock
        self.late_steps = 0
        self._inputs: np.ndarray | None = None
        self._j = 0

    def __getattr__(self, name):  # the wrapped controller's interface (mpc, plans, route, ...)
        if name in ("inner", "clock"):
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self) -> None:
        self._inputs, self._j, self.late_steps = None, 0, 0
        reset = getattr(self.inner, "reset", None)
        if reset is not None:
            reset()

    def prepare(self, x: np.ndarray, obstacles: ObstacleSet):
        """The cold start before the loop (not timed against the deadline); its plan is the first stored one."""
        self._inputs, self._j, self.late_steps = None, 0, 0
        prepare = getattr(self.inner, "prepare", None)
        plan = prepare(x, obstacles) if prepare is not None else None
        U = getattr(plan, "U", None)
        if getattr(plan, "feasible", False) and U is not None and np.all(np.isfinite(U)):
            self._inputs, self._j = np.asarray(U), 0
        return plan

    def step(self, x: np.ndarray, obstacles: ObstacleSet) -> tuple[np.ndarray, StepInfo]:
        t0 = self.clock()
        u, info = self.inner.step(x, obstacles)
        elapsed = (self.clock() - t0) * 1e3
        late = elapsed > self.ts_ms
        if late:
            self.late_steps += 1
            if self._inputs is not None and self._j < len(self._inputs):
                u = self._inputs[self._j]
            info = replace(info, late=True)
        if info.inputs is not None and np.all(np.isfinite(info.inputs)):
            self._inputs, self._j = np.asarray(info.inputs), 1  # this plan's input 1 is for the next period
        else:
            self._j += 1
        return u, info
