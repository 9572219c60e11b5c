"""Routes for the vehicle's r-sphere through box obstacles: the layer above the safe MPC.

:func:`plan_route` computes a polyline from ``start`` to ``goal`` along which the sphere of radius
``R = radius + cfg.margin`` stays clear of every obstacle (``ObstacleSet.clearance(p, R) >= 0``) and
whose points stay inside the search bounds (the bounding box of start, goal and obstacles grown by
``cfg.bounds_pad``, or the caller's box).  Planners (``cfg.planner``):

* ``grid``: A* over a 26-connected grid of step ``cfg.resolution``.  A cell is free when its clearance
  is at least ``sqrt(R^2 + 3 h^2 / 4) - R`` beyond R, which makes every grid edge between free cells valid
  (see :func:`segment_free`).  When the goal's cell is not in the start's connected component of free
  cells, the search has exhausted them and proves that no route exists at that resolution.
* ``rrtconnect`` / ``bitstar``: OMPL's RRT-Connect / BIT* on R^3 with the same point validity, motions
  checked at ``cfg.resolution``.  They stop after ``cfg.max_iterations`` evaluations of OMPL's termination
  condition (one per iteration of the planner's loop; OMPL 2.0's Python API has no iteration-count
  condition, so the count is kept by a Python callable), or at ``cfg.time_limit`` when that is set.
  RRT-Connect returns its first solution; BIT* improves its solution until the budget is spent.

Every route is then shortcut (``cfg.simplify``: greedily to the farthest visible vertex, then again on a
densified copy) and re-checked segment by segment with :func:`segment_free`, which is exact for the
continuous motion, not only at samples: for samples a, b at spacing s with distances d_a, d_b to an
obstacle, every point p = (1 - t) a + t b has ``d(p)^2 >= (1 - t) d_a^2 + t d_b^2 - t (1 - t) s^2``
(the parallelogram law at p's nearest obstacle point), and the check requires that bound >= R^2.

Every :class:`Route` carries a :class:`RouteStatus`, what the planner concluded, and ``reason``, the same
in words.  A start or goal whose R-sphere is not free (or that lies outside the bounds) is refused
(``refused_start`` / ``refused_goal``).  :func:`route_blocked` re-checks a route against a changed world
(replanning), and :func:`distance_to_route` is the distance from a point to the polyline.

Budgets and determinism: the planners' budgets are counts (``cfg.max_expansions`` A* expansions for
``grid``, ``cfg.max_iterations`` for OMPL), so with ``cfg.time_limit = None`` (the default) no wall clock
enters a planner's decision and the route depends on the inputs only, not on the machine's load.  A
``time_limit`` (s) adds a wall-clock stop (for real-time use); its clock is :func:`plan_route`'s ``clock``
argument, which also times ``plan_ms``.  ``grid`` is deterministic.  OMPL has one process-wide random
seed that takes effect only before its first random number; :func:`plan_route` sets it to
``cfg.seed + 1`` before the first OMPL plan of a process, so the first OMPL plan of a process (and the
sequence of plans after it) is reproducible, but two OMPL plans in one process do not repeat each other.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from vk.config import RouteConfig
from vk.geometry.boxes import Box, ObstacleSet

__all__ = [
    "Route",
    "RouteStatus",
    "default_bounds",
    "distance_to_route",
    "plan_route",
    "route_blocked",
    "segment_free",
]

_TOL = 1e-12


class RouteStatus(StrEnum):
    """What a planning call concluded.

    * ``found``: a route, re-checked for the continuous motion.
    * ``no_route``: proven that none exists (``grid``: the free cells connected to the start, searched
      exhaustively, do not reach the goal at that resolution).
    * ``budget_exhausted``: the planner stopped (``max_expansions`` / ``max_iterations`` or ``time_limit``)
      without a route: no proof either way.
    * ``refused_start`` / ``refused_goal``: the start's (goal's) sphere is not free, lies outside the search
      bounds, or reaches no free grid cell: not planned from (to) there.  A refused start is no proof (a
      vehicle that moves may plan again); the goal does not move.
    * ``not_planned``: the problem exceeds the planner's size limit (``grid``: ``max_cells``).
    * ``recheck_failed``: the planner's path failed the continuous validity re-check.
    """

    FOUND = "found"
    NO_ROUTE = "no_route"
    BUDGET_EXHAUSTED = "budget_exhausted"
    REFUSED_START = "refused_start"
    REFUSED_GOAL = "refused_goal"
    NOT_PLANNED = "not_planned"
    RECHECK_FAILED = "recheck_failed"


@dataclass(frozen=True, eq=False)
class Route:
    """A planned route: ``points`` (n, 3) from start to goal (empty when not ``found``), its ``length`` (m,
    inf when not found), the ``planner`` that made it, the planning time ``plan_ms``, whether it was
    ``found``, the human-readable ``reason`` when not ("no route: ..."), the typed ``status``
    (:class:`RouteStatus`) and the work the search did (``expansions``: A* node expansions for ``grid``,
    termination-condition evaluations for OMPL; 0 when the straight line is free or nothing was searched).

    ``status`` may be left out for a found route (it is then ``found``); a route that was not found needs
    it, and ``found`` must agree with it (``found`` is ``status is RouteStatus.FOUND``).
    """

    points: np.ndarray
    length: float
    planner: str
    plan_ms: float
    found: bool
    reason: str | None = None
    status: RouteStatus | None = None
    expansions: int = 0
    corners: int = field(init=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=float).reshape(-1, 3)
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "corners", max(0, len(pts) - 2))
        status = self.status
        if status is None:
            if not self.found:
                raise ValueError("a route that was not found needs its status (RouteStatus)")
            status = RouteStatus.FOUND
        status = RouteStatus(status)
        if (status is RouteStatus.FOUND) != bool(self.found):
            raise ValueError(f"found={self.found} contradicts status {status!r}")
        object.__setattr__(self, "status", status)


def default_bounds(world: ObstacleSet, start: Sequence[float], goal: Sequence[float], pad: float) -> Box:
    """The bounding box of start, goal and the obstacles, grown by ``pad`` on every side."""
    pts = np.vstack([np.asarray(start, float), np.asarray(goal, float), world.lo, world.hi])
    return Box(pts.min(axis=0) - pad, pts.max(axis=0) + pad)


def _distances(points: np.ndarray, world: ObstacleSet) -> np.ndarray:
    """Unsigned Euclidean distance of each point (rows) to each obstacle (columns); 0 inside."""
    p = points[:, None, :]
    gap = np.maximum(np.maximum(world.lo[None] - p, p - world.hi[None]), 0.0)
    return np.sqrt((gap * gap).sum(axis=2))


def segment_free(a, b, world: ObstacleSet, clearance: float, resolution: float, bounds: Box | None = None) -> bool:
    """Whether the whole segment a -> b keeps the ``clearance``-sphere free of every obstacle (and inside
    ``bounds``), checked at samples at most ``resolution`` apart with the exact bound between samples."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if bounds is not None and not (bounds.contains(a) and bounds.contains(b)):
        return False
    if len(world) == 0:
        return True
    length = float(np.linalg.norm(b - a))
    n = max(1, math.ceil(length / resolution))
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    d2 = _distances(a + t * (b - a), world) ** 2
    r2 = clearance * clearance
    if np.any(d2 < r2):
        return False
    s2 = (length / n) ** 2
    if s2 <= _TOL:
        return True
    lo, hi = d2[:-1], d2[1:]
    tau = np.clip((lo + s2 - hi) / (2 * s2), 0.0, 1.0)
    q = (1 - tau) * lo + tau * hi - tau * (1 - tau) * s2
    return bool(np.all(q >= r2))


