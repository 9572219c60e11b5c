"""The VBOC NLP solved by fatrop (``ocp.solver: fatrop``, the default) and by IPOPT: the same labels."""

import dataclasses
import json

import numpy as np
import pytest
from pydantic import ValidationError

from vk.config import PlatformConfig, VbocDatasetConfig, VbocOcpConfig, VbocSamplingConfig
from vk.viability.vboc import VbocSolver, replay, roll_pitch_range, sample_problem, slice_problems

PLATFORM = PlatformConfig()
R = PLATFORM.safety_radius
OCP = VbocOcpConfig(horizon=12, dt=0.04, substeps=2, jit=False, solver="ipopt")
FATROP = OCP.model_copy(update={"solver": "fatrop"})


@pytest.fixture(scope="module")
def solvers():
    return VbocSolver(PLATFORM, OCP), VbocSolver(PLATFORM, FATROP)


def problems(n, seed=3):
    sampling = VbocSamplingConfig()
    rp = roll_pitch_range(PLATFORM, sampling)
    return [sample_problem(np.random.default_rng([seed, i]), sampling, R, rp) for i in range(n)]


def test_fatrop_gives_ipopts_gamma_within_one_percent(solvers):
    ipopt, fatrop = solvers
    _, (along_y, *_) = slice_problems(2.0, R, 3)  # a fixed problem: eta0 = 0, d = +e_y, the vehicle near -y
    for k, pr in enumerate([along_y, *problems(3)]):
        a, b = ipopt.solve(pr, key=(k,)), fatrop.solve(pr, key=(k,))
        assert a.success and b.success, (a.status, b.status)
        assert b.status == "Solve_Succeeded" and b.iterations > 0
        assert b.gamma == pytest.approx(a.gamma, rel=1e-2)
        # the solution in IPOPT's order (the permutation back): x_0 carries gamma d, and it is a certificate
        assert b.X.shape == a.X.shape and b.U.shape == a.U.shape
        np.testing.assert_allclose(b.X[0, 6:], b.gamma * pr.d, atol=1e-9)
        xs = replay(PLATFORM, FATROP, b.X[0], b.U)
        assert np.all(xs[:, :3] >= pr.b[0::2] + R - 2e-3) and np.all(xs[:, :3] <= pr.b[1::2] - R + 2e-3)
        assert np.linalg.norm(xs[-1, 6:]) < 5e-3  # at rest


def test_fatrop_bounds_and_starts_are_in_ipopts_order(solvers):
    """A fixed gamma (the bound on w[0]) and a warm start in IPOPT's order reach fatrop's own layout."""
    ipopt, fatrop = solvers
    pr = problems(1, seed=5)[0]
    ref = ipopt.solve(pr)
    assert not fatrop.solve(pr, fixed_gamma=1.03 * ref.gamma).success
    assert fatrop.solve(pr, fixed_gamma=0.97 * ref.gamma).success
    w0 = np.concatenate([[ref.gamma], ref.X[1:].ravel(), ref.U.ravel() / PLATFORM.u_max])
    warm = fatrop.solve(pr, w0=w0)
    assert warm.success and warm.gamma == pytest.approx(ref.gamma, rel=1e-3)


def test_a_bad_solver_is_refused_naming_the_field():
    with pytest.raises(ValidationError, match="solver") as info:
        VbocOcpConfig(solver="snopt")
    assert "'ipopt' or 'fatrop'" in str(info.value)
    with pytest.raises(ValidationError) as info:
        VbocDatasetConfig.model_validate({"name": "x", "problems": 1, "ocp": {"solver": "acados"}})
    assert [e["loc"] for e in info.value.errors()] == [("ocp", "solver")]


