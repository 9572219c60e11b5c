"""Route guidance: a route layer above the safe MPC (not in the paper).

The paper's MPC tracks the goal itself, and its greedy box is local: a box face between the
vehicle and the goal is a dead end.  :class:`RouteGuidance` wraps the safe-abort supervisor
(or anything with its ``step`` / ``prepare`` / ``reset`` and an ``mpc`` with the
:class:`~vk.control.mpc.MpcController` interface) and changes only the MPC's *reference*:

* a route from start to goal is planned once (:func:`vk.geometry.route.plan_route`, timed and
  counted: :attr:`RouteGuidance.plans`);
* at every step the reference position is the farthest point of the route (by arc length)
  inside the current greedy box eroded by r + the MPC's box margin (the box the MPC uses:
  :meth:`MpcController.box` keeps its last result, so the box is computed once per step);
  when no route point is in the box, the point ``lookahead`` m along the route past the
  vehicle's projection on it; it moves at most ``reference_speed`` m/s.  Attitude: the goal pose's;
  twist: zero.  The reference is set
  through ``MpcController.set_target(..., keep_warm_start=True)`` (only when it moved);
* replanning, from the current position: when the obstacle set changes and the route is
  blocked by it (:func:`vk.geometry.route.route_blocked`, checked only on a change), or when
  the vehicle is more than ``replan_distance`` m from the route (at most once every
  ``replan_interval`` steps).  A replan that finds nothing keeps the old route.

Time budget: :meth:`RouteGuidance.budget_s` grows with every route found, from the time it was planned
(a replan that finds a longer route extends the episode; ``vk.simulation.fly``'s ``budget``).

The safety layer is the paper's and is untouched: box state constraint, terminal constraint
and safe abort live in the wrapped supervisor.  Per step, :attr:`RouteGuidance.log` holds the
reference, the guidance time (ms, without planning) and whether the step replanned.

Moving obstacles (docs/moving.md; ``guidance.moving``): the route box is chosen among the obstacles swept over the
MPC's window, as the MPC's own box (:meth:`vk.control.mpc.MpcController.box_world`); the route is planned among
:meth:`RouteGuidance.route_world`: the static part of the world (``static``: the obstacles that do not move; a new
set only when that part changes) or the world swept over the window (``predicted``: renewed every
``replan_interval`` steps).  A static world is used as it is.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from vk.config.mpc import GuidanceConfig
from vk.control.info import StepInfo
from vk.control.moving import is_moving, static_part
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.route import Route, RouteStatus, distance_to_route, plan_route, route_blocked
from vk.geometry.shrinking import PositionInObstacleError, sphere_core_box, sphere_free_boxes

__all__ = [
    "PlanRecord",
    "RouteGuidance",
    "farthest_in_box",
    "no_route_proven",
    "plan_guided_route",
    "planning_world",
    "route_box",
    "route_budget",
]


@dataclass(frozen=True)
class PlanRecord:
    """One planning call: the step it ran before (-1: before the flight), why, its time and result
    (``status``: the route's :class:`~vk.geometry.route.RouteStatus`; ``reason``: the same in words)."""

    step: int
    cause: str  # "initial" | "blocked" | "off-route" | "no-route-yet"
    plan_ms: float
    found: bool
    length: float
    reason: str | None
    no_route: bool = False  # the planner concluded that no route exists (:func:`no_route_proven`)
    status: RouteStatus | None = None  # None only for records made without a route
    travelled: float = 0.0  # m the vehicle had flown when the plan ran (its path length since the flight began)


#: The statuses that settle an episode: a proof that no route exists, or a goal that is not admissible
#: (the goal does not move, and :func:`plan_guided_route` has already tried it without the margins).
_FINAL = frozenset({RouteStatus.NO_ROUTE, RouteStatus.REFUSED_GOAL})


def no_route_proven(route: Route) -> bool:
    """Whether the planner *concluded* that no route exists: ``route.status`` is ``no_route`` (the grid's
    connectivity proof) or ``refused_goal`` (the goal is not admissible).  Not: the budget ran out, the
    grid was not built, the re-check failed, or the start was refused (the vehicle may leave it)."""
    return route.status in _FINAL


def planning_world(world: ObstacleSet, clearance: float, shape: str = "cube") -> ObstacleSet:
    """The obstacles routes are planned among, for the MPC's box ``shape`` (``BoxConfig.shape``).

    ``cube``: the obstacles grown by ``clearance`` on every face (their Minkowski sum with the cube
    +- clearance).  A position p is admissible in some eroded box of the cube MPC exactly when the cube
    p +- (r + box margin) is free of obstacles, i.e. when p lies outside every grown obstacle: routes are
    planned among these for a point (the planner's sphere of radius r would clear an edge where the cube
    does not).  ``sphere``: the obstacles themselves, and routes are planned and checked for the sphere of
    radius ``clearance`` (the planner is Euclidean-exact; growing boxes as boxes would be the cube's rule).
    """
    if shape == "sphere":
        return world
    return ObstacleSet(world.lo - clearance, world.hi + clearance)


def plan_guided_route(
    world: ObstacleSet,
    start,
    goal,
    radius: float,
    box_margin: float,
    cfg: GuidanceConfig | None = None,
    *,
    clock: Callable[[], float] = time.perf_counter,
    shape: str = "cube",
) -> Route:
    """The route guidance's route from ``start`` to ``goal``: :func:`vk.geometry.route.plan_route` for a point
    with ``cfg.route.margin`` clearance among the obstacles grown by ``radius + box_margin``.  When the start
    or the goal is refused (``refused_start`` / ``refused_goal``: closer than that to an obstacle, or no free
    grid cell next to it), planned again for the obstacles grown by ``radius`` alone with no margin (the set
    the vehicle's cube must stay out of); its result is final.  ``plan_ms`` is the sum of both calls;
    ``clock``: :func:`~vk.geometry.route.plan_route`'s.  ``shape``: the MPC's box shape; ``sphere`` plans
    the same two tries for the sphere of radius ``radius + box_margin`` (then ``radius``) among ``world``
    (:func:`planning_world`)."""
    cfg = cfg or GuidanceConfig(kind="route")
    start = np.asarray(start, float)[:3]
    sphere = shape == "sphere"  # the clearance goes to the planner's sphere instead of growing the boxes
    c = radius + box_margin
    route = plan_route(planning_world(world, c, shape), start, goal, c if sphere else 0.0, cfg.route, clock=clock)
    if route.status in (RouteStatus.REFUSED_START, RouteStatus.REFUSED_GOAL):
        # the start (or goal) is admissible for the MPC but closer than the margins: plan for r alone
        t = route.plan_ms
        tight = cfg.route.model_copy(update={"margin": 0.0})
        c = radius
        route = plan_route(planning_world(world, c, shape), start, goal, c if sphere else 0.0, tight, clock=clock)
        route = replace(route, plan_ms=route.plan_ms + t)
    return route


def route_budget(duration: float, route: Route | None, cfg: GuidanceConfig) -> float:
    """The time budget (s) of a flight with ``route`` planned before it: ``max(duration, length / speed +
    settle)`` (the budget that also grows with later plans: :meth:`RouteGuidance.budget_s`)."""
    if route is None or not route.found or not cfg.scale_duration:
        return float(duration)
    return max(float(duration), route.length / cfg.speed + cfg.settle)


def _arc(points: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def farthest_in_box(points: np.ndarray, arc: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float | None:
    """The largest arc length s of the polyline ``points`` (cumulative lengths ``arc``) whose point is in
    the box [lo, hi]; None when the polyline misses the box.  Liang-Barsky clipping, all segments at once."""
    a, d = points[:-1], np.diff(points, axis=0)
    if len(a) == 0:
        inside = np.all(points >= lo) and np.all(points <= hi)
        return 0.0 if inside else None
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - a) / d, (hi - a) / d
    flat = d == 0
    ok_flat = (a >= lo) & (a <= hi)
    tmin = np.where(flat, np.where(ok_flat, -np.inf, np.inf), np.minimum(t1, t2))
    tmax = np.where(flat, np.where(ok_flat, np.inf, -np.inf), np.maximum(t1, t2))
    t_in = np.maximum(tmin.max(axis=1), 0.0)
    t_out = np.minimum(tmax.min(axis=1), 1.0)
    hit = np.flatnonzero(t_in <= t_out)
    if hit.size == 0:
        return None
    k = int(hit[-1])
    return float(arc[k] + t_out[k] * (arc[k + 1] - arc[k]))


_AXIS = np.array([0, 0, 1, 1, 2, 2])
_IS_LO = np.array([True, False, True, False, True, False])


def route_box(
    p0: np.ndarray,
    ahead: np.ndarray,
    obstacles: ObstacleSet,
    half_width,
    clearance: float,
    shape: str = "cube",
    radius: float = 0.0,
) -> tuple[Box, int] | None:
    """An obstacle-free box around ``p0`` that keeps the route ahead inside it, eroded by ``clearance``.

    ``ahead`` (k, 3): route points ahead of the vehicle, in order.  The *core* is the bounding box of
    p0 and the farthest of them such that every core up to it, grown by ``clearance``, is free of
    obstacles and inside B_0 = p0 +- half_width.  Then the greedy shrinking of the paper, but among
    the cuts that keep the core (one always exists: the core and an obstacle are disjoint boxes, so
    some axis separates them), the largest volume first.  Returns (box, index in ``ahead`` of that point,
    -1 for p0 alone), or None
    when even p0 +- clearance is not free (the caller falls back to the MPC's greedy box).

    ``shape="sphere"`` (the MPC's ``BoxConfig.shape``; ``radius``: the vehicle's r <= ``clearance``): the
    same for the sphere (:mod:`vk.geometry.shrinking`): the core is the *centre box* of p0 and the point,
    grown by the box margin ``clearance - radius``, free when it is inside B_0 eroded by r and at least r
    from every obstacle; the cuts are against the obstacles rounded by r (or the corner move when no cut
    keeps the core: :func:`~vk.geometry.shrinking.sphere_core_box`); the result is the implied box (the
    centre box grown by r), so its erosion by ``clearance`` holds the point, as for the cube.
    """
    initial = Box.around(p0, half_width)
    pts = np.vstack([p0[None], ahead])
    if shape == "sphere":
        margin = clearance - radius
        c_lo, c_hi = np.minimum(pts, p0) - margin, np.maximum(pts, p0) + margin
        inner = initial.eroded(radius)
        free = np.all(c_lo >= inner.lo, axis=1) & np.all(c_hi <= inner.hi, axis=1)
        near = obstacles.overlapping(initial)  # the others are farther than r from B_0 eroded by r
        world = ObstacleSet(obstacles.lo[near], obstacles.hi[near])
        free &= sphere_free_boxes(c_lo, c_hi, world, radius)
        if not free[0]:
            return None
        k = int(np.argmin(free)) - 1 if not free.all() else len(free) - 1
        return sphere_core_box(c_lo[k], c_hi[k], initial, world, radius), k - 1
    ids = np.flatnonzero(obstacles.overlapping(initial))
    o_lo, o_hi = obstacles.lo[ids], obstacles.hi[ids]
    c_lo = np.minimum(pts, p0) - clearance
    c_hi = np.maximum(pts, p0) + clearance
    free = np.all(c_lo >= initial.lo, axis=1) & np.all(c_hi <= initial.hi, axis=1)
    if len(ids):
        hit = (o_lo[None] < c_hi[:, None]).all(axis=2) & (c_lo[:, None] < o_hi[None]).all(axis=2)
        free &= ~hit.any(axis=1)
    if not free[0]:
        return None
    k = int(np.argmin(free)) - 1 if not free.all() else len(free) - 1
    core_lo, core_hi = c_lo[k], c_hi[k]
    lo, hi = initial.lo.copy(), initial.hi.copy()
    if len(ids):
        # cut[j, face]: the coordinate the face (x_lo, x_hi, y_lo, ...) takes to exclude obstacle j; keep: that
        # cut keeps the core (both independent of the box, so computed once)
        cut = np.empty((len(ids), 6))
        cut[:, 0::2], cut[:, 1::2] = o_hi, o_lo
        keep = np.empty((len(ids), 6), dtype=bool)
        keep[:, 0::2], keep[:, 1::2] = o_hi <= core_lo, o_lo >= core_hi
        if not keep.any(axis=1).all():  # cannot happen (see above); refuse rather than loop
            return None
    while len(ids):
        over = (o_lo < hi).all(axis=1) & (lo < o_hi).all(axis=1)
        if not over.any():
            break
        size = hi - lo
        side = np.where(_IS_LO, hi[_AXIS] - cut, cut - lo[_AXIS])
        vol = np.where(keep & over[:, None], side * (size.prod() / size[_AXIS]), -np.inf)
        a, f = divmod(int(np.argmax(vol)), 6)
        (lo if f % 2 == 0 else hi)[f // 2] = cut[a, f]
    return Box(lo, hi), k - 1


def _point_at(points: np.ndarray, arc: np.ndarray, s: float) -> np.ndarray:
    s = float(np.clip(s, 0.0, arc[-1]))
    k = int(np.clip(np.searchsorted(arc, s, side="right") - 1, 0, max(len(points) - 2, 0)))
    if len(points) == 1 or arc[k + 1] <= arc[k]:
        return points[min(k + 1, len(points) - 1)].copy() if s >= arc[-1] else points[k].copy()
    f = (s - arc[k]) / (arc[k + 1] - arc[k])
    return points[k] + f * (points[k + 1] - points[k])


def _points_at(points: np.ndarray, arc: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The polyline's points at arc lengths ``s`` (k,) -> (k, 3)."""
    if len(points) == 1:
        return np.repeat(points, len(s), axis=0)
    return np.stack([np.interp(s, arc, points[:, a]) for a in range(3)], axis=1)


def _projection(points: np.ndarray, arc: np.ndarray, p: np.ndarray) -> float:
    """Arc length of the point of the polyline nearest to p."""
    if len(points) == 1:
        return 0.0
    a, d = points[:-1], np.diff(points, axis=0)
    dd = (d * d).sum(axis=1)
    t = np.clip(((p - a) * d).sum(axis=1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * d - p, axis=1)
    k = int(np.argmin(dist))
    return float(arc[k] + t[k] * (arc[k + 1] - arc[k]))


class RouteGuidance:
    """The route layer around the supervisor: ``step(x, world) -> (u, StepInfo)`` (see the module docstring).

    ``supervisor``: the safe-abort supervisor (its ``mpc`` is the MPC whose reference is moved);
    ``goal``: the goal pose (6); ``radius``: the vehicle's safety radius r.
    """

    def __init__(self, supervisor, cfg: GuidanceConfig, goal: np.ndarray, radius: float):
        self.supervisor, self.cfg, self.radius = supervisor, cfg, float(radius)
        self.set_goal(goal)

    @property
    def mpc(self):
        return self.supervisor.mpc

    # --- episode set-up ---------------------------------------------------------------------

    def set_goal(self, goal: np.ndarray) -> None:
        """A new goal pose (6): the MPC's target (controller reset) and no route (planned by :meth:`plan`)."""
        goal = np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (6,):
            raise ValueError(f"goal must be a pose (6), got shape {goal.shape}")
        self.goal = goal.copy()
        self.mpc.set_target(self.goal)
        self.route: Route | None = None
        self.plans: list[PlanRecord] = []
        self.log: list[dict] = []
        self._world: ObstacleSet | None = None
        self._last_replan = -(10**9)
        self._ref: np.ndarray | None = None
        self._box_ms = 0.0
        self._k = 0
        self._travelled, self._last_p = 0.0, None
        self._view: ObstacleSet | None = None  # moving obstacles: the world routes are planned among
        self._view_k = -(10**9)

    def route_world(self, world: ObstacleSet) -> ObstacleSet:
        """The obstacles the route is planned and checked among: ``world`` when static; among moving obstacles
        (``guidance.moving``), its static part (``static``; the same object while that part does not change) or
        the world swept over the MPC's window (``predicted``; the same object for ``replan_interval`` steps)."""
        if not is_moving(world):
            return world
        last = self._view
        if self.cfg.moving == "static":
            view = static_part(world)
            if last is not None and np.array_equal(last.lo, view.lo) and np.array_equal(last.hi, view.hi):
                return last
        else:
            if last is not None and self._k - self._view_k < self.cfg.replan_interval:
                return last
            view, self._view_k = self.mpc.box_world(world), self._k
        self._view = view
        return view

    def reset(self) -> None:
        self.supervisor.reset()

    def close(self) -> None:
        close = getattr(self.supervisor, "close", None)
        if close is not None:
            close()

    def _adopt(self, route: Route) -> None:
        self.route = route
        self._pts = np.asarray(route.points, dtype=float)
        self._arc = _arc(self._pts)

    @property
    def clearance(self) -> float:
        """r + the MPC's box margin: the MPC keeps positions in the box eroded by this much.  With the cube
        box (``BoxConfig.shape``) it is the L-infinity clearance: a position p is admissible in some eroded box
        exactly when the cube p +- clearance is free of obstacles; with the sphere box, the route keeps the
        sphere of this radius free (:func:`plan_guided_route`)."""
        return self.radius + self.mpc.cfg.box_margin

    def planning_world(self, world: ObstacleSet) -> ObstacleSet:
        """The obstacles routes are planned among (:func:`planning_world` for the MPC's box shape): grown by
        :attr:`clearance` for the cube; for the sphere, ``world`` itself, routes keeping :attr:`clearance`
        from it."""
        return planning_world(world, self.clearance, self.mpc.box_cfg.shape)

    def plan(self, start: np.ndarray, world: ObstacleSet, cause: str = "initial", step: int = -1) -> Route:
        """Plan from ``start`` to the goal among ``world`` (timed, recorded in :attr:`plans`); a found
        route is adopted; the result is returned either way.

        The planner's sphere is the wrong shape for the box MPC (a sphere of radius r clears an obstacle's
        edge where the cube p +- r does not), so the route is planned for a point with ``route.margin``
        clearance among the obstacles grown by r + the box margin (:meth:`planning_world`).
        """
        t0 = time.perf_counter()
        route = plan_guided_route(
            world, start, self.goal[:3], self.radius, self.mpc.cfg.box_margin, self.cfg, shape=self.mpc.box_cfg.shape
        )
        ms = (time.perf_counter() - t0) * 1e3
        rec = PlanRecord(step, cause, ms, route.found, route.length, route.reason, no_route_proven(route), route.status,
                         self._travelled)  # fmt: skip
        self.plans.append(rec)
        if route.found:
            self._adopt(route)
        self._world = world
        return route

    def budget_s(self, duration: float) -> float:
        """The episode's time budget (s) after the plans so far: at least ``duration``, and for every plan
        that found a route, ``(travelled + length) / speed + settle``, ``travelled`` the path the vehicle had
        flown when the plan ran and ``length`` the new route's from there: the budget grows when a replanned
        route makes the whole way longer, not while a stuck vehicle replans in place.  At most
        ``budget_growth`` times the first route's budget (so every flight ends).  With ``scale_duration:
        false``: ``duration``.  It never decreases during a flight (plans are only added); with only the
        initial plan it is :func:`route_budget`."""
        budget = float(duration)
        if not self.cfg.scale_duration:
            return budget
        first = next((p for p in self.plans if p.found), None)
        if first is None:
            return budget
        cap = self.cfg.budget_growth * max(budget, first.length / self.cfg.speed + self.cfg.settle)
        for p in self.plans:
            if p.found:
                budget = max(budget, (p.travelled + p.length) / self.cfg.speed + self.cfg.settle)
        return min(budget, cap)

    @property
    def plan_count(self) -> int:
        return len(self.plans)

    @property
    def plan_ms_total(self) -> float:
        return float(sum(p.plan_ms for p in self.plans))

    # --- per step ---------------------------------------------------------------------------

    def _maybe_replan(self, x: np.ndarray, world: ObstacleSet) -> bool:
        g, k = self.cfg, self._k
        world = self.route_world(world)
        if self.route is None:  # none found yet: the goal is the reference; try again now and then
            if k - self._last_replan >= g.replan_interval:
                self._last_replan = k
                self.plan(x, world, "initial" if not self.plans else "no-route-yet", k)
                return True
            return False
        if world is not self._world:
            self._world = world
            # the sphere's routes keep r + box margin from the raw world; the cube's keep the margin from grown boxes
            radius = self.clearance if self.mpc.box_cfg.shape == "sphere" else 0.0
            if route_blocked(self.route, self.planning_world(world), radius, g.route.margin, g.route.resolution):
                self._last_replan = k
                self.plan(x, world, "blocked", k)
                return True
        if k - self._last_replan >= g.replan_interval and distance_to_route(x[:3], self.route) > g.replan_distance:
            self._last_replan = k
            self.plan(x, world, "off-route", k)
            return True
        return False

    def reference(self, x: np.ndarray, world: ObstacleSet) -> np.ndarray:
        """The reference position (3) at state ``x``: see the module docstring (the goal without a route)."""
        if self.route is None or not self.route.found:
            return self.goal[:3].copy()
        pts, arc = self._pts, self._arc
        t0 = time.perf_counter()
        box: Box | None = None
        clearance = self.clearance
        if self.cfg.box == "route":
            s0 = _projection(pts, arc, x[:3])
            half = np.asarray(self.mpc.box_cfg.half_width, dtype=float)
            end = min(s0 + 2 * float(np.max(half)) * np.sqrt(3), arc[-1])
            ahead = _points_at(pts, arc, np.append(np.arange(s0 + 0.1, end, 0.1), end))
            boxes_among = self.mpc.box_world(world)  # among moving obstacles, their sweep (the MPC's own box's)
            chosen = route_box(
                x[:3], ahead.reshape(-1, 3), boxes_among, half, clearance, self.mpc.box_cfg.shape, self.radius
            )
            if chosen is not None:
                box = chosen[0]
                self.mpc.use_box(x[:3], world, box)
        if box is None:
            try:
                box = self.mpc.box(x[:3], world)
            except PositionInObstacleError:
                box = None
        self._box_ms = (time.perf_counter() - t0) * 1e3
        s = None
        if box is not None:
            e = box.eroded(clearance)
            if np.all(e.hi >= e.lo):
                s = farthest_in_box(pts, arc, e.lo, e.hi)
        if s is None:
            s = _projection(pts, arc, x[:3]) + self.cfg.lookahead
        if s >= arc[-1] - 1e-9:
            return self.goal[:3].copy()
        return _point_at(pts, arc, s)

    def _set_reference(self, p: np.ndarray) -> None:
        if self._ref is not None:
            # a rate-limited reference: a far jump of the cost's reference in one real-time iteration
            # leaves the iterate off its constraints (the terminal one first); the vehicle follows anyway
            step = self.cfg.reference_speed * self.mpc.cfg.ts
            d = p - self._ref
            n = float(np.linalg.norm(d))
            if n > step:
                p = self._ref + d * (step / n)
            if np.array_equal(p, self._ref) and not self.cfg.velocity_feedforward:
                return
        # with velocity feedforward the reference state carries the reference point's own velocity (its motion
        # over the last step, so at most reference_speed): the cost pulls the vehicle to move with it, not to
        # stop at it; a held reference point asks for rest
        v = np.zeros(3)
        if self.cfg.velocity_feedforward and self._ref is not None:
            v = (p - self._ref) / self.mpc.cfg.ts
        self._ref = p
        self.mpc.set_target(np.concatenate([p, self.goal[3:6], v, np.zeros(3)]), keep_warm_start=True)

    def prepare(self, x: np.ndarray, world: ObstacleSet):
        """Plan (when no route yet), set the first reference, then the supervisor's cold start."""
        if self.route is None and not self.plans:
            self.plan(x, self.route_world(world), "initial", -1)
        self._last_replan = 0 if self.route is None else self._last_replan
        self._world = self.route_world(world)
        self._ref = None
        ref = self.reference(np.asarray(x, float), world)
        prepare = getattr(self.supervisor, "prepare", None)
        # the cold start resets the MPC, not its target: set the reference first
        self._set_reference(ref)
        return prepare(x, world) if prepare is not None else None

    def step(self, x: np.ndarray, world: ObstacleSet) -> tuple[np.ndarray, StepInfo]:
        x = np.asarray(x, dtype=float)
        if self._last_p is not None:
            self._travelled += float(np.linalg.norm(x[:3] - self._last_p))
        self._last_p = x[:3].copy()
        n_plans = len(self.plans)
        t_plan = 0.0
        t0 = time.perf_counter()
        replanned = self._maybe_replan(x, world)
        if replanned:
            t_plan = sum(p.plan_ms for p in self.plans[n_plans:]) / 1e3
        self._box_ms = 0.0
        self._set_reference(self.reference(x, world))
        ref = self._ref
        ms = (time.perf_counter() - t0 - t_plan) * 1e3 - self._box_ms
        self.log.append({"ref": ref, "guidance_ms": ms, "replanned": replanned})
        self._k += 1
        u, info = self.supervisor.step(x, world)
        # the greedy box was computed here (and reused by the solve): it stays in the step's solve time
        if self._box_ms and np.isfinite(info.solve_ms) and info.verdict in ("feasible", "infeasible"):
            info = replace(info, solve_ms=info.solve_ms + self._box_ms)
        return u, info