def _polyline_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def _greedy_shortcut(points: np.ndarray, free: Callable[[np.ndarray, np.ndarray], bool]) -> np.ndarray:
    """From each kept vertex jump to the farthest later vertex it sees (the last one is always kept)."""
    out, i, n = [points[0]], 0, len(points)
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not free(points[i], points[j]):
            j -= 1
        out.append(points[j])
        i = j
    return np.array(out)


def _densify(points: np.ndarray, spacing: float) -> np.ndarray:
    out = [points[0]]
    for a, b in itertools.pairwise(points):
        k = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
        out += [a + (b - a) * (i / k) for i in range(1, k + 1)]
    return np.array(out)


def _simplify(points: np.ndarray, free: Callable[[np.ndarray, np.ndarray], bool], spacing: float) -> np.ndarray:
    best = _greedy_shortcut(points, free)
    for _ in range(6):
        cand = _greedy_shortcut(_densify(best, spacing), free)
        if _polyline_length(cand) >= _polyline_length(best) - 1e-6:
            break
        best = cand
    return best


# --- planners: each returns a _Plan -----------------------------------------------------------------


class _Plan(NamedTuple):
    points: np.ndarray | None  # None: no route (see status)
    status: RouteStatus
    reason: str | None
    expansions: int


class _Stop:
    """The optional wall-clock stop of a planning call: ``clock() > deadline`` (never without a time limit)."""

    def __init__(self, clock: Callable[[], float], t0: float, time_limit: float | None):
        self.clock = clock
        self.deadline = None if time_limit is None else t0 + time_limit

    def __call__(self) -> bool:
        return self.deadline is not None and self.clock() > self.deadline


