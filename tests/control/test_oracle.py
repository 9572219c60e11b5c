"""The oracle J*: the closed-loop cost, and the full-knowledge OCP that normalises it."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from vk.config import MpcConfig, PlatformConfig
from vk.control.oracle import closed_loop_cost, solve_oracle
from vk.control.stages import stage_function
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.route import segment_free
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model

START, GOAL = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0])
EMPTY = ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3)))


@pytest.fixture(scope="module")
def cfg() -> MpcConfig:
    # CasADi's VM: no C compile in the tests (the compiled stages give the same numbers, only faster)
    base = MpcConfig()
    return base.model_copy(update={"solver": base.solver.model_copy(update={"compile": False})})


@pytest.fixture(scope="module")
def platform() -> PlatformConfig:
    return PlatformConfig()


@pytest.fixture(scope="module")
def slow(cfg, platform):
    return solve_oracle(EMPTY, START, GOAL, platform.safety_radius, cfg, platform, 1.0, 2.5)


def test_closed_loop_cost_known_answer():
    X = np.zeros((2, 12))
    X[0, 0] = 1.0  # 1 m off in x: q_x = 100
    X[1, 6] = 2.0  # 2 m/s in x: q_vx = 10 -> 40
    U = np.zeros((2, 6))
    U[0, 0] = 2.0  # u / u_max = 0.5 -> 0.25 R = 0.5
    U[1, :2] = 4.0  # 1 + 1 -> 2 R = 4
    q = (100.0,) * 6 + (10.0,) * 3 + (50.0,) * 3
    J = closed_loop_cost(X, U, np.zeros(12), q, input_weight=2.0, u_max=4.0, ts=0.1)
    assert J == pytest.approx(0.1 * (100 + 40 + 0.5 + 4))
    x_ref = np.zeros(12)
    x_ref[0] = 1.0  # now step 0 is on the reference and step 1 is 1 m off
    assert closed_loop_cost(X, U, x_ref, q, 2.0, 4.0, 0.1) == pytest.approx(0.1 * (0 + 100 + 40 + 0.5 + 4))
    assert closed_loop_cost(np.zeros((0, 12)), np.zeros((0, 6)), np.zeros(12), q, 1.0, 1.0, 0.02) == 0.0
    with pytest.raises(ValueError, match="as many steps"):
        closed_loop_cost(X, U[:1], np.zeros(12), q, 1.0, 1.0, 0.1)


def test_oracle_flight_is_the_mpc_model_on_the_ts_grid(slow, cfg, platform):
    assert slow.success and slow.status == "Solve_Succeeded"
    K = round(2.5 / cfg.ts)
    assert slow.X.shape == (K, 12) and slow.U.shape == (K, 6)
    model = hexarotor_model(platform)
    assert np.all(slow.U >= -1e-9) and np.all(slow.U <= model.u_max * (1 + 1e-9))
    np.testing.assert_allclose(slow.X[0, :3], START)
    # the inputs are held over dt, and replaying them on the MPC's stage gives the reported states and J
    assert np.all(slow.U[1:5] == slow.U[0])
    F = stage_function(model, cfg.ts, cfg.substeps)
    x = slow.X[0]
    for k in range(K):
        np.testing.assert_allclose(x, slow.X[k], atol=1e-9)
        x = np.asarray(F(x, slow.U[k] / model.u_max)).ravel()
    np.testing.assert_allclose(x, slow.final_state, atol=1e-9)
    x_ref = np.zeros(12)
    x_ref[:3] = GOAL
    J = closed_loop_cost(slow.X, slow.U, x_ref, cfg.q, cfg.input_weight, model.u_max, cfg.ts)
    assert slow.J == pytest.approx(J, rel=1e-12)
    assert slow.max_speed <= 1.0 + 1e-4


def test_oracle_beats_hovering_and_faster_is_cheaper(slow, cfg, platform):
    model = hexarotor_model(platform)
    K = len(slow.X)
    X = np.zeros((K, 12))
    X[:, :3] = START
    x_ref = np.zeros(12)
    x_ref[:3] = GOAL
    hover = closed_loop_cost(
        X, np.tile(hover_input(model), (K, 1)), x_ref, cfg.q, cfg.input_weight, model.u_max, cfg.ts
    )
    assert slow.J < hover
    fast = solve_oracle(EMPTY, START, GOAL, platform.safety_radius, cfg, platform, 4.0, 2.5)
    assert fast.success
    assert fast.J <= slow.J * (1 + 1e-6)
    assert fast.max_speed > 1.0  # the looser bound is used
    assert np.linalg.norm(fast.final_state[:3] - GOAL) < 0.05


def test_oracle_keeps_the_sphere_clear_of_an_obstacle_on_the_straight_line(cfg, platform):
    r = platform.safety_radius
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([3.0, 0.0, 1.0])
    world = ObstacleSet.from_boxes([Box.from_center_size([1.5, 0.0, 1.0], [0.4, 0.4, 0.4])])
    assert not segment_free(start, goal, world, r, 0.05)
    route = np.array([start, [1.0, 1.0, 1.0], [2.0, 1.0, 1.0], goal])
    assert all(segment_free(a, b, world, r, 0.05) for a, b in itertools.pairwise(route))
    res = solve_oracle(world, start, goal, r, cfg, platform, 2.0, 4.0, route)
    assert res.success and res.obstacles == 1
    points = np.vstack([res.X[:, :3], res.final_state[None, :3]])
    clearance = min(world.min_clearance(p, r) for p in points)
    assert clearance >= -1e-3
    assert res.min_clearance_m == pytest.approx(clearance, abs=1e-9)
    assert np.linalg.norm(res.final_state[:3] - goal) < 0.1


def test_oracle_is_deterministic(slow, cfg, platform):
    again = solve_oracle(EMPTY, START, GOAL, platform.safety_radius, cfg, platform, 1.0, 2.5)
    assert again.J == slow.J
    np.testing.assert_array_equal(again.X, slow.X)
    np.testing.assert_array_equal(again.U, slow.U)
    assert again.iterations == slow.iterations


def test_oracle_failure_reports_nan(cfg, platform):
    res = solve_oracle(EMPTY, START, GOAL, platform.safety_radius, cfg, platform, 1.0, 1.0, max_iter=2)
    assert not res.success
    assert res.status == "Maximum_Iterations_Exceeded"
    assert math.isnan(res.J)
    assert res.iterations == 2


def test_oracle_rejects_bad_arguments(cfg, platform):
    with pytest.raises(ValueError, match="speed and duration"):
        solve_oracle(EMPTY, START, GOAL, 0.5, cfg, platform, 0.0, 1.0)
    with pytest.raises(ValueError, match="goal"):
        solve_oracle(EMPTY, START, np.zeros(4), 0.5, cfg, platform, 1.0, 1.0)
    with pytest.raises(ValueError, match="route_points"):
        solve_oracle(EMPTY, START, GOAL, 0.5, cfg, platform, 1.0, 1.0, np.zeros((2, 2)))


def test_oracle_solves_again_with_an_obstacle_the_filter_left_out(cfg, platform):
    # the route detours far around the box, beyond the filter's reach: the first optimum cuts back through it
    r = platform.safety_radius
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([4.0, 0.0, 1.0])
    world = ObstacleSet.from_boxes([Box.from_center_size([2.0, 0.0, 1.0], [0.3, 0.3, 0.3])])
    route = np.array([start, [2.0, 2.5, 1.0], goal])
    res = solve_oracle(world, start, goal, r, cfg, platform, 2.0, 4.0, route, obstacle_margin=0.0)
    assert res.success and res.solves == 2 and res.obstacles == 1
    assert res.min_clearance_m >= -1e-3
