import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from vk.config import load_scenario
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.shrinking import PositionInObstacleError, greedy_box
from vk.service.bench import can_grow

R = 0.557
H = 2.0


@st.composite
def scenes(draw, max_obstacles=12):
    n = draw(st.integers(0, max_obstacles))
    lo = np.array(draw(st.lists(st.tuples(*[st.floats(-3.5, 3.0)] * 3), min_size=n, max_size=n))).reshape(-1, 3)
    size = np.array(draw(st.lists(st.tuples(*[st.floats(0.05, 3.0)] * 3), min_size=n, max_size=n))).reshape(-1, 3)
    obs = ObstacleSet(lo, lo + size)
    p0 = np.array(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
    assume(not obs.containing(p0).any())
    return obs, p0


def check_valid(g, obs, p0):
    assert not obs.overlapping(g.box).any(), "box overlaps an obstacle"
    assert g.box.contains(p0), "box lost p0"
    assert g.initial.contains_box(g.box), "box left the initial box"


@given(scenes(), st.sampled_from(["robust", "paper"]))
def test_box_is_free_contains_p0_and_stays_in_initial_box(scene, method):
    obs, p0 = scene
    check_valid(greedy_box(p0, obs, H, R, method), obs, p0)


@given(scenes())
def test_robust_box_is_tight(scene):
    obs, p0 = scene
    g = greedy_box(p0, obs, H, R)
    assert can_grow(g.box, g.initial, obs, step=0.01) == []


@given(scenes())
def test_robust_box_keeps_p0_in_eroded_box_when_possible(scene):
    obs, p0 = scene
    # A box holding p0 in its eroded form exists exactly when the cube p0 +- r is free.
    assume(not obs.overlapping(Box.around(p0, R)).any())
    eroded = greedy_box(p0, obs, H, R).eroded(R)
    # up to rounding: p0 + R rounds to a face at R when p0 is tiny (p0_y = 7.6e-163 touches a face at
    # y = 0.557 in the cube test but lies 7.6e-163 beyond the eroded face 0.557 - 0.557 = 0)
    assert eroded.contains(p0, tol=1e-12)


def test_paper_scenario_box():
    sc = load_scenario("paper")
    obs = ObstacleSet.from_specs(sc.obstacles)
    for method in ("robust", "paper"):
        g = greedy_box(sc.start, obs, sc.box.half_width, R, method)
        np.testing.assert_allclose(g.b, [-1.25, 1.75, -2.0, 2.0, -2.0, 2.0])
        assert [m.face for m in g.moves] == ["x_hi", "x_lo"]


def test_obstacle_inside_the_box_without_crossing_a_face_is_excluded():
    obs = ObstacleSet([[0.5, -0.2, -0.2]], [[1.0, 0.2, 0.2]])  # wholly inside p0 +- 2
    for method in ("robust", "paper"):
        g = greedy_box([0, 0, 0], obs, H, R, method)
        assert not obs.overlapping(g.box).any()
        assert g.box.hi[0] == 0.5  # the only cut of that obstacle that keeps p0 with the most volume


def test_wall_spanning_past_p0_is_cut_on_the_valid_face():
    # Crosses the y and z faces, but only the x_hi cut keeps p0 inside.
    obs = ObstacleSet([[0.7, -3.0, -3.0]], [[1.0, 3.0, 3.0]])
    g = greedy_box([0, 0, 0], obs, H, R, "paper")
    np.testing.assert_allclose(g.b, [-2, 0.7, -2, 2, -2, 2])


def test_obstacle_containing_p0_is_a_clear_error():
    obs = ObstacleSet([[5, 5, 5], [-1, -1, -1]], [[6, 6, 6], [1, 1, 1]])
    with pytest.raises(PositionInObstacleError, match="inside obstacle 1"):
        greedy_box([0.2, 0, 0], obs, H, R)
    with pytest.raises(PositionInObstacleError):  # on the boundary counts as inside
        greedy_box([1.0, 0, 0], obs, H, R)


def test_ties_are_deterministic_in_face_order():
    # Mirror-symmetric obstacles: both x cuts give the same volume; x_lo (first in b order) wins first.
    obs = ObstacleSet([[1.0, -3, -3], [-1.5, -3, -3]], [[1.5, 3, 3], [-1.0, 3, 3]])
    g = greedy_box([0, 0, 0], obs, H, R, "paper")
    assert [m.face for m in g.moves] == ["x_lo", "x_hi"]
    assert g.moves[0].obstacles == (1,)
    again = greedy_box([0, 0, 0], obs, H, R, "paper")
    assert again.moves == g.moves


def test_paper_method_can_lose_the_core_robust_keeps_it():
    # The only face this obstacle crosses is z_hi; cutting it at 0.2 < r leaves p0 outside the eroded box.
    obs = ObstacleSet([[-1.1, -1.7, 0.2]], [[1.1, -0.6, 2.8]])
    r = 0.5
    paper = greedy_box([0, 0, 0], obs, H, r, "paper")
    robust = greedy_box([0, 0, 0], obs, H, r, "robust")
    assert not paper.eroded(r).contains([0, 0, 0])
    assert robust.eroded(r).contains([0, 0, 0])
    np.testing.assert_allclose(robust.b, [-2, 2, -0.6, 2, -2, 2])


def test_paper_method_can_be_loose_robust_regrows():
    obs = ObstacleSet([[0.6, 1.5, -0.5], [1.7, 1.5, 1.7]], [[1.9, 3.2, 0.4], [3.7, 2.1, 3.4]])
    paper = greedy_box([0, 0, 0], obs, H, 0.5, "paper")
    robust = greedy_box([0, 0, 0], obs, H, 0.5, "robust")
    assert can_grow(paper.box, paper.initial, obs) == [1]  # x_hi could move out again
    assert can_grow(robust.box, robust.initial, obs) == []
    assert robust.box.volume > paper.box.volume
    assert robust.moves[-1].kind == "regrow" and robust.moves[-1].face == "x_hi"


def test_per_axis_half_width_and_bad_method():
    g = greedy_box([1, 2, 3], ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3))), (1.0, 2.0, 3.0))
    np.testing.assert_allclose(g.b, [-1, 1, -2, 2, -3, 3])
    with pytest.raises(ValueError, match="method"):
        greedy_box([0, 0, 0], ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3))), method="fast")


