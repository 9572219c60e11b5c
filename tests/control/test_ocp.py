"""The OCP as data: variable layout, cost, bounds; the stage function compiled or not."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import load_mpc, load_scenario
from vk.control.ocp import OcpProblem
from vk.control.stages import compile_function, stage_function
from vk.geometry.boxes import Box


@pytest.fixture(scope="module")
def problem():
    scenario = load_scenario("paper")
    cfg = load_mpc("paper").model_copy(
        update={"terminal": load_mpc("paper").terminal.model_copy(update={"kind": "none"})}
    )
    return OcpProblem.build(cfg, scenario.platform, np.array(scenario.target))


def test_pack_unpack_round_trip(problem):
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(problem.horizon + 1, 12)), rng.normal(size=(problem.horizon, 6))
    w = problem.pack(X, U)
    assert w.shape == (problem.horizon * 18 + 12,)
    X2, U2 = problem.unpack(w)
    np.testing.assert_array_equal(X, X2)
    np.testing.assert_array_equal(U, U2)
    np.testing.assert_array_equal(w[18:30], X[1])  # HPIPM's order: x0 u0 x1 u1 ...


def test_cost_diagonal_is_half_the_cost_up_to_a_constant(problem):
    rng = np.random.default_rng(1)
    H, g = problem.cost_diagonal()
    w1, w2 = rng.normal(size=problem.nw), rng.normal(size=problem.nw)

    def q(w):
        return 0.5 * w @ (H * w) + g @ w

    assert (q(w1) - q(w2)) == pytest.approx(0.5 * (problem.cost(w1) - problem.cost(w2)), rel=1e-9)
    assert problem.cost(problem.pack(np.tile(problem.x_ref, (61, 1)), np.zeros((60, 6)))) == pytest.approx(0.0)


def test_bounds(problem):
    x0 = np.arange(12) * 0.01
    x0[:3] = [0.2, 0.0, 1.0]  # well inside: no face relaxed
    box = Box([-1.0, -2.0, -0.5], [1.5, 2.0, 2.5])
    lb, ub = problem.bounds(x0, box)
    xi, ui = problem.x_index(), problem.u_index()
    np.testing.assert_array_equal(lb[xi[0]], x0)
    np.testing.assert_array_equal(ub[xi[0]], x0)
    shrink = problem.radius + problem.margin
    np.testing.assert_allclose(lb[xi[1:, :3]], np.tile(box.lo + shrink, (60, 1)))
    np.testing.assert_allclose(ub[xi[1:, :3]], np.tile(box.hi - shrink, (60, 1)))
    assert np.all(ub[xi[1:, 3:5]] == problem.attitude_max) and np.all(np.isinf(ub[xi[1:, 6:]]))
    assert np.all(lb[ui] == 0.0) and np.all(ub[ui] == 1.0)


def test_equilibrium_terminal_bounds_the_terminal_twist():
    scenario = load_scenario("paper")
    base = load_mpc("paper")
    cfg = base.model_copy(update={"terminal": base.terminal.model_copy(update={"kind": "equilibrium"})})
    pb = OcpProblem.build(cfg, scenario.platform, np.array(scenario.target))
    lb, ub = pb.bounds(np.zeros(12), Box.around([0, 0, 0], 2.0))
    xN = pb.x_index()[-1]
    np.testing.assert_allclose(ub[xN[6:]], pb.rest_band)
    np.testing.assert_allclose(lb[xN[6:]], -pb.rest_band)


def test_compiled_stage_equals_the_casadi_function_and_compiling_falls_back(problem, tmp_path, monkeypatch):
    F = stage_function(problem.model, problem.ts)
    x, u = np.linspace(-0.2, 0.3, 12), np.full(6, 0.4)
    fast = compile_function(F, tmp_path)
    assert fast is not F and list(tmp_path.glob("*.so"))
    np.testing.assert_allclose(np.asarray(fast(x, u)).ravel(), np.asarray(F(x, u)).ravel(), rtol=1e-12, atol=1e-12)
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    with pytest.warns(UserWarning, match="could not compile"):
        slow = compile_function(F, tmp_path / "other")
    assert slow is F


def test_position_bounds_relax_to_the_vehicle_inside_the_margin_band_never_past_r(problem):
    box = Box([-1.0, -2.0, -0.5], [1.5, 2.0, 2.5])
    r, m = problem.radius, problem.margin
    x0 = np.zeros(12)
    x0[:3] = [1.5 - r - m / 2, 0.0, -0.5 + r - 0.05]  # x: inside the band at x_hi; z: already past the r-box
    lb, ub = problem.bounds(x0, box)
    xi = problem.x_index()
    assert ub[xi[1, 0]] == pytest.approx(x0[0])  # relaxed to where the vehicle is
    assert lb[xi[1, 0]] == pytest.approx(-1.0 + r + m)  # the other face keeps its margin
    assert lb[xi[1, 2]] == pytest.approx(-0.5 + r)  # never beyond the box eroded by r
