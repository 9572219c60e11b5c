import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vk.model.dynamics import discretize, euler_rate_matrix, rk4, rotation
from vk.model.equilibria import hover_input

angles = st.tuples(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(-np.pi, np.pi)).map(np.array)


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def test_free_fall(model):
    F = discretize(model, dt=0.1, substeps=4)
    x = np.zeros(12)
    u = np.zeros(6)
    for k in range(1, 11):
        x = np.array(F(x, u)).ravel()
        t = 0.1 * k
        assert x[2] == pytest.approx(-model.gravity * t**2 / 2, rel=1e-12)
        assert x[8] == pytest.approx(-model.gravity * t, rel=1e-12)
    np.testing.assert_allclose(x[[0, 1, 3, 4, 5, 6, 7, 9, 10, 11]], 0, atol=1e-12)


@given(angles)
def test_rotation_is_orthonormal(eta):
    R = rotation(eta)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@given(angles, st.tuples(*[st.floats(-3, 3)] * 3).map(np.array))
def test_euler_rates_give_body_angular_velocity(eta, w):
    # d/dt R(eta) = R [omega]x  when  eta_dot = T(eta) omega.
    h = 1e-6
    eta_dot = euler_rate_matrix(eta) @ w
    dR = (rotation(eta + h * eta_dot) - rotation(eta - h * eta_dot)) / (2 * h)
    np.testing.assert_allclose(dR, rotation(eta) @ skew(w), atol=1e-6 * (1 + np.abs(eta_dot).max()))


def test_casadi_and_numpy_dynamics_agree(model):
    rng = np.random.default_rng(0)
    f = model.casadi_function()
    x = rng.normal(size=(50, 12))
    x[:, 3:5] = rng.uniform(-1, 1, (50, 2))
    u = rng.uniform(0, model.u_max, (50, 6))
    batched = model.f(x, u)
    for i in range(50):
        np.testing.assert_allclose(batched[i], np.array(f(x[i], u[i])).ravel(), rtol=1e-12, atol=1e-9)


def test_hover_is_an_equilibrium(model):
    eta = np.array([0.08, -0.1, 0.7])
    x = np.concatenate([[1.0, 2.0, 3.0], eta, np.zeros(6)])
    np.testing.assert_allclose(model.f(x, hover_input(model, eta)), 0, atol=1e-9)


def test_rk4_is_fourth_order(model):
    rng = np.random.default_rng(1)
    x0 = np.concatenate([np.zeros(3), [0.2, -0.3, 0.1], rng.normal(size=3), rng.normal(size=3)])
    u = hover_input(model) * np.array([1.3, 0.7, 1.1, 0.9, 1.2, 0.8])
    T = 0.5
    ref = rk4(model.f, x0, u, T, 4096)
    errors = [np.linalg.norm(rk4(model.f, x0, u, T, n) - ref) for n in (8, 16, 32)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    np.testing.assert_allclose(orders, 4.0, atol=0.25)


def test_discretize_matches_numpy_rk4_and_is_symbolic(model):
    rng = np.random.default_rng(2)
    x0 = np.concatenate([rng.normal(size=3), [0.1, 0.2, -0.3], rng.normal(size=6)])
    u = rng.uniform(0, model.u_max, 6)
    F = discretize(model, 0.02, 5)
    np.testing.assert_allclose(np.array(F(x0, u)).ravel(), rk4(model.f, x0, u, 0.02, 5), rtol=1e-12, atol=1e-12)
    # Usable in an OCP: differentiable CasADi expression.
    x, uu = ca.SX.sym("x", 12), ca.SX.sym("u", 6)
    J = ca.Function("J", [x, uu], [ca.jacobian(F(x, uu), x)])
    assert J(x0, u).shape == (12, 12)


def test_discretize_rejects_bad_steps(model):
    with pytest.raises(ValueError, match="substeps"):
        discretize(model, 0.02, 0)
    with pytest.raises(ValueError, match="dt"):
        discretize(model, -0.02, 1)
