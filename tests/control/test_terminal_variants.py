"""The safe-MPC lab's baselines as terminal kinds: the soft terminal constraint and the receding constraint."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from vk.config import PlantConfig, load_mpc, load_scenario
from vk.control.abort import SafeAbort
from vk.control.mpc import MpcController
from vk.control.ocp import IpoptReference
from vk.geometry.boxes import ObstacleSet
from vk.service.flight import with_terminal
from vk.service.models import load_kernel
from vk.simulation import Plant, fly

# A short horizon and a fast climb toward the paper scene's ceiling (z = 2.75): at 5.4 m/s no plan keeps the
# kernel row at x_N (the hard problem is infeasible) while the box still holds the whole horizon.
N = 20
FAST, SLOWER = 5.4, 4.0


@pytest.fixture(scope="module")
def paper():
    scenario = load_scenario("paper")
    return scenario, load_kernel("shipped"), ObstacleSet.from_specs(scenario.obstacles)


def controller(paper, kind, horizon=N, terminal=None, solver=None, q_scale=1.0):
    scenario, kernel, _ = paper
    cfg = with_terminal(load_mpc("paper"), kind).model_copy(update={"horizon": horizon})
    q = tuple(w * q_scale if i < 3 else w for i, w in enumerate(cfg.q))
    cfg = cfg.model_copy(
        update={
            "q": q,
            "terminal": cfg.terminal.model_copy(update=terminal or {}),
            "solver": cfg.solver.model_copy(update=solver or {}),
        }
    )
    return MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)


def climbing(speed):
    x = np.zeros(12)
    x[8] = speed
    return x


@pytest.fixture(scope="module")
def soft_and_hard(paper):
    return {k: controller(paper, k) for k in ("soft", "kernel", "none")}


def test_soft_plan_violates_h_where_the_hard_problem_is_infeasible(paper, soft_and_hard):
    obstacles, tol = paper[2], load_mpc("paper").feasibility.terminal_tol
    plans = {k: c.prepare(climbing(FAST), obstacles) for k, c in soft_and_hard.items()}
    assert not plans["kernel"].feasible  # no plan satisfies h(x_N) >= 0 from here
    soft = plans["soft"]
    assert soft.feasible and soft.reason == "feasible"  # the check does not reject it for h ...
    assert soft.terminal_margin < -tol and not soft.terminal_accepted  # ... which it violates, and reports
    # the penalty pulls toward h: less violation than without a terminal constraint
    term = soft_and_hard["soft"].solver.terminal
    free = plans["none"]
    assert free.feasible and term.margin(free.X[-1], free.box.lo, free.box.hi) < soft.terminal_margin - 0.5
    # the QP's slack is the linearised violation of the smooth h at the solution
    h = term.value(soft.X[-1], soft.box.lo, soft.box.hi)
    assert soft_and_hard["soft"].solver._ocp.out[4] == pytest.approx(-h, abs=1e-6)


def test_soft_sqp_matches_ipopt_on_the_same_penalised_problem(paper, soft_and_hard):
    obstacles = paper[2]
    c = soft_and_hard["soft"]
    x = climbing(FAST)
    plan = c.prepare(x, obstacles)
    w = c.save_guess()
    sol = IpoptReference(c.problem, tol=1e-9).solve(x, plan.box, w)  # IPOPT from the SQP's point: its optimum
    assert sol.success
    X, U = c.problem.unpack(w)
    assert np.abs(U - sol.U).max() < 1e-6
    term = c.solver.terminal
    assert term.value(X[-1], plan.box.lo, plan.box.hi) == pytest.approx(
        term.value(sol.X[-1], plan.box.lo, plan.box.hi), abs=1e-6
    )


def test_soft_violation_shrinks_as_its_price_grows_and_vanishes_where_h_can_hold(paper, soft_and_hard):
    obstacles = paper[2]
    margins = [
        controller(paper, "soft", terminal={"soft_weight_l1": l1, "soft_weight_l2": 1.0})
        .prepare(climbing(FAST), obstacles)
        .terminal_margin
        for l1 in (10.0, 100.0, 1000.0)
    ]
    assert margins[0] < margins[1] < margins[2] < 0.0
    # where the hard problem is feasible the (exact) penalty gives the hard plan
    hard, soft = (soft_and_hard[k].prepare(climbing(SLOWER), obstacles) for k in ("kernel", "soft"))
    assert hard.feasible and soft.feasible and soft.terminal_accepted
    assert abs(soft.terminal_margin) < 1e-4 and abs(hard.terminal_margin) < 1e-4  # both on the kernel's face
    assert np.abs(soft.U - hard.U).max() / soft_and_hard["soft"].u_max < 1e-4


@pytest.fixture(scope="module")
def receding(paper):
    return controller(paper, "receding")


@pytest.mark.parametrize("qp_solver", ["hpipm-ocp", "casadi-hpipm"])
def test_receding_row_is_imposed_at_stage_r_only(paper, receding, qp_solver):
    """Solved to convergence with the row at r = 8: h(x_8) = 0 (active), the other stages free (h(x_7) < 0),
    the same plan as IPOPT's with the row at x_8, on both QP backends."""
    obstacles, r = paper[2], 8
    c = receding if qp_solver == "hpipm-ocp" else controller(paper, "receding", solver={"qp_solver": qp_solver})
    assert c.solver.qp_solver == qp_solver
    x = climbing(SLOWER)
    box = c.box(x[:3], obstacles)
    res = c.solver.solve(x, box, c.problem.hover_guess(x), 100, stage=r)
    assert res.success and res.step < 1e-6
    X, U = c.problem.unpack(res.w)
    term = c.solver.terminal
    assert abs(term.value(X[r], box.lo, box.hi)) < 1e-6
    assert term.margin(X[r - 1], box.lo, box.hi) < -0.01  # not imposed there
    if qp_solver == "hpipm-ocp":
        sol = IpoptReference(c.problem, tol=1e-9).solve(x, box, res.w, stage=r)
        # the SQP stops at a step of 1e-6: its plan is IPOPT's within 3.1e-5 of u_max here (the IPOPT kernel's: 1e-5)
        assert sol.success and np.abs(U - sol.U).max() < 1e-4


