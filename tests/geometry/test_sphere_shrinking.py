"""The sphere-exact greedy box (shape="sphere"): every centre of the centre box P keeps its r-sphere free,
P keeps p0, the rounded cut has its closed form, the scalar and numpy paths agree, r = 0 is the cube."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from vk.geometry import shrinking
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.shrinking import PositionInObstacleError, greedy_box, sphere_corner, sphere_cuts
from vk.service.bench import free_position, random_scene

R = 0.557
H = 2.0
TOL = 1e-9


def edge_obstacle(clear: float, r: float = R) -> ObstacleSet:
    """A tall box whose vertical edge lies diagonally in front of the origin, ``r + clear`` from it."""
    a = (r + clear) / np.sqrt(2)
    return ObstacleSet([[a, a, -1.0]], [[a + 1.0, a + 1.0, 1.0]])


@st.composite
def sphere_scenes(draw, max_obstacles=12):
    n = draw(st.integers(0, max_obstacles))
    lo = np.array(draw(st.lists(st.tuples(*[st.floats(-3.5, 3.0)] * 3), min_size=n, max_size=n))).reshape(-1, 3)
    size = np.array(draw(st.lists(st.tuples(*[st.floats(0.05, 3.0)] * 3), min_size=n, max_size=n))).reshape(-1, 3)
    obs = ObstacleSet(lo, lo + size)
    p0 = np.array(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
    assume(obs.min_clearance(p0, R) >= 1e-9)  # the r-sphere at p0 is free
    return obs, p0


def assert_sphere_free(g, obs, rng, points=200):
    """Every centre of P (its 8 corners, random interior points) is >= r from every obstacle."""
    P = g.center_box
    corners = np.array([[(P.hi if (k >> a) & 1 else P.lo)[a] for a in range(3)] for k in range(8)])
    inner = P.lo + rng.random((points, 3)) * P.size
    for p in np.vstack([corners, inner]):
        assert obs.min_clearance(p, g.r) >= -TOL, f"centre {p} of P has its r-sphere in an obstacle"


@given(sphere_scenes(), st.sampled_from(["robust", "paper"]))
def test_every_centre_of_the_box_keeps_the_sphere_free(scene, method):
    obs, p0 = scene
    g = greedy_box(p0, obs, H, R, method, "sphere")
    P = g.center_box
    assert P.contains(p0), "P lost p0"
    assert not P.is_empty
    assert g.initial.eroded(R).contains_box(P), "P left B_0 eroded by r"
    assert g.initial.contains_box(g.box), "the implied box left B_0"
    assert g.is_free(obs)
    assert_sphere_free(g, obs, np.random.default_rng(0))
    # the implied box is P grown by r: consumers that erode it by r get P (up to rounding)
    np.testing.assert_allclose(g.box.eroded(R).lo, P.lo, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.box.eroded(R).hi, P.hi, rtol=0, atol=1e-12)
    assert obs.admits(g.box, R, "sphere")


@given(sphere_scenes())
def test_robust_sphere_box_is_tight(scene):
    """No face of P can move out by 1 cm without an r-sphere meeting an obstacle or leaving B_0 eroded by r."""
    obs, p0 = scene
    g = greedy_box(p0, obs, H, R, "robust", "sphere")
    P, P0 = g.center_box, g.initial.eroded(R)
    for p in range(6):
        lo, hi = P.lo.copy(), P.hi.copy()
        (hi if p % 2 else lo)[p // 2] += 0.01 if p % 2 else -0.01
        grown = Box(lo, hi)
        if P0.contains_box(grown) and len(obs):
            assert obs.box_distance(grown).min() < R, f"face {p} could still grow"


def test_edge_case_cube_loses_p0_sphere_keeps_it():
    """The field's case: 0.1 m sphere-clear of an edge, not cube-clear."""
    obs = edge_obstacle(0.1)
    assert obs.min_clearance([0, 0, 0], R) == pytest.approx(0.1)
    assert obs.overlapping(Box.around([0, 0, 0], R)).any()  # the r-cube at p0 is not free
    for method in ("robust", "paper"):
        cube = greedy_box([0, 0, 0], obs, H, R, method)
        assert not cube.eroded(R).contains([0, 0, 0])  # no cube box has p0 in its eroded form
        sphere = greedy_box([0, 0, 0], obs, H, R, method, "sphere")
        P = sphere.center_box
        assert P.contains([0, 0, 0])
        # the corner move: P's corner on the rounded edge, toward p0: 0.1 / sqrt(2) on x and y
        np.testing.assert_allclose(P.hi, [0.1 / np.sqrt(2), 0.1 / np.sqrt(2), H - R], atol=1e-12)
        np.testing.assert_allclose(P.lo, [R - H] * 3, atol=1e-12)
        np.testing.assert_allclose(sphere.box.hi, P.hi + R, atol=1e-12)
        assert [(m.face, m.kind, m.obstacles) for m in sphere.moves] == [
            ("x_hi", "corner", (0,)),
            ("y_hi", "corner", (0,)),
        ]
        assert obs.box_distance(P)[0] == pytest.approx(R, abs=1e-12)


