"""Route guidance (vk.control.guidance): a dead end of the paper's scheme is flown to the goal with a route,
an enclosed goal has no route, a route blocked by a new obstacle is replanned; the safety layer is unchanged."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError

from vk.config import MpcConfig, PlantConfig, ScenarioConfig, load_mpc
from vk.config.mpc import GuidanceConfig
from vk.config.scenario import BoxConfig
from vk.control.guidance import (
    RouteGuidance,
    farthest_in_box,
    no_route_proven,
    plan_guided_route,
    planning_world,
    route_box,
    route_budget,
)
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.route import Route, RouteStatus, plan_route, route_blocked
from vk.service.flight import flight_controller, with_guidance
from vk.simulation import Plant, fly
from vk.simulation.metrics import at_goal

# a wall (a plate 3 m x 3 m, 0.3 m thick) between start and goal: the greedy box stops under it
WALL = [{"center": [0.0, 0.0, 2.0], "size": [3.0, 3.0, 0.3]}]
GOAL = (0.0, 0.0, 4.0, 0.0, 0.0, 0.0)


def _scenario(obstacles, target=GOAL, duration=5.0) -> ScenarioConfig:
    return ScenarioConfig(name="wall", target=target, duration=duration, obstacles=obstacles)


def _fly(scenario: ScenarioConfig, cfg: MpcConfig):
    ctrl = flight_controller(scenario, cfg)[0].outer
    world = ObstacleSet.from_specs(scenario.obstacles)
    duration = scenario.duration
    if isinstance(ctrl, RouteGuidance):
        duration = route_budget(duration, ctrl.plan(np.zeros(3), world), cfg.guidance)
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    episode = fly(ctrl, plant, world, round(duration / cfg.ts), radius=scenario.platform.safety_radius)
    return ctrl, episode


@pytest.fixture(scope="module")
def paper_cfg():
    return load_mpc("paper")


def test_wall_is_a_dead_end_without_a_route_and_flown_with_one(paper_cfg):
    scenario = _scenario(WALL)
    _, none = _fly(scenario, with_guidance(paper_cfg, "none"))
    assert not at_goal(none.final_state, np.array(GOAL))  # parked under the wall
    assert min(r.clearance for r in none) >= 0
    ctrl, guided = _fly(scenario, with_guidance(paper_cfg, "route"))
    assert ctrl.route.found and ctrl.route.length > 4.5  # a detour around the plate
    assert at_goal(guided.final_state, np.array(GOAL))
    assert min(r.clearance for r in guided) >= 0
    assert all(r.info.mode == "nominal" for r in guided)  # the safety layer never had to step in
    assert ctrl.plan_count == 1 and len(ctrl.log) == len(guided)
    assert np.median([e["guidance_ms"] for e in ctrl.log]) < 1.0  # generous: a shared CI machine


def test_enclosed_goal_has_no_route(paper_cfg):
    # a closed shell of six plates around the goal
    c, h, t = np.array(GOAL[:3]), 1.5, 0.2
    shell = []
    for a in range(3):
        for sgn in (-1, 1):
            centre, size = c.copy(), np.full(3, 2 * h + t)
            centre[a] += sgn * h
            size[a] = t
            shell.append({"center": centre.tolist(), "size": size.tolist()})
    scenario = _scenario(shell)
    ctrl = flight_controller(scenario, with_guidance(paper_cfg, "route"))[0].outer
    route = ctrl.plan(np.zeros(3), ObstacleSet.from_specs(scenario.obstacles))
    assert not route.found and no_route_proven(route), route.reason
    assert route.status is RouteStatus.NO_ROUTE and ctrl.plans[-1].status is RouteStatus.NO_ROUTE
    assert ctrl.plans[-1].cause == "initial" and ctrl.plan_ms_total > 0 and ctrl.plans[-1].no_route


def test_replans_when_a_new_obstacle_blocks_the_route(paper_cfg):
    scenario = _scenario([], target=(3.0, 0.0, 3.0, 0.0, 0.0, 0.0))
    ctrl = flight_controller(scenario, with_guidance(paper_cfg, "route"))[0].outer
    empty = ObstacleSet.from_specs([])
    x = np.zeros(12)
    ctrl.prepare(x, empty)
    assert len(ctrl.route.points) == 2  # the straight line
    for _ in range(3):
        ctrl.step(x, empty)
    assert ctrl.plan_count == 1
    aside = ObstacleSet.from_specs([{"center": [-3.0, 3.0, 0.0], "size": [0.5, 0.5, 0.5]}])
    ctrl.step(x, aside)  # a new world, the route still free: no replan
    assert ctrl.plan_count == 1
    block = ObstacleSet.from_specs([{"center": [1.5, 0.0, 1.5], "size": [1.0, 3.0, 1.0]}])
    u, info = ctrl.step(x, block)
    assert ctrl.plan_count == 2 and ctrl.plans[-1].cause == "blocked" and ctrl.log[-1]["replanned"]
    assert ctrl.route.found and not route_blocked(ctrl.route, ctrl.planning_world(block), 0.0, 0.05, 0.1)
    assert np.all(np.isfinite(u)) and info.verdict in ("feasible", "infeasible")


def test_bad_planner_config_names_the_field():
    with pytest.raises(ValidationError, match=r"guidance\.route\.planner"):
        MpcConfig.model_validate({"guidance": {"kind": "route", "route": {"planner": "dijkstra"}}})
    with pytest.raises(ValidationError, match=r"guidance\.route\.resolution"):
        MpcConfig.model_validate({"guidance": {"route": {"resolution": -1.0}}})
    with pytest.raises(ValidationError, match=r"guidance\.kind"):
        MpcConfig.model_validate({"guidance": {"kind": "astar"}})


def test_farthest_in_box_and_route_box():
    pts = np.array([[0.0, 0, 0], [2, 0, 0], [2, 2, 0]])
    arc = np.array([0.0, 2, 4])
    assert farthest_in_box(pts, arc, np.array([-1.0, -1, -1]), np.array([3.0, 1, 1])) == pytest.approx(3.0)
    assert farthest_in_box(pts, arc, np.array([5.0, 5, 5]), np.array([6.0, 6, 6])) is None
    world = ObstacleSet.from_specs([{"center": [1.0, 1.5, 0.0], "size": [1.0, 1.0, 1.0]}])
    ahead = np.array([[0.5 * k, 0.0, 0.0] for k in range(1, 5)])
    box, k = route_box(np.zeros(3), ahead, world, 3.0, 0.3)
    assert not world.overlapping(box).any()
    assert box.eroded(0.3).contains(ahead[k]) and box.eroded(0.3).contains(np.zeros(3))


def test_budget_scales_with_the_route():
    cfg = GuidanceConfig(kind="route", speed=1.0, settle=2.0)

    class R:
        found, length = True, 7.0

    assert route_budget(5.0, R(), cfg) == pytest.approx(9.0)
    assert route_budget(5.0, None, cfg) == 5.0
    assert route_budget(5.0, R(), cfg.model_copy(update={"scale_duration": False})) == 5.0


def test_set_target_can_keep_the_warm_start(paper_cfg):
    scenario = _scenario([])
    ctrl = flight_controller(scenario, with_guidance(paper_cfg, "route"))[0].outer
    mpc, empty = ctrl.mpc, ObstacleSet.from_specs([])
    mpc.prepare(np.zeros(12), empty)
    w = mpc.save_guess()
    mpc.set_target(np.array([1.0, 0, 1, 0, 0, 0]), keep_warm_start=True)
    assert mpc.save_guess() is w and np.allclose(mpc.target[:3], [1, 0, 1])
    mpc.set_target(np.array(GOAL))
    assert mpc.save_guess() is None
    box = Box(np.array([-1.0, -1, -1]), np.array([1.0, 1, 1]))
    mpc.use_box(np.zeros(3), empty, box)
    assert mpc.box(np.zeros(3), empty) is box


class _Mpc:
    """The MPC interface the guidance's planning uses (no solver: planning and the budget only)."""

    cfg = MpcConfig()
    box_cfg = BoxConfig(shape="cube")

    def set_target(self, target, keep_warm_start=False) -> None:
        self.target = np.asarray(target, float)


