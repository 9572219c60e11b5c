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
  checked at ``cfg.resolution``; running out of ``cfg.time_limit`` means "no route found within T s".

Every route is then shortcut (``cfg.simplify``: greedily to the farthest visible vertex, then again on a
densified copy) and re-checked segment by segment with :func:`segment_free`, which is exact for the
continuous motion, not only at samples: for samples a, b at spacing s with distances d_a, d_b to an
obstacle, every point p = (1 - t) a + t b has ``d(p)^2 >= (1 - t) d_a^2 + t d_b^2 - t (1 - t) s^2``
(the parallelogram law at p's nearest obstacle point), and the check requires that bound >= R^2.

A start or goal whose R-sphere is not free (or that lies outside the bounds) is refused with the
reason.  :func:`route_blocked` re-checks a route against a changed world (replanning), and
:func:`distance_to_route` is the distance from a point to the polyline.

Determinism: ``grid`` is deterministic.  OMPL has one process-wide random seed that takes effect only
before its first random number; :func:`plan_route` sets it to ``cfg.seed + 1`` before the first OMPL
plan of a process, so the first OMPL plan of a process (and the sequence of plans after it) is
reproducible, but two OMPL plans in one process do not repeat each other.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from vk.config import RouteConfig
from vk.geometry.boxes import Box, ObstacleSet

__all__ = ["Route", "default_bounds", "distance_to_route", "plan_route", "route_blocked", "segment_free"]

_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class Route:
    """A planned route: ``points`` (n, 3) from start to goal (empty when not ``found``), its ``length`` (m,
    inf when not found), the ``planner`` that made it, the planning time ``plan_ms`` and, when not found,
    the ``reason`` ("no route: ...")."""

    points: np.ndarray
    length: float
    planner: str
    plan_ms: float
    found: bool
    reason: str | None = None
    corners: int = field(init=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=float).reshape(-1, 3)
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "corners", max(0, len(pts) - 2))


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


# --- planners: each returns (points, None) or (None, reason) --------------------------------------

#: Weighted A* (heuristic x 1.5): far fewer expansions than exact A*; the shortcut pass removes most of the
#: extra length, and completeness (the connectivity proof) does not depend on the weight.
_ASTAR_WEIGHT = 1.5


def _grid(world, start, goal, clearance, cfg: RouteConfig, bounds: Box, deadline: float):
    from scipy import ndimage

    h = cfg.resolution
    shape = np.floor((bounds.hi - bounds.lo) / h).astype(int) + 1
    ncells = int(np.prod(shape))
    if ncells > cfg.max_cells:
        return None, f"not planned: a grid of {ncells} cells at {h} m exceeds max_cells {cfg.max_cells}"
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
        return None, f"no route at resolution {h} m: no free grid cell is reachable from the {what}"
    labels, _ = ndimage.label(free, structure=np.ones((3, 3, 3), bool))
    s_lab = {labels[c] for c in s_cells}
    g_cells = [c for c in g_cells if labels[c] in s_lab]
    if not g_cells:
        n_comp = int(sum(int((labels == lab).sum()) for lab in s_lab))
        return None, (
            f"no route at resolution {h} m: the {n_comp} free cells connected to the start do not reach the goal"
        )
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
        n_pop += 1
        if n_pop % 4096 == 0 and time.perf_counter() > deadline:
            return None, f"no route found within {cfg.time_limit} s (grid search stopped)"
        for o, c in nbrs:
            j = i + o
            if flat[j] and j not in closed:
                gj = g + c
                if gj < g_cost.get(j, math.inf):
                    g_cost[j], parent[j] = gj, i
                    heapq.heappush(heap, (gj + heur[j], gj, j))
    if found is None:  # cannot happen: the goal cell is in the start's component
        return None, f"no route at resolution {h} m: the free cells connected to the start are exhausted"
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
    return pts[keep], None


_OMPL_SEEDED = False


def _ompl(world, start, goal, clearance, cfg: RouteConfig, bounds: Box):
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
    ss.solve(cfg.time_limit)
    if not ss.haveExactSolutionPath():
        return None, f"no route found within {cfg.time_limit} s ({cfg.planner})"
    path = ss.getSolutionPath()
    pts = np.array([[path.getState(i)[k] for k in range(3)] for i in range(path.getStateCount())])
    pts[0], pts[-1] = start, goal
    return pts, None


def plan_route(
    world: ObstacleSet,
    start: Sequence[float],
    goal: Sequence[float],
    radius: float,
    cfg: RouteConfig | None = None,
    bounds: Box | None = None,
) -> Route:
    """A route for the ``radius``-sphere (plus ``cfg.margin``) from ``start`` to ``goal`` among ``world``.

    ``bounds``: where the sphere's centre may go (default: :func:`default_bounds` with ``cfg.bounds_pad``).
    Returns a :class:`Route` (``found=False`` with the reason when there is none or none was found).
    """
    cfg = cfg or RouteConfig()
    t0 = time.perf_counter()
    start, goal = np.asarray(start, float).reshape(3), np.asarray(goal, float).reshape(3)
    clearance = float(radius) + cfg.margin
    bounds = bounds if bounds is not None else default_bounds(world, start, goal, cfg.bounds_pad)

    def result(points, reason=None) -> Route:
        ms = 1e3 * (time.perf_counter() - t0)
        if points is None:
            return Route(np.empty((0, 3)), math.inf, cfg.planner, ms, False, reason)
        return Route(points, _polyline_length(points), cfg.planner, ms, True)

    for what, p in (("start", start), ("goal", goal)):
        if not bounds.contains(p):
            return result(None, f"no route: the {what} {p.tolist()} lies outside the search bounds {bounds}")
        c = world.min_clearance(p, clearance)
        if c < 0:
            return result(
                None,
                f"no route: the {what}'s {clearance:.3f} m sphere (r + margin) is not free "
                f"({-c:.3f} m into an obstacle's neighbourhood)",
            )

    def free(a, b) -> bool:
        return segment_free(a, b, world, clearance, cfg.resolution, bounds)

    if free(start, goal):
        return result(np.vstack([start, goal]))
    if cfg.planner == "grid":
        pts, reason = _grid(world, start, goal, clearance, cfg, bounds, t0 + cfg.time_limit)
    else:
        pts, reason = _ompl(world, start, goal, clearance, cfg, bounds)
    if pts is None:
        return result(None, reason)
    if cfg.simplify:
        pts = _simplify(pts, free, max(2 * cfg.resolution, 0.1))
    if not all(free(a, b) for a, b in itertools.pairwise(pts)):
        return result(None, f"no route: the {cfg.planner} path failed the continuous validity re-check")
    return result(pts)


def route_blocked(route: Route, world: ObstacleSet, radius: float, margin: float, resolution: float) -> bool:
    """Whether some segment of ``route`` no longer keeps ``radius + margin`` from ``world`` (True when the
    route was not found)."""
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