#: Weighted A* (heuristic x 1.5): far fewer expansions than exact A*; the shortcut pass removes most of the
#: extra length, and completeness (the connectivity proof) does not depend on the weight.
_ASTAR_WEIGHT = 1.5


#: Expansions between two reads of the clock (only with a time limit): the clock is not read per node.
_CLOCK_EVERY = 4096


def _grid(world, start, goal, clearance, cfg: RouteConfig, bounds: Box, out_of_time: _Stop) -> _Plan:
    from scipy import ndimage

    h = cfg.resolution
    shape = np.floor((bounds.hi - bounds.lo) / h).astype(int) + 1
    ncells = int(np.prod(shape))
    if ncells > cfg.max_cells:
        reason = f"not planned: a grid of {ncells} cells at {h} m exceeds max_cells {cfg.max_cells}"
        return _Plan(None, RouteStatus.NOT_PLANNED, reason, 0)
    axes = [bounds.lo[k] + h * np.arange(shape[k]) for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    need = math.sqrt(clearance**2 + 0.75 * h * h)  # every edge (<= h sqrt 3) between free cells is valid
    free = np.ones(ncells, bool)
    for k in range(len(world)):
        gap = np.maximum(np.maximum(world.lo[k] - centres, centres - world.hi[k]), 0.0)
        free &= (gap * gap).sum(axis=1) >= need * need
    free = free.reshape(shape)

    def attach(p):
        """Free cells among the 4 x 4 x 4 around p that p reaches by a valid segment, nearest first."""
        base = np.floor((p - bounds.lo) / h).astype(int)
        cells = []
        for off in np.ndindex(4, 4, 4):
            c = base + np.array(off) - 1
            if np.all(c >= 0) and np.all(c < shape) and free[tuple(c)]:
                cells.append((float(np.linalg.norm(bounds.lo + h * c - p)), tuple(int(v) for v in c)))
        cells.sort()
        return [c for _, c in cells if segment_free(p, bounds.lo + h * np.array(c), world, clearance, h, bounds)]

    s_cells, g_cells = attach(start), attach(goal)
    if not s_cells or not g_cells:
        what = "start" if not s_cells else "goal"
        status = RouteStatus.REFUSED_START if not s_cells else RouteStatus.REFUSED_GOAL
        return _Plan(None, status, f"no route at resolution {h} m: no free grid cell is reachable from the {what}", 0)
    labels, _ = ndimage.label(free, structure=np.ones((3, 3, 3), bool))
    s_lab = {labels[c] for c in s_cells}
    g_cells = [c for c in g_cells if labels[c] in s_lab]
    if not g_cells:
        n_comp = int(sum(int((labels == lab).sum()) for lab in s_lab))
        reason = f"no route at resolution {h} m: the {n_comp} free cells connected to the start do not reach the goal"
        return _Plan(None, RouteStatus.NO_ROUTE, reason, 0)
    if out_of_time():
        return _Plan(None, RouteStatus.BUDGET_EXHAUSTED, f"no route found within {cfg.time_limit} s (grid built)", 0)
    # A* on the padded flat grid (a False border layer makes flat neighbour offsets safe).
    pad = np.pad(free, 1)
    pshape = pad.shape
    flat = pad.ravel().tolist()  # Python lists: fast scalar indexing in the loop
    strides = np.array([pshape[1] * pshape[2], pshape[2], 1])
    steps = [np.array(d) - 1 for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)]
    nbrs = [(int(np.dot(d, strides)), float(h * np.linalg.norm(d))) for d in steps]

    def idx(c):
        return int(np.dot(np.array(c) + 1, strides))

    def pos(i):
        c = np.array(np.unravel_index(i, pshape)) - 1
        return bounds.lo + h * c

    goals = {idx(c): float(np.linalg.norm(bounds.lo + h * np.array(c) - goal)) for c in g_cells}
    gpos = np.asarray(goal, float)
    coords = np.array(np.unravel_index(np.arange(len(flat)), pshape), dtype=float).T
    heur = (_ASTAR_WEIGHT * np.linalg.norm(bounds.lo + h * (coords - 1) - gpos, axis=1)).tolist()
    g_cost: dict[int, float] = {}
    parent: dict[int, int] = {}
    heap = []
    for c in s_cells:
        i = idx(c)
        g0 = float(np.linalg.norm(bounds.lo + h * np.array(c) - start))
        if g0 < g_cost.get(i, math.inf):
            g_cost[i], parent[i] = g0, -1
            heapq.heappush(heap, (g0 + heur[i], g0, i))
    closed = set()
    found = None
    n_pop = 0
    while heap:
        _, g, i = heapq.heappop(heap)
        if i in closed:
            continue
        closed.add(i)
        if i in goals:
            found = i
            break
        if n_pop >= cfg.max_expansions:
            reason = f"no route found within {cfg.max_expansions} expansions (grid search stopped)"
            return _Plan(None, RouteStatus.BUDGET_EXHAUSTED, reason, n_pop)
        n_pop += 1
        if n_pop % _CLOCK_EVERY == 0 and out_of_time():
            reason = f"no route found within {cfg.time_limit} s (grid search stopped)"
            return _Plan(None, RouteStatus.BUDGET_EXHAUSTED, reason, n_pop)
        for o, c in nbrs:
            j = i + o
            if flat[j] and j not in closed:
                gj = g + c
                if gj < g_cost.get(j, math.inf):
                    g_cost[j], parent[j] = gj, i
                    heapq.heappush(heap, (gj + heur[j], gj, j))
    if found is None:  # cannot happen: the goal cell is in the start's component
        reason = f"no route at resolution {h} m: the free cells connected to the start are exhausted"
        return _Plan(None, RouteStatus.NO_ROUTE, reason, n_pop)
    chain = []
    i = found
    while i != -1:
        chain.append(pos(i))
        i = parent[i]
    pts = np.vstack([start, *reversed(chain), goal])
    # drop the collinear interior vertices of the grid path
    keep = [0]
    for k in range(1, len(pts) - 1):
        d1, d2 = pts[k] - pts[keep[-1]], pts[k + 1] - pts[k]
        if np.linalg.norm(np.cross(d1, d2)) > 1e-9 * (np.linalg.norm(d1) * np.linalg.norm(d2) + 1e-12):
            keep.append(k)
    keep.append(len(pts) - 1)
    return _Plan(pts[keep], RouteStatus.FOUND, None, n_pop)


