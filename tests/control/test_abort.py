"""The safe-abort supervisor follows the paper's counter rules exactly (Sec. IV-B)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vk.config import PlantConfig, load_mpc, load_scenario
from vk.control.abort import Mode, SafeAbort
from vk.control.mpc import MpcController
from vk.geometry.boxes import Box, ObstacleSet
from vk.service.models import load_kernel
from vk.simulation import Plant
from vk.simulation import fly as fly_loop


class InfeasibleSteps:
    """The MPC with chosen steps reported infeasible: ``infeasible(k)`` for its k-th solve since the last
    reset (retries of a step keep k; the cold start before the loop is k = -1).  Everything else is the MPC's."""

    def __init__(self, mpc: MpcController, infeasible):
        self._mpc, self._infeasible = mpc, infeasible

    def __getattr__(self, name):
        return getattr(self._mpc, name)

    def _verdict(self, plan):
        if self._infeasible(self._mpc.steps - 1):
            return replace(plan, feasible=False, reason="forced infeasible (test double)")
        return plan

    def solve(self, *args, **kwargs):
        return self._verdict(self._mpc.solve(*args, **kwargs))

    def prepare(self, *args, **kwargs):
        return self._verdict(self._mpc.prepare(*args, **kwargs))

    def step(self, state, obstacles):
        plan = self.solve(state, obstacles)
        return plan.U[0], plan.step_info()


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
