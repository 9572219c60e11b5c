"""The acados peer (vk.service.peer, benchmarks/peer_acados.py): the export holds the same OCP, the
script's own formulas reproduce vk's dynamics and terminal constraint, vk's compiled network as the
peer's CasADi external is vk's phi, the sweep's selection and settings record, what vk sends the
script, the ratios of ``vk bench mpc --peer``, and a missing peer is said.

The script runs in its own environment (acados' casadi), but its numpy helpers and its CasADi
builders take the casadi module as an argument, so vk's CasADi can check them here (the external's
C is compiled here with the system compiler).  A real peer run is tested only where ``.venv-peer``
exists (``make bench-peer``).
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
from vk.service.peer import (
    COND_NS,
    NOT_INSTALLED,
    WARM_STARTS,
    PeerError,
    PeerStep,
    export_problem,
    peer_python,
    peer_script,
    run_peer,
)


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


def test_vks_compiled_network_as_the_peers_external_is_vks_terminal_constraint(tmp_path, script, problem):
    """benchmarks/peer_network.c around vk's own network C: h and dh/dx through CasADi's external call (as
    acados' generated code makes it) are vk's, and each linearisation runs one forward + backward pass."""
    import shutil

    if shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    pb = problem
    data = script.load_export(export_problem(tmp_path / "p.npz", pb, []))
    so = script.network_library(data, ca, tmp_path / "net")
    assert so.is_file() and script.network_library(data, ca, tmp_path / "net") == so  # built once
    src = (tmp_path / "net" / "vk_peer_net.c").read_text()
    assert "vk_net_eval" in src and "jac_vk_peer_phi" in src and "vk_kernel_features" in src
    assert "-O3" in script.NETWORK_FLAGS and "-march=native" in script.NETWORK_FLAGS
    weights = script.NetworkWeights(data, so)
    assert weights.W[0].dtype == np.float32 and len(weights.W) == len(pb.kernel.kernel.layers) - 2
    x, p = ca.MX.sym("x", 12), ca.MX.sym("p", 6)
    h = script._terminal_h(data, ca, x, p, network="external", library=so)
    H = ca.Function("h", [x, p], [h, ca.jacobian(h, x)])
    rng = np.random.default_rng(3)
    n = 5
    for _ in range(n):
        xv = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.4, 0.4, 3), rng.uniform(-1.5, 1.5, 6)])
        lo, hi = xv[:3] - rng.uniform(0.6, 2.5, 3), xv[:3] + rng.uniform(0.6, 2.5, 3)
        hv, G = H(xv, np.concatenate([lo, hi]))
        v_vk, g_vk = pb.kernel.value_and_grad(xv, lo, hi)
        assert float(hv) == pytest.approx(v_vk, rel=1e-5, abs=1e-6)  # float32 hidden layers, as vk's C
        np.testing.assert_allclose(np.asarray(G).ravel(), g_vk, rtol=1e-4, atol=1e-5)
    calls = weights.counters()
    assert calls == {"forward_passes": n, "jacobian_reuses": n}, calls  # the Jacobian reuses the value call's pass
    with pytest.raises(ValueError, match="library"):
        script._terminal_h(data, ca, x, p, network="external")


def _pooled(wall, tot, du, status=0, n=4):
    return {
        "wall": [wall] * n, "tot": [tot] * n, "lin": [0.1] * n, "qp": [0.2] * n, "qp_iter": [3] * n,
        "du": [du] * n, "status": [status] * n,
    }  # fmt: skip


def test_the_sweep_headline_is_the_fastest_that_agrees_with_vk(script):
    pooled = {
        (10, 0): _pooled(2.0, 1.5, 1e-4),
        (5, 2): _pooled(1.2, 0.9, 0.07),  # faster, but another answer (an early-stopped warm start)
        (20, 1): _pooled(1.8, 1.4, 5e-4),
        (1, 0): _pooled(1.0, 0.8, 1e-4, status=2),  # fastest, but failed solves
    }
    sweep, best = script.summarise_sweep(pooled, 2e-3)
    assert [(r["cond_N"], r["warm_start"]) for r in sweep] == list(pooled)
    assert (best["cond_N"], best["warm_start"]) == (20, 1) and best["median_ms"] == 1.8
    assert best["selected_by"] == "every solve succeeded and agrees with vk"
    assert [r["agrees"] for r in sweep] == [True, False, True, False]
    assert sweep[0]["time_tot_median_ms"] == 1.5 and sweep[0]["p99_ms"] == 2.0 and sweep[3]["status_ok"] == 0
    # none agrees: the fastest of all, still marked
    sweep, best = script.summarise_sweep({(5, 2): _pooled(1.2, 0.9, 0.07), (10, 0): _pooled(2.0, 1.5, 0.05)}, 2e-3)
    assert (best["cond_N"], best["warm_start"]) == (5, 2) and not any(r["agrees"] for r in sweep)
    assert best["selected_by"].startswith("none agrees")
    # one step on another answer (the rest agree): the fastest that agrees at 99 % of its steps, said so
    spike = {**_pooled(1.5, 1.0, 1e-4, n=200), "du": [1e-4] * 199 + [0.09]}
    sweep, best = script.summarise_sweep({(5, 2): _pooled(1.2, 0.9, 0.07, n=200), (10, 0): spike}, 2e-3)
    assert (best["cond_N"], best["warm_start"]) == (10, 0) and best["selected_by"].startswith("fewest failed")
    assert sweep[1]["u0_abs_diff_max"] == 0.09 and sweep[1]["u0_abs_diff_p99"] < 2e-3


def test_the_settings_record_says_what_the_peer_is(script):
    meta = {"terminal": "kernel", "substeps": 2, "qp_max_iter": 30}
    st = dict(script.DEFAULT_SETTINGS)
    assert st["network"] == "external" and st["dynamics"] == "sx" and st["compile_flags"] == "-O3 -march=native"
    rec = script.settings_record(meta, st, {"cond_N": 15, "warm_start": 1}, True, 10, 3, 2e-3)
    assert rec["nlp_solver"] == "SQP_RTI" and rec["qp_solver"] == "PARTIAL_CONDENSING_HPIPM"
    assert (rec["qp_solver_cond_N"], rec["qp_solver_warm_start"]) == (15, 1)
    assert rec["hessian_approx"] == "GAUSS_NEWTON" and "RK4, 2 substeps" in rec["integrator"]
    assert rec["ext_fun_compile_flags"] == "-O3 -march=native" and "-march=native" in rec["network_compile_flags"]
    assert "external" in rec["network"] and "by pointer" in rec["network"] and rec["dynamics"].startswith("SX")
    old = script.settings_record(meta, {**st, "network": "mx", "dynamics": "mx", "compile_flags": "-O2"},
                                 {"cond_N": 10, "warm_start": 0}, False, 10, 1, 2e-3)  # fmt: skip
    assert "DM constants" in old["network"] and old["network_compile_flags"] is None and "MX" in old["dynamics"]
    assert (
        script.settings_record({**meta, "terminal": "none"}, st, {"cond_N": 1, "warm_start": 0}, False, 0, 1, 1.0)[
            "network"
        ]
        == "none"
    )
    json.dumps(rec)


def test_run_peer_sends_the_sweep_to_the_script(tmp_path, problem):
    fake = tmp_path / "python"
    log = tmp_path / "args"
    fake.write_text(f'#!/bin/sh\necho "$@" > {log}\necho \'{{"steps": 1}}\' > "$4"\n')
    fake.chmod(0o755)
    rep = run_peer(_steps(problem, 1), problem, python=fake, max_steps=1, extra_args=["--network", "mx"])
    assert rep == {"steps": 1}
    args = log.read_text().split()
    assert args[args.index("--cond-n") + 1] == ",".join(map(str, COND_NS)) == "1,5,10,15,20,30,60"
    assert args[args.index("--warm-start") + 1] == ",".join(map(str, WARM_STARTS)) == "0,1,2"
    assert args[args.index("--repeats") + 1] == "3" and args[args.index("--steps") + 1] == "1"
    assert args[args.index("--network") + 1] == "mx"
    run_peer(_steps(problem, 1), problem, python=fake, cond_ns=[10], warm_starts=[0], repeats=1)
    args = log.read_text().split()
    assert args[args.index("--cond-n") + 1] == "10" and args[args.index("--warm-start") + 1] == "0"


def _fake_report(n: int) -> dict:
    return {
        "peer": "acados SQP_RTI + HPIPM (fake)", "settings": {"qp_solver_cond_N": 20, "network": "external"},
        "sweep": [{"cond_N": 20, "warm_start": 1, "median_ms": 2.0, "p99_ms": 3.0, "time_tot_median_ms": 1.25}],
        "qp_solver_cond_N": 20, "qp_solver_warm_start": 1, "steps": n,
        "median_ms": 2.0, "p99_ms": 3.0, "max_ms": 4.0, "time_tot_median_ms": 1.25, "time_tot_p99_ms": 1.5,
        "time_lin_median_ms": 0.5, "time_qp_median_ms": 0.6, "time_sim_median_ms": 0.0,
        "preparation_median_ms": 0.7, "feedback_median_ms": 0.8, "feedback_p99_ms": 1.0,
        "solver_stats_ms": {"median": 1.25, "p99": 1.5}, "solver_lin_median_ms": 0.5, "solver_qp_median_ms": 0.6,
        "qp_iterations_median": 4.0, "u0_abs_diff_median": 1e-6, "u0_abs_diff_max": 1e-4,
        "status_counts": {"0": n}, "build_s": 0.0,
    }  # fmt: skip


def test_bench_peer_part_passes_the_report_through_with_both_ratios(monkeypatch, problem):
    import vk.service.peer as peer_mod
    from vk.service.bench import _peer_part

    base = _steps(problem, 3)
    parts = [  # vk's step 3.0 ms: box 0.2, line search 0.3, check 0.5 -> solver work 2.0 ms (medians)
        {"box": 0.2, "linearize": 0.4, "kernel": 0.1, "qp": 1.5, "line_search": 0.3, "check": 0.5, "feedback_ms": 1.6},
        {"box": 0.1, "linearize": 0.4, "kernel": 0.1, "qp": 1.2, "line_search": 0.2, "check": 0.2, "feedback_ms": 1.2},
        {"box": 0.3, "linearize": 0.5, "kernel": 0.1, "qp": 2.0, "line_search": 0.4, "check": 0.6, "feedback_ms": 2.0},
    ]
    totals = [3.0, 2.5, 4.0]
    steps = [PeerStep(s.x0, s.lo, s.hi, s.w, s.u0, t, p) for s, t, p in zip(base, totals, parts, strict=True)]
    seen = {}

    def fake_run(st, pb, **kw):
        seen.update(kw, steps=len(st))
        return _fake_report(len(st))

    monkeypatch.setattr(peer_mod, "peer_python", lambda: peer_mod.Path("/bin/sh"))
    monkeypatch.setattr(peer_mod, "run_peer", fake_run)
    cfg = load_mpc("paper")
    out = _peer_part(steps, type("M", (), {"problem": problem})(), cfg)
    assert seen["steps"] == 3 and seen["qp_max_iter"] == cfg.solver.qp_max_iter
    work = [t - p["box"] - p["line_search"] - p["check"] for t, p in zip(totals, parts, strict=True)]  # 2.0, 2.0, 2.5
    assert out["peer_vk_median_ms"] == 3.0 and out["peer_vk_solver_median_ms"] == pytest.approx(np.median(work))
    assert out["peer_ratio"] == pytest.approx(3.0 / 2.0)  # whole step: vk median / peer wall median
    assert out["peer_solver_ratio"] == pytest.approx(2.0 / 1.25)  # like for like: vk's solver work / time_tot
    assert out["peer_feedback_ratio"] == pytest.approx(1.6 / 0.8)
    assert out["peer_p99_ratio"] == pytest.approx(np.percentile(totals, 99) / 3.0)
    assert out["peer_settings"] == {"qp_solver_cond_N": 20, "network": "external"}
    assert out["peer_sweep"][0]["cond_N"] == 20 and (out["peer_cond_N"], out["peer_warm_start"]) == (20, 1)
    for k in ("time_tot_median_ms", "time_tot_p99_ms", "preparation_median_ms", "feedback_median_ms",
              "feedback_p99_ms", "time_lin_median_ms", "time_qp_median_ms"):  # fmt: skip
        assert out[f"peer_{k}"] == _fake_report(3)[k], k
    assert out["peer_u0_abs_diff_max"] == 1e-4 and "N_cond = 20" in out["peer"]
    # steps without timings: no like-for-like ratio (nan), the whole-step ratio still
    bare = _peer_part(base, type("M", (), {"problem": problem})(), cfg)
    assert np.isnan(bare["peer_solver_ratio"]) and bare["peer_ratio"] == pytest.approx(1.5 / 2.0)
    json.dumps(out)
    # the text report states both ratios, the feedback, and which side is faster
    from vk.cli.bench import _peer_lines

    text = _peer_lines(out)
    assert "whole step" in text and "acados 1.50x faster" in text  # vk 3.0 ms against acados' 2.0
    assert "like for like" in text and "acados 1.60x faster" in text  # 2.0 ms of solver work against 1.25
    assert "feedback" in text and "acados 2.00x faster" in text
    assert "vk 1.33x faster" in _peer_lines(bare)  # 1.5 ms against 2.0: vk faster, said so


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
    report = run_peer(
        steps, mpc.problem, terminal_upper=cfg.terminal.upper, qp_max_iter=cfg.solver.qp_max_iter,
        cond_ns=[5, 60], warm_starts=[0, 2], repeats=1,
    )  # fmt: skip
    assert report is not None and report["steps"] == 8
    assert report["status_counts"] == {"0": 8}, report["status_counts"]
    assert report["u0_abs_diff_max"] < 2e-3, report["u0_abs_diff"]  # normalised input units (u / u_max)
    assert report["phases_u0_abs_diff_max"] < 2e-3  # the split iteration (rti_phase 1, 2) solves the same
    assert len(report["step_ms"]) == 8 and report["median_ms"] > 0
    assert {(r["cond_N"], r["warm_start"]) for r in report["sweep"]} == {(5, 0), (5, 2), (60, 0), (60, 2)}
    st = report["settings"]
    assert st["network"].startswith("vk's compiled network") and st["ext_fun_compile_flags"] == "-O3 -march=native"
    assert (st["qp_solver_cond_N"], st["qp_solver_warm_start"]) == (report["qp_solver_cond_N"],
                                                                     report["qp_solver_warm_start"])  # fmt: skip
    for k in (
        "time_tot_median_ms",
        "time_tot_p99_ms",
        "preparation_median_ms",
        "feedback_median_ms",
        "feedback_p99_ms",
    ):
        assert report[k] > 0, k
    calls = report["network_calls"]
    assert calls["forward_passes"] == calls["jacobian_reuses"] > 0  # one forward + backward per linearisation
    json.dumps(report)


@pytest.mark.parametrize("kind", ["raw", "physics", "physics-frames"])
def test_the_scripts_features_are_vks_for_every_kind(script, kind):
    """The peer's own copy of the feature formulas (it runs without vk) against vk.viability.features."""
    from vk.viability.features import feature_matrix, feature_params

    params = feature_params(kind, r=0.557, dt=0.04, horizon=25, att_max=np.radians(60))
    rng = np.random.default_rng(5)
    for _ in range(8):
        d = rng.normal(size=6)
        z = np.concatenate([rng.uniform(-0.4, 0.4, 2), rng.uniform(-np.pi, np.pi, 1), d / np.linalg.norm(d),
                            np.ravel([[-rng.uniform(0.6, 2), rng.uniform(0.6, 2)] for _ in range(3)])])  # fmt: skip
        ours = np.array(script.kernel_features(list(z), script._Ops(np), params), float)
        np.testing.assert_allclose(ours, feature_matrix(z[None], params)[0, 15:], rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="physics-frames"):
        script.kernel_features(list(z), script._Ops(np), {"kind": "body"})
