"""The safe-abort supervisor follows the paper's counter rules exactly (Sec. IV-B)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from helpers import InfeasibleSteps

from vk.config import PlantConfig, load_mpc, load_scenario
from vk.control.abort import RF_COLUMNS, Mode, SafeAbort
from vk.control.mpc import MpcController
from vk.control.terminal import kernel_inputs
from vk.geometry.boxes import Box, ObstacleSet
from vk.service.flight import with_terminal
from vk.service.models import load_kernel
from vk.simulation import Plant
from vk.simulation import fly as fly_loop


@pytest.fixture(scope="module")
def setup():
    scenario = load_scenario("paper")
    cfg = load_mpc("paper")
    mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, load_kernel("shipped"))
    return scenario, cfg, mpc, ObstacleSet.from_specs(scenario.obstacles)


def fly(setup, infeasible, steps):
    scenario, cfg, mpc, obstacles = setup
    # the abort OCP solved in the loop's thread: when a background solve is ready depends on the machine's speed
    sup = SafeAbort(InfeasibleSteps(mpc, infeasible), cfg.abort.model_copy(update={"background": False}))
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    plans = []

    def keep(k, rec):
        plans.append(sup.plan)

    recs = fly_loop(sup, plant, obstacles, steps, radius=scenario.platform.safety_radius, on_step=keep).records
    return sup, plant, recs, plans


def test_short_infeasibility_plays_the_stored_plan_then_resets(setup):
    N = setup[2].horizon
    bad = set(range(10, 25))  # 15 < N infeasible solves
    _, _, recs, plans = fly(setup, lambda k: k in bad, 40)
    for k, rec in enumerate(recs):
        if k in bad:
            c = k - 9
            assert rec.info.mode == "backup" and rec.info.counter == c
            # the input applied is the stored plan's c-th input: the plan of the last feasible step (9)
            np.testing.assert_allclose(rec.u, plans[9].U[c])
        else:
            assert rec.info.mode == "nominal" and rec.info.counter == 0
    assert recs[10].info.transition == "nominal->backup" and recs[25].info.transition == "backup->nominal"
    # the abort plan is requested at the first infeasible step and logged once, when it is ready
    assert recs[10].info.abort_status in ("pending", "Solve_Succeeded")
    logged = [k for k, r in enumerate(recs) if np.isfinite(r.info.abort_ms)]
    assert len(logged) == 1 and 10 <= logged[0] < 25
    assert all(r.clearance > 0 for r in recs)
    assert N > len(bad)


def test_n_infeasible_steps_trigger_the_abort_which_ends_at_rest(setup):
    scenario, cfg, mpc, _ = setup
    N, M = mpc.horizon, cfg.abort.horizon
    start = 20
    sup, plant, recs, plans = fly(setup, lambda k: k >= start, start + N + M + 15)
    modes = [r.info.mode for r in recs]
    assert modes[:start] == ["nominal"] * start
    assert modes[start : start + N - 1] == ["backup"] * (N - 1)
    assert [r.info.counter for r in recs[start : start + N - 1]] == list(range(1, N))
    assert modes[start + N - 1] == "abort" and recs[start + N - 1].info.counter == N
    assert modes[start + N - 1 : start + N - 1 + M] == ["abort"] * M
    assert set(modes[start + N - 1 + M :]) == {"hold"}
    assert sup.abort_plan.success
    # the abort plan starts where the stored plan ended and stays in that plan's box
    np.testing.assert_allclose(sup.abort_plan.X[0], plans[start - 1].X[-1])
    e = sup.abort_plan.box.eroded(scenario.platform.safety_radius)
    assert np.all(sup.abort_plan.X[:, :3] >= e.lo - 1e-6) and np.all(sup.abort_plan.X[:, :3] <= e.hi + 1e-6)
    # ... with the MPC's margin from the r-eroded faces at every step (the start lies inside the margin box)
    P, m, tol = sup.abort_plan.X[:, :3], cfg.box_margin, 1e-6
    inner = sup.abort_plan.box.eroded(scenario.platform.safety_radius + m)
    assert np.all(P[0] >= inner.lo - tol) and np.all(P[0] <= inner.hi + tol)
    assert np.min(np.minimum(P - e.lo, e.hi - P)) >= m - tol
    # ends at rest without collision
    assert np.linalg.norm(plant.x[6:12]) < 0.02
    assert min(r.clearance for r in recs) > 0
    assert sup.mode is Mode.HOLD
    # counted: one abort, its plan ends at rest, and the vehicle was at rest after its M steps
    assert sup.aborts == 1 and sup.aborts_at_rest == 1 and sup.resumes == 0
    (a,) = sup.abort_log
    assert a.step == start + N - 1 and a.stage == N and a.plan_success and a.at_rest
    assert a.final_speed == pytest.approx(np.linalg.norm(recs[start + N - 1 + M].x[6:12]))
    assert a.resumed_step is None
    assert [r.info.transition for r in recs if r.info.transition] == [
        "nominal->backup", "backup->abort", "abort->hold"
    ]  # fmt: skip
    # the safe state's index in the predicted states counts down in backup, none in abort
    assert [r.info.safe_index for r in recs[start - 1 : start + 2]] == [N, N - 1, N - 2]
    assert recs[start + N].info.safe_index == -1


def test_infeasible_before_any_plan_is_reported(setup):
    recs = fly(setup, lambda k: k < 2, 4)[2]
    assert [r.info.mode for r in recs] == ["no_plan", "no_plan", "nominal", "nominal"]
    assert all(r.info.verdict == "infeasible" for r in recs[:2])


def test_supervisor_off_is_the_plain_mpc(setup):
    scenario, cfg, mpc, obstacles = setup
    off = SafeAbort(InfeasibleSteps(mpc, lambda k: k == 1), cfg.abort.model_copy(update={"enabled": False}))
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    recs = fly_loop(off, plant, obstacles, 3, radius=scenario.platform.safety_radius).records
    assert [r.info.mode for r in recs] == ["nominal", "unsupervised", "nominal"]


def test_background_abort_solve_gives_the_same_plan_as_inline(setup):
    scenario, cfg, mpc, obstacles = setup
    N = mpc.horizon
    plans = []
    for background in (True, False):
        sup = SafeAbort(InfeasibleSteps(mpc, lambda k: k >= 5), cfg.abort.model_copy(update={"background": background}))
        try:
            plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
            recs = fly_loop(sup, plant, obstacles, 5 + N + 2, radius=scenario.platform.safety_radius).records
        finally:
            sup.close()
        assert recs[-1].info.mode == "abort"
        plans.append(sup.abort_plan)
    np.testing.assert_array_equal(plans[0].X, plans[1].X)
    np.testing.assert_array_equal(plans[0].U, plans[1].U)


def test_feedback_backup_tracks_the_stored_plan_under_mismatch(setup):
    """A heavier, weaker vehicle drifts off a replayed plan; LQR feedback keeps it on the plan."""
    scenario, cfg, mpc, obstacles = setup
    errors = {}
    for backup in ("open_loop", "feedback"):
        sup = SafeAbort(InfeasibleSteps(mpc, lambda k: k >= 10), cfg.abort.model_copy(update={"backup": backup}))
        try:
            plant = Plant(scenario.platform, PlantConfig(mass_scale=1.1, thrust_scale=0.95), cfg.ts, np.zeros(12))
            recs = fly_loop(sup, plant, obstacles, 40, radius=scenario.platform.safety_radius).records
        finally:
            sup.close()
        assert [r.info.mode for r in recs[10:]] == ["backup"] * 30
        plan = sup.plan  # the plan of step 9, played from step 10 on
        errors[backup] = np.linalg.norm(plant.x[:3] - plan.X[31, :3])  # after step 39 the state should be X[31]
        assert all(np.all(r.u >= 0) and np.all(r.u <= mpc.u_max) for r in recs)
    assert errors["feedback"] < 0.3 * errors["open_loop"]
    assert errors["open_loop"] > 0.05  # the mismatch is real


def test_abort_ocp_keeps_the_margin_and_relaxes_a_face_only_where_it_starts(setup):
    """From rest near a face: the plan keeps box_margin from the other faces; a start inside the margin
    band relaxes that face to the start position (never beyond the r-eroded box), as the MPC's QP does."""
    scenario, cfg, mpc, _ = setup
    sup = SafeAbort(mpc, cfg.abort.model_copy(update={"background": False}))
    ocp, r, m, tol = sup.abort_ocp, scenario.platform.safety_radius, cfg.box_margin, 1e-6
    box = Box(np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0]))
    e = box.eroded(r)
    x0 = np.zeros(12)
    x0[:3] = 0.5 * (e.lo + e.hi)
    x0[6] = 0.3  # moving +x at 0.3 m/s toward the x face
    x0[0] = e.hi[0] - m - 0.2
    plan = ocp.solve(x0, box)
    assert plan.success
    P = plan.X[:, :3]
    assert np.min(np.minimum(P - e.lo, e.hi - P)) >= m - tol
    # a start inside the margin band of the x face: that face relaxes to the start, the others keep the margin
    x0[0], x0[6] = e.hi[0] - 0.3 * m, 0.0
    lo, hi = ocp.position_bounds(x0, box)
    inner = box.eroded(r + m)
    np.testing.assert_allclose(hi[0], x0[0])
    np.testing.assert_allclose(lo, inner.lo)
    np.testing.assert_allclose(hi[1:], inner.hi[1:])
    plan = ocp.solve(x0, box)
    assert plan.success
    P = plan.X[:, :3]
    assert np.all(P[:, 0] <= x0[0] + tol) and np.all(P <= e.hi + tol) and np.all(P >= inner.lo - tol)


