import numpy as np
import pytest

from vk.config import PlatformConfig
from vk.model.equilibria import hover_feasible, hover_input, max_hover_tilt
from vk.model.hexarotor import allocation, allocation_closed_form, hexarotor_model


@pytest.mark.parametrize("tilt", [0.0, 10.0, 20.0, 35.0])
@pytest.mark.parametrize("arm", [0.2, 0.385])
def test_closed_form_equals_geometric_construction(tilt, arm):
    cfg = PlatformConfig(tilt_deg=tilt, arm_length=arm)
    F, M = allocation(cfg)
    Fc, Mc = allocation_closed_form(cfg)
    np.testing.assert_allclose(F, Fc, rtol=0, atol=1e-15)
    np.testing.assert_allclose(M, Mc, rtol=0, atol=1e-15)


def test_full_actuation_needs_tilt():
    assert hexarotor_model(PlatformConfig()).is_fully_actuated()
    assert np.linalg.matrix_rank(hexarotor_model(PlatformConfig()).wrench_map) == 6
    # Untilted rotors all push along e3: [F; M] loses the two lateral forces.
    flat = hexarotor_model(PlatformConfig(tilt_deg=0.0))
    assert not flat.is_fully_actuated()
    assert np.linalg.matrix_rank(flat.wrench_map) == 4


def test_rotor_one_reaction_torque_sign(platform):
    # Rotor 1 lies on the x axis, its tilt is about that axis, its reaction torque is +c_t z_1.
    F, M = allocation(platform)
    z1 = F[:, 0] / platform.thrust_coefficient
    assert z1[0] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(
        M[:, 0],
        platform.thrust_coefficient * np.cross([platform.arm_length, 0, 0], z1) + platform.torque_coefficient * z1,
    )


def test_level_hover_input(platform, model):
    u = hover_input(model)
    expected = platform.mass * platform.gravity / (6 * platform.thrust_coefficient * np.cos(platform.tilt))
    np.testing.assert_allclose(u, expected, rtol=1e-9)
    assert expected == pytest.approx(4060, abs=1)
    assert np.all(u <= platform.u_max)


def test_tilted_hover_input_cancels_gravity_and_moments(platform, model):
    from vk.model.dynamics import rotation

    eta = np.array([0.1, -0.05, 1.2])
    u = hover_input(model, eta)
    assert np.all(u >= 0) and np.all(u <= platform.u_max)
    np.testing.assert_allclose(rotation(eta) @ model.F @ u, [0, 0, platform.mass * platform.gravity], atol=1e-9)
    np.testing.assert_allclose(model.M @ u, 0, atol=1e-9)


def test_the_direct_hover_input_is_the_lps(model):
    """With the square wrench map hover_input solves the equality constraints directly: the LP's solution."""
    from vk.model.equilibria import _hover_lp

    rng, a = np.random.default_rng(11), 0.95 * max_hover_tilt(model).square  # within the hover-feasible square
    for eta in rng.uniform([-a, -a, -np.pi], [a, a, np.pi], size=(20, 3)):
        np.testing.assert_allclose(hover_input(model, eta), _hover_lp(model, eta), atol=1e-9 * model.u_max)


def test_hover_infeasible_beyond_rotor_limits(model):
    with pytest.raises(ValueError, match="no admissible hover input"):
        hover_input(model, (0.0, np.radians(25), 0.0))
    assert not hover_feasible(model, (0.0, np.radians(25), 0.0))


def test_max_hover_tilt_is_the_boundary(model):
    tilt = max_hover_tilt(model)
    eps = np.radians(0.01)
    for axis, (lo, hi) in enumerate((tilt.roll, tilt.pitch)):
        for bound, sign in ((lo, -1), (hi, 1)):
            inside = [0.0, 0.0, 0.3]
            inside[axis] = bound - sign * eps
            outside = list(inside)
            outside[axis] = bound + sign * eps
            assert hover_feasible(model, inside)
            if abs(bound) < model.attitude_max - eps:
                assert not hover_feasible(model, outside)
    a = tilt.square
    for phi in (-a, a):
        for theta in (-a, a):
            assert hover_feasible(model, (phi * 0.999, theta * 0.999, 0.0))
    assert 0 < a <= min(-tilt.roll[0], tilt.roll[1], -tilt.pitch[0], tilt.pitch[1])
    # Yaw does not change hover feasibility.
    assert hover_feasible(model, (0.999 * tilt.roll[1], 0.0, 2.5))


def test_hover_tilt_grows_with_rotor_limit():
    weak = max_hover_tilt(hexarotor_model(PlatformConfig(u_max=6000.0)))
    strong = max_hover_tilt(hexarotor_model(PlatformConfig()))
    assert weak.square < strong.square
