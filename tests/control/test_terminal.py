"""The kernel terminal constraint: inputs re-expressed from p_N, gradient, CasADi twin, exact margin."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from vk.control.terminal import KernelTerminal, RecedingConstraint, SoftTerminal, kernel_inputs
from vk.service.models import load_kernel

LO, HI = np.array([-1.5, -1.2, -1.0]), np.array([1.7, 1.1, 3.4])


@pytest.fixture(scope="module")
def term():
    return KernelTerminal.from_kernel(load_kernel("shipped"), alpha=0.05, eps=1e-3)


def state(rng, p=(0.2, -0.1, 0.3)):
    x = np.zeros(12)
    x[0:3] = p
    x[3:6] = rng.uniform(-0.3, 0.3, 3)
    x[6:12] = rng.normal(size=6) * [1, 1, 1, 0.5, 0.5, 0.5]
    return x


def test_inputs_are_the_box_seen_from_the_terminal_position_clipped_to_b_max(term):
    x = np.zeros(12)
    x[0:3] = [0.5, -0.2, 0.4]
    x[6] = 2.0
    z = kernel_inputs(x, LO, HI, term.b_max)
    np.testing.assert_allclose(z[3:9], [1, 0, 0, 0, 0, 0])
    # x: lo - p = -2.0, hi - p = 1.2; y: -1.0, 1.3; z: -1.4, 3.0 -> clipped to b_max = 2
    np.testing.assert_allclose(z[9:], [-2.0, 1.2, -1.0, 1.3, -1.4, 2.0])
    assert term.b_max == 2.0


@pytest.mark.parametrize("p", [(0.2, -0.1, 0.3), (0.6, 0.0, 1.05)])  # second: x_lo and both z faces clipped
def test_gradient_matches_central_differences(term, p):
    rng = np.random.default_rng(1)
    for _ in range(3):
        x = state(rng, p)
        h, g = term.value_and_grad(x, LO, HI)
        assert h == pytest.approx(term.value(x, LO, HI), rel=1e-12)
        e = 1e-6
        num = np.array([(term.value(x + e * d, LO, HI) - term.value(x - e * d, LO, HI)) / (2 * e) for d in np.eye(12)])
        np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6)


def test_casadi_twin_equals_numpy(term):
    X, L, H = ca.MX.sym("x", 12), ca.MX.sym("lo", 3), ca.MX.sym("hi", 3)
    f = ca.Function("h", [X, L, H], [term.casadi(X, L, H)])
    rng = np.random.default_rng(2)
    for p in [(0.2, -0.1, 0.3), (0.6, 0.0, 1.0)]:
        x = state(rng, p)
        assert float(f(x, LO, HI)) == pytest.approx(term.value(x, LO, HI), rel=1e-9, abs=1e-9)


def test_margin_is_the_exact_constraint(term):
    rng = np.random.default_rng(3)
    x = state(rng)
    speed = np.linalg.norm(x[6:12])
    phi = term.kernel(kernel_inputs(x, LO, HI, term.b_max))
    assert term.margin(x, LO, HI) == pytest.approx(0.95 * phi - speed, rel=1e-12)
    # the smooth version differs only by eps in the norm
    assert abs(term.value(x, LO, HI) - term.margin(x, LO, HI)) < 1e-3
    rest = x.copy()
    rest[6:12] = 0.0
    assert term.margin(rest, LO, HI) == np.inf
    # a fast state toward a near wall is not viable
    wall = x.copy()
    wall[0:3] = [HI[0] - 0.6, 0.0, 0.3]
    wall[6:12] = [4.0, 0, 0, 0, 0, 0]
    assert term.margin(wall, LO, HI) < 0


def test_soft_penalty_is_zero_where_h_holds_and_grows_with_the_violation():
    soft = SoftTerminal(l1=10.0, l2=3.0)
    assert soft.slack(0.2) == 0.0 and soft.penalty(0.2) == 0.0 and soft.penalty_slope(0.2) == 0.0
    assert soft.slack(-0.5) == 0.5
    assert soft.penalty(-0.5) == pytest.approx(10.0 * 0.5 + 3.0 * 0.25)
    values = [soft.penalty(-v) for v in (0.1, 0.2, 0.4, 0.8)]
    assert values == sorted(values) and len(set(values)) == len(values)
    e = 1e-6  # the slope is the derivative in h
    assert soft.penalty_slope(-0.5) == pytest.approx((soft.penalty(-0.5 + e) - soft.penalty(-0.5 - e)) / (2 * e))


def test_receding_index_moves_as_defined():
    rc = RecedingConstraint(horizon=10)
    # the safe stage: the last stage past r that passes the check, else r (its row was imposed)
    assert rc.safe_stage(4, lambda i: i in (6, 8)) == 8
    assert rc.safe_stage(4, lambda i: i == 3) == 4
    assert rc.safe_stage(10, lambda i: False) == 10
    checked = []
    assert rc.safe_stage(4, lambda i: checked.append(i) or i == 9) == 9
    assert checked == [10, 9]  # searched from the end: the first hit is the last safe stage
    # next solve, one step later: s - 1 (unshifted right after the cold start: s)
    assert rc.next_stage(8) == 7 and rc.next_stage(8, shifted=False) == 8 and rc.next_stage(1) == 1
    # after an infeasible solve the stored plan's safe state is one step nearer; reached at r = 1: back to N
    assert rc.after_infeasible(5) == 4 and rc.after_infeasible(1) == 10
