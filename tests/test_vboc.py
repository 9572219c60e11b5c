import numpy as np
import pytest

from vk.config import PlatformConfig, VbocOcpConfig, VbocSamplingConfig
from vk.vboc import (
    VbocProblem,
    VbocSolver,
    horizon_check,
    pad_solution,
    replay,
    roll_pitch_range,
    sample_problem,
    slice_problems,
)

PLATFORM = PlatformConfig()
R = PLATFORM.safety_radius
OCP = VbocOcpConfig(horizon=12, dt=0.04, substeps=2, jit=False)


@pytest.fixture(scope="module")
def solver():
    return VbocSolver(PLATFORM, OCP)


def problems(n, seed=3):
    sampling = VbocSamplingConfig()
    rp = roll_pitch_range(PLATFORM, sampling)
    return [sample_problem(np.random.default_rng([seed, i]), sampling, R, rp) for i in range(n)]


def test_sampling_follows_the_paper_ranges():
    sampling = VbocSamplingConfig()
    rp = roll_pitch_range(PLATFORM, sampling)
    assert np.degrees(rp) == pytest.approx(7.547, abs=0.01)
    for p in problems(200):
        assert np.all(np.abs(p.eta0[:2]) <= rp) and -np.pi <= p.eta0[2] <= np.pi
        assert np.linalg.norm(p.d) == pytest.approx(1.0)
        assert np.all(p.b[0::2] <= -R) and np.all(p.b[0::2] >= -2.0)
        assert np.all(p.b[1::2] >= R) and np.all(p.b[1::2] <= 2.0)
    again = problems(3)
    np.testing.assert_array_equal(problems(3)[2].vector, again[2].vector)


def test_each_solution_is_a_certificate(solver):
    """Replaying u* through the 0.1 ms plant keeps the r-sphere in the box and ends at rest."""
    for pr in problems(6):
        res = solver.solve(pr)
        assert res.success, res.status
        assert res.gamma == pytest.approx(np.linalg.norm(res.X[0, 6:]))
        assert np.all(res.U >= 0) and np.all(res.U <= PLATFORM.u_max)
        xs = replay(PLATFORM, OCP, res.X[0], res.U)
        lo, hi = pr.b[0::2] + R, pr.b[1::2] - R
        assert np.all(xs[:, :3] >= lo - 2e-3) and np.all(xs[:, :3] <= hi + 2e-3)
        assert np.all(np.abs(xs[:, 3:5]) <= PLATFORM.attitude_max + 1e-3)
        assert np.linalg.norm(xs[-1, 6:]) < 5e-3  # at rest
        assert np.linalg.norm(xs[-1, :6] - xs[-2, :6]) < 1e-3


def test_more_twist_than_gamma_is_not_viable(solver):
    for pr in problems(3, seed=5):
        res = solver.solve(pr)
        assert res.success
        forced = solver.solve(pr, fixed_gamma=1.03 * res.gamma)
        assert not forced.success, forced.status
        ok = solver.solve(pr, fixed_gamma=0.97 * res.gamma)
        assert ok.success


def test_gamma_grows_with_room_along_d_and_vanishes_without_room():
    # The default 1 s horizon: at 0.48 s (M = 12) gamma is limited by the horizon, not by the room.
    solver = VbocSolver(PLATFORM, OCP.model_copy(update={"horizon": 25}))
    _, probs = slice_problems(2.0, R, 9)
    gammas = np.array([solver.solve(p, key=(k,)).gamma for k, p in enumerate(probs)])
    up, down = gammas[0::2], gammas[1::2]  # room along +y shrinks as y0 grows, along -y it grows
    assert np.all(np.diff(up) < 0) and np.all(np.diff(down) > 0)
    # No room left along d: ~0 (only the sampled-time position constraint lets a few cm/s through).
    assert up[-1] < 0.02 * up.max() and down[0] < 0.02 * down.max()
    assert up[0] > 5.0
    # The box is symmetric in y but the platform is not (three-fold symmetry: see the roll limits).
    np.testing.assert_allclose(up, down[::-1], rtol=0.05)


def test_longer_horizon_warm_start_and_check(solver):
    long = VbocSolver(PLATFORM, OCP.model_copy(update={"horizon": 18}))
    pr = problems(1, seed=8)[0]
    short = solver.solve(pr)
    w0 = pad_solution(short, long)
    assert w0.size == 1 + 12 * 18 + 6 * 18
    report = horizon_check(solver, long, problems(4, seed=9))
    assert report["compared"] == 4 and report["median_ratio"] >= 1 - 1e-6


def test_problem_validation():
    with pytest.raises(ValueError, match="unit vector"):
        VbocProblem(np.zeros(3), np.ones(6), np.array([-1, 1, -1, 1, -1, 1.0]))
    with pytest.raises(ValueError, match="lo faces <= 0"):
        VbocProblem(np.zeros(3), np.eye(6)[0], np.array([0.5, 1, -1, 1, -1, 1.0]))
    with pytest.raises(ValueError, match="eta0 must be 3"):
        VbocProblem(np.zeros(2), np.eye(6)[0], np.array([-1, 1, -1, 1, -1, 1.0]))


def test_jit_build_leaves_no_files_in_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    jit = VbocSolver(PLATFORM, OCP.model_copy(update={"horizon": 4, "jit": True}))
    assert jit.solve(problems(1)[0]).success
    assert list(tmp_path.iterdir()) == []
