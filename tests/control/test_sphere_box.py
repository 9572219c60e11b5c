"""The sphere box in the MPC and the route guidance: a start 0.1 m sphere-clear of an obstacle's edge but not
cube-clear is infeasible at once with the paper's cube box and takes off with the sphere box."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from vk.config import BoxConfig, load_mpc, load_scenario
from vk.control.guidance import plan_guided_route, planning_world, route_box
from vk.control.mpc import MpcController
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.layouts import Layout
from vk.geometry.route import RouteStatus
from vk.geometry.shrinking import greedy_box
from vk.service.evaluate import fly_layout
from vk.service.flight import with_terminal

START = np.array([0.0, 0.0, 1.0])
GOAL = (-1.5, 1.5, 1.0)


def edge_spec(r: float, clear: float = 0.1) -> list[dict]:
    """A 1 x 1 x 2 m box whose vertical edge lies diagonally in front of START (+x, +y), ``r + clear`` away."""
    a = (r + clear) / np.sqrt(2)
    return [{"center": [a + 0.5, a + 0.5, 1.0], "size": [1.0, 1.0, 2.0]}]


@pytest.fixture(scope="module")
def platform():
    return load_scenario("paper").platform


def mpc(platform, kernel, shape: str) -> MpcController:
    return MpcController(
        with_terminal(load_mpc("paper"), "kernel"), platform, np.array([*GOAL, 0, 0, 0]), BoxConfig(shape=shape), kernel
    )


def test_the_field_case_is_sphere_clear_but_not_cube_clear(platform):
    r = platform.safety_radius
    world = ObstacleSet.from_specs(edge_spec(r))
    assert world.min_clearance(START, r) == pytest.approx(0.1)
    assert world.overlapping(Box.around(START, r)).any()
    assert BoxConfig().shape == "sphere"  # the default


def test_first_solve_is_infeasible_with_the_cube_and_feasible_with_the_sphere(platform, kernel):
    r = platform.safety_radius
    world = ObstacleSet.from_specs(edge_spec(r))
    x0 = np.concatenate([START, np.zeros(9)])
    cube = mpc(platform, kernel, "cube").prepare(x0, world)
    assert not cube.feasible
    assert not cube.box.eroded(r).contains(START)  # the cube box cannot keep p0 in its eroded form
    c = mpc(platform, kernel, "sphere")
    plan = c.prepare(x0, world)
    assert plan.feasible, plan.reason
    assert plan.box.eroded(r).contains(START)
    assert world.overlapping(plan.box).any()  # the implied box overlaps the edge: only its erosion is free
    assert world.admits(plan.box, r, "sphere") and not world.admits(plan.box, r, "cube")
    # every predicted centre keeps its r-sphere clear
    assert min(world.min_clearance(p, r) for p in plan.X[:, :3]) >= -1e-6
    first = c.solve(x0, world)
    assert first.feasible, first.reason


def test_use_box_is_shape_aware(platform, kernel):
    r = platform.safety_radius
    world = ObstacleSet.from_specs(edge_spec(r))
    g = greedy_box(START, world, 2.0, r, shape="sphere")
    sphere, cube = mpc(platform, kernel, "sphere"), mpc(platform, kernel, "cube")
    sphere.use_box(START, world, g.box)
    assert sphere.box(START, world) is g.box
    with pytest.raises(ValueError, match="overlaps an obstacle"):
        cube.use_box(START, world, g.box)
    too_big = Box(g.box.lo, g.box.hi + np.array([0.05, 0.05, 0.0]))  # its erosion's corner comes within r of the edge
    with pytest.raises(ValueError, match="r-sphere"):
        sphere.use_box(START, world, too_big)


@pytest.mark.parametrize("shape", ["cube", "sphere"])
def test_a_short_flight_leaves_the_start_only_with_the_sphere(platform, kernel, shape):
    lay = Layout(name="edge", start=tuple(START), goal=GOAL, obstacles=edge_spec(platform.safety_radius))
    row, df = fly_layout(lay, terminal="kernel", guidance="route", duration=2.0, box={"shape": shape})
    moved = float(np.linalg.norm(df[["p_x", "p_y", "p_z"]].to_numpy() - START, axis=1).max())
    assert row["min_clearance_m"] >= 0
    if shape == "cube":
        assert row["outcome"] != "success" and moved < 0.01  # never leaves the start
        assert df["status"].iloc[0] == "infeasible"
    else:
        assert df["status"].iloc[0] == "feasible"
        assert moved > 1.0 and row["outcome"] == "success", row["outcome"]


def test_route_guidance_plans_for_the_sphere(platform):
    r = platform.safety_radius
    world = ObstacleSet.from_specs(edge_spec(r))
    margin = load_mpc("paper").box_margin
    cube = plan_guided_route(world, START, GOAL, r, margin)
    assert not cube.found and cube.status == RouteStatus.REFUSED_START  # the start is in the cube-grown edge
    sphere = plan_guided_route(world, START, GOAL, r, margin, shape="sphere")
    assert sphere.found
    assert planning_world(world, r + margin, "sphere") is world
    # the route keeps the sphere of radius r (+ the planner's margin) clear of the edge
    pts = np.linspace(sphere.points[:-1], sphere.points[1:], 20).reshape(-1, 3)
    assert min(world.min_clearance(p, r) for p in pts) >= -1e-9


def test_route_box_for_the_sphere_keeps_the_route_ahead(platform):
    r = platform.safety_radius
    clearance = r + load_mpc("paper").box_margin
    world = ObstacleSet.from_specs(edge_spec(r))
    ahead = START + np.outer(np.linspace(0.1, 1.0, 10), [-1.0, 0.0, 0.0])  # straight away from the edge, along -x
    assert route_box(START, ahead, world, 2.0, clearance) is None  # the cube core at p0 is not free
    box, k = route_box(START, ahead, world, 2.0, clearance, "sphere", r)
    assert k == len(ahead) - 1
    e = box.eroded(clearance)
    assert e.contains(START) and e.contains(ahead[k])
    assert world.admits(box, r, "sphere")
    assert world.box_distance(box.eroded(r)).min() >= r - 1e-9
    # diagonally away (-x, +y) the core (the box of p0 and the point) soon reaches toward the edge along y
    diagonal = START + np.outer(np.linspace(0.1, 1.0, 10), np.array([-1.0, 1.0, 0.0]) / np.sqrt(2))
    box, k = route_box(START, diagonal, world, 2.0, clearance, "sphere", r)
    assert 0 <= k < len(diagonal) - 1 and box.eroded(clearance).contains(diagonal[k])
    assert world.admits(box, r, "sphere")


@settings(max_examples=60)
@given(
    st.lists(st.tuples(*[st.floats(-3.0, 3.0)] * 3, *[st.floats(0.1, 2.0)] * 3), max_size=10),
    st.tuples(*[st.floats(-0.4, 0.4)] * 3),
    st.lists(st.tuples(*[st.floats(-0.3, 0.3)] * 3), min_size=1, max_size=20),
)
def test_route_box_sphere_property(specs, p0, steps):
    """Random worlds: the sphere route box's erosion by r keeps every centre's sphere free, stays in B_0 and
    its erosion by the clearance holds p0 and the farthest admitted route point."""
    r, clearance = 0.557, 0.567
    world = ObstacleSet.from_specs([{"center": s[:3], "size": s[3:]} for s in specs])
    p0 = np.array(p0)
    # p0's core, the cube p0 +- margin, is then at least r from every obstacle
    assume(world.min_clearance(p0, r + np.sqrt(3) * (clearance - r)) > 1e-9 if len(world) else True)
    ahead = p0 + np.cumsum(np.array(steps), axis=0)
    out = route_box(p0, ahead, world, 2.0, clearance, "sphere", r)
    assert out is not None
    box, k = out
    assert Box.around(p0, 2.0).contains_box(box)
    assert world.admits(box, r, "sphere")
    e = box.eroded(clearance)
    assert e.contains(p0, tol=1e-9)
    if k >= 0:
        assert e.contains(ahead[k], tol=1e-9)
