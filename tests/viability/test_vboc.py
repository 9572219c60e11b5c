import ctypes
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from vk.config import PlatformConfig, VbocOcpConfig, VbocSamplingConfig
from vk.viability.vboc import (
    VbocProblem,
    VbocSolver,
    compile_library,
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


JIT = OCP.model_copy(update={"horizon": 4, "dt": 0.1, "substeps": 1, "jit": True})  # the smallest NLP to compile


def test_the_compiled_nlp_is_cached_and_agrees_with_the_uncompiled_one(tmp_path, monkeypatch):
    monkeypatch.setenv("VK_CACHE", str(tmp_path / "cache"))
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    first = VbocSolver(PLATFORM, JIT)
    assert first.library is not None and not first.cache_hit and first.compile_error is None
    assert first.library.parent == tmp_path / "cache" / "casadi"
    nlp = first._nlp
    assert all(nlp.get_function(f).class_name() == "External" for f in nlp.get_function())  # every derivative in C
    vm = VbocSolver(PLATFORM, JIT.model_copy(update={"jit": False}))
    assert vm.library is None
    compiled = [first.solve(pr, key=(k,)) for k, pr in enumerate(problems(4))]
    for k, (pr, a) in enumerate(zip(problems(4), compiled, strict=True)):
        b = vm.solve(pr, key=(k,))
        assert a.success and b.success, (a.status, b.status)
        assert a.gamma == pytest.approx(b.gamma, rel=1e-6)

    # a second build (another worker on this machine) loads the library without compiling
    mtime = first.library.stat().st_mtime_ns

    def no_compile(*args, **kwargs):
        raise AssertionError(f"compiled again: {args}")

    monkeypatch.setattr("vk.viability.vboc.subprocess.run", no_compile)
    second = VbocSolver(PLATFORM, JIT)
    assert second.cache_hit and second.library == first.library
    assert first.library.stat().st_mtime_ns == mtime
    assert [p.name for p in (tmp_path / "cache" / "casadi").iterdir()] == [first.library.name]  # no temp left
    assert second.solve(problems(1)[0], key=(0,)).gamma == pytest.approx(compiled[0].gamma, rel=1e-9)
    assert list((tmp_path / "cwd").iterdir()) == []  # nothing written to the working directory


def test_a_compile_failure_falls_back_to_the_uncompiled_solver_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("VK_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    with pytest.warns(UserWarning, match="could not compile the VBOC NLP .*no-such-compiler.*uncompiled solver"):
        solver = VbocSolver(PLATFORM, JIT)
    assert solver.library is None and "no-such-compiler" in solver.compile_error
    assert solver.solve(problems(1)[0]).success
    assert not list((tmp_path / "casadi").glob("*.so"))


def test_a_cached_library_that_does_not_load_is_compiled_again(tmp_path, monkeypatch):
    """A bad file under the cache's name: compiled once more; still bad, so the warned fallback."""
    monkeypatch.setenv("VK_CACHE", str(tmp_path))
    compiles = []

    def bad_compiler(cmd, **kwargs):  # "compiles" a file that is no library
        compiles.append(cmd)
        Path(cmd[cmd.index("-o") + 1]).write_bytes(b"not a shared library")

    monkeypatch.setattr("vk.viability.vboc.subprocess.run", bad_compiler)
    with pytest.warns(UserWarning, match="could not compile the VBOC NLP"):
        VbocSolver(PLATFORM, JIT)
    assert len(compiles) == 1
    with pytest.warns(UserWarning, match="could not compile the VBOC NLP"):
        solver = VbocSolver(PLATFORM, JIT)
    assert len(compiles) == 2  # the cached file did not load: compiled again, once
    assert solver.library is None and any(f"vboc_{n}-" in solver.compile_error for n in ("nlp", "fatrop"))
    assert solver.solve(problems(1)[0]).success


def test_concurrent_compiles_of_one_source_leave_one_whole_library(tmp_path):
    src = "int vk_answer(void) { return 42; }\n"
    with ThreadPoolExecutor(4) as pool:
        out = list(pool.map(lambda _: compile_library(src, "answer", tmp_path), range(4)))
    assert len({so for so, _ in out}) == 1
    assert [p.name for p in tmp_path.iterdir()] == [out[0][0].name]  # no temp files or folders left
    assert ctypes.CDLL(str(out[0][0])).vk_answer() == 42
    assert compile_library(src, "answer", tmp_path) == (out[0][0], True)


def test_dataset_generation_reports_a_worker_that_solves_uncompiled(ray_session, tmp_path, monkeypatch):
    """A worker's own warning stays in its log: the driver says it (here the cache cannot be created)."""
    from vk.config import VbocDatasetConfig
    from vk.service.generate import generate

    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv("VK_CACHE", str(tmp_path / "a-file"))  # handed to the workers (VK_*)
    cfg = VbocDatasetConfig.model_validate(
        {
            "name": "fallback",
            "problems": 2,
            "shard_size": 2,
            "root": str(tmp_path / "datasets"),
            "workers": 1,
            "ocp": JIT.model_dump(),
        }
    )
    messages = []
    manifest = generate(cfg, progress=messages.append)
    assert manifest["complete"]
    assert [m for m in messages if "could not compile the VBOC NLP" in m and "a-file" in m]


def test_the_tilt_range_is_computed_once_per_platform(monkeypatch):
    """roll_pitch_range's grid search runs once per platform value (source_problem asks on every problem)."""
    import vk.viability.vboc as vboc

    calls = []
    real = vboc.max_hover_tilt
    monkeypatch.setattr(vboc, "max_hover_tilt", lambda model: calls.append(model.mass) or real(model))
    vboc._hover_square.cache_clear()
    sampling = VbocSamplingConfig()
    first = roll_pitch_range(PLATFORM, sampling)
    assert first == real(vboc.hexarotor_model(PLATFORM)).square
    assert roll_pitch_range(PlatformConfig(), sampling) == first and len(calls) == 1  # an equal config: cached
    heavier = PLATFORM.model_copy(update={"mass": 1.5 * PLATFORM.mass})
    assert roll_pitch_range(heavier, sampling) < first and len(calls) == 2  # another platform: its own range
    assert roll_pitch_range(PLATFORM, VbocSamplingConfig(roll_pitch_max_deg=10.0)) == pytest.approx(np.radians(10))
    assert len(calls) == 2
    vboc._hover_square.cache_clear()
