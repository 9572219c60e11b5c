"""The acados peer (vk.service.peer, benchmarks/peer_acados.py): the export holds the same OCP, the
script's own formulas reproduce vk's dynamics and terminal constraint, and a missing peer is said.

The script runs in its own environment (acados' casadi), but its numpy helpers and its CasADi
builders take the casadi module as an argument, so vk's CasADi can check them here.  A real peer
run is tested only where ``.venv-peer`` exists (``make bench-peer``).
"""

from __future__ import annotations

import importlib.util
import json
import sys

import casadi as ca
import numpy as np
import pytest

from vk.config import load_mpc, load_scenario
from vk.control.ocp import OcpProblem
from vk.control.stages import stage_function
from vk.control.terminal import KernelTerminal, kernel_inputs
from vk.geometry.boxes import Box
from vk.service.models import load_kernel
from vk.service.peer import NOT_INSTALLED, PeerError, PeerStep, export_problem, peer_python, peer_script, run_peer


def _script():
    spec = importlib.util.spec_from_file_location("peer_acados", peer_script())
    mod = importlib.util.module_from_spec(spec)
    sys.modules["peer_acados"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def script():
    return _script()


@pytest.fixture(scope="module")
def problem():
    scenario, cfg = load_scenario("paper"), load_mpc("paper")
    kernel = load_kernel("shipped")
    term = KernelTerminal.from_kernel(kernel, cfg.terminal.alpha, cfg.terminal.norm_eps)
    return OcpProblem.build(cfg, scenario.platform, np.array(scenario.target), term)


def _steps(pb: OcpProblem, n: int = 3, seed: int = 0) -> list[PeerStep]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x0 = np.zeros(12)
        x0[:3] = rng.uniform(-0.5, 0.5, 3)
        x0[6:9] = rng.uniform(-0.5, 0.5, 3)
        lo, hi = x0[:3] - rng.uniform(0.6, 2.0, 3), x0[:3] + rng.uniform(0.6, 2.0, 3)
        out.append(PeerStep(x0, lo, hi, pb.hover_guess(x0), rng.uniform(0, 1, 6), 1.5))
    return out


def test_the_export_round_trips_with_what_the_script_needs(tmp_path, script, problem):
    pb, steps = problem, _steps(problem)
    path = export_problem(tmp_path / "p.npz", pb, steps, terminal_upper=100.0, qp_max_iter=30)
    data = script.load_export(path)
    meta = data["meta"]
    assert (meta["horizon"], meta["ts"], meta["substeps"], meta["terminal"]) == (
        pb.horizon,
        pb.ts,
        pb.substeps,
        "kernel",
    )
    assert meta["steps"] == 3 and meta["qp_max_iter"] == 30 and meta["terminal_upper"] == 100.0
    assert data["inertia"].shape == (3, 3) and data["F"].shape == (3, 6) and data["M"].shape == (3, 6)
    np.testing.assert_array_equal(data["F"], pb.model.F)
    assert data["step_x0"].shape == (3, 12) and data["step_w"].shape == (3, pb.nw) and data["step_u0"].shape == (3, 6)
    np.testing.assert_array_equal(data["step_w"][1], steps[1].w)
    np.testing.assert_array_equal(data["step_lo"][2], steps[2].lo)
    # the cost: the script's stage weights (q, R) and terminal P rebuild vk's cost diagonal exactly
    H, _ = pb.cost_diagonal()
    rebuilt = pb.pack(
        np.vstack([np.tile(data["q"], (pb.horizon, 1)), data["p"]]), np.tile(data["input_weight"], (pb.horizon, 1))
    )
    np.testing.assert_array_equal(rebuilt, H)
    np.testing.assert_array_equal(data["x_ref"], pb.x_ref)
    k = pb.kernel.kernel
    assert meta["kernel"]["layers"] == len(k.layers) and meta["kernel"]["activation"] == k.arch.activation
    assert data["kernel_W1"].shape == k.layers[1][0].shape
    # the same problem's hash, whatever the steps; another horizon, another hash
    assert script.problem_key(data) == script.problem_key(
        script.load_export(export_problem(tmp_path / "q.npz", pb, steps[:1]))
    )
    other = export_problem(tmp_path / "r.npz", OcpProblem(**{**pb.__dict__, "horizon": 25}), [])
    assert script.problem_key(script.load_export(other)) != script.problem_key(data)


def test_the_scripts_bounds_are_vks(tmp_path, script, problem):
    pb = problem
    data = script.load_export(export_problem(tmp_path / "p.npz", pb, []))
    x0 = np.zeros(12)
    x0[:3] = [0.1, -1.44, 0.3]  # inside the margin band of the y = -2 face: that face relaxes to the vehicle
    box = Box(np.array([-2.0, -2.0, -2.0]), np.array([2.0, 2.0, 2.0]))
    lbw, ubw = pb.bounds(x0, box)
    plo, phi_ = script.position_bounds(data["meta"], x0, box.lo, box.hi)
    xi = pb.x_index()
    np.testing.assert_array_equal(lbw[xi[1, :3]], plo)
    np.testing.assert_array_equal(ubw[xi[-1, :3]], phi_)
    assert plo[1] == -1.44 and plo[0] == -2.0 + (problem.radius + problem.margin)


def test_the_scripts_phi_is_vks_at_a_few_points(tmp_path, script, problem):
    pb = problem
    data = script.load_export(export_problem(tmp_path / "p.npz", pb, []))
    kernel, term = pb.kernel.kernel, pb.kernel
    rng = np.random.default_rng(1)
    for _ in range(6):
        x = np.zeros(12)
        x[:3], x[3:5], x[6:12] = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.4, 0.4, 2), rng.uniform(-1.5, 1.5, 6)
        lo, hi = x[:3] - rng.uniform(0.6, 2.5, 3), x[:3] + rng.uniform(0.6, 2.5, 3)
        z_vk = kernel_inputs(x, lo, hi, term.b_max, term.eps)
        z = script.kernel_inputs(data["meta"], x, lo, hi, term.eps)
        np.testing.assert_allclose(z, z_vk, rtol=0, atol=1e-15)
        assert script.kernel_phi(data, z) == pytest.approx(kernel(z_vk), rel=1e-10)