_OMPL_SEEDED = False


def _ompl(world, start, goal, clearance, cfg: RouteConfig, bounds: Box, out_of_time: _Stop) -> _Plan:
    global _OMPL_SEEDED
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    ou.setLogLevel(ou.LOG_ERROR)
    if not _OMPL_SEEDED:
        ou.RNG.setSeed(cfg.seed + 1)  # OMPL refuses 0; effective only before its first random number
        _OMPL_SEEDED = True
    space = ob.RealVectorStateSpace(3)
    rb = ob.RealVectorBounds(3)
    for k in range(3):
        rb.setLow(k, float(bounds.lo[k]))
        rb.setHigh(k, float(bounds.hi[k]))
    space.setBounds(rb)
    ss = og.SimpleSetup(space)
    # States keep R' = sqrt(R^2 + s^2 / 4) (s: the motion-check spacing), so that OMPL's sampled motion
    # checks imply the continuous one (see segment_free); start and goal need only R (checked by the caller).
    lo, hi = world.lo, world.hi
    r2 = clearance * clearance + cfg.resolution**2 / 4
    ends = (tuple(float(v) for v in start), tuple(float(v) for v in goal))

    def valid(s) -> bool:
        p = (s[0], s[1], s[2])
        if p in ends:
            return True
        gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        return bool(np.all((gap * gap).sum(axis=1) >= r2))

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(cfg.resolution / max(space.getMaximumExtent(), 1e-9))
    s, g = space.allocState(), space.allocState()
    for k in range(3):
        s[k], g[k] = float(start[k]), float(goal[k])
    ss.setStartAndGoalStates(s, g)
    if cfg.planner == "rrtconnect":
        planner = og.RRTConnect(si)
    else:
        planner = og.BITstar(si)
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    ss.setPlanner(planner)
    # A count budget: OMPL evaluates the condition once per iteration of the planner's loop (and a few
    # times in set-up), in the planning thread, so the count is as reproducible as the samples.
    evals = 0
    stopped_by_clock = False

    def stop() -> bool:
        nonlocal evals, stopped_by_clock
        evals += 1
        if evals > cfg.max_iterations:
            return True
        stopped_by_clock = out_of_time()
        return stopped_by_clock

    ss.solve(ob.PlannerTerminationCondition(stop))
    n = min(evals, cfg.max_iterations)
    if not ss.haveExactSolutionPath():
        budget = f"{cfg.time_limit} s" if stopped_by_clock else f"{cfg.max_iterations} iterations"
        return _Plan(None, RouteStatus.BUDGET_EXHAUSTED, f"no route found within {budget} ({cfg.planner})", n)
    path = ss.getSolutionPath()
    pts = np.array([[path.getState(i)[k] for k in range(3)] for i in range(path.getStateCount())])
    pts[0], pts[-1] = start, goal
    return _Plan(pts, RouteStatus.FOUND, None, n)