class _Supervisor:
    mpc = _Mpc()


def test_a_longer_replanned_route_grows_the_budget():
    cfg = GuidanceConfig(kind="route", speed=1.0, settle=2.0)
    ctrl = RouteGuidance(_Supervisor(), cfg, np.array([4.0, 0, 0, 0, 0, 0]), 0.3)
    empty = ObstacleSet.from_specs([])
    first = ctrl.plan(np.zeros(3), empty)
    assert first.found and first.length == pytest.approx(4.0)
    assert ctrl.budget_s(7.0) == 7.0  # 4 m / 1 m/s + 2 s < 7 s
    assert ctrl.budget_s(5.0) == pytest.approx(6.0) == route_budget(5.0, first, cfg)
    # after 1 m of flight a wall between the vehicle and the goal: the new route goes around it
    ctrl._travelled = 1.0
    wall = ObstacleSet.from_specs([{"center": [2.5, 0.0, 0.0], "size": [0.3, 2.0, 2.0]}])
    again = ctrl.plan(np.array([1.0, 0, 0]), wall, "blocked", 50)
    assert again.found and again.length > 3.5
    assert ctrl.plans[-1].travelled == 1.0
    grown = (1.0 + again.length) / cfg.speed + cfg.settle
    assert ctrl.budget_s(5.0) == pytest.approx(grown) and grown > route_budget(5.0, first, cfg)
    # a stuck vehicle replanning in place (nothing flown since) does not grow it further
    ctrl.plan(np.array([1.0, 0, 0]), wall, "off-route", 200)
    assert ctrl.budget_s(5.0) == pytest.approx(grown)
    # a plan that finds nothing adds nothing
    ctrl.plan(np.array([2.5, 0, 0]), wall, "off-route", 250)
    assert not ctrl.plans[-1].found and ctrl.plans[-1].status is RouteStatus.REFUSED_START
    assert ctrl.budget_s(5.0) == pytest.approx(grown)
    # the growth is capped at budget_growth x the first route's budget (every flight ends)
    ctrl._travelled = 100.0
    ctrl.plan(np.array([1.0, 0, 0]), wall, "off-route", 300)
    assert ctrl.budget_s(5.0) == pytest.approx(cfg.budget_growth * 6.0)
    ctrl.cfg = cfg.model_copy(update={"scale_duration": False})
    assert ctrl.budget_s(5.0) == 5.0