def test_abort_from_the_margin_face_moving_outward_uses_the_band_instead_of_failing(setup):
    """The MPC may plan its terminal state onto the face of the box eroded by r + margin with an outward
    velocity (the kernel's box is the one eroded by r): the abort OCP stops within half the band, never past
    the box eroded by r + margin / 2, and keeps the margin on the other faces."""
    scenario, cfg, mpc, _ = setup
    ocp, r, m, tol = SafeAbort(mpc, cfg.abort).abort_ocp, scenario.platform.safety_radius, cfg.box_margin, 1e-6
    box = Box(np.array([-1.25, -2.0, -1.7]), np.array([1.75, 2.0, 2.3]))
    inner, outer = box.eroded(r + m), box.eroded(r + m / 2)
    x0 = np.zeros(12)
    x0[:3] = [inner.hi[0], 0.0, inner.hi[2]]  # on two margin faces
    x0[6], x0[8] = 0.08, 0.02  # moving out through both
    plan = ocp.solve(x0, box)
    assert plan.success, plan.status
    P = plan.X[:, :3]
    assert np.all(P <= outer.hi + tol) and np.all(P >= outer.lo - tol)
    assert P[:, 0].max() > inner.hi[0] + 1e-4  # it did need the band
    assert np.all(P[:, 1] >= inner.lo[1] - tol) and np.all(P[:, 1] <= inner.hi[1] + tol)  # the margin elsewhere
    assert np.linalg.norm(plan.X[-1, 6:12]) < 1e-3  # at rest


