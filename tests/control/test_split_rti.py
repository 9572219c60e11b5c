"""The split real-time iteration (preparation between samples, feedback at the measured state), the compiled
line search + rollout check, and the QP's warm start: each leaves the MPC's steps what they were."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import PlantConfig, load_mpc
from vk.control.info import StepInfo
from vk.control.mpc import MpcController
from vk.geometry.boxes import ObstacleSet
from vk.simulation.loop import fly
from vk.simulation.plant import Plant

OPEN = ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3)))
TARGET = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def controller(scenario, kernel, **solver):
    cfg = load_mpc("paper")
    if solver:
        cfg = cfg.model_copy(update={"solver": cfg.solver.model_copy(update=solver)})
    return MpcController(cfg, scenario.platform, TARGET, scenario.box, kernel)


def flight(c: MpcController, scenario, steps: int, split: bool, obstacles=OPEN):
    """(inputs, plans) of ``steps`` closed-loop steps on the nominal plant, with or without the preparation."""
    plant = Plant(scenario.platform, PlantConfig(), c.cfg.ts, np.zeros(12))
    c.prepare(plant.x.copy(), obstacles)
    us, plans = [], []
    for _ in range(steps):
        plan = c.solve(plant.x.copy(), obstacles)
        plant.step(plan.U[0])
        if split:
            c.prepare_next()
        us.append(plan.U[0].copy())
        plans.append(plan)
    return np.array(us), plans


def test_the_split_iteration_is_the_unsplit_one_to_the_bit(scenario, kernel):
    a, b = controller(scenario, kernel), controller(scenario, kernel)
    ua, pa = flight(a, scenario, 12, split=False)
    ub, pb = flight(b, scenario, 12, split=True)
    assert np.array_equal(ua, ub)
    assert [p.reason for p in pa] == [p.reason for p in pb]
    for p in pb[1:]:  # prepared between samples: the feedback is the step less the preparation
        t = p.timings
        assert t["preparation_ms"] > 0.0
        assert t["feedback_ms"] == pytest.approx(p.solve_ms - t["preparation_ms"])
    for p in pa:  # prepared inline: timed apart all the same, the step is both
        assert p.solve_ms == pytest.approx(p.timings["feedback_ms"] + p.timings["preparation_ms"])


def test_a_stale_preparation_is_not_used(scenario, kernel):
    a, b = controller(scenario, kernel), controller(scenario, kernel)
    flight(a, scenario, 4, split=False)
    flight(b, scenario, 4, split=True)
    saved = b.save_guess()
    b.restore_guess(None if saved is None else saved.copy())  # another iterate: the preparation is stale
    x = np.zeros(12)
    x[:3] = [0.05, 0.0, 0.02]
    pa, pb = a.solve(x, OPEN), b.solve(x, OPEN)
    assert np.array_equal(pa.U, pb.U)


def test_the_prepared_kernel_row_gives_the_same_steps(scenario, kernel):
    a, b = controller(scenario, kernel), controller(scenario, kernel, prepare_kernel=True)
    ua, _ = flight(a, scenario, 10, split=True)
    ub, _ = flight(b, scenario, 10, split=True)
    assert np.array_equal(ua, ub)


def test_the_compiled_pass_is_the_numpy_line_search_and_check(scenario, kernel):
    a, b = controller(scenario, kernel, compiled_pass=False), controller(scenario, kernel)
    assert a.solver._pass is None and b.solver._pass is not None
    ua, pa = flight(a, scenario, 12, split=True)
    ub, pb = flight(b, scenario, 12, split=True)
    # the same arithmetic but for the order of the sums: a merit test at the rounding level (a converged step,
    # dw ~ 1e-8) may take the other branch, far inside the solver's tolerance
    np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-6 * a.u_max)
    for x, y in zip(pa, pb, strict=True):
        assert x.reason == y.reason
        np.testing.assert_allclose(y.X, x.X, rtol=0, atol=1e-6)
        assert y.terminal_margin == pytest.approx(x.terminal_margin, abs=1e-6)


def test_the_qp_warm_start_starts_every_episode_cold(scenario, kernel):
    c = controller(scenario, kernel)
    u1, _ = flight(c, scenario, 6, split=True)
    u2, _ = flight(c, scenario, 6, split=True)  # prepare() resets: the same episode again
    assert np.array_equal(u1, u2)


def test_the_loop_prepares_between_samples(scenario):
    calls = []

    class Split:
        def step(self, x, world):
            calls.append("step")
            return np.full(6, 5000.0), StepInfo(verdict="feasible", reason="feasible", solve_ms=0.0, iterations=1)

        def prepare_next(self):
            calls.append("prepare_next")

    plant = Plant(scenario.platform, PlantConfig(), 0.02, np.zeros(12))
    fly(Split(), plant, OPEN, 3, radius=0.1)
    assert calls == ["step", "prepare_next"] * 3
