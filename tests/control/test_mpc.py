"""The MPC: one step moves toward the target within every constraint; SQP agrees with IPOPT;
an active kernel constraint holds; infeasibility is reported, never hidden."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import ConfigError, MpcConfig, PlantConfig, load_mpc, validate
from vk.control.mpc import MpcController
from vk.control.ocp import IpoptReference
from vk.geometry.boxes import Box, ObstacleSet
from vk.service.flight import with_terminal
from vk.simulation.plant import Plant

OPEN = ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3)))
TARGET = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def controller(scenario, kernel, terminal="kernel", target=TARGET, **solver):
    cfg = with_terminal(load_mpc("paper"), terminal)
    if solver:
        cfg = cfg.model_copy(update={"solver": cfg.solver.model_copy(update=solver)})
    return MpcController(cfg, scenario.platform, target, scenario.box, kernel if terminal == "kernel" else None)


def assert_plan_within_constraints(c: MpcController, plan, tol=1e-6):
    pb = c.problem
    e = plan.box.eroded(pb.radius)
    P = plan.X[1:, :3]
    assert np.all(P >= e.lo - tol) and np.all(P <= e.hi + tol), "rollout leaves the eroded box"
    assert np.abs(plan.X[1:, 3:5]).max() <= pb.attitude_max + 1e-3
    assert plan.U.min() >= 0.0 and plan.U.max() <= pb.model.u_max


def test_one_step_moves_toward_target_within_constraints(scenario, kernel):
    c = controller(scenario, kernel)
    x0 = np.zeros(12)
    plan = c.solve(x0, OPEN)
    assert plan.feasible, plan.reason
    assert_plan_within_constraints(c, plan)
    d0 = np.linalg.norm(x0[:3] - TARGET[:3])
    assert np.linalg.norm(plan.X[-1, :3] - TARGET[:3]) < 0.5 * d0
    # the margin is recomputed from the rollout here, not taken from a flag
    assert c.problem.kernel.margin(plan.X[-1], plan.box.lo, plan.box.hi) >= -c.cfg.feasibility.terminal_tol
    plant = Plant(scenario.platform, PlantConfig(), c.cfg.ts, x0)
    for _ in range(10):
        u, info = c.step(plant.x, OPEN)
        assert info.verdict == "feasible"
        plant.step(u)
    assert np.linalg.norm(plant.x[:3] - TARGET[:3]) < d0 - 0.05


@pytest.mark.parametrize("terminal", ["kernel", "equilibrium", "none"])
def test_sqp_agrees_with_ipopt_on_a_converged_plan(scenario, kernel, terminal):
    c = controller(scenario, kernel, terminal, init_iterations=80, step_tol=1e-9)
    x0 = np.zeros(12)
    x0[6:9] = [0.3, -0.2, 0.4]
    box = Box.around(x0[:3], 2.0)
    res = c.solver.solve(x0, box, c.problem.hover_guess(x0), 80)
    assert res.success, res.status
    X, U = c.problem.unpack(res.w)
    ref = IpoptReference(c.problem, tol=1e-9).solve(x0, box, res.w)
    assert ref.success, ref.status
    assert np.abs(ref.X - X).max() < 2e-3
    assert np.abs(ref.U - U).max() < 2e-2
    cost_sqp, cost_ref = c.problem.cost(res.w), c.problem.cost(c.problem.pack(ref.X, ref.U))
    assert abs(cost_sqp - cost_ref) <= 1e-4 * cost_ref


def test_active_kernel_constraint_holds_on_the_plan(scenario, kernel):
    """The paper's start: the target lies beyond the ceiling, so the plan ends against the box with speed."""
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    target = np.array(scenario.target)
    c = controller(scenario, kernel, "kernel", target, init_iterations=40)
    plan = c.solve(np.zeros(12), obstacles)
    assert plan.feasible, plan.reason
    assert_plan_within_constraints(c, plan)
    free = controller(scenario, kernel, "none", target, init_iterations=40).solve(np.zeros(12), obstacles)
    term = c.problem.kernel
    # without the constraint the terminal state is not viable: the constraint is active ...
    assert term.margin(free.X[-1], free.box.lo, free.box.hi) < -0.1
    # ... and with it the plan's terminal state satisfies (1 - alpha) phi >= ||nu|| up to the tolerance
    margin = term.margin(plan.X[-1], plan.box.lo, plan.box.hi)
    assert -c.cfg.feasibility.terminal_tol <= margin < 0.1
    assert np.linalg.norm(plan.X[-1, 6:12]) > 0.1
    # the merit penalty grew with the active constraint's multiplier; a reset (a new episode) starts it afresh
    assert c.solver.mu > 1.0
    c.reset()
    assert c.solver.mu == 1.0


