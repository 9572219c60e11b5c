"""The plant (RK4 at 0.1 ms, zero-order hold, mismatch, noise) and the path clearance."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import ConfigError, PlantConfig, PlatformConfig, load_plant, validate
from vk.geometry.boxes import ObstacleSet
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model
from vk.simulation.plant import Plant, path_clearance

WALL = ObstacleSet.from_specs([{"center": [1.0, 0.0, 0.0], "size": [0.2, 2.0, 2.0]}])


def test_hover_input_holds_the_nominal_plant():
    p = PlatformConfig()
    plant = Plant(p, PlantConfig(), 0.02, np.zeros(12))
    u = hover_input(hexarotor_model(p))
    for _ in range(50):
        plant.step(u)
    assert np.abs(plant.x).max() < 1e-8
    assert plant.substeps == 200 and plant.path.shape == (201, 3)


def test_heavier_plant_sinks_under_the_nominal_hover_input():
    p = PlatformConfig()
    plant = Plant(p, PlantConfig(mass_scale=1.1), 0.02, np.zeros(12))
    u = hover_input(hexarotor_model(p))
    for _ in range(25):
        plant.step(u)
    # a = g (1 - 1/1.1) downwards for 0.5 s
    assert plant.x[2] == pytest.approx(-0.5 * 9.81 * (1 - 1 / 1.1) * 0.5**2, rel=1e-3)


def test_input_noise_is_seeded_and_clipped():
    p = PlatformConfig()
    u = np.full(6, p.u_max)  # noise above u_max is clipped away on one side
    runs = []
    for _ in range(2):
        plant = Plant(p, PlantConfig(input_noise=0.05, seed=3), 0.02, np.zeros(12))
        runs.append(plant.step(u))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = Plant(p, PlantConfig(input_noise=0.05, seed=4), 0.02, np.zeros(12)).step(u)
    assert not np.array_equal(runs[0], other)


def test_path_through_an_obstacle_is_a_collision_and_a_graze_is_not():
    r = 0.5
    through = np.linspace([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], 101)
    assert path_clearance(through, WALL, r) < -r
    graze = np.linspace([0.0, 1.0 + r + 0.01, 0.0], [2.0, 1.0 + r + 0.01, 0.0], 101)  # passes beside the wall
    assert path_clearance(graze, WALL, r) == pytest.approx(0.01, abs=1e-9)
    corner = np.array([[0.9 - 0.3, 1.0 + 0.4, 0.0]])  # 0.5 m from the wall's edge: touching
    assert path_clearance(corner, WALL, r) == pytest.approx(0.0, abs=1e-12)
    assert path_clearance(through, ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3))), r) == np.inf
    # the same numbers as the scalar clearance of vk.geometry.boxes
    for p in graze[::10]:
        assert path_clearance(p[None], WALL, r) == pytest.approx(WALL.min_clearance(p, r))


def test_plant_presets_load_and_bad_values_are_named():
    assert load_plant("nominal").mass_scale == 1.0
    assert load_plant("mismatch").mass_scale > 1.0
    with pytest.raises(ConfigError, match="mass_scale"):
        validate(PlantConfig, {"mass_scale": -1.0}, "plant.yaml")
