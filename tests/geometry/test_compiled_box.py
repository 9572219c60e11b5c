"""The compiled greedy box (vk/geometry/greedy_box.c, :mod:`vk.geometry.compiled_box`) against the Python
reference (``shrinking.COMPILED = False``): the same box, centre box, initial box (bit for bit, signed zeros
included), the same moves, the same errors; the fallbacks (no compiler, more than SMALL_N obstacles, SMALL_N < 0)."""

import threading
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vk.geometry import compiled_box, shrinking
from vk.geometry.boxes import ObstacleSet
from vk.geometry.shrinking import greedy_box

R = 0.557

pytestmark = pytest.mark.skipif(compiled_box.compiled_box() is None, reason="no C compiler: nothing compiled to check")


def python_box(*args):
    saved, shrinking.COMPILED = shrinking.COMPILED, False
    try:
        return greedy_box(*args)
    finally:
        shrinking.COMPILED = saved


def outcome(fn, *args):
    try:
        return fn(*args)
    except Exception as exc:  # the error is part of the behaviour compared
        return exc


def bits(box) -> tuple[bytes, bytes]:
    return np.asarray(box.lo, dtype=float).tobytes(), np.asarray(box.hi, dtype=float).tobytes()


def assert_same(args) -> bool:
    """The compiled and the Python box of ``greedy_box(*args)`` agree; True when the compiled path computed it."""
    p0, obs, h, r, method, shape = args
    compiled = outcome(shrinking._greedy_compiled, np.asarray(p0, dtype=float), obs, h, r, method, shape)
    fast, ref = outcome(greedy_box, *args), outcome(python_box, *args)
    if isinstance(ref, Exception):
        assert compiled is None or isinstance(compiled, Exception), "a compiled box where the Python path raises"
        for got in (fast, compiled) if compiled is not None else (fast,):
            assert type(got) is type(ref) and str(got) == str(ref)
        return False
    assert not isinstance(compiled, Exception), compiled
    assert not isinstance(fast, Exception), fast
    for g in (fast, compiled) if compiled is not None else (fast,):
        assert bits(g.box) == bits(ref.box)
        assert bits(g.initial) == bits(ref.initial)
        assert bits(g.center_box) == bits(ref.center_box)
        assert g.moves == ref.moves
        assert [type(m.coordinate) for m in g.moves] == [type(m.coordinate) for m in ref.moves]
        assert (g.method, g.shape, g.r, type(g.r)) == (ref.method, ref.shape, ref.r, type(ref.r))
        assert g.p0 is fast.p0 or np.array_equal(g.p0, ref.p0)
        assert type(g) is type(ref) and vars(g).keys() == vars(ref).keys()  # built without __init__: all fields
        assert [vars(m) for m in g.moves] == [vars(m) for m in ref.moves]
        assert [type(m.obstacles) for m in g.moves] == [type(m.obstacles) for m in ref.moves]
        assert all(type(i) is int for m in g.moves for i in m.obstacles)
    return compiled is not None


coord = st.floats(-3.5, 3.0, allow_nan=False)
grid = st.integers(-14, 12).map(lambda k: k * 0.25)  # on a grid: touching faces, ties, p0 on an extension


@st.composite
def obstacle_sets(draw, max_obstacles=36):
    n = draw(st.integers(0, max_obstacles))
    c = draw(st.sampled_from([coord, grid]))
    lo = np.array(draw(st.lists(st.tuples(c, c, c), min_size=n, max_size=n))).reshape(-1, 3)
    s = st.floats(0.05, 3.0) if c is coord else st.integers(1, 10).map(lambda k: k * 0.25)
    size = np.array(draw(st.lists(st.tuples(s, s, s), min_size=n, max_size=n))).reshape(-1, 3)
    return ObstacleSet(lo, lo + size)


@st.composite
def calls(draw):
    obs = draw(obstacle_sets())
    p = st.sampled_from([-0.5, 0.0, 0.25, 0.5]) if draw(st.booleans()) else st.floats(-1.0, 1.0)
    p0 = np.array(draw(st.tuples(p, p, p)))
    r = draw(st.sampled_from([0.0, 0, 0.1, 0.25, R, 0.8, 1.5]))
    h = draw(st.sampled_from([1.0, 2.0, 2, 3.0, (1.0, 2.0, 1.5), (0.4, 0.4, 0.4)]))
    method = draw(st.sampled_from(["robust", "paper"]))
    shape = draw(st.sampled_from(["sphere", "cube"]))
    return p0, obs, h, r, method, shape


@settings(max_examples=600, deadline=None)
@given(calls())
def test_compiled_box_is_the_python_box(args):
    assert_same(args)