def test_a_failed_step_right_after_a_feasible_one_is_a_recorded_rf_failure(setup):
    scenario, cfg, mpc, _ = setup
    N = mpc.horizon
    sup, _, recs, plans = fly(setup, lambda k: k in (10, 11), 14)
    assert [k for k, r in enumerate(recs) if r.info.rf_failure] == [10]  # 11: already in backup
    (f,) = sup.rf_failures
    prev = plans[9]  # the plan the kernel accepted at step 9
    assert f.step == 10 and f.stage == N and prev.terminal_accepted
    np.testing.assert_array_equal(f.x, prev.X[N])
    np.testing.assert_array_equal(f.lo, prev.box.lo)
    np.testing.assert_array_equal(f.hi, prev.box.hi)
    np.testing.assert_allclose(f.z, kernel_inputs(prev.X[N], prev.box.lo, prev.box.hi, mpc.problem.kernel.b_max))
    np.testing.assert_array_equal(f.state, recs[10].x)
    assert f.margin == prev.terminal_margin >= -cfg.feasibility.terminal_tol and f.reason.startswith("forced")
    row = f.as_row()
    assert list(row) == [*RF_COLUMNS, "reason"] and row["x_8"] == prev.X[N, 8] and row["z_14"] == f.z[14]
    # the plain MPC (supervisor off) records them the same way
    off = SafeAbort(InfeasibleSteps(mpc, lambda k: k == 5), cfg.abort.model_copy(update={"enabled": False}))
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    recs = fly_loop(off, plant, setup[3], 7, radius=scenario.platform.safety_radius).records
    assert [r.info.rf_failure for r in recs] == [False] * 5 + [True, False]
    assert [f.step for f in off.rf_failures] == [5]
    # a new flight starts a new record
    off.reset()
    assert off.rf_failures == [] and off.aborts == 0