def test_infeasible_ocp_is_reported_not_applied_as_feasible(scenario, kernel):
    """5 m/s toward a wall 0.8 m ahead: no admissible input stops the r-sphere in time."""
    wall = ObstacleSet.from_specs([{"center": [1.5, 0.0, 0.0], "size": [0.2, 6.0, 6.0]}])
    c = controller(scenario, kernel, "kernel", np.array([0.0, 0, 0, 0, 0, 0]))
    x0 = np.zeros(12)
    x0[6] = 5.0
    plan = c.solve(x0, wall)
    assert not plan.feasible
    assert plan.reason != "feasible"
    _, info = c.step(x0, wall)
    assert info.verdict == "infeasible" and info.reason


def test_an_infeasible_qp_is_a_failure_not_a_solution(scenario, kernel):
    """The eroded box lies 1 m away from the vehicle at rest: x_1 cannot be in it."""
    c = controller(scenario, kernel)
    x0 = np.zeros(12)
    res = c.solver.solve(x0, Box([1.0, 1.0, 1.0], [3.5, 3.5, 3.5]), c.problem.hover_guess(x0), 1)
    assert not res.success and res.status.startswith("qp_failed")
    ok = c.solver.solve(x0, Box.around(x0[:3], 2.0), c.problem.hover_guess(x0), 1)
    assert ok.success and ok.status == "ok"


def test_bad_mpc_config_names_the_field():
    with pytest.raises(ConfigError) as exc:
        validate(MpcConfig, {"terminal": {"kind": "viable", "alpha": 1.5}}, "test.yaml")
    text = str(exc.value)
    assert "terminal.kind" in text and "terminal.alpha" in text
    with pytest.raises(ConfigError, match="horizon"):
        validate(MpcConfig, {"horizon": 1}, "test.yaml")


def test_kernel_terminal_needs_a_kernel(scenario):
    with pytest.raises(ValueError, match="needs a kernel"):
        MpcController(load_mpc("paper"), scenario.platform, TARGET, scenario.box, None)


def test_prepare_runs_the_cold_start_before_the_loop(scenario, kernel):
    c = controller(scenario, kernel)
    x0 = np.zeros(12)
    cold = c.prepare(x0, OPEN)
    assert cold.feasible and cold.iterations > 1
    first = c.solve(x0, OPEN)  # the loop's first step: one real-time iteration from the cold start, unshifted
    assert first.feasible and first.iterations == 1
    assert np.abs(first.U[0] - cold.U[0]).max() < 0.05 * c.u_max


def test_the_box_follows_the_box_config_shape(scenario, kernel):
    """``BoxConfig.shape`` picks the greedy box; ``use_box`` checks a given box by the same shape's rule."""
    from vk.config import BoxConfig
    from vk.geometry.shrinking import greedy_box

    r = scenario.platform.safety_radius
    a = (r + 0.1) / np.sqrt(2)  # an edge diagonally 0.1 m sphere-clear of the origin, not cube-clear
    edge = ObstacleSet([[a, a, -1.0]], [[a + 1.0, a + 1.0, 1.0]])
    cfg = with_terminal(load_mpc("paper"), "kernel")
    for shape in ("sphere", "cube"):
        c = MpcController(cfg, scenario.platform, TARGET, BoxConfig(shape=shape), kernel)
        assert c.box(np.zeros(3), edge) == greedy_box(np.zeros(3), edge, 2.0, r, "robust", shape).box
        other = greedy_box(np.zeros(3), edge, 2.0, r, "robust", "cube" if shape == "sphere" else "sphere").box
        if shape == "sphere":
            c.use_box(np.zeros(3), edge, other)  # a cube box is free for the sphere too
        else:
            with pytest.raises(ValueError, match="overlaps"):
                c.use_box(np.zeros(3), edge, other)  # the sphere's implied box overlaps the edge
    assert MpcController(cfg, scenario.platform, TARGET, None, kernel).box_cfg.shape == "sphere"
