"""The route planner (vk.geometry.route) and its config (vk.config.route)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from vk.config import ConfigError, PlatformConfig, RouteConfig, validate
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.route import Route, RouteStatus, distance_to_route, plan_route, route_blocked

R = PlatformConfig().safety_radius  # the default platform's r


def wall_with_hole(half: float, y_hole: float = 2.0) -> ObstacleSet:
    """A wall x in [-0.15, 0.15], y, z in [-3, 3] + hole of half-width ``half`` centred at (y_hole, 0)."""
    y0, y1, z0, z1 = y_hole - half, y_hole + half, -half, half
    return ObstacleSet.from_boxes(
        [
            Box([-0.15, -3, -3], [0.15, y0, 3]),
            Box([-0.15, y1, -3], [0.15, 3 + y_hole, 3]),
            Box([-0.15, y0, -3], [0.15, y1, z0]),
            Box([-0.15, y0, z1], [0.15, y1, 3]),
        ]
    )


def assert_clear(route, world, clearance, step=0.01):
    assert route.found, route.reason
    for a, b in zip(route.points[:-1], route.points[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        for t in np.linspace(0, 1, n + 1):
            assert world.min_clearance(a + t * (b - a), clearance) >= 0


@pytest.mark.parametrize("planner", ["grid", "rrtconnect"])
def test_wall_with_hole_is_routed_through_it_with_clearance(planner):
    world = wall_with_hole(0.9)
    cfg = RouteConfig(planner=planner, bounds_pad=0.0)
    route = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    assert_clear(route, world, R + cfg.margin)
    assert route.status is RouteStatus.FOUND and route.reason is None and route.expansions > 0
    np.testing.assert_allclose(route.points[0], [-2, 0, 0])
    np.testing.assert_allclose(route.points[-1], [2, 0, 0])
    assert route.length < 7.0 and route.corners <= 4 and route.planner == planner
    (k,) = [k for k in range(len(route.points) - 1) if route.points[k][0] < 0 <= route.points[k + 1][0]]
    a, b = route.points[k], route.points[k + 1]
    at_wall = a + (b - a) * (-a[0] / (b[0] - a[0]))
    assert 1.1 < at_wall[1] < 2.9 and -0.9 < at_wall[2] < 0.9  # through the hole


def test_clutter_route_keeps_clearance_at_fine_spacing():
    rng = np.random.default_rng(3)
    boxes = [Box.from_center_size(rng.uniform([0.5, -2, -2], [4.5, 2, 2]), rng.uniform(0.3, 1.2, 3)) for _ in range(8)]
    world = ObstacleSet.from_boxes(
        [b for b in boxes if np.linalg.norm(b.center) > 2 and np.linalg.norm(b.center - [5, 0, 0]) > 2]
    )
    cfg = RouteConfig()
    route = plan_route(world, [0, 0, 0], [5, 0, 0], R, cfg)
    assert_clear(route, world, R + cfg.margin)


def test_enclosed_goal_is_refused():
    shell = [
        Box([2, -1.5, -1.5], [2.3, 1.5, 1.5]), Box([4.7, -1.5, -1.5], [5, 1.5, 1.5]),
        Box([2, -1.5, -1.5], [5, -1.2, 1.5]), Box([2, 1.2, -1.5], [5, 1.5, 1.5]),
        Box([2, -1.5, -1.5], [5, 1.5, -1.2]), Box([2, -1.5, 1.2], [5, 1.5, 1.5]),
    ]  # fmt: skip
    route = plan_route(ObstacleSet.from_boxes(shell), [0, 0, 0], [3.5, 0, 0], R)
    assert not route.found and route.reason.startswith("no route") and route.status is RouteStatus.NO_ROUTE
    assert route.points.shape == (0, 3) and route.length == np.inf


def test_gap_narrower_than_the_vehicle_is_refused():
    world = wall_with_hole(0.95 * R)  # width 1.9 r < 2 r
    cfg = RouteConfig(bounds_pad=0.0)
    route = plan_route(world, [-2, 2, 0], [2, 2, 0], R, cfg, bounds=Box([-3, -3, -3], [3, 5, 3]))
    assert not route.found and "no route" in route.reason and route.status is RouteStatus.NO_ROUTE


def test_start_in_an_obstacle_neighbourhood_is_refused():
    world = ObstacleSet.from_boxes([Box([1, -1, -1], [2, 1, 1])])
    route = plan_route(world, [0.7, 0, 0], [5, 0, 0], R)
    assert not route.found and "start" in route.reason and "not free" in route.reason
    assert route.status is RouteStatus.REFUSED_START
    route = plan_route(world, [-3, 0, 0], [2.3, 0, 0], R)
    assert route.status is RouteStatus.REFUSED_GOAL and "goal" in route.reason
    route = plan_route(world, [-3, 0, 0], [5, 0, 0], R, bounds=Box([-2, -3, -3], [6, 3, 3]))
    assert route.status is RouteStatus.REFUSED_START and "outside the search bounds" in route.reason


def test_a_grid_over_max_cells_is_not_planned():
    route = plan_route(wall_with_hole(0.9), [-2, 0, 0], [2, 0, 0], R, RouteConfig(max_cells=1000))
    assert route.status is RouteStatus.NOT_PLANNED and "max_cells" in route.reason and not route.found


def test_route_blocked_after_an_obstacle_appears_and_distance():
    world = ObstacleSet.from_boxes([Box([1.5, -1, -1], [2.5, 1, 1])])
    cfg = RouteConfig()
    route = plan_route(world, [0, 0, 0], [4, 0, 0], R, cfg)
    assert route.found and not route_blocked(route, world, R, cfg.margin, cfg.resolution)
    mid = route.points[len(route.points) // 2]
    new = ObstacleSet.from_boxes([*world, Box.around(mid, 0.2)])
    assert route_blocked(route, new, R, cfg.margin, cfg.resolution)
    assert distance_to_route(route.points[0], route) == 0.0
    assert distance_to_route(mid, route) < 1e-9
    assert distance_to_route([0, 0, 10], route) >= 10 - route.points[:, 2].max() - 1e-9


def test_free_line_is_a_straight_route():
    route = plan_route(ObstacleSet.from_boxes([Box([5, 5, 5], [6, 6, 6])]), [0, 0, 0], [3, 0, 0], R)
    assert route.found and route.points.shape == (2, 3) and route.length == pytest.approx(3.0)


@pytest.mark.parametrize(
    ("data", "field"),
    [({"time_limit": -1.0}, "time_limit"), ({"planner": "astar9"}, "planner"), ({"margin": -0.1}, "margin"),
     ({"resolution": 0.0}, "resolution"), ({"max_expansions": 0}, "max_expansions"),
     ({"max_iterations": 1.5}, "max_iterations")],
)  # fmt: skip
def test_bad_route_config_names_the_field(data, field):
    with pytest.raises(ConfigError) as exc:
        validate(RouteConfig, data, "route")
    assert exc.value.errors[0][0] == field


def test_grid_is_deterministic():
    world = wall_with_hole(0.9)
    cfg = RouteConfig(bounds_pad=0.0)
    a = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    b = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    np.testing.assert_array_equal(a.points, b.points)


def test_ompl_plan_is_deterministic_given_the_seed():
    code = (
        "from vk.config import RouteConfig\n"
        "from tests.geometry.test_route import wall_with_hole, R\n"
        "from vk.geometry.route import plan_route\n"
        "r = plan_route(wall_with_hole(0.9), [-2, 0, 0], [2, 0, 0], R,"
        " RouteConfig(planner='rrtconnect', bounds_pad=0.0, seed=7))\n"
        "print(r.points.round(9).tolist())\n"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True) for _ in range(2)]
    assert runs[0].stdout == runs[1].stdout and runs[0].stdout.strip()


class SlowClock:
    """A clock that advances ``step`` s per read: a machine far more loaded than any real one."""

    def __init__(self, step: float = 10.0):
        self.t, self.step, self.reads = 0.0, step, 0

    def __call__(self) -> float:
        self.reads += 1
        self.t += self.step
        return self.t


def test_the_route_does_not_depend_on_the_clock_without_a_time_limit():
    world, cfg = wall_with_hole(0.9), RouteConfig(bounds_pad=0.0)
    assert cfg.time_limit is None
    real = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    slow = SlowClock()
    late = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg, clock=slow)
    assert real.found and late.found and late.expansions == real.expansions > 4096
    np.testing.assert_array_equal(late.points, real.points)
    assert slow.reads == 2 and late.plan_ms == pytest.approx(1e4)  # read only for plan_ms
    assert real.plan_ms < 1e4


def test_a_time_limit_stops_on_the_given_clock():
    world = wall_with_hole(0.9)
    cfg = RouteConfig(bounds_pad=0.0, time_limit=1.0)
    assert plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg, clock=time.perf_counter).found
    route = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg, clock=SlowClock())
    assert route.status is RouteStatus.BUDGET_EXHAUSTED and "1.0 s" in route.reason and not route.found


def test_the_expansion_budget_stops_the_grid_search():
    world = wall_with_hole(0.9)
    full = plan_route(world, [-2, 0, 0], [2, 0, 0], R, RouteConfig(bounds_pad=0.0))
    cut = plan_route(world, [-2, 0, 0], [2, 0, 0], R, RouteConfig(bounds_pad=0.0, max_expansions=100))
    assert full.found and full.expansions > 100
    assert cut.status is RouteStatus.BUDGET_EXHAUSTED and cut.expansions == 100 and "100 expansions" in cut.reason
    just = plan_route(world, [-2, 0, 0], [2, 0, 0], R, RouteConfig(bounds_pad=0.0, max_expansions=full.expansions))
    np.testing.assert_array_equal(just.points, full.points)  # a budget that suffices changes nothing


def test_the_iteration_budget_stops_ompl():
    world = wall_with_hole(0.95 * R)  # narrower than the sphere: the sampling planner never succeeds
    bounds = Box([-3, -3, -3], [3, 5, 3])
    cfg = RouteConfig(planner="rrtconnect", bounds_pad=0.0, max_iterations=50)
    route = plan_route(world, [-2, 2, 0], [2, 2, 0], R, cfg, bounds=bounds)
    assert route.status is RouteStatus.BUDGET_EXHAUSTED and route.expansions == 50
    assert "50 iterations (rrtconnect)" in route.reason
    timed = cfg.model_copy(update={"max_iterations": 10**9, "time_limit": 1.0})
    route = plan_route(world, [-2, 2, 0], [2, 2, 0], R, timed, bounds=bounds, clock=SlowClock())
    assert route.status is RouteStatus.BUDGET_EXHAUSTED and "1.0 s (rrtconnect)" in route.reason


def test_route_status_and_found_agree():
    pts = np.array([[0.0, 0, 0], [1, 0, 0]])
    assert Route(pts, 1.0, "grid", 0.1, True).status is RouteStatus.FOUND  # found: the status may be left out
    r = Route(np.empty((0, 3)), np.inf, "grid", 0.1, False, "why", RouteStatus.NO_ROUTE)
    assert r.status == "no_route" and not r.found
    with pytest.raises(ValueError, match="needs its status"):
        Route(np.empty((0, 3)), np.inf, "grid", 0.1, False, "why")
    with pytest.raises(ValueError, match="contradicts"):
        Route(pts, 1.0, "grid", 0.1, False, None, RouteStatus.FOUND)