def test_rest_is_no_kernel_terminal_and_gives_no_rf_failures(setup):
    scenario, cfg, _, obstacles = setup
    eq_cfg = with_terminal(cfg, "equilibrium")
    eq = MpcController(eq_cfg, scenario.platform, np.array(scenario.target), scenario.box)
    sup = SafeAbort(InfeasibleSteps(eq, lambda k: k == 5), eq_cfg.abort.model_copy(update={"background": False}))
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    recs = fly_loop(sup, plant, obstacles, 7, radius=scenario.platform.safety_radius).records
    assert recs[5].info.mode == "backup" and not any(r.info.rf_failure for r in recs) and sup.rf_failures == []


@pytest.fixture(scope="module")
def receding(setup):
    """A receding-constraint MPC on an aggressive cost (position weights x30, N = 20): its row moves.  Its abort
    OCPs start fast and may have no solution: IPOPT's iterations are capped to keep the test quick."""
    scenario, cfg, _, obstacles = setup
    rc_cfg = with_terminal(cfg, "receding").model_copy(
        update={
            "horizon": 20,
            "q": tuple(w * 30.0 if i < 3 else w for i, w in enumerate(cfg.q)),
            "abort": cfg.abort.model_copy(update={"max_iter": 60}),
            # plain real-time iterations: the rollout misses the row often, so the row moves (what is tested)
            "solver": cfg.solver.model_copy(update={"recover_iterations": 0}),
        }
    )
    # the kernel decides where the solves fail and how far the stored plan's safe stage falls short of N: this
    # flight was chosen with the IPOPT kernel (a nominal step 6 with safe stage 14); with the fatrop kernel every
    # solve from step 2 fails and the stored plan is safe to N - 1, which leaves no countdown short of N to test
    kernel = load_kernel("shipped-ipopt")
    mpc = MpcController(rc_cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)
    return scenario, rc_cfg, mpc, obstacles


def test_receding_backup_counts_down_to_the_plans_safe_stage_and_aborts_from_it(receding):
    mpc = receding[2]
    N, start = mpc.horizon, 7
    sup, _, recs, plans = fly(receding, lambda k: k >= start, start + N + 3)
    stored = plans[start - 1]
    s = stored.safe_stage
    assert recs[start - 1].info.mode == "nominal" and s < N - 2  # a safe stage short of N
    modes = [r.info.mode for r in recs]
    assert modes[start : start + s - 1] == ["backup"] * (s - 1)
    assert [r.info.counter for r in recs[start : start + s - 1]] == list(range(1, s))
    assert [r.info.safe_index for r in recs[start : start + s - 1]] == list(range(s - 1, 0, -1))
    assert modes[start + s - 1] == "abort" and recs[start + s - 1].info.counter == s  # c = s, not N
    # the abort plan starts at the stored plan's safe state X[s], not at X[N]
    np.testing.assert_allclose(sup.abort_plan.X[0], stored.X[s])
    assert sup.abort_log[0].stage == s and sup.abort_log[0].step == start + s - 1
    # the MPC's row counted down with the backup: the solve at counter c imposed it at s - c
    assert [r.info.row_stage for r in recs[start : start + s - 1]] == list(range(s - 1, 0, -1))


