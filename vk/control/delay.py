"""Input-delay compensation (``mpc.input_delay: d``): the controller plans from where its input will take effect.

A vehicle whose actuators apply each command d samples late (:class:`vk.config.PlantConfig` ``input_delay``)
is, to an MPC that does not know it, a model error that no margin covers: at 40 ms the closed loop goes unstable
(README, the mismatch sweep).  :class:`DelayCompensation` wraps the outermost controller (the supervisor, or the
route guidance around it) and, at every step, predicts the state d samples ahead with the controller's own model
and the d inputs already sent but not yet applied, then asks the controller for its input at that predicted
state.  With the true delay equal to d and an exact model the prediction is exact, and the delayed loop is the
undelayed one shifted by d samples.  Before the first command, the inputs not yet sent are taken as the model's
level hover input (a vehicle at rest); after it, as the first command (what a delayed actuator applies then,
:class:`vk.simulation.plant.Plant`).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from vk.geometry.boxes import ObstacleSet
from vk.model.dynamics import RigidBodyModel, discretize
from vk.model.equilibria import hover_input

__all__ = ["DelayCompensation"]


class DelayCompensation:
    """``step(x, obstacles) -> (u, StepInfo)`` of ``inner`` at the state predicted ``delay`` samples ahead.

    ``model``, ``ts``, ``substeps``: the controller's prediction model and sample (RK4, the input held).
    """

    def __init__(self, inner, model: RigidBodyModel, ts: float, delay: int, substeps: int = 1):
        if delay < 1:
            raise ValueError(f"delay must be >= 1 sample, got {delay}")
        self.inner, self.delay = inner, int(delay)
        self._f = discretize(model, ts, substeps, name="delay_prediction")
        self._hover = hover_input(model)
        self._sent: deque[np.ndarray] = deque(maxlen=self.delay)
        self._first: np.ndarray | None = None
        self.last_prediction: np.ndarray | None = None

    def __getattr__(self, name):  # the wrapped controller's interface (mpc, supervisor, plans, ...)
        if name in ("inner", "_f", "_sent"):
            raise AttributeError(name)
        return getattr(self.inner, name)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The state when the next command takes effect: x flown through the inputs still in the actuator's queue."""
        pad = self._hover if self._first is None else self._first
        queue = [pad] * (self.delay - len(self._sent)) + list(self._sent)
        xp = np.asarray(x, dtype=float)
        for u in queue:
            xp = np.asarray(self._f(xp, u)).ravel()
        return xp

    def reset(self) -> None:
        self._sent.clear()
        self._first = self.last_prediction = None
        reset = getattr(self.inner, "reset", None)
        if reset is not None:
            reset()

    def prepare(self, x: np.ndarray, obstacles: ObstacleSet):
        """The cold start at the state the first command will act on (the queue empty: the vehicle at rest)."""
        self._sent.clear()
        self._first = None
        prepare = getattr(self.inner, "prepare", None)
        return prepare(self.predict(x), obstacles) if prepare is not None else None

    def step(self, x: np.ndarray, obstacles: ObstacleSet):
        xp = self.predict(x)
        self.last_prediction = xp
        u, info = self.inner.step(xp, obstacles)
        u = np.asarray(u, dtype=float)
        if self._first is None:
            self._first = u.copy()
        self._sent.append(u.copy())
        return u, info