def test_rounded_cut_known_answer():
    """The cut's closed form x_hi = O.lo_x - sqrt(r^2 - other^2), seen through the re-grow.

    A wall above (y >= 0.8) puts P's y_hi at 0.8 - r; an obstacle ahead (x >= 0.9, y >= 0.5) is first cut at
    x = 0.9 - r (y gap 0 then), and the re-grow pushes x_hi out to its rounded edge: the y gap is now
    0.5 - (0.8 - r), so x_hi = 0.9 - sqrt(r^2 - (0.5 - 0.8 + r)^2).  The cube keeps x_hi at 0.9 - r.
    """
    obs = ObstacleSet([[-3.0, 0.8, -3.0], [0.9, 0.5, -3.0]], [[3.0, 3.0, 3.0], [3.0, 3.0, 3.0]])
    robust = greedy_box([0, 0, 0], obs, H, R, "robust", "sphere")
    paper = greedy_box([0, 0, 0], obs, H, R, "paper", "sphere")
    cube = greedy_box([0, 0, 0], obs, H, R, "robust")
    gap_y = 0.5 - (0.8 - R)
    assert robust.center_box.hi[1] == pytest.approx(0.8 - R, abs=1e-12)
    assert robust.center_box.hi[0] == pytest.approx(0.9 - np.sqrt(R**2 - gap_y**2), abs=1e-12)
    assert paper.center_box.hi[0] == pytest.approx(0.9 - R, abs=1e-12)
    assert cube.eroded(R).hi[0] == pytest.approx(0.9 - R, abs=1e-12)
    assert robust.moves[-1].kind == "regrow" and robust.moves[-1].face == "x_hi"
    assert robust.center_box.volume > cube.eroded(R).volume


def test_face_on_obstacle_is_cut_as_by_the_cube():
    """With no gap on the other axes the rounded cut is the cube's: the face goes r before the obstacle."""
    wall = ObstacleSet([[0.9, -3.0, -3.0]], [[1.2, 3.0, 3.0]])
    for method in ("robust", "paper"):
        sphere = greedy_box([0, 0, 0], wall, H, R, method, "sphere")
        cube = greedy_box([0, 0, 0], wall, H, R, method)
        np.testing.assert_allclose(sphere.box.lo, cube.box.lo, atol=1e-12)
        np.testing.assert_allclose(sphere.box.hi, cube.box.hi, atol=1e-12)


def test_corner_of_three_faces():
    a = (R + 0.05) / np.sqrt(3)
    obs = ObstacleSet([[a, a, a]], [[a + 1, a + 1, a + 1]])
    g = greedy_box([0, 0, 0], obs, H, R, "robust", "sphere")
    np.testing.assert_allclose(g.center_box.hi, [0.05 / np.sqrt(3)] * 3, atol=1e-12)
    assert [m.face for m in g.moves] == ["x_hi", "y_hi", "z_hi"]
    assert g.is_free(obs)