class Scripted:
    """The MPC with its j-th loop solve (its own count: cold starts and a step's retry not counted) reported
    infeasible when ``infeasible(j)``, and its i-th cold start (the flight's own is i = 0) when ``cold(i)``."""

    def __init__(self, mpc: MpcController, infeasible, cold=lambda i: False):
        self._mpc, self._infeasible, self._cold = mpc, infeasible, cold
        self.solves = self.colds = 0

    def __getattr__(self, name):
        return getattr(self._mpc, name)

    def solve(self, state, obstacles, guess=None, retry=False):
        plan = self._mpc.solve(state, obstacles, guess, retry)
        j = self.solves - 1 if retry else self.solves
        self.solves += 0 if retry else 1
        if self._infeasible(j):
            return self._mpc.move_stage(replace(plan, feasible=False, reason="forced infeasible"))
        return plan

    def prepare(self, state, obstacles):
        i, self.colds = self.colds, self.colds + 1
        plan = self._mpc.prepare(state, obstacles)
        return replace(plan, feasible=False, reason="forced infeasible cold start") if self._cold(i) else plan


def fly_scripted(setup, double, steps, **abort):
    scenario, cfg, _, obstacles = setup
    sup = SafeAbort(double, cfg.abort.model_copy(update={"background": False, **abort}))
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    recs = fly_loop(sup, plant, obstacles, steps, radius=scenario.platform.safety_radius).records
    return sup, plant, recs


def test_resume_after_an_abort_at_rest_flies_on_to_the_goal(setup):
    scenario, cfg, mpc, _ = setup
    N, M, start = mpc.horizon, cfg.abort.horizon, 10
    sup, plant, recs = fly_scripted(setup, Scripted(mpc, lambda j: start <= j < start + N), 450, resume=True)
    transitions = [(k, r.info.transition) for k, r in enumerate(recs) if r.info.transition]
    hold = start + N - 1 + M  # the first hold step
    assert transitions == [
        (start, "nominal->backup"), (start + N - 1, "backup->abort"), (hold, "abort->hold"), (hold + 1, "hold->nominal")
    ]  # fmt: skip
    # resumed at rest, from a cold start there (timed in the step), and counted
    resumed = recs[hold + 1]
    assert np.linalg.norm(resumed.x[6:12]) <= cfg.abort.resume_speed
    assert resumed.info.verdict == "feasible" and resumed.info.timings["resume"] == resumed.info.solve_ms
    assert sup.resumes == 1 and sup.aborts == 1 and sup.aborts_at_rest == 1
    assert sup.abort_log[0].resumed_step == hold + 1
    assert all(r.info.mode == "nominal" for r in recs[hold + 1 :])
    # ... and the mission goes on: the goal reached, at rest, without a collision
    assert np.linalg.norm(plant.x[:3] - np.array(scenario.target[:3])) < 0.05
    assert np.linalg.norm(plant.x[6:12]) < 0.05
    assert min(r.clearance for r in recs) > 0


def test_an_infeasible_cold_start_keeps_holding_and_is_retried_every_interval(setup):
    _, cfg, mpc, _ = setup
    N, M, start, every = mpc.horizon, cfg.abort.horizon, 10, 4
    double = Scripted(mpc, lambda j: start <= j < start + N, cold=lambda i: i in (1, 2))
    sup, _, recs = fly_scripted(setup, double, start + N + M + 2 * every + 5, resume=True, resume_interval=every)
    hold = start + N - 1 + M
    tries = [k for k, r in enumerate(recs) if r.info.reason.startswith("resume:")]
    assert tries == [hold + 1, hold + 1 + every]  # the two refused cold starts, every `every` steps
    assert all(recs[k].info.mode == "hold" for k in tries)
    assert recs[hold + 1 + 2 * every].info.transition == "hold->nominal" and sup.resumes == 1
    assert double.colds == 4  # the flight's own cold start and three tries


def test_resume_off_keeps_holding(setup):
    _, cfg, mpc, _ = setup
    N, M, start = mpc.horizon, cfg.abort.horizon, 10
    sup, _, recs = fly_scripted(setup, Scripted(mpc, lambda j: start <= j < start + N), start + N + M + 5)
    assert [r.info.mode for r in recs[start + N - 1 + M :]] == ["hold"] * 6 and sup.resumes == 0