def test_compiled_box_on_random_scenes_mostly_computes():
    """The bench's scenes (the MPC's shapes and methods): the compiled path computes (not a fallback) most of them."""
    from vk.service.bench import free_position, random_scene

    rng = np.random.default_rng(24)
    computed = total = 0
    for i in range(400):
        obs = random_scene(rng, int(rng.integers(0, 31)), extent=3.0 if i % 2 else 5.0, size=(0.1, 2.5))
        p0 = free_position(rng, obs, 2.0)
        r, h = float(rng.choice([0.0, 0.2, R])), float(rng.choice([1.0, 2.0, 3.0]))
        for method in ("robust", "paper"):
            for shape in ("sphere", "cube"):
                computed += assert_same((p0, obs, h, r, method, shape))
                total += 1
    assert computed > 0.8 * total


def test_compiled_box_along_the_paper_flight():
    """Positions along the paper scenario's straight line start -> target, the MPC's box config."""
    from vk.config import load_scenario

    sc = load_scenario("paper")
    obs = ObstacleSet.from_specs(sc.obstacles)
    start, target = np.array(sc.start, dtype=float), np.array(sc.target[:3], dtype=float)
    computed = 0
    for t in np.linspace(0.0, 1.0, 101):
        p = start + t * (target - start)
        for method in ("robust", "paper"):
            for shape in ("sphere", "cube"):
                computed += assert_same((p, obs, sc.box.half_width, sc.platform.safety_radius, method, shape))
    assert computed > 0


def test_more_obstacles_than_small_n_and_negative_small_n_fall_back(monkeypatch):
    from vk.service.bench import free_position, random_scene

    rng = np.random.default_rng(3)
    obs = random_scene(rng, 300, extent=3.0, size=(0.1, 0.6))
    p0 = next(p for p in (free_position(rng, obs, 1.0) for _ in range(1000)) if obs.min_clearance(p, R) > 0)
    assert shrinking._greedy_compiled(p0, obs, 2.0, R, "robust", "sphere") is None  # > SMALL_N overlap B_0
    assert_same((p0, obs, 2.0, R, "robust", "sphere"))
    small = ObstacleSet([[1.0, -1, -1]], [[2.0, 1, 1]])
    assert shrinking._greedy_compiled(np.zeros(3), small, 2.0, R, "robust", "cube") is not None
    monkeypatch.setattr(shrinking, "SMALL_N", -1)  # the tests' way to force the numpy path
    assert shrinking._greedy_compiled(np.zeros(3), small, 2.0, R, "robust", "cube") is None
    monkeypatch.setattr(shrinking, "SMALL_N", 400)  # more than the workspace's first capacity
    assert shrinking._greedy_compiled(p0, obs, 2.0, R, "robust", "sphere") is not None
    assert_same((p0, obs, 2.0, R, "robust", "sphere"))
    assert_same((p0, obs, 2.0, R, "paper", "cube"))


def test_errors_are_the_python_ones():
    obs = ObstacleSet([[-1.0, -1, -1]], [[1.0, 1, 1]])
    for shape in ("cube", "sphere"):
        assert not assert_same((np.zeros(3), obs, 2.0, R, "robust", shape))  # p0 inside
    near = ObstacleSet([[0.3, -1, -1]], [[1.0, 1, 1]])
    assert not assert_same((np.zeros(3), near, 2.0, R, "robust", "sphere"))  # r-sphere not free
    assert not assert_same((np.zeros(3), near, 0.3, R, "robust", "sphere"))  # half_width < r
    assert not assert_same((np.array([np.nan, 0, 0]), near, 2.0, R, "robust", "cube"))
    assert not assert_same((np.zeros(3), near, -1.0, R, "robust", "cube"))


def test_threads_have_their_own_workspace():
    from vk.service.bench import free_position, random_scene

    rng = np.random.default_rng(5)
    cases = []
    while len(cases) < 40:
        obs = random_scene(rng, 20, extent=3.0, size=(0.1, 2.0))
        p = free_position(rng, obs, 2.0)
        if obs.min_clearance(p, R) > 0:
            cases.append((p, obs))
    want = [python_box(p, o, 2.0, R, "robust", "sphere") for p, o in cases]
    errors: list = []

    def work():
        try:
            for _ in range(20):
                for (p, o), w in zip(cases, want, strict=True):
                    g = greedy_box(p, o, 2.0, R, "robust", "sphere")
                    assert bits(g.box) == bits(w.box) and g.moves == w.moves
        except AssertionError as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


def test_no_compiler_warns_once_and_uses_python(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(compiled_box, "_state", [])
    obs = ObstacleSet([[1.0, -1, -1]], [[2.0, 1, 1]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g = greedy_box(np.zeros(3), obs, 2.0, R, "robust", "sphere")
        greedy_box(np.zeros(3), obs, 2.0, R, "robust", "cube")
    assert len([str(w.message) for w in caught if "compiled greedy box" in str(w.message)]) == 1
    assert compiled_box.compiled_box() is None
    ref = python_box(np.zeros(3), obs, 2.0, R, "robust", "sphere")
    assert bits(g.box) == bits(ref.box) and g.moves == ref.moves