def test_sphere_not_free_is_a_clear_error():
    obs = edge_obstacle(-0.05)  # the sphere reaches 5 cm into the edge's neighbourhood
    with pytest.raises(PositionInObstacleError, match="r-sphere") as exc:
        greedy_box([0, 0, 0], obs, H, R, "robust", "sphere")
    assert exc.value.index == 0 and exc.value.distance == pytest.approx(R - 0.05)
    greedy_box([0, 0, 0], obs, H, R, "robust")  # the cube only refuses a position inside an obstacle
    inside = ObstacleSet([[5, 5, 5], [-1, -1, -1]], [[6, 6, 6], [1, 1, 1]])
    with pytest.raises(PositionInObstacleError, match="obstacle 1"):
        greedy_box([0.2, 0, 0], inside, H, R, shape="sphere")


def test_sphere_just_touching_is_free():
    """A sphere exactly r from the obstacle is free (closed): p0 stays in P, on its face."""
    wall = ObstacleSet([[R, -3.0, -3.0]], [[1.0, 3.0, 3.0]])
    g = greedy_box([0, 0, 0], wall, H, R, "robust", "sphere")
    assert g.center_box.hi[0] == pytest.approx(0.0, abs=1e-15) and g.center_box.contains([0, 0, 0], tol=1e-15)


def test_zero_radius_is_the_cube_and_bad_arguments():
    rng = np.random.default_rng(3)
    for _ in range(50):
        obs = random_scene(rng, 8, extent=3.0)
        p0 = free_position(rng, obs, 1.0)
        for method in ("robust", "paper"):
            assert greedy_box(p0, obs, H, 0.0, method, "sphere").box == greedy_box(p0, obs, H, 0.0, method).box
    empty = ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="shape"):
        greedy_box([0, 0, 0], empty, H, R, shape="ball")
    with pytest.raises(ValueError, match="half_width"):
        greedy_box([0, 0, 0], empty, (1.0, 0.5, 1.0), R, shape="sphere")
    g = greedy_box([1, 2, 3], empty, (1.0, 2.0, 3.0), R, shape="sphere")
    np.testing.assert_allclose(g.b, [-1, 1, -2, 2, -3, 3])
    assert g.moves == () and g.initial.contains_box(g.box)


def test_cuts_and_corner_helpers():
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([0.5, 0.2, 1.0])
    o_lo, o_hi = np.array([[0.8, 0.6, -5.0], [3.0, 3.0, 3.0]]), np.array([[2.0, 2.0, 5.0], [4.0, 4.0, 4.0]])
    viol, cut = sphere_cuts(lo, hi, o_lo, o_hi, R)
    assert viol.tolist() == [True, False]  # gaps (0.3, 0.4, 0): 0.5 < r
    assert cut[0, 1] == pytest.approx(0.8 - np.sqrt(R**2 - 0.4**2))  # x_hi with the y gap
    assert cut[0, 3] == pytest.approx(0.6 - np.sqrt(R**2 - 0.3**2))  # y_hi with the x gap
    t_lo, t_hi = sphere_corner(np.zeros(3), np.zeros(3), o_lo[:1], o_hi[:1], R)
    n = np.hypot(0.8, 0.6)
    np.testing.assert_allclose(t_hi[0], [0.8 - 0.8 * R / n, 0.6 - 0.6 * R / n, np.inf])
    assert np.all(t_lo == -np.inf)


def _numpy_path(*args, **kw):
    saved, shrinking.SMALL_N = shrinking.SMALL_N, -1
    try:
        return greedy_box(*args, **kw)
    finally:
        shrinking.SMALL_N = saved