def _numpy_path(monkeypatch, *args, **kw):
    from vk.geometry import shrinking

    with monkeypatch.context() as m:
        m.setattr(shrinking, "SMALL_N", -1)
        return greedy_box(*args, **kw)


@pytest.mark.parametrize("method", ["robust", "paper"])
def test_small_path_matches_numpy_path(monkeypatch, method):
    """The scalar path for <= SMALL_N obstacles gives the numpy path's box and moves exactly."""
    from vk.service.bench import free_position, random_scene

    rng = np.random.default_rng(16)
    for i in range(600):
        n = int(rng.integers(0, 31))
        obs = random_scene(rng, n, extent=3.0 if i % 2 else 5.0, size=(0.1, 2.5))
        p0 = free_position(rng, obs, 2.0)
        r = float(rng.choice([0.0, 0.2, R]))
        h = float(rng.choice([1.0, H, 3.0]))
        fast = greedy_box(p0, obs, h, r, method)
        ref = _numpy_path(monkeypatch, p0, obs, h, r, method)
        np.testing.assert_allclose(fast.box.lo, ref.box.lo, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast.box.hi, ref.box.hi, rtol=0, atol=1e-12)
        assert fast.box == ref.box  # in fact bit for bit
        assert fast.moves == ref.moves


@given(scenes(max_obstacles=30))
def test_small_path_matches_numpy_path_hypothesis(scene):
    from vk.geometry import shrinking

    obs, p0 = scene
    for method in ("robust", "paper"):
        fast = greedy_box(p0, obs, H, R, method)
        saved, shrinking.SMALL_N = shrinking.SMALL_N, -1
        try:
            ref = greedy_box(p0, obs, H, R, method)
        finally:
            shrinking.SMALL_N = saved
        assert fast.box == ref.box and fast.moves == ref.moves