def test_the_compiled_ipopt_nlp_still_loads_and_agrees_with_fatrop(tmp_path, monkeypatch):
    """IPOPT stays selectable, compiled too (test_vboc.py compiles the default, fatrop)."""
    monkeypatch.setenv("VK_CACHE", str(tmp_path))
    jit = OCP.model_copy(update={"horizon": 4, "dt": 0.1, "substeps": 1, "jit": True})
    compiled = VbocSolver(PLATFORM, jit)
    assert compiled.library is not None and compiled.library.name.startswith("vboc_nlp-")  # IPOPT's old cache name
    fatrop = VbocSolver(PLATFORM, jit.model_copy(update={"jit": False, "solver": "fatrop"}))
    for k, pr in enumerate(problems(2)):
        a, b = compiled.solve(pr, key=(k,)), fatrop.solve(pr, key=(k,))
        assert a.success and b.success
        assert b.gamma == pytest.approx(a.gamma, rel=1e-2)


def test_the_dataset_records_its_solver(ray_session, tmp_path):
    from vk.service.datasets import config_hash, load_dataset
    from vk.service.generate import generate

    base = {"name": "solver", "problems": 2, "shard_size": 2, "root": str(tmp_path), "workers": 1}
    cfg = VbocDatasetConfig.model_validate(base | {"ocp": FATROP.model_copy(update={"horizon": 6}).model_dump()})
    manifest = generate(cfg, progress=lambda _: None)
    assert manifest["complete"]
    assert manifest["config"]["ocp"]["solver"] == "fatrop"
    stored = json.loads((tmp_path / f"solver-{config_hash(cfg)}" / "config.json").read_text())
    assert stored["ocp"]["solver"] == "fatrop"
    assert len(load_dataset(manifest["path"])) == 2  # both labelled
    other = cfg.model_copy(update={"ocp": cfg.ocp.model_copy(update={"solver": "ipopt"})})
    assert config_hash(other) != config_hash(cfg)  # another solver, another dataset


def test_the_stage_derivatives_given_as_sx_are_casadis_own():
    """The fatrop NLP's stages carry their Jacobian and Lagrangian Hessian as SX: the same values as AD."""
    import casadi as ca

    from vk.model.dynamics import NX, discretize
    from vk.model.hexarotor import hexarotor_model
    from vk.viability.vboc import stage_with_derivatives

    step = discretize(hexarotor_model(PLATFORM), 0.04, 2, normalised=True, unrolled=True, io_names=False)
    stage = stage_with_derivatives(step)
    x, u, lam = ca.MX.sym("x", NX), ca.MX.sym("u", 6), ca.MX.sym("lam", NX)
    z = ca.vertcat(x, u)
    mine = ca.Function("mine", [x, u, lam], [ca.jacobian(stage(x, u), z), ca.hessian(ca.dot(lam, stage(x, u)), z)[0]])
    ref = ca.Function("ref", [x, u, lam], [ca.jacobian(step(x, u), z), ca.hessian(ca.dot(lam, step(x, u)), z)[0]])
    rng = np.random.default_rng(0)
    for _ in range(3):
        args = [rng.normal(size=NX), rng.uniform(0, 1, 6), rng.normal(size=NX)]
        for a, b in zip(mine(*args), ref(*args), strict=True):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)


def test_the_joined_stage_derivatives_are_casadis_own():
    """The stage on z = [x; u] (the fatrop NLP's layout): its Jacobian and Lagrangian Hessian are AD's."""
    import casadi as ca

    from vk.model.dynamics import NX, discretize
    from vk.model.hexarotor import hexarotor_model
    from vk.viability.vboc import stage_with_derivatives

    step = discretize(hexarotor_model(PLATFORM), 0.04, 2, normalised=True, unrolled=True, io_names=False)
    stage = stage_with_derivatives(step, joined=True)
    assert stage.n_in() == 1 and stage.size1_in(0) == NX + 6
    z, lam = ca.MX.sym("z", NX + 6), ca.MX.sym("lam", NX)
    ref_out = step(z[:NX], z[NX:])
    mine = ca.Function("mine", [z, lam], [ca.jacobian(stage(z), z), ca.hessian(ca.dot(lam, stage(z)), z)[0]])
    ref = ca.Function("ref", [z, lam], [ca.jacobian(ref_out, z), ca.hessian(ca.dot(lam, ref_out), z)[0]])
    rng = np.random.default_rng(1)
    for _ in range(3):
        args = [np.concatenate([rng.normal(size=NX), rng.uniform(0, 1, 6)]), rng.normal(size=NX)]
        for a, b in zip(mine(*args), ref(*args), strict=True):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)