def test_receding_index_moves_as_defined_along_a_flight(paper):
    """An aggressive flight (the position weights x30) where the row is often active and solves fail: each
    solve's stage is the previous plan's safe stage - 1, or the previous stage - 1 after an infeasible
    solve; a feasible plan's safe stage is the last stage from its row on that passes the kernel check."""
    scenario, _, obstacles = paper
    c = controller(paper, "receding", q_scale=30.0)
    tol = c.cfg.feasibility.terminal_tol
    sup = SafeAbort(c, c.cfg.abort.model_copy(update={"enabled": False}))  # the plain MPC: a solve every step
    plant = Plant(scenario.platform, PlantConfig(), c.cfg.ts, np.zeros(12))
    infos = fly(sup, plant, obstacles, 30, radius=scenario.platform.safety_radius).infos
    assert {i.feasible for i in infos} == {True, False}
    assert infos[0].row_stage == N
    moved = set()
    for prev, cur in itertools.pairwise(infos):
        if prev.feasible:
            assert cur.row_stage == max(prev.safe_index - 1, 1)
        else:
            assert cur.row_stage == (prev.row_stage - 1 if prev.row_stage > 1 else N)
        moved.add(cur.row_stage)
    assert len(moved) > 3
    term = c.solver.terminal
    for i in infos:
        if i.feasible:
            X, lo, hi = i.predicted, i.box.lo, i.box.hi
            assert i.safe_index >= i.row_stage
            assert term.margin(X[i.safe_index], lo, hi) >= -tol
            assert all(term.margin(X[k], lo, hi) < -tol for k in range(i.safe_index + 1, N + 1))


def test_receding_rows_give_the_hard_terminal_qp_when_r_is_n(paper, receding):
    """With r = N the receding QP (a row at every stage, all but N's zero) is the kernel's QP: the same steps
    (to the interior point's tolerance: the zero rows change its path, not its solution)."""
    obstacles = paper[2]
    hard = controller(paper, "kernel")
    x = climbing(SLOWER)
    box = hard.box(x[:3], obstacles)
    w = hard.problem.hover_guess(x)
    a = hard.solver.solve(x, box, w, 3)
    b = receding.solver.solve(x, box, w, 3, stage=N)
    assert a.success and b.success
    assert np.abs(a.w - b.w).max() < 1e-5
