"""Moving obstacles in the closed loop (issue 26): the controller gets the obstacles where they are at each step,
and the clearance of every plant substep is taken against them at that substep's time."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import PlantConfig, PlatformConfig
from vk.geometry.boxes import Box, ObstacleSet
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model
from vk.simulation import Plant, StepInfo, fly
from vk.simulation.plant import path_clearance, substep_clearances
from vk.simulation.sensing import Sensor

TS, R = 0.02, 0.3
# a 0.2 m cube coming at the hovering vehicle along -x at 1 m/s: its face at x = 0.90375 - t meets the
# r-sphere (r = 0.3) at t* = 0.60375 s, in step 30 (t in [0.60, 0.62]) at substep 37.5 of 200
INCOMING = {"center": [1.00375, 0.0, 0.0], "size": [0.2, 0.2, 0.2], "velocity": [-1.0, 0.0, 0.0]}


class Hover:
    """Holds the hover input; logs the worlds it was given."""

    def __init__(self):
        self.u = hover_input(hexarotor_model(PlatformConfig()))
        self.worlds: list[ObstacleSet] = []

    def prepare(self, x, world):
        self.worlds.append(world)

    def step(self, x, world):
        self.worlds.append(world)
        return self.u, StepInfo(verdict="feasible", reason="feasible", solve_ms=0.0, box=Box.around(x[:3], 1.0))


def _plant() -> Plant:
    return Plant(PlatformConfig(), PlantConfig(), TS, np.zeros(12))


def test_a_moving_obstacle_that_hits_a_hovering_vehicle_collides_at_the_right_substep():
    world = ObstacleSet.from_specs([INCOMING])
    plant, paths = _plant(), {}
    ep = fly(Hover(), plant, world, 35, radius=R, on_step=lambda k, rec: paths.setdefault(k, plant.path.copy()))
    clearance = np.array([r.clearance for r in ep])
    assert np.all(clearance[:30] > 0) and np.all(clearance[30:] < 0)  # the first collision: step 30
    assert clearance[29] == pytest.approx(0.90375 - 0.60 - R, abs=1e-6)  # the end of step 29: t = 0.60
    per_substep = substep_clearances(paths[30], world, R, 30 * TS, TS / plant.substeps)
    assert plant.substeps == 200 and len(per_substep) == 201
    assert int(np.flatnonzero(per_substep < 0)[0]) == 38  # t = 0.6038 > t* = 0.60375 > 0.6037
    assert per_substep.min() == pytest.approx(clearance[30])
    # the same obstacle frozen where it starts never touches the vehicle
    frozen = ObstacleSet.from_specs([INCOMING | {"velocity": [0.0, 0.0, 0.0]}])
    still = fly(Hover(), _plant(), frozen, 35, radius=R)
    assert min(r.clearance for r in still) == pytest.approx(1.00375 - 0.1 - R, abs=1e-6)


def test_the_controller_gets_the_obstacles_where_they_are_at_each_step():
    world = ObstacleSet.from_specs([INCOMING])
    ctl = Hover()
    fly(ctl, _plant(), world, 4, radius=R)
    assert [w.time for w in ctl.worlds] == pytest.approx([0.0, 0.0, TS, 2 * TS, 3 * TS])  # prepare, steps 0..3
    for w in ctl.worlds:
        np.testing.assert_allclose(w[0].center, [1.00375 - w.time, 0.0, 0.0])
    # through the sensor: sensed where they are, with their motion
    ctl, sensor = Hover(), Sensor(world, 1.5)
    fly(ctl, _plant(), world, 4, radius=R, sensor=sensor)
    assert all(len(w) == 1 and w.moving for w in ctl.worlds)
    np.testing.assert_allclose(ctl.worlds[-1][0].center, [1.00375 - 3 * TS, 0.0, 0.0])


def test_a_static_world_keeps_its_clearance():
    wall = ObstacleSet.from_specs([{"center": [1.0, 0.0, 0.0], "size": [0.2, 2.0, 2.0]}])
    plant, paths = _plant(), []
    ep = fly(Hover(), plant, wall, 5, radius=R, on_step=lambda k, rec: paths.append(plant.path.copy()))
    for rec, path in zip(ep, paths, strict=True):
        # the clearance the loop records is the static formula on the substep path, unchanged
        P = path[:, None, :]
        outside = np.linalg.norm(np.maximum(np.maximum(wall.lo[None] - P, P - wall.hi[None]), 0.0), axis=2)
        depth = np.minimum(P - wall.lo[None], wall.hi[None] - P).min(axis=2)
        assert rec.clearance == float((np.where(depth > 0, -depth, outside) - R).min())
    assert path_clearance(paths[0], wall, R) == path_clearance(paths[0], wall, R, 5.0, 1e-4)  # time unused


def test_path_clearance_among_moving_obstacles_needs_the_substep_time():
    world = ObstacleSet.from_specs([INCOMING])
    with pytest.raises(ValueError, match="needs dt"):
        path_clearance(np.zeros((3, 3)), world, R)