def test_the_fatrop_nlps_jacobian_and_hessian_are_those_of_the_expanded_nlp():
    """jac_g and hess_l, assembled from the stages' SX blocks, against plain SX AD of the same NLP expanded."""
    import casadi as ca

    solver = VbocSolver(PLATFORM, FATROP.model_copy(update={"horizon": 5}))
    nlp = solver._nlp
    sx = nlp.oracle().expand()  # every stage inlined: its custom derivatives gone, CasADi's own AD
    w, p = sx.sx_in(0), sx.sx_in(1)
    f, g = sx(w, p)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    lag = lam_f * f + ca.dot(lam_g, g)
    ref = ca.Function("ref", [w, p, lam_f, lam_g], [ca.jacobian(g, w), ca.gradient(lag, w), ca.hessian(lag, w)[0]])
    jac_g, hess_l = nlp.get_function("nlp_jac_g"), nlp.get_function("nlp_hess_l")
    rng = np.random.default_rng(2)
    for pr in problems(2, seed=7):
        wv, lv = rng.normal(size=w.numel()), rng.normal(size=g.numel())
        J, grad, H = (np.array(ca.densify(v)) for v in ref(wv, pr.vector, -1.0, lv))
        np.testing.assert_allclose(np.array(ca.densify(jac_g(wv, pr.vector)[1])), J, rtol=1e-10, atol=1e-10)
        mine_grad, mine_h = hess_l(wv, pr.vector, -1.0, lv)
        np.testing.assert_allclose(np.array(mine_grad).ravel(), grad.ravel(), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(np.array(ca.densify(mine_h)), H, rtol=1e-10, atol=1e-10)  # the full symmetric H


def test_the_hover_start_is_the_lps_input_and_falls_back_to_level_hover():
    """The start's inputs are hover_input's (solved directly from the square wrench map: the LP's solution), and the
    level hover where no admissible input holds the problem's attitude."""
    from vk.model.equilibria import _hover_lp, hover_input

    solver = VbocSolver(PLATFORM, FATROP.model_copy(update={"horizon": 3}))
    u_max, M = solver.model.u_max, 3
    start_inputs = lambda w: w[1 + 12 * M :].reshape(M, 6) * solver.platform.u_max  # noqa: E731
    for pr in problems(20, seed=11):
        np.testing.assert_allclose(start_inputs(solver.initial_guess(pr))[0], _hover_lp(solver.model, pr.eta0),
                                   atol=1e-9 * u_max)  # fmt: skip
    too_tilted = problems(1, seed=11)[0]
    too_tilted = dataclasses.replace(too_tilted, eta0=np.array([1.3, -0.4, 0.2]))  # no admissible hover input
    with pytest.raises(ValueError):
        hover_input(solver.model, too_tilted.eta0)
    np.testing.assert_allclose(start_inputs(solver.initial_guess(too_tilted))[0], _hover_lp(solver.model, (0, 0, 0)),
                               atol=1e-9 * u_max)  # fmt: skip


def test_the_vboc_nlp_is_compiled_with_the_fast_flags(tmp_path, monkeypatch):
    """-O3, with AVX2/FMA exactly where the CPU has them (the flags are part of the library's cache key)."""
    import vk.viability.vboc as vboc
    from vk.compiled import cpu_has_avx2

    assert "-O3" in vboc.CC_FLAGS and ("-mavx2" in vboc.CC_FLAGS) == cpu_has_avx2()
    seen = []

    def fake_compile(src, name, force=False, flags=()):
        seen.append(list(flags))
        raise OSError("not compiling in this test")

    monkeypatch.setattr(vboc, "compile_library", fake_compile)
    with pytest.warns(UserWarning, match="could not compile the VBOC NLP"):
        VbocSolver(PLATFORM, FATROP.model_copy(update={"horizon": 3, "jit": True}))
    assert seen == [vboc.CC_FLAGS]