def plan_route(
    world: ObstacleSet,
    start: Sequence[float],
    goal: Sequence[float],
    radius: float,
    cfg: RouteConfig | None = None,
    bounds: Box | None = None,
    *,
    clock: Callable[[], float] = time.perf_counter,
) -> Route:
    """A route for the ``radius``-sphere (plus ``cfg.margin``) from ``start`` to ``goal`` among ``world``.

    ``bounds``: where the sphere's centre may go (default: :func:`default_bounds` with ``cfg.bounds_pad``).
    ``clock`` (s, monotonic): read for ``plan_ms`` and, only when ``cfg.time_limit`` is set, for the
    wall-clock stop; with ``time_limit = None`` the route does not depend on it (only ``plan_ms`` does).
    Returns a :class:`Route`; when none was found, ``found=False`` with the ``status`` and the ``reason``.
    """
    cfg = cfg or RouteConfig()
    t0 = clock()
    out_of_time = _Stop(clock, t0, cfg.time_limit)
    start, goal = np.asarray(start, float).reshape(3), np.asarray(goal, float).reshape(3)
    clearance = float(radius) + cfg.margin
    bounds = bounds if bounds is not None else default_bounds(world, start, goal, cfg.bounds_pad)

    def refused(status: RouteStatus, reason: str, expansions: int = 0) -> Route:
        ms = 1e3 * (clock() - t0)
        return Route(np.empty((0, 3)), math.inf, cfg.planner, ms, False, reason, status, expansions)

    for what, p in (("start", start), ("goal", goal)):
        status = RouteStatus.REFUSED_START if what == "start" else RouteStatus.REFUSED_GOAL
        if not bounds.contains(p):
            return refused(status, f"no route: the {what} {p.tolist()} lies outside the search bounds {bounds}")
        c = world.min_clearance(p, clearance)
        if c < 0:
            return refused(
                status,
                f"no route: the {what}'s {clearance:.3f} m sphere (r + margin) is not free "
                f"({-c:.3f} m into an obstacle's neighbourhood)",
            )

    def free(a, b) -> bool:
        return segment_free(a, b, world, clearance, cfg.resolution, bounds)

    if free(start, goal):
        pts = np.vstack([start, goal])
        return Route(pts, _polyline_length(pts), cfg.planner, 1e3 * (clock() - t0), True)
    planner = _grid if cfg.planner == "grid" else _ompl
    plan = planner(world, start, goal, clearance, cfg, bounds, out_of_time)
    if plan.points is None:
        return refused(plan.status, plan.reason or plan.status.value, plan.expansions)
    pts = plan.points
    if cfg.simplify:
        pts = _simplify(pts, free, max(2 * cfg.resolution, 0.1))
    if not all(free(a, b) for a, b in itertools.pairwise(pts)):
        reason = f"no route: the {cfg.planner} path failed the continuous validity re-check"
        return refused(RouteStatus.RECHECK_FAILED, reason, plan.expansions)
    ms = 1e3 * (clock() - t0)
    return Route(pts, _polyline_length(pts), cfg.planner, ms, True, None, RouteStatus.FOUND, plan.expansions)


def route_blocked(route: Route, world: ObstacleSet, radius: float, margin: float, resolution: float) -> bool:
    """Whether some segment of ``route`` comes closer than ``radius + margin`` to ``world`` (True when the
    route was not found): the check of a route against a changed world."""
    if not route.found:
        return True
    clearance = radius + margin
    pts = route.points
    if len(pts) == 1:
        return world.min_clearance(pts[0], clearance) < 0
    return not all(segment_free(a, b, world, clearance, resolution) for a, b in itertools.pairwise(pts))


def distance_to_route(p: Sequence[float], route: Route) -> float:
    """Euclidean distance from ``p`` to the route's polyline (inf when the route was not found)."""
    if not route.found or len(route.points) == 0:
        return math.inf
    p = np.asarray(p, float)
    pts = route.points
    if len(pts) == 1:
        return float(np.linalg.norm(p - pts[0]))
    a, d = pts[:-1], np.diff(pts, axis=0)
    dd = (d * d).sum(axis=1)
    t = np.clip(((p - a) * d).sum(axis=1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * d - p, axis=1).min())
