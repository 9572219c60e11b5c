"""The route planner (vk.geometry.route) and its config (vk.config.route)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from vk.config import ConfigError, RouteConfig, validate
from vk.geometry.boxes import SAFETY_RADIUS, Box, ObstacleSet
from vk.geometry.route import distance_to_route, plan_route, route_blocked

R = SAFETY_RADIUS
FAST = {"time_limit": 1.0}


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
    cfg = RouteConfig(planner=planner, bounds_pad=0.0, **FAST)
    route = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    assert_clear(route, world, R + cfg.margin)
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
    cfg = RouteConfig(**FAST)
    route = plan_route(world, [0, 0, 0], [5, 0, 0], R, cfg)
    assert_clear(route, world, R + cfg.margin)


def test_enclosed_goal_is_refused():
    shell = [
        Box([2, -1.5, -1.5], [2.3, 1.5, 1.5]), Box([4.7, -1.5, -1.5], [5, 1.5, 1.5]),
        Box([2, -1.5, -1.5], [5, -1.2, 1.5]), Box([2, 1.2, -1.5], [5, 1.5, 1.5]),
        Box([2, -1.5, -1.5], [5, 1.5, -1.2]), Box([2, -1.5, 1.2], [5, 1.5, 1.5]),
    ]  # fmt: skip
    route = plan_route(ObstacleSet.from_boxes(shell), [0, 0, 0], [3.5, 0, 0], R, RouteConfig(**FAST))
    assert not route.found and route.reason.startswith("no route")
    assert route.points.shape == (0, 3) and route.length == np.inf


def test_gap_narrower_than_the_vehicle_is_refused():
    world = wall_with_hole(0.95 * R)  # width 1.9 r < 2 r
    cfg = RouteConfig(bounds_pad=0.0, **FAST)
    route = plan_route(world, [-2, 2, 0], [2, 2, 0], R, cfg, bounds=Box([-3, -3, -3], [3, 5, 3]))
    assert not route.found and "no route" in route.reason


def test_start_in_an_obstacle_neighbourhood_is_refused():
    world = ObstacleSet.from_boxes([Box([1, -1, -1], [2, 1, 1])])
    route = plan_route(world, [0.7, 0, 0], [5, 0, 0], R, RouteConfig(**FAST))
    assert not route.found and "start" in route.reason and "not free" in route.reason


def test_route_blocked_after_an_obstacle_appears_and_distance():
    world = ObstacleSet.from_boxes([Box([1.5, -1, -1], [2.5, 1, 1])])
    cfg = RouteConfig(**FAST)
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
     ({"resolution": 0.0}, "resolution")],
)  # fmt: skip
def test_bad_route_config_names_the_field(data, field):
    with pytest.raises(ConfigError) as exc:
        validate(RouteConfig, data, "route")
    assert exc.value.errors[0][0] == field


def test_grid_is_deterministic():
    world = wall_with_hole(0.9)
    cfg = RouteConfig(bounds_pad=0.0, **FAST)
    a = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    b = plan_route(world, [-2, 0, 0], [2, 0, 0], R, cfg)
    np.testing.assert_array_equal(a.points, b.points)


def test_ompl_plan_is_deterministic_given_the_seed():
    code = (
        "from vk.config import RouteConfig\n"
        "from tests.geometry.test_route import wall_with_hole, R\n"
        "from vk.geometry.route import plan_route\n"
        "r = plan_route(wall_with_hole(0.9), [-2, 0, 0], [2, 0, 0], R,"
        " RouteConfig(planner='rrtconnect', bounds_pad=0.0, seed=7, time_limit=0.3))\n"
        "print(r.points.round(9).tolist())\n"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True) for _ in range(2)]
    assert runs[0].stdout == runs[1].stdout and runs[0].stdout.strip()
