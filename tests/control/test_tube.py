"""The robust scheme: constraint tightening (tube), the strict abort (re-plan from the actual state), the
tracking error the tube must cover, and the robust preset flown under model mismatch."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from helpers import InfeasibleSteps

from vk.config import PlantConfig, TubeConfig, load_mpc, load_scenario
from vk.control.abort import AbortOcp, SafeAbort
from vk.control.mpc import MpcController
from vk.control.ocp import OcpProblem
from vk.geometry.boxes import Box, ObstacleSet
from vk.simulation import Plant
from vk.simulation import fly as fly_loop
from vk.simulation.metrics import abort_speeds, outcome
from vk.simulation.plant import STATE_COLUMNS

TUBE = {"position_error": 0.05, "input_reserve": 0.08, "time_constant": 0.2}


def test_tube_profile_starts_at_zero_and_grows_to_its_bound():
    e, rho = TubeConfig(**TUBE).profile(60, 0.02)
    assert len(e) == 61 and len(rho) == 60
    assert e[0] == 0.0 and rho[0] == 0.0
    assert np.all(np.diff(e) > 0) and np.all(np.diff(rho) > 0)
    assert 0.049 < e[-1] <= 0.05 and rho[-1] <= 0.08
    assert e[10] == pytest.approx(0.05 * (1 - np.exp(-1.0)))
    assert not TubeConfig().enabled and TubeConfig(position_error=0.01).enabled


def test_tube_config_refuses_bad_values():
    with pytest.raises(ValueError, match="input_reserve"):
        TubeConfig(input_reserve=0.6)
    with pytest.raises(ValueError, match="position_error"):
        TubeConfig(position_error=-0.1)


def test_paper_problem_has_no_tube_and_the_tube_tightens_positions_inputs_and_the_kernel_box(scenario, kernel):
    from vk.control.terminal import KernelTerminal

    kt = KernelTerminal.from_kernel(kernel, 0.05, 1e-3)
    paper = load_mpc("paper")
    tubed = paper.model_copy(update={"tube": TubeConfig(**TUBE)})
    a = OcpProblem.build(paper, scenario.platform, np.zeros(6), kt)
    b = OcpProblem.build(tubed, scenario.platform, np.zeros(6), kt)
    assert a.tube is None and a.reserve is None
    box = Box(np.array([-2.0, -2.0, -1.0]), np.array([2.0, 2.0, 3.0]))
    x0 = np.zeros(12)
    la, ua = a.bounds(x0, box)
    lb, ub = b.bounds(x0, box)
    xi, ui = a.x_index(), a.u_index()
    r, m = scenario.platform.safety_radius, paper.box_margin
    np.testing.assert_allclose(la[xi[1:, 0:3]], np.tile(box.lo + r + m, (60, 1)))
    e, rho = TubeConfig(**TUBE).profile(60, paper.ts)
    np.testing.assert_allclose(lb[xi[1:, 0:3]], box.lo + r + m + np.array(e[1:])[:, None])
    np.testing.assert_allclose(ub[xi[1:, 0:3]], box.hi - r - m - np.array(e[1:])[:, None])
    assert np.all(la[ui] == 0.0) and np.all(ua[ui] == 1.0)
    np.testing.assert_allclose(lb[ui], np.tile(np.array(rho)[:, None], (1, 6)))
    np.testing.assert_allclose(ub[ui], 1.0 - np.tile(np.array(rho)[:, None], (1, 6)))
    lo, hi = b.kernel_box(box.lo, box.hi)
    np.testing.assert_allclose(lo, box.lo + 0.05)
    np.testing.assert_allclose(hi, box.hi - 0.05)
    assert a.kernel_box(box.lo, box.hi)[0] is box.lo
    # a vehicle already inside the band: the face relaxes to where it is, never beyond the box eroded by r
    x_in = x0.copy()
    x_in[0] = box.lo[0] + r + 0.01
    lb2, _ = b.bounds(x_in, box)
    assert np.all(lb2[xi[1:, 0]] <= x_in[0] + 1e-12) and np.all(lb2[xi[1:, 0]] >= box.lo[0] + r - 1e-12)


def test_tubed_mpc_plans_keep_the_tube_and_the_check_rejects_a_rollout_inside_it(scenario, kernel):
    cfg = load_mpc("robust")
    assert cfg.tube.enabled  # the preset
    mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x0 = np.zeros(12)
    plan = mpc.prepare(x0, obstacles)
    assert plan.feasible, plan.reason
    pb = mpc.problem
    lo, hi = pb.position_limits(x0, plan.box, 0.0)
    P = plan.X[1:, 0:3]
    assert np.all(P >= lo - 1e-6) and np.all(P <= hi + 1e-6)
    U = plan.U / mpc.u_max
    assert np.all(U >= pb.reserve[:, None] - 1e-6) and np.all(U <= 1.0 - pb.reserve[:, None] + 1e-6)
    # the same rollout moved into the tube's band at the last stage (still inside the box eroded by r)
    X = plan.X.copy()
    face = int(np.argmin(X[-1, :3] - (plan.box.lo + pb.radius)))
    X[-1, face] = plan.box.lo[face] + pb.radius + 0.5 * pb.tube[-1]
    reason, _, _ = mpc._check(X, plan.box)
    assert reason.startswith("position leaves the box less the tube")
    paper = MpcController(load_mpc("paper"), scenario.platform, np.array(scenario.target), scenario.box, kernel)
    assert not paper._check(X, plan.box)[0].startswith("position")  # the paper's check lets it pass


def test_tubed_abort_keeps_the_bound_and_the_reserve(scenario, kernel):
    """From 4 cm inside the tube's face at 0.5 m/s toward it, the tubed abort brakes within it (to the soft
    penalty's few mm) and keeps the input reserve; the paper's abort runs past it (it keeps r + margin only)."""
    box = Box(np.array([-1.5, -1.5, -1.0]), np.array([1.5, 1.5, 2.0]))
    reach = {}
    for name in ("robust", "paper-feedback"):
        cfg = load_mpc(name)
        mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)
        r, e, rho = mpc.problem.radius, 0.05, cfg.tube.input_reserve
        face = box.hi[0] - r - cfg.box_margin - e
        x0 = np.zeros(12)
        x0[0], x0[6] = face - 0.04, 0.5
        plan = AbortOcp(mpc.problem, cfg.abort).solve(x0, box)
        assert plan.success, plan.status
        reach[name] = float(plan.X[:, 0].max() - face)
        U = plan.U / mpc.u_max
        assert np.all(U >= rho - 1e-6) and np.all(U <= 1 - rho + 1e-6)
        assert np.all(plan.X[1:, 0] <= box.hi[0] - r - 0.5 * cfg.box_margin + 1e-6)  # the hard box
    assert reach["robust"] < 0.005 < reach["paper-feedback"]


def _fly_abort(scenario, kernel, replan: str, plant: PlantConfig, steps: int):
    cfg = load_mpc("robust")
    abort = cfg.abort.model_copy(update={"background": False, "replan": replan})
    mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)
    sup = SafeAbort(InfeasibleSteps(mpc, lambda k: k >= 10), abort)
    try:
        p = Plant(scenario.platform, plant, cfg.ts, np.zeros(12))
        recs = fly_loop(sup, p, ObstacleSet.from_specs(scenario.obstacles), steps, radius=mpc.problem.radius).records
    finally:
        sup.close()
    return sup, recs, cfg


def test_strict_abort_replans_from_the_actual_state_under_mismatch(scenario, kernel):
    mismatch = PlantConfig(mass_scale=1.1, inertia_scale=1.15, thrust_scale=0.95)
    sup, recs, cfg = _fly_abort(scenario, kernel, "always", mismatch, 10 + 60 + 30)
    (a,) = sup.abort_log
    assert a.replan == "replanned" and sup.abort_replans == 1 and sup.abort_replan_failures == 0
    assert a.deviation > 0  # the vehicle was not where the stored plan said
    start = recs[a.step]
    np.testing.assert_allclose(sup.abort_plan.X[0], start.x)  # the flown abort plan starts at the actual state
    assert np.isfinite(start.info.abort_ms)  # the re-plan's solve is logged at its step
    # the tracking error is reported in backup and abort, not in nominal flight
    modes = [r.info.mode for r in recs]
    err = np.array([r.info.tracking_error for r in recs])
    assert np.all(np.isnan(err[np.array(modes) == "nominal"]))
    assert np.all(np.isfinite(err[np.isin(modes, ["backup", "abort"])]))
    assert min(r.clearance for r in recs) > 0
    # the paper's rule flies the plan as solved
    sup2, _, _ = _fly_abort(scenario, kernel, "never", mismatch, 10 + 60 + 2)
    (b,) = sup2.abort_log
    assert b.replan == "" and sup2.abort_replans == 0 and b.deviation == pytest.approx(a.deviation)
    # "deviation" keeps the plan of a vehicle that is where the plan starts (the nominal plant)
    sup3, _, _ = _fly_abort(scenario, kernel, "deviation", PlantConfig(), 10 + 60 + 2)
    (c,) = sup3.abort_log
    assert c.deviation < cfg.abort.replan_tol and c.replan == "kept"


def _abort_frame(speed_at_end: float, final_speed: float) -> tuple:
    rows = []
    for k, (mode, tr, v) in enumerate(
        [("nominal", "", 0.5), ("abort", "nominal->abort", 0.5), ("hold", "abort->hold", speed_at_end), ("hold", "", 0)]
    ):
        row = dict.fromkeys(STATE_COLUMNS, 0.0)
        row.update(step=k, v_x=v, mode=mode, transition=tr, status="abort", clearance=1.0, abort_status="Solve")
        rows.append(row)
    final = np.zeros(12)
    final[6] = final_speed
    return pd.DataFrame(rows), final


def test_the_abort_outcome_is_strict_at_rest_within_its_horizon():
    ok, final = _abort_frame(0.01, 0.0)
    late, final2 = _abort_frame(0.2, 0.0)  # settled only later, in hold
    np.testing.assert_allclose(abort_speeds(late), [0.2])
    assert outcome(ok, final, [5, 5, 5]) == "abort-triggered"
    assert outcome(late, final2, [5, 5, 5]) == "abort-failed"


def test_robust_preset_flies_the_paper_scene_under_mismatch_without_collision():
    """The robust preset, a short flight among the paper's obstacles with route guidance on the mismatch plant."""
    from vk.geometry.layouts import Layout
    from vk.service.evaluate import fly_layout

    scene = load_scenario("paper")
    layout = Layout(name="paper", start=(0.0, 0.0, 0.0), goal=tuple(scene.target[:3]), obstacles=scene.obstacles)
    row, steps = fly_layout(layout, terminal="kernel", mpc="robust", plant="mismatch", duration=3.0)
    assert row["outcome"] != "collision" and row["min_clearance_m"] > 0
    assert row["plant"] == "mismatch" and len(steps) >= 150
    assert "tracking_error" in steps


@pytest.mark.parametrize("plant", ["nominal", "mismatch"])
def test_the_paper_flight_with_the_robust_preset_reaches_its_target(tmp_path, plant):
    """The paper's 5 s flight (no guidance) with the robust preset: at the target, without collision, keeping
    more clearance than the tube's growth leaves the paper's scheme on the same plant."""
    from vk.config import load_plant
    from vk.service.flight import run_flight

    scene = load_scenario("paper")
    robust = run_flight(scene, load_mpc("robust"), load_plant(plant), tmp_path / "robust", progress=False)
    assert robust["reached_target"] and robust["collisions"] == 0 and robust["min_clearance_m"] > 0
    paper = run_flight(scene, load_mpc("paper"), load_plant(plant), tmp_path / "paper", progress=False)
    assert robust["min_clearance_m"] > paper["min_clearance_m"]