def test_the_scripts_casadi_dynamics_and_terminal_constraint_are_vks(tmp_path, script, problem):
    """The script's OCP builders, here with vk's CasADi: RK4 step, h(x_N) and its (custom) gradient."""
    pb = problem
    data = script.load_export(export_problem(tmp_path / "p.npz", pb, []))
    xs, us = ca.SX.sym("x", 12), ca.SX.sym("u", 6)
    F_script = ca.Function("f", [xs, us], [script._dynamics(data, ca, xs, us)])
    F_vk = stage_function(pb.model, pb.ts, pb.substeps)
    x, p = ca.MX.sym("x", 12), ca.MX.sym("p", 6)
    h = script._terminal_h(data, ca, x, p, True)
    H = ca.Function("h", [x, p], [h, ca.jacobian(h, x)])
    rng = np.random.default_rng(2)
    for _ in range(4):
        xv = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.4, 0.4, 3), rng.uniform(-1.5, 1.5, 6)])
        uv = rng.uniform(0, 1, 6)
        np.testing.assert_allclose(
            np.asarray(F_script(xv, uv)).ravel(), np.asarray(F_vk(xv, uv)).ravel(), rtol=1e-12, atol=1e-12
        )
        lo, hi = xv[:3] - rng.uniform(0.6, 2.5, 3), xv[:3] + rng.uniform(0.6, 2.5, 3)
        hv, G = H(xv, np.concatenate([lo, hi]))
        v_vk, g_vk = pb.kernel.value_and_grad(xv, lo, hi)
        assert float(hv) == pytest.approx(v_vk, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(np.asarray(G).ravel(), g_vk, rtol=1e-6, atol=1e-9)


def test_without_the_peer_it_is_none_with_the_message(tmp_path, monkeypatch, capsys, problem):
    monkeypatch.setenv("VK_PEER_PYTHON", str(tmp_path / "no-such-python"))
    assert peer_python() is None
    assert run_peer(_steps(problem, 1), problem) is None
    assert NOT_INSTALLED in capsys.readouterr().err
    from vk.service.bench import _peer_part

    cfg = load_mpc("paper")
    mpc = type("M", (), {"problem": problem})()
    assert _peer_part(_steps(problem, 1), mpc, cfg) == {"peer": NOT_INSTALLED}
    assert "make bench-peer" in capsys.readouterr().err


def test_a_failing_peer_raises_with_its_error_output(tmp_path, problem):
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\necho 'acados: something broke' >&2\nexit 3\n")
    fake.chmod(0o755)
    with pytest.raises(PeerError, match=r"exit 3(.|\n)*something broke"):
        run_peer(_steps(problem, 1), problem, python=fake)


_PEER = peer_python()


@pytest.mark.slow
@pytest.mark.skipif(_PEER is None, reason="the acados peer is not installed (make bench-peer)")
def test_the_peer_solves_the_same_problem_as_vk(problem):
    """vk's MPC on the paper flight's first steps; acados' RTI on the same states agrees on the first input."""
    from vk.config import PlantConfig
    from vk.control.mpc import MpcController
    from vk.geometry.boxes import ObstacleSet
    from vk.simulation.plant import Plant

    scenario, cfg = load_scenario("paper"), load_mpc("paper")
    mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, load_kernel("shipped"))
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x = np.zeros(12)
    x[:3] = scenario.start
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, x)
    mpc.prepare(x, obstacles)
    steps = []
    for _ in range(8):
        w = mpc.warm_start(x)
        plan = mpc.solve(x, obstacles)
        assert plan.feasible
        steps.append(PeerStep(x.copy(), plan.box.lo, plan.box.hi, w, plan.U[0] / mpc.u_max, plan.solve_ms))
        x = plant.step(plan.U[0])
    report = run_peer(steps, mpc.problem, terminal_upper=cfg.terminal.upper, qp_max_iter=cfg.solver.qp_max_iter)
    assert report is not None and report["steps"] == 8
    assert report["status_counts"] == {"0": 8}, report["status_counts"]
    assert report["u0_abs_diff_max"] < 2e-3, report["u0_abs_diff"]  # normalised input units (u / u_max)
    assert len(report["step_ms"]) == 8 and report["median_ms"] > 0
    json.dumps(report)
