"""HPIPM through its own OCP interface: the same QP step as CasADi's plugin, failures reported, fallbacks warned."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from vk.config import load_mpc, load_scenario
from vk.control import hpipm_ocp
from vk.control.mpc import MpcController
from vk.geometry.boxes import ObstacleSet
from vk.service import setup as vk_setup
from vk.service.models import load_kernel

BUILDS = ["casadi"] + (["avx2"] if hpipm_ocp.builds()["avx2"].available() and hpipm_ocp.cpu_has_avx2() else [])


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper"), load_mpc("paper"), load_kernel("shipped")


def controller(paper, horizon=60, **solver):
    scenario, cfg, kernel = paper
    cfg = cfg.model_copy(update={"horizon": horizon, "solver": cfg.solver.model_copy(update=solver)})
    return MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)


def first_qp(paper):
    """(controller, its OCP-interface QP) after the cold start and the first step of the paper flight."""
    scenario, _, _ = paper
    c = controller(paper)
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x = np.zeros(12)
    x[:3] = scenario.start
    c.prepare(x, obstacles)
    c.solve(x, obstacles)
    return c, c.solver._ocp


def fill_plugin(solver, q):
    """The CasADi plugin's arguments from the OCP interface's registered arrays (the same QP)."""
    N, qa = solver.problem.horizon, solver._qp.args
    nA, nB = 144 * N, 72 * N
    src = solver._source.copy()
    src[:nA], src[nA : nA + nB], src[nA + nB + 12 * N :] = q.A, q.B, q.G
    qa[1][:] = solver._g + solver._H * q.w
    qa[2][:] = src[solver._perm]
    qa[3][: 12 * N], qa[4][: 12 * N] = q.gap, q.gap
    qa[3][-1], qa[4][-1] = -q.scal[0], q.scal[1] - q.scal[0]
    qa[5][:], qa[6][:] = q.lbw - q.w, q.ubw - q.w


@pytest.mark.parametrize("build", BUILDS)
@pytest.mark.parametrize("condensing", [0, 5])
def test_the_ocp_interface_returns_the_plugins_step_on_the_paper_flights_qps(paper, build, condensing):
    scenario, _, _ = paper
    c = controller(paper, hpipm_build=build, qp_condensing=condensing)
    assert c.solver.qp_solver == "hpipm-ocp" and c.solver.hpipm_build == build
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x = np.zeros(12)
    x[:3] = scenario.start
    c.prepare(x, obstacles)
    for _ in range(5):  # a few real-time iterations along the plan
        plan = c.solve(x, obstacles)
        q = c.solver._ocp
        assert q.out[0] == 0 and q.out[2] < 1e-9  # converged, the point satisfies the QP's constraints
        fill_plugin(c.solver, q)
        c.solver._qp()
        dw = c.solver._qp.res[0]
        # two interior-point solvers, each stopped at its own tolerance: on these QPs they differ by up to 1.4e-4
        # in the last stages' inputs (9.4e-5 with the IPOPT kernel); a different QP differs by orders more
        assert np.abs(q.dw - dw).max() < 3e-4 * max(1.0, np.abs(dw).max())
        assert abs(abs(q.out[3]) - abs(c.solver._qp.res[2][-1])) < 1e-3 * max(1.0, abs(q.out[3]))
        x = plan.X[1]


def test_both_backends_fly_the_same_plan(paper):
    scenario, _, _ = paper
    a, b = controller(paper, qp_solver="hpipm-ocp"), controller(paper, qp_solver="casadi-hpipm")
    assert (a.solver.qp_solver, b.solver.qp_solver) == ("hpipm-ocp", "casadi-hpipm")
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x = np.zeros(12)
    x[:3] = scenario.start
    pa, pb = a.prepare(x, obstacles), b.prepare(x, obstacles)
    for _ in range(20):
        pa, pb = a.solve(x, obstacles), b.solve(x, obstacles)
        assert pa.feasible and pb.feasible
        assert np.abs(pa.U - pb.U).max() / a.u_max < 1e-3
        assert abs(pa.terminal_margin - pb.terminal_margin) < 1e-2
        x = pa.X[1]


def test_an_infeasible_qp_is_reported_not_returned(paper):
    c, q = first_qp(paper)
    q.ubw[q.ubw.size - 12 + 2] = q.lbw[q.lbw.size - 12 + 2] - 1.0  # x_N's z: upper bound below the lower
    q.solve()
    assert c.solver._ocp_status().startswith("qp_failed")


def test_a_missing_avx2_build_falls_back_with_a_warning(monkeypatch, tmp_path):
    monkeypatch.setattr(hpipm_ocp, "avx2_dir", lambda: tmp_path / "none")
    monkeypatch.setattr(hpipm_ocp, "_WARNED", set())
    with pytest.warns(UserWarning, match="vk setup hpipm"):
        assert hpipm_ocp.choose_build("auto") == "casadi"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert hpipm_ocp.choose_build("casadi") == "casadi"


def test_setup_refuses_a_wheel_with_another_checksum_and_writes_nothing(monkeypatch, tmp_path):
    dest = tmp_path / "hpipm" / "v"
    monkeypatch.setattr(vk_setup, "avx2_dir", lambda: dest)
    monkeypatch.setattr(vk_setup, "builds", lambda: {"avx2": hpipm_ocp.HpipmBuild("avx2", dest / "a", dest / "b", ())})
    fake = tmp_path / "fake.whl"
    fake.write_bytes(b"not the pinned wheel")
    with pytest.raises(vk_setup.SetupError, match="SHA-256"):
        vk_setup.fetch_hpipm(wheel=fake, log=lambda *_: None)
    assert not dest.exists() and list(dest.parent.iterdir()) == []


def test_options_reach_hpipm(paper):
    _, q = first_qp(paper)
    assert q.out[1] > 2
    q.set_option("iter_max", 2)
    q.solve()
    assert q.out[1] == 2 and q.out[0] != 0  # capped: HPIPM reports the iteration limit
