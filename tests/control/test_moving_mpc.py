"""The safe MPC among moving obstacles (issue 26, docs/moving.md): the swept box, the abort's box, the lapses.

A static world takes the paper's path (the same plan to the bit); a box is free of every mover over the window
T_w = (N + M) Ts + hold; the abort stops in a box free over the stop and the hold; a vehicle caught by an obstacle
coming at it collides only after the guarantee has lapsed.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError

from vk.config import PlantConfig, load_mpc
from vk.config.mpc import GuidanceConfig, MovingConfig
from vk.config.override import override
from vk.control.abort import Mode, SafeAbort
from vk.control.guidance import RouteGuidance
from vk.control.moving import box_free_over, box_world, is_moving, static_part, static_set, window_knots
from vk.control.mpc import MpcController
from vk.geometry.boxes import ObstacleSet
from vk.geometry.shrinking import PositionInObstacleError
from vk.simulation import Plant
from vk.simulation import fly as fly_loop


def mover(center, size, velocity) -> ObstacleSet:
    c, s = np.asarray(center, float), np.asarray(size, float)
    return ObstacleSet((c - s / 2)[None], (c + s / 2)[None], np.asarray(velocity, float)[None])


def joined(*sets: ObstacleSet) -> ObstacleSet:
    """One set of the obstacles of ``sets`` (origin 0), with their velocities."""
    return ObstacleSet(
        np.vstack([s.lo for s in sets]), np.vstack([s.hi for s in sets]), np.vstack([s.velocity for s in sets])
    )


@pytest.fixture(scope="module")
def setup(scenario, kernel):
    cfg = load_mpc("paper")
    mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)
    return scenario, cfg, mpc, ObstacleSet.from_specs(scenario.obstacles)


def test_config_window_and_validation():
    cfg = load_mpc("paper")
    assert cfg.window_s == pytest.approx((60 + 50) * 0.02 + 1.0)
    assert override(cfg, {"moving.hold_s": 0.0}).window_s == pytest.approx(2.2)
    for bad in (-1.0, float("nan"), float("inf"), 61.0):
        with pytest.raises(ValidationError, match="hold_s"):
            MovingConfig(hold_s=bad)
    with pytest.raises(ValidationError, match="predict"):
        MovingConfig(predict="later")
    with pytest.raises(ValidationError, match="moving"):
        GuidanceConfig(moving="sometimes")


def test_a_static_world_is_used_as_it_is(setup):
    _, _, mpc, world = setup
    assert not is_moving(world)
    assert mpc.box_world(world) is world and box_world(world, 3.2) is world and static_part(world) is world


def test_a_far_mover_leaves_the_paper_plan_unchanged_to_the_bit(setup):
    """The paper scene plus an obstacle moving far away: the sweep of the static obstacles is themselves, so every
    box and plan of the first steps is the static scene's, bit for bit."""
    scenario, cfg, mpc, static = setup
    moving = joined(static, mover([60.0, 60.0, 60.0], [1.0, 1.0, 1.0], [1.0, 0.0, 0.0]))
    assert moving.moving

    def flight(world):
        plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
        recs = fly_loop(mpc, plant, world, 15).records
        return np.array([r.info.predicted for r in recs]), [r.info.box for r in recs]

    (Xs, boxes_s), (Xm, boxes_m) = flight(static), flight(moving)
    assert np.array_equal(Xs, Xm)
    assert all(a == b for a, b in zip(boxes_s, boxes_m, strict=True))


def test_the_box_is_free_of_every_mover_over_the_window(setup):
    scenario, cfg, mpc, _ = setup
    r, shape = scenario.platform.safety_radius, scenario.box.shape
    rng = np.random.default_rng(7)
    T = cfg.window_s
    checked = 0
    for _ in range(40):
        c = rng.uniform(-3, 3, (5, 3))
        s = rng.uniform(0.3, 1.2, (5, 3))
        speed = rng.uniform(0.5, 2.0, 5) * (rng.random(5) < 0.7)  # some static
        d = rng.normal(size=(5, 3))
        v = d / np.linalg.norm(d, axis=1, keepdims=True) * speed[:, None]
        world = ObstacleSet(c - s / 2, c + s / 2, v).at(rng.uniform(0, 2))
        p = rng.uniform(-1, 1, 3)
        try:
            box = mpc.box(p, world)
        except PositionInObstacleError:
            continue
        checked += 1
        knots = window_knots(T, cfg.moving.pieces)
        assert len(knots) == cfg.moving.pieces + 1 and knots[-1] == pytest.approx(T)
        for a, b in itertools.pairwise(knots):  # each part's exact sweep: the whole motion
            assert world.swept(a, b).admits(box, r, shape)
        for t in np.linspace(0.0, T, 41):
            assert world.at(t).admits(box, r, shape)
        assert box_free_over(box, world, knots, r, shape)
        # 1 s later, the rest of the window cut where the window's own parts end: still free (the abort's check)
        assert box_free_over(box, world.at(1.0), window_knots(T, cfg.moving.pieces, since=1.0), r, shape)
    assert checked >= 10


