"""The route layer above the MPC (:mod:`vk.geometry.route`): which planner finds a collision-free
route for the vehicle's r-sphere from start to goal, and with what clearance, resolution and budget.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from vk.config.base import Frozen, NonNegReal, PosInt

__all__ = ["PLANNERS", "RouteConfig"]

PLANNERS = ("grid", "rrtconnect", "bitstar")


class RouteConfig(Frozen):
    """A route planner and its settings (the measured choice: ``benchmarks/route_planners.py``, README).

    ``planner``: ``grid`` (A* over a grid of ``resolution`` m, 26-connected; exhausting the free cells
    connected to the start proves that no route exists at that resolution), ``rrtconnect`` (OMPL's
    RRT-Connect, first solution) or ``bitstar`` (OMPL's BIT*, asymptotically optimal, runs until
    ``time_limit``).
    ``time_limit``: s, the budget of a sampling planner (a planner that runs out of it reports "no route
    found within T s"); the grid search stops there too.
    ``margin``: m, extra clearance beyond the safety radius r: every point of a route keeps the
    (r + margin)-sphere free of obstacles.
    ``resolution``: m, the spacing at which motions are collision-checked, and the grid step.
    ``bounds_pad``: m, the search space is the bounding box of start, goal and obstacles grown by this
    (unless the caller gives explicit bounds).
    ``simplify``: shortcut the planner's path (keeping it valid) so that routes are short with few corners.
    ``seed``: seed of the sampling planners' random numbers (OMPL's global RNG seed: it takes effect
    only before OMPL's first random number in a process, see :func:`vk.geometry.route.plan_route`).
    ``max_cells``: the largest grid the ``grid`` planner builds (a bigger one is refused with a reason:
    coarsen ``resolution`` or shrink ``bounds_pad``).
    """

    planner: Literal["grid", "rrtconnect", "bitstar"] = "grid"
    time_limit: Annotated[float, Field(strict=True, gt=0, le=600, allow_inf_nan=False)] = 1.0
    margin: NonNegReal = 0.05
    resolution: Annotated[float, Field(strict=True, gt=0, le=1.0, allow_inf_nan=False)] = 0.1
    bounds_pad: NonNegReal = 1.0
    simplify: bool = True
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**31)] = 0
    max_cells: PosInt = 4_000_000