@pytest.mark.parametrize("method", ["robust", "paper"])
def test_small_path_matches_numpy_path(method):
    """The scalar path for <= SMALL_N obstacles gives the numpy path's box and moves, bit for bit."""
    rng = np.random.default_rng(17)
    checked = 0
    for i in range(300):
        obs = random_scene(rng, int(rng.integers(0, 31)), extent=3.0 if i % 2 else 5.0, size=(0.1, 2.5))
        p0 = free_position(rng, obs, 2.0)
        r = float(rng.choice([0.2, R]))
        h = float(rng.choice([1.0, H, 3.0]))
        try:
            fast = greedy_box(p0, obs, h, r, method, "sphere")
        except PositionInObstacleError:
            with pytest.raises(PositionInObstacleError):
                _numpy_path(p0, obs, h, r, method, "sphere")
            continue
        ref = _numpy_path(p0, obs, h, r, method, "sphere")
        assert fast.box == ref.box and fast.center_box == ref.center_box
        assert fast.moves == ref.moves
        checked += 1
    assert checked > 150


@given(sphere_scenes(max_obstacles=30))
def test_small_path_matches_numpy_path_hypothesis(scene):
    obs, p0 = scene
    for method in ("robust", "paper"):
        fast = greedy_box(p0, obs, H, R, method, "sphere")
        ref = _numpy_path(p0, obs, H, R, method, "sphere")
        assert fast.box == ref.box and fast.center_box == ref.center_box and fast.moves == ref.moves


def test_paper_scenario_box_is_the_cubes():
    """The paper's obstacles face the start: the sphere box is the cube's, moves and all."""
    from vk.config import load_scenario

    sc = load_scenario("paper")
    obs = ObstacleSet.from_specs(sc.obstacles)
    for method in ("robust", "paper"):
        cube = greedy_box(sc.start, obs, sc.box.half_width, R, method)
        sphere = greedy_box(sc.start, obs, sc.box.half_width, R, method, "sphere")
        assert sphere.box == cube.box and sphere.moves == cube.moves


def test_starts_near_edges_and_corners():
    """Seeded starts r to r + 0.3 m from a random obstacle's corner, in random directions: the guarantee holds,
    corner moves happen, and the scalar and numpy paths agree on them."""
    rng = np.random.default_rng(5)
    corners = 0
    for _ in range(400):
        obs = random_scene(rng, int(rng.integers(1, 25)), extent=3.0, size=(0.1, 2.0))
        j = rng.integers(len(obs))
        d = rng.normal(size=3)
        p0 = np.where(rng.random(3) < 0.5, obs.lo[j], obs.hi[j]) + d / np.linalg.norm(d) * (R + rng.uniform(0, 0.3))
        if obs.min_clearance(p0, R) < 0:
            continue
        for method in ("robust", "paper"):
            g = greedy_box(p0, obs, H, R, method, "sphere")
            assert g.center_box.contains(p0) and g.is_free(obs)
            corners += any(m.kind == "corner" for m in g.moves)
            ref = _numpy_path(p0, obs, H, R, method, "sphere")
            assert g.box == ref.box and g.moves == ref.moves
    assert corners > 50


def test_core_box_keeps_its_core_and_refuses_a_core_that_is_not_free():
    from vk.geometry.shrinking import sphere_core_box

    obs = edge_obstacle(0.1)
    initial = Box.around([0, 0, 0], H)
    core_lo, core_hi = np.array([-0.5, -0.01, -0.2]), np.array([0.01, 0.01, 0.2])
    box = sphere_core_box(core_lo, core_hi, initial, obs, R)
    P = box.eroded(R)
    assert P.contains(core_lo, tol=1e-12) and P.contains(core_hi, tol=1e-12)
    assert obs.box_distance(P).min() >= R - TOL and initial.contains_box(box)
    with pytest.raises(ValueError, match="core"):
        sphere_core_box(np.zeros(3), np.array([0.2, 0.2, 0.0]), initial, obs, R)  # reaches toward the edge
