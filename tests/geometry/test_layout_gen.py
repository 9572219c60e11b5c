import itertools

import numpy as np
import pytest

from vk.geometry.generators import FAMILIES, PAPER_GOAL, generate_family_set, generate_layouts
from vk.geometry.layouts import load_layouts, write_layouts

R, MARGIN, N = 0.557, 0.1, 30


@pytest.fixture(scope="module")
def drawn():
    return {family: generate_layouts(family, N, seed=7, r=R, margin=MARGIN) for family in FAMILIES}


def dumps(layouts, exclude=None):
    return [lay.model_dump(exclude=exclude) for lay in layouts]


@pytest.mark.parametrize("family", FAMILIES)
def test_clearance_sizes_names(drawn, family):
    layouts = drawn[family]
    assert len(layouts) == N
    assert [lay.name for lay in layouts] == [f"{family}-7-{i:03d}" for i in range(N)]
    for lay in layouts:
        assert lay.family == family
        assert lay.obstacles
        assert all(min(o.size) > 0 for o in lay.obstacles)
        obs = lay.obstacle_set()
        for point in (lay.start, lay.goal):
            assert obs.clearance(point, R).min() >= MARGIN
        assert np.linalg.norm(np.subtract(lay.goal, lay.start)) < 8.0


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_and_independent_of_count(drawn, family):
    again = generate_layouts(family, N, seed=7, r=R, margin=MARGIN)
    assert dumps(again) == dumps(drawn[family])
    other = generate_layouts(family, N, seed=8, r=R, margin=MARGIN)
    assert all(a != b for a, b in zip(dumps(other, {"name"}), dumps(drawn[family], {"name"}), strict=True))
    assert dumps(generate_layouts(family, 5, seed=3, r=R)) == dumps(generate_layouts(family, 10, seed=3, r=R)[:5])


@pytest.mark.parametrize("family", FAMILIES)
def test_round_trip(drawn, family, tmp_path):
    path = write_layouts(tmp_path / f"{family}.json", drawn[family])
    assert load_layouts(path, safety_radius=R) == drawn[family]


def test_paper_like_geometry(drawn):
    for lay in drawn["paper-like"]:
        assert lay.start == (0.0, 0.0, 0.0)
        assert lay.reachable is None
        assert np.all(np.abs(np.subtract(lay.goal, PAPER_GOAL)) <= 0.3)
        assert len(lay.obstacles) == 3
        seg = np.array(lay.goal)
        for o in lay.obstacles:
            c = np.array(o.center)
            t = np.clip(c @ seg / (seg @ seg), 0, 1)
            assert np.linalg.norm(c - t * seg) <= 1.0 + 1e-9
            assert all(0.3 <= s <= 2.0 for s in o.size)
    jittered = generate_layouts("paper-like", 10, seed=1, r=R, goal_jitter=0.0, obstacles=1)
    assert all(lay.goal == PAPER_GOAL and len(lay.obstacles) == 1 for lay in jittered)


def test_clutter_geometry(drawn):
    for lay in drawn["clutter"]:
        assert len(lay.obstacles) == 6
        assert 2.0 <= np.linalg.norm(np.subtract(lay.goal, lay.start)) <= 6.0
        for p in (lay.start, lay.goal):
            assert abs(p[0]) <= 3 and abs(p[1]) <= 3 and 0.5 <= p[2] <= 4.5
        for o in lay.obstacles:
            assert abs(o.center[0]) <= 3 and abs(o.center[1]) <= 3 and 0 <= o.center[2] <= 5
            assert all(0.3 <= s <= 1.5 for s in o.size)


def test_ceiling_geometry(drawn):
    for lay in drawn["ceiling"]:
        assert lay.start == (0.0, 0.0, 0.0)
        (slab,) = lay.obstacles
        assert slab.size[2] == pytest.approx(0.3)
        assert all(1.5 <= s <= 3.0 for s in slab.size[:2])
        assert abs(slab.center[0]) <= 0.5 and abs(slab.center[1]) <= 0.5
        bottom, top = slab.center[2] - 0.15, slab.center[2] + 0.15
        assert 1.5 - 1e-9 <= bottom <= 3.0 + 1e-9
        assert 1.0 - 1e-9 <= lay.goal[2] - top <= 2.0 + 1e-9
        assert abs(lay.goal[0]) <= 2 and abs(lay.goal[1]) <= 2


