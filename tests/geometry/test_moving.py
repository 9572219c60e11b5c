"""Moving obstacles (issue 26): ObstacleSet.at / swept / corners_at / subset, the layout fields (velocity, path,
workspace) and their validation, the ``moving`` family and the obstacle-speed transform."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vk.config import ConfigError
from vk.config.base import MAX_OBSTACLE_SPEED_MPS
from vk.config.scenario import ObstacleSpec
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.generators import FAMILIES, generate_layouts
from vk.geometry.layouts import WALL_THICKNESS_M, Layout, at_obstacle_speed, load_layouts
from vk.simulation.sensing import Sensor

R = 0.557


def _set(*specs: dict) -> ObstacleSet:
    return ObstacleSet.from_specs([ObstacleSpec.model_validate(s) for s in specs])


STATIC = {"center": [0.0, 0.0, 0.0], "size": [1.0, 1.0, 1.0]}
LINEAR = {"center": [0.0, 3.0, 0.0], "size": [1.0, 0.5, 2.0], "velocity": [1.0, -0.5, 0.25]}
# out to x = 2 at t = 1, on to (2, 2) at t = 3, then held there
PATH = {
    "center": [0.0, -3.0, 0.0],
    "size": [0.4, 0.4, 0.4],
    "path": {"points": [[0.0, -3.0, 0.0], [2.0, -3.0, 0.0], [2.0, -1.0, 0.0]], "times": [0.0, 1.0, 3.0]},
}


def test_a_static_set_is_unchanged_and_returns_itself():
    specs = [STATIC, {"center": [2.0, 1.0, 0.5], "size": [0.3, 0.4, 0.5]}]
    world = _set(*specs)
    boxes = [Box.from_center_size(s["center"], s["size"]) for s in specs]
    assert np.array_equal(world.lo, np.array([b.lo for b in boxes])) and world.paths is None
    assert not world.moving and world.max_speed == 0.0 and not world.velocity.any()
    assert world.at(2.5) is world and world.swept(0.0, 4.0) is world
    lo, hi = world.corners_at([0.0, 1.0, 7.0])
    assert lo.shape == (3, 2, 3) and np.array_equal(lo[2], world.lo) and np.array_equal(hi[1], world.hi)
    # the specs dump (and so hash) as before the motion fields existed
    dumped = ObstacleSpec.model_validate(STATIC).model_dump(mode="json")
    assert dumped == STATIC
    assert "workspace" not in Layout(name="a", start=(3, 3, 3), goal=(4, 4, 4)).model_dump(mode="json")


def test_at_moves_every_obstacle_from_the_absolute_time():
    world = _set(STATIC, LINEAR, PATH)
    assert world.moving and world.max_speed == pytest.approx(2.0)  # the path's first segment: 2 m at 1 s
    np.testing.assert_array_equal(world.velocity, [[0, 0, 0], [1.0, -0.5, 0.25], [2.0, 0.0, 0.0]])
    later = world.at(2.0)
    assert later.time == 2.0
    np.testing.assert_allclose(later.lo[1], world.lo[1] + 2.0 * np.array([1.0, -0.5, 0.25]))
    np.testing.assert_allclose(later[2].center, [2.0, -2.0, 0.0])  # halfway along the second segment
    np.testing.assert_allclose(later.velocity[2], [0.0, 1.0, 0.0])
    assert np.array_equal(later.lo[0], world.lo[0])
    np.testing.assert_allclose(world.at(10.0)[2].center, [2.0, -1.0, 0.0])  # the path holds its last point
    assert not world.at(10.0).velocity[2].any()
    # at(t1).at(t2) is at(t1 + t2), bit for bit: positions come from the absolute time
    for t1, t2 in ((0.3, 0.7), (1.1, 0.45), (0.02, 0.02)):
        a, b = world.at(t1).at(t2), world.at(t1 + t2)
        assert a.time == b.time and np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)
        assert np.array_equal(a.velocity, b.velocity)
    # the existing methods work on the positions at the origin
    p = later[1].center
    assert later.containing(p)[1] and not world.containing(p)[1]
    assert later.min_clearance(p) < 0 < world.at(0.0).clearance(p)[1]


def test_corners_at_are_the_sets_at_those_times():
    world = _set(STATIC, LINEAR, PATH).at(0.5)
    times = np.array([0.0, 0.25, 1.7, 4.0])
    lo, hi = world.corners_at(times)
    for j, t in enumerate(times):
        assert np.allclose(lo[j], world.at(t).lo) and np.allclose(hi[j], world.at(t).hi)


def test_swept_is_the_exact_bounding_box_over_the_interval():
    world = _set(STATIC, LINEAR, PATH)
    dense = np.linspace(0.5, 2.5, 4001)
    lo, hi = world.corners_at(dense)
    swept = world.swept(0.5, 2.5)
    assert not swept.moving
    np.testing.assert_allclose(swept.lo, lo.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(swept.hi, hi.max(axis=0), atol=1e-12)
    # an out-and-back path: both ends at the start, the swept box still reaches its far knot
    back = _set({"center": [0, 0, 0], "size": [1, 1, 1],
                 "path": {"points": [[0, 0, 0], [3, 0, 0], [0, 0, 0]], "times": [0, 1, 2]}})  # fmt: skip
    assert back.swept(0.0, 2.0).hi[0, 0] == pytest.approx(3.5)
    assert back.at(0.5).swept(0.0, 0.25).hi[0, 0] == pytest.approx(2.75)  # t in [0.5, 0.75]: centre 1.5 .. 2.25
    with pytest.raises(ValueError, match="t0 <= t1"):
        world.swept(1.0, 0.5)


def test_subset_keeps_the_motion():
    world = _set(STATIC, LINEAR, PATH).at(1.0)
    sub = world.subset([False, True, True])
    assert len(sub) == 2 and sub.moving and sub.time == 1.0
    assert np.allclose(sub.at(1.5).lo, world.at(1.5).lo[1:])


def test_the_sensor_senses_moving_obstacles_where_they_are():
    world = _set({"center": [5.0, 0.0, 0.0], "size": [0.5, 0.5, 0.5], "velocity": [-1.0, 0.0, 0.0]})
    sensor = Sensor(world, 2.0)
    assert len(sensor.sense([0, 0, 0], 0.0)) == 0  # 5 m away
    seen = sensor.sense([0, 0, 0], 3.0)  # now at x = 2: its face at 1.75 is inside the 2 m cube
    assert len(seen) == 1 and np.allclose(seen[0].center, [2.0, 0.0, 0.0]) and seen.moving
    assert np.allclose(sensor.sense([0, 0, 0], 4.0)[0].center, [1.0, 0.0, 0.0])  # tracked where it is


def _layout_error(obstacle: dict, **extra) -> list[tuple[str, str]]:
    data = {"name": "a", "start": [5.0, 5.0, 5.0], "goal": [6.0, 6.0, 6.0], "obstacles": [STATIC, obstacle]}
    with pytest.raises(ConfigError) as exc:
        from vk.config import validate

        validate(Layout, data | extra, "layouts.json")
    return exc.value.errors


@pytest.mark.parametrize(
    ("obstacle", "field", "reason"),
    [
        (STATIC | {"velocity": [float("nan"), 0, 0]}, "obstacles.1.velocity.0", "finite"),
        (STATIC | {"velocity": [MAX_OBSTACLE_SPEED_MPS, 1.0, 0]}, "obstacles.1.velocity", "above the bound"),
        (STATIC | {"path": {"points": [[1, 0, 0], [2, 0, 0]], "speed": 1}}, "obstacles.1.path.points.0", "jump"),
        (STATIC | {"path": {"points": [[0, 0, 0], [1, 0, 0]], "times": [0, 0]}}, "obstacles.1.path.times.1",
         "increase"),
        (STATIC | {"path": {"points": [[0, 0, 0], [50, 0, 0]], "times": [0, 1]}}, "obstacles.1.path.times.1",
         "above the bound"),
        (STATIC | {"path": {"points": [[0, 0, 0], [1, 0, 0]], "speed": 20}}, "obstacles.1.path.speed", "10"),
        (STATIC | {"path": {"points": [[0, 0, 0], [1, 0, 0]], "times": [0, 1], "speed": 1}},
         "obstacles.1.path.times", "exactly one"),
        (STATIC | {"path": {"points": [[0, 0, 0], [1, 0, 0]], "times": [0.5, 1]}}, "obstacles.1.path.times.0",
         "t = 0"),
        (STATIC | {"velocity": [1, 0, 0], "path": {"points": [[0, 0, 0], [1, 0, 0]], "speed": 1}},
         "obstacles.1.path", "not both"),
    ],
)  # fmt: skip
def test_bad_motion_is_refused_naming_the_field(obstacle, field, reason):
    errors = _layout_error(obstacle)
    assert any(path == field and reason in why for path, why in errors), errors


def test_a_path_with_a_speed_is_timed_along_the_polyline():
    spec = ObstacleSpec.model_validate(STATIC | {"path": {"points": [[0, 0, 0], [3, 0, 0], [3, 4, 0]], "speed": 2.0}})
    times, _ = spec.path.knots()
    assert times == (0.0, 1.5, 3.5) and spec.moving
    world = ObstacleSet.from_specs([spec])
    assert world.max_speed == pytest.approx(2.0)
    np.testing.assert_allclose(world.at(2.5)[0].center, [3.0, 2.0, 0.0])


def test_the_workspace_closes_the_world_and_is_validated(tmp_path):
    ws = {"lo": [-1.0, -2.0, 0.0], "hi": [4.0, 2.0, 3.0]}
    lay = Layout(name="w", start=(0, 0, 1), goal=(3, 0, 1), workspace=ws)
    world = lay.obstacle_set()
    assert len(world) == 6 and len(lay.obstacle_set(walls=False)) == 0
    assert world.min_clearance([0.0, 1.5, 1.0], R) == pytest.approx(0.5 - R)  # 0.5 m from the y = 2 wall
    assert world.containing([0.0, 2.0 + WALL_THICKNESS_M / 2, 1.0]).any()
    assert not world.containing([0.0, 1.99, 1.0]).any()
    with pytest.raises(ValueError, match="outside the workspace"):
        Layout(name="w", start=(-1.5, 0, 1), goal=(3, 0, 1), workspace=ws)
    with pytest.raises(ValueError, match="hi must be > lo"):
        Layout(name="w", start=(0, 0, 1), goal=(3, 0, 1), workspace={"lo": [0, 0, 0], "hi": [4, 0, 3]})
    path = tmp_path / "l.json"
    path.write_text(json.dumps([{"name": "w", "start": [0, 1.7, 1], "goal": [3, 0, 1], "workspace": ws}]))
    with pytest.raises(ConfigError) as exc:
        load_layouts(path, safety_radius=R)
    assert exc.value.errors == [("[0].start", f"the r-sphere (r = {R} m) at the start leaves the workspace")]
    assert load_layouts(path)[0].workspace.hi == (4.0, 2.0, 3.0)


def test_moving_obstacles_are_checked_at_t_0(tmp_path):
    # crosses the start later: allowed; covers it at t = 0: refused
    crossing = {"center": [0.0, 3.0, 0.0], "size": [0.5, 0.5, 0.5], "velocity": [0.0, -1.0, 0.0]}
    Layout(name="a", start=(0, 0, 0), goal=(3, 0, 0), obstacles=[crossing])
    path = tmp_path / "l.json"
    on_start = crossing | {"center": [0.0, 0.6, 0.0]}
    path.write_text(json.dumps([{"name": "a", "start": [0, 0, 0], "goal": [3, 0, 0], "obstacles": [on_start]}]))
    with pytest.raises(ConfigError, match=r"\[0\].start: the r-sphere .* overlaps obstacles\[0\] at t = 0"):
        load_layouts(path, safety_radius=R)


def test_the_moving_family_crosses_the_line_and_keeps_start_and_goal_clear():
    assert FAMILIES.index("moving") == len(FAMILIES) - 1  # the other families keep their random streams
    layouts = generate_layouts("moving", 20, 3, R)
    again = generate_layouts("moving", 20, 3, R)
    assert [a.model_dump() for a in layouts] == [b.model_dump() for b in again]
    assert generate_layouts("moving", 3, 4, R)[0].model_dump() != layouts[0].model_dump()
    for lay in layouts:
        assert lay.moving and lay.family == "moving" and lay.name.startswith("moving-3-")
        start, goal = np.array(lay.start), np.array(lay.goal)
        u = (goal - start) / np.linalg.norm(goal - start)
        for ob in lay.obstacles:
            c, v = np.array(ob.center), np.array(ob.velocity)
            assert 0.5 <= np.linalg.norm(v) <= 2.0 and abs(np.dot(v, u)) < 1e-9  # across the line
            rel = c - start
            t_c = -np.dot(rel - np.dot(rel, u) * u, v) / np.dot(v, v)
            on = c + v * t_c - start
            assert t_c > 0 and np.linalg.norm(on - np.dot(on, u) * u) < 1e-9  # it reaches the line, later
            assert 0.3 <= np.dot(on, u) / np.linalg.norm(goal - start) <= 0.7
        for speed in (None, 0.5, 1.0, 2.0, MAX_OBSTACLE_SPEED_MPS):
            flown = at_obstacle_speed(lay, speed)
            world = flown.obstacle_set()
            assert world.clearance(flown.start, R).min() >= 0.1 and world.clearance(flown.goal, R).min() >= 0.1


def test_at_obstacle_speed_keeps_where_and_when_each_crosses():
    lay = generate_layouts("moving", 1, 0, R)[0]
    fast = at_obstacle_speed(lay, 2.0)
    start, goal = np.array(lay.start), np.array(lay.goal)
    u = (goal - start) / np.linalg.norm(goal - start)
    for a, b in zip(lay.obstacles, fast.obstacles, strict=True):
        va, vb = np.array(a.velocity), np.array(b.velocity)
        assert np.linalg.norm(vb) == pytest.approx(2.0) and np.allclose(vb / 2.0, va / np.linalg.norm(va))
        rel = np.array(a.center) - start
        t_c = -np.dot(rel - np.dot(rel, u) * u, va) / np.dot(va, va)
        np.testing.assert_allclose(np.array(a.center) + va * t_c, np.array(b.center) + vb * t_c, atol=1e-12)
    assert fast.obstacle_set().max_speed == pytest.approx(2.0)
    assert at_obstacle_speed(lay, None) is lay
    static = generate_layouts("clutter", 1, 0, R)[0]
    assert at_obstacle_speed(static, 2.0) is static


def test_approach_leans_the_obstacles_toward_the_vehicle_and_keeps_the_track_clear():
    plain = generate_layouts("moving", 10, 3, R)
    assert [a.model_dump() for a in generate_layouts("moving", 10, 3, R, approach=(0.0, 0.0))] == [
        b.model_dump() for b in plain
    ]  # the default draws nothing: the layouts are the same
    leaning = generate_layouts("moving", 10, 3, R, approach=(30.0, 70.0))
    for lay in leaning:
        start, goal = np.array(lay.start), np.array(lay.goal)
        u = (goal - start) / np.linalg.norm(goal - start)
        for ob in lay.obstacles:
            v = np.array(ob.velocity)
            lean = np.degrees(np.arcsin(-np.dot(v, u) / np.linalg.norm(v)))
            assert 30.0 - 1e-9 <= lean <= 70.0 + 1e-9  # toward the start, by an angle in the range
        # the whole track (at every speed the axis may give) keeps start and goal clear
        for speed in (None, 2.0, MAX_OBSTACLE_SPEED_MPS):
            flown = at_obstacle_speed(lay, speed)
            for t in np.linspace(0.0, 20.0, 401):
                world = flown.obstacle_set().at(t)
                assert world.clearance(flown.start, R).min() >= 0.1 and world.clearance(flown.goal, R).min() >= 0.1
    with pytest.raises(ValueError, match="approach"):
        generate_layouts("moving", 1, 3, R, approach=(10.0, 85.0))
