"""Range-limited sensing: the controller knows only the obstacles it has sensed.

At every control step a :class:`Sensor` senses the cube p +- R around the vehicle's position p:
an obstacle whose interior meets that cube's interior is *sensed* (the whole obstacle becomes
known, as a mapped box).  Knowledge accumulates: the set the controller gets is the map of
everything sensed so far (a vehicle remembers what it has seen), so new regions are discovered
as the vehicle flies (the paper's "new regions are progressively discovered").  When nothing new
is sensed the very same :class:`~vk.geometry.boxes.ObstacleSet` object is returned: the MPC's
box cache and the route guidance's replanning key on its identity.

The plant and the collision check always use the true obstacles (:func:`vk.simulation.loop.fly`).

**The rule** (:func:`check_sensing`): the box must never reach into space that has not been
sensed, so the greedy box's initial box p +- ``box.half_width`` must lie inside the sensed cube
p +- R: half-width <= R (every axis).  Then every obstacle that meets the initial box has been
sensed at this step, and the box is obstacle-free among the true obstacles too; the abort plan
and the stored plan stay in such boxes.  A configuration with R < half-width is refused.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vk.config.eval import sensing_problem
from vk.geometry.boxes import Box, ObstacleSet

__all__ = ["Sensor", "check_sensing"]


def check_sensing(
    sensing_range: float | None, half_width: float | Sequence[float], where: str = "sensing.range"
) -> None:
    """Refuse a sensing range smaller than the box's initial half-width (the rule in the module docstring;
    :func:`vk.config.eval.sensing_problem` words it, for the configs too).

    ``where``: the name of the range's field in the message (e.g. ``sensing_ranges``).  None: everything is
    known, nothing to check.  Raises :class:`ValueError` naming both fields.
    """
    h = tuple(float(v) for v in np.atleast_1d(np.asarray(half_width, dtype=float)))
    problem = sensing_problem(sensing_range, h, where)
    if problem:
        raise ValueError(problem)


class Sensor:
    """The obstacles of ``world`` sensed within the cube p +- ``sensing_range``, accumulated (a map).

    ``half_width``: the box's initial half-width, checked against the range (:func:`check_sensing`).
    :meth:`sense` at each step returns the map so far; :meth:`reset` forgets it.
    """

    def __init__(self, world: ObstacleSet, sensing_range: float, half_width: float | Sequence[float] | None = None):
        if not (np.isfinite(sensing_range) and sensing_range > 0):
            raise ValueError(f"sensing.range must be a finite number > 0, got {sensing_range}")
        if half_width is not None:
            check_sensing(sensing_range, half_width)
        self.world, self.range = world, float(sensing_range)
        self.reset()

    def reset(self) -> None:
        """Forget the map (a new flight)."""
        self.known = np.zeros(len(self.world), dtype=bool)
        self._map = ObstacleSet(np.empty((0, 3)), np.empty((0, 3)))

    @property
    def map(self) -> ObstacleSet:
        """The obstacles sensed so far (the object :meth:`sense` last returned)."""
        return self._map

    def cube(self, position: Sequence[float]) -> Box:
        """The sensed cube p +- R."""
        return Box.around(np.asarray(position, dtype=float)[:3], self.range)

    def sense(self, position: Sequence[float], t: float = 0.0) -> ObstacleSet:
        """Sense at ``position``: the map of every obstacle sensed so far (the same object when nothing is new).

        Moving obstacles (``world.moving``): at time ``t`` (s after the world's origin) an obstacle is sensed where
        it is then, and the map holds every sensed obstacle where it is at ``t``, with its motion
        (:meth:`~vk.geometry.boxes.ObstacleSet.subset` of ``world.at(t)``; a vehicle that has seen an obstacle
        keeps tracking it): a new object at every call.
        """
        if self.world.moving:
            now = self.world.at(t)
            self.known |= now.overlapping(self.cube(position))
            self._map = now.subset(self.known)
            return self._map
        new = self.world.overlapping(self.cube(position)) & ~self.known
        if new.any():
            self.known |= new
            self._map = ObstacleSet(self.world.lo[self.known], self.world.hi[self.known])
        return self._map