def test_the_pieces_of_a_diagonal_sweep_cover_the_motion_and_are_tighter_than_one_box():
    world = mover([0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [1.0, 1.0, 0.0]).at(0.3)
    one, eight = box_world(world, 3.2), box_world(world, 3.2, pieces=8)
    assert len(one) == 1 and len(eight) == 8
    assert np.prod(eight.hi - eight.lo, axis=1).sum() < 0.5 * np.prod(one.hi - one.lo)  # the staircase
    for t in np.linspace(0.0, 3.2, 97):  # every position over the window lies in a piece
        at = world.at(t)
        assert np.any(np.all(eight.lo <= at.lo, axis=1) & np.all(at.hi <= eight.hi, axis=1))
    assert box_world(world, 3.2, predict="current", pieces=8) is world
    assert list(window_knots(3.2, 8, since=1.0)) == pytest.approx([0.0, 0.2, 0.6, 1.0, 1.4, 1.8, 2.2])
    assert list(window_knots(3.2, 8, since=4.0)) == [0.0]


def test_the_swept_box_excludes_what_the_snapshot_box_lets_in(setup, kernel):
    """An obstacle outside the initial box now that crosses in front of the vehicle within the window: the
    snapshot box (``predict: current``) reaches its path, the swept box does not."""
    scenario, cfg, mpc, _ = setup
    r, shape = scenario.platform.safety_radius, scenario.box.shape
    world = mover([1.5, -3.0, 0.0], [0.5, 0.5, 0.5], [0.0, 1.0, 0.0])
    swept = mpc.box(np.zeros(3), world)
    naive_cfg = override(cfg, {"moving.predict": "current"})
    naive = MpcController(naive_cfg, scenario.platform, np.zeros(6), scenario.box, kernel)
    assert naive.box_world(world) is world
    current = naive.box(np.zeros(3), world)
    assert world.admits(current, r, shape) and not world.swept(0.0, cfg.window_s).admits(current, r, shape)
    assert world.swept(0.0, cfg.window_s).admits(swept, r, shape)
    assert swept.hi[0] < current.hi[0] or swept.lo[1] > current.lo[1] or swept.hi[1] < current.hi[1]


class Scripted:
    """The MPC with every loop solve from the ``start``-th on reported infeasible."""

    def __init__(self, mpc: MpcController, start: int):
        self._mpc, self._start, self.solves = mpc, start, 0

    def __getattr__(self, name):
        return getattr(self._mpc, name)

    def solve(self, state, obstacles, guess=None, retry=False):
        plan = self._mpc.solve(state, obstacles, guess, retry)
        j = self.solves - 1 if retry else self.solves
        self.solves += 0 if retry else 1
        return replace(plan, feasible=False, reason="forced infeasible") if j >= self._start else plan


def test_the_abort_stops_in_a_box_free_of_the_movers_over_the_stop_and_the_hold(setup):
    """Forced infeasible from step 20 on among the paper's obstacles and a mover crossing the flight: the backup,
    the abort and the hold stay in the stored plan's box, which no obstacle enters over the window; the first step
    past the window is the first lapse."""
    scenario, cfg, mpc, static = setup
    r, shape = scenario.platform.safety_radius, scenario.box.shape
    world = joined(static, mover([2.5, 2.5, 2.0], [0.5, 0.5, 0.5], [0.0, -1.0, 0.0]))
    start, N, M = 20, cfg.horizon, cfg.abort.horizon
    sup = SafeAbort(Scripted(mpc, start), cfg.abort.model_copy(update={"background": False}))
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    window = round(cfg.window_s / cfg.ts)  # steps
    steps = start + window + 5
    recs = fly_loop(sup, plant, world, steps, radius=r).records
    modes = [rec.info.mode for rec in recs]
    assert modes[start + N - 1] == "abort" and modes[start + N - 1 + M] == "hold" and sup.mode is Mode.HOLD
    (a,) = sup.abort_log
    assert a.box_clear is True and a.plan_success
    box, j = sup.plan.box, start - 1  # the last feasible plan's: step 19
    assert sup.abort_plan.box is box
    for k in range(j, j + window + 1):  # the obstacles over the whole window of the stored plan
        assert world.at(k * cfg.ts).admits(box, r, shape)
    assert all(rec.clearance > 0 for rec in recs)
    # the guarantee ends with the window: the lapses are the steps after it
    assert sup.lapse_step == j + window and sup.lapses == steps - (j + window)


def test_an_obstacle_coming_at_a_hovering_vehicle_hits_it_only_after_the_guarantee_lapsed(setup, kernel):
    """A vehicle holding its position with an obstacle coming straight at it at 1 m/s: the MPC is feasible while
    a box free of the sweep exists, then the stored plan, its abort and the hold keep it clear over the plan's
    window; the obstacle reaches it only after the window ran out (a lapse: the guarantee's precondition, a
    feasible plan every T_w, failed), never before."""
    scenario, cfg, _, _ = setup
    cfg = override(cfg, {"abort.background": False})
    mpc = MpcController(cfg, scenario.platform, np.zeros(6), scenario.box, kernel)
    sup = SafeAbort(mpc, cfg.abort)
    world = mover([6.0, 0.0, 0.0], [0.5, 0.5, 0.5], [-1.0, 0.0, 0.0])
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    recs = fly_loop(sup, plant, world, 300, radius=scenario.platform.safety_radius).records
    assert sup.aborts == 1 and sup.abort_log[0].box_clear is True
    lapse = sup.lapse_step
    assert lapse is not None
    assert all(rec.clearance > 0 for rec in recs[:lapse])
    hit = next((k for k, rec in enumerate(recs) if rec.clearance <= 0), None)
    assert hit is None or hit >= lapse


def test_an_obstacle_passing_a_hovering_vehicle_is_no_lapse(setup, kernel):
    """The same obstacle passing 1 m to the side (its sweep never covers the vehicle): always a feasible plan, no
    lapse, no collision."""
    scenario, cfg, _, _ = setup
    mpc = MpcController(cfg, scenario.platform, np.zeros(6), scenario.box, kernel)
    sup = SafeAbort(mpc, cfg.abort.model_copy(update={"background": False}))
    world = mover([6.0, 1.0, 0.0], [0.5, 0.5, 0.5], [-1.0, 0.0, 0.0])
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, np.zeros(12))
    recs = fly_loop(sup, plant, world, 450, radius=scenario.platform.safety_radius).records
    assert sup.lapses == 0 and sup.aborts == 0
    assert all(rec.info.mode == "nominal" for rec in recs) and min(rec.clearance for rec in recs) > 0
    assert np.linalg.norm(plant.x[:3]) < 0.05