def test_guided_planning_branches_on_the_status():
    g = GuidanceConfig(kind="route")
    world = ObstacleSet.from_specs([{"center": [0.0, 0.0, 2.0], "size": [3.0, 3.0, 0.3]}])
    r, margin = 0.3, 0.05
    # a start closer than r + box margin + route margin (admissible for the cube): planned without the margins
    start = [0.0, 0.0, 1.85 - r - 0.07]
    with_margins = plan_route(planning_world(world, r + margin), start, [0.0, 0.0, 4.0], 0.0, g.route)
    assert with_margins.status is RouteStatus.REFUSED_START
    route = plan_guided_route(world, start, [0.0, 0.0, 4.0], r, margin, g)
    assert route.found and route.status is RouteStatus.FOUND and route.plan_ms > 0
    # a goal inside the plate: refused (also without the margins), and final
    goal = plan_guided_route(world, [0.0, 0.0, 0.0], [0.0, 0.0, 2.0], r, margin, g)
    assert goal.status is RouteStatus.REFUSED_GOAL and no_route_proven(goal)
    # a start inside it: refused, no proof (the vehicle may move)
    inside = plan_guided_route(world, [0.0, 0.0, 2.0], [0.0, 0.0, 4.0], r, margin, g)
    assert inside.status is RouteStatus.REFUSED_START and not no_route_proven(inside)
    # a search that runs out of its budget is no proof either
    tight = g.model_copy(update={"route": g.route.model_copy(update={"max_expansions": 1})})
    cut = plan_guided_route(world, [0.0, 0.0, 0.0], [0.0, 0.0, 4.0], r, margin, tight)
    assert cut.status is RouteStatus.BUDGET_EXHAUSTED and not no_route_proven(cut)


def test_the_no_route_decision_reads_the_status_not_the_reason():
    """Rewording a planner's message changes nothing: the decision is the status's alone."""
    empty = np.empty((0, 3))
    final = {RouteStatus.NO_ROUTE, RouteStatus.REFUSED_GOAL}
    words = (None, "", "no route at resolution 0.1 m: the free cells do not reach the goal", "budget spent", "x")
    for status in RouteStatus:
        if status is RouteStatus.FOUND:
            continue
        decisions = {no_route_proven(Route(empty, np.inf, "grid", 0.1, False, w, status)) for w in words}
        assert decisions == {status in final}, status
    # a planned route whose reason is reworded keeps its decision
    world = ObstacleSet.from_specs([{"center": [0.0, 0.0, 2.0], "size": [3.0, 3.0, 0.3]}])
    goal = plan_guided_route(world, [0.0, 0.0, 0.0], [0.0, 0.0, 2.0], 0.3, 0.05, GuidanceConfig(kind="route"))
    for reason in ("the planner gave up", "no route found within 10 iterations", None):
        assert no_route_proven(replace(goal, reason=reason)) == no_route_proven(goal) is True