def opening(lay):
    """The free rectangle (w, h) in the wall's y-z plane, from the wall boxes alone."""
    obs = lay.obstacle_set()
    ys, zs = (np.unique(np.round([*obs.lo[:, k], *obs.hi[:, k]], 9)) for k in (1, 2))  # edges, ulps merged
    free = []
    for (ya, yb), (za, zb) in itertools.product(itertools.pairwise(ys), itertools.pairwise(zs)):
        ym, zm = (ya + yb) / 2, (za + zb) / 2
        inside = (obs.lo[:, 1] < ym) & (ym < obs.hi[:, 1]) & (obs.lo[:, 2] < zm) & (zm < obs.hi[:, 2])
        if not inside.any():
            free.append((ya, yb, za, zb))
    assert free, "the wall has no opening"
    f = np.array(free)
    w, h = f[:, 1].max() - f[:, 0].min(), f[:, 3].max() - f[:, 2].min()
    assert np.sum((f[:, 1] - f[:, 0]) * (f[:, 3] - f[:, 2])) == pytest.approx(w * h)  # one rectangle
    return w, h


def test_gap_geometry_and_reachable(drawn):
    flags = []
    for lay in drawn["gap"]:
        assert len(lay.obstacles) in (3, 4)
        assert all(o.center[0] == 1.5 and o.size[0] == pytest.approx(0.3) for o in lay.obstacles)
        assert lay.start[0] == pytest.approx(0.0) and lay.goal[0] == pytest.approx(3.0)
        assert lay.start[2] >= 0 and lay.goal[2] >= 0
        w, h = opening(lay)
        assert 0.7 - 1e-9 <= w <= 2.0 + 1e-9 and 0.7 - 1e-9 <= h <= 2.0 + 1e-9
        assert lay.reachable is bool(min(w, h) > 2 * R)
        flags.append(lay.reachable)
    assert True in flags and False in flags
    moved = generate_layouts("gap", 3, seed=0, r=R, wall_x=2.0, opening=(1.5, 1.5))
    assert all(lay.reachable and lay.obstacles[0].center[0] == 2.0 for lay in moved)
    assert all(opening(lay) == pytest.approx((1.5, 1.5)) for lay in moved)


def test_errors():
    with pytest.raises(ValueError, match="paper-like, clutter, gap, ceiling"):
        generate_layouts("maze", 1, 0, R)
    with pytest.raises(TypeError, match="bogus"):
        generate_layouts("gap", 1, 0, R, bogus=1)
    with pytest.raises(TypeError, match="height"):
        generate_layouts("gap", 1, 0, R, height=(1, 2))  # a ceiling parameter
    with pytest.raises(ValueError, match="count"):
        generate_layouts("clutter", -1, 0, R)
    with pytest.raises(RuntimeError, match=r"clutter layout 0 .*start"):
        generate_layouts("clutter", 1, 0, R, margin=10.0)
    with pytest.raises(RuntimeError, match="gap layout 0"):
        generate_layouts("gap", 1, 0, R, approach=0.2)
    assert generate_layouts("ceiling", 0, 0, R) == []


def test_family_set():
    specs = [{"family": "gap", "count": 4, "wall_x": 2.0}, {"family": "ceiling", "count": 3}]
    layouts = generate_family_set(specs, seed=5, r=R, margin=MARGIN)
    assert dumps(layouts) == dumps(generate_layouts("gap", 4, 5, R, wall_x=2.0) + generate_layouts("ceiling", 3, 5, R))
    assert len({lay.name for lay in layouts}) == 7
    assert specs[0] == {"family": "gap", "count": 4, "wall_x": 2.0}  # not consumed
    with pytest.raises(ValueError, match="more than once"):
        generate_family_set([*specs, {"family": "gap", "count": 1}], seed=5, r=R, margin=MARGIN)
    assert generate_family_set([], seed=5, r=R, margin=MARGIN) == []