def test_guidance_plans_among_the_static_part_or_the_sweep(setup):
    scenario, cfg, mpc, static = setup
    world = joined(static, mover([2.5, 2.5, 2.0], [0.5, 0.5, 0.5], [0.0, -1.0, 0.0]))
    part = static_part(world)
    assert np.array_equal(part.lo, static.lo) and np.array_equal(part.hi, static.hi) and not part.moving
    sup = SafeAbort(mpc, cfg.abort)
    g = RouteGuidance(sup, GuidanceConfig(kind="route"), np.array(scenario.target), scenario.platform.safety_radius)
    first = g.route_world(world)
    assert g.route_world(world.at(0.5)) is first  # the static part did not change: the same set
    g = RouteGuidance(sup, GuidanceConfig(kind="route", moving="predicted", replan_interval=5),
                      np.array(scenario.target), scenario.platform.safety_radius)  # fmt: skip
    sweep = g.route_world(world)
    assert sweep is mpc.box_world(world)  # the MPC's own sweep (its pieces over the window)
    g._k = 4
    assert g.route_world(world.at(0.08)) is sweep
    g._k = 5
    assert g.route_world(world.at(0.1)) is not sweep


def test_the_fast_static_set_is_the_validated_one():
    rng = np.random.default_rng(3)
    lo = rng.uniform(-3, 3, (7, 3))
    hi = lo + rng.uniform(0.1, 1.0, (7, 3))
    fast, ref = static_set(lo, hi), ObstacleSet(lo, hi)
    assert sorted(vars(fast)) == sorted(vars(ref))
    for k, v in vars(ref).items():
        assert np.array_equal(vars(fast)[k], v) if v is not None else vars(fast)[k] is None
    assert not fast.moving and fast.at(1.0) is fast and fast.swept(0.0, 1.0) is fast and fast.max_speed == 0.0
    p = np.array([0.1, 0.2, 0.3])
    assert np.array_equal(fast.clearance(p, 0.5), ref.clearance(p, 0.5))
    assert fast.lo.flags.writeable is False and fast.hi.flags.writeable is False
