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
    RRT-Connect, first solution) or ``bitstar`` (OMPL's BIT*, asymptotically optimal, runs until its
    budget is spent).
    Budgets: counts, so that a planner's result depends on its inputs only, not on the machine's load.
    ``max_expansions``: the ``grid`` planner's A* node expansions (a search that reaches it reports
    ``budget_exhausted``, no proof either way).  Measured on the generator families (seed 0, planned as
    the route guidance plans them, :func:`vk.control.guidance.plan_guided_route`): gap layouts need a
    median of ~7 400 and at most 51 652 (100 layouts), ceiling at most 9 742, paper-like 5 174, clutter
    153 (40 layouts each); the default, 500 000, is ~10x the largest (at ~15 us per expansion on a
    loaded shared core, ~8 s of search where that layout took ~1 s in all).
    ``max_iterations``: the OMPL planners' budget, in evaluations of OMPL's termination condition (about one
    per iteration of the planner's loop; OMPL 2.0's Python API has no iteration-count condition of its own,
    so :func:`vk.geometry.route.plan_route` counts them).  RRT-Connect needs a median of ~20 and at most
    ~10 200 (a gap layout) on the same families (40 layouts each); the default, 20 000, is ~1.3 s of
    RRT-Connect on an unreachable gap layout, about the 1 s time limit it replaces.  BIT* spends all of it
    (~1 s).
    ``time_limit``: s, an optional wall-clock stop on top of the counts (None, the default: none), for
    real-time planning; a planner that reaches it reports ``budget_exhausted`` ("no route found within
    T s").  With it the route may depend on the machine's load.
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
    max_expansions: PosInt = 500_000
    max_iterations: PosInt = 20_000
    time_limit: Annotated[float, Field(strict=True, gt=0, le=600, allow_inf_nan=False)] | None = None
    margin: NonNegReal = 0.05
    resolution: Annotated[float, Field(strict=True, gt=0, le=1.0, allow_inf_nan=False)] = 0.1
    bounds_pad: NonNegReal = 1.0
    simplify: bool = True
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**31)] = 0
    max_cells: PosInt = 4_000_000
