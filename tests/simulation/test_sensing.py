"""Range-limited sensing: what is sensed, the map's identity, the rule, and what the loop gives the controller."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import PlantConfig, PlatformConfig
from vk.control.info import StepInfo
from vk.geometry.boxes import Box, ObstacleSet
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model
from vk.simulation import Plant, Sensor, check_sensing, fly

# along +x: a near box (sensed from the start with R = 1.5), a far one (sensed once p_x > 1.5), one never reached
WORLD = ObstacleSet.from_specs(
    [
        {"center": [1.0, 1.2, 0.0], "size": [0.4, 0.4, 0.4]},
        {"center": [3.5, 0.0, 0.0], "size": [0.4, 0.4, 0.4]},
        {"center": [30.0, 0.0, 0.0], "size": [1.0, 1.0, 1.0]},
    ]
)


def test_sensing_accumulates_a_map_and_keeps_its_identity():
    s = Sensor(WORLD, 1.5)
    first = s.sense([0.0, 0.0, 0.0])
    assert len(first) == 1 and np.allclose(first.lo[0], WORLD.lo[0])
    assert s.sense([0.1, 0.0, 0.0]) is first  # nothing new: the same object (the MPC and guidance cache on it)
    second = s.sense([1.8, 0.0, 0.0])  # the far box enters the cube [0.3, 3.3] x ...: 3.3 < 3.3 is no overlap
    assert second is first
    second = s.sense([1.9, 0.0, 0.0])
    assert second is not first and len(second) == 2
    back = s.sense([-5.0, 0.0, 0.0])  # flown away: what was sensed stays known
    assert back is second and s.known.tolist() == [True, True, False]
    s.reset()
    assert len(s.map) == 0 and len(s.sense([-5.0, 0.0, 0.0])) == 0


def test_a_range_below_the_box_half_width_is_refused_naming_both_fields():
    with pytest.raises(ValueError, match=r"sensing.range = 1.5 m is smaller than box.half_width = 2 m"):
        Sensor(WORLD, 1.5, half_width=2.0)
    with pytest.raises(ValueError, match=r"box\.half_width"):
        check_sensing(1.0, (0.5, 1.2, 0.5), "sensing_ranges")
    check_sensing(2.0, 2.0)  # equal is allowed: the initial box is the sensed cube
    check_sensing(None, 5.0)  # everything known
    Sensor(WORLD, 2.0, half_width=(1.0, 2.0, 1.0))


class Recorder:
    """Hover, and record the obstacle set every call got."""

    def __init__(self):
        self.u = hover_input(hexarotor_model(PlatformConfig()))
        self.seen: list[tuple[str, np.ndarray, ObstacleSet]] = []

    def prepare(self, x, world):
        self.seen.append(("prepare", x[:3].copy(), world))

    def step(self, x, world):
        self.seen.append(("step", x[:3].copy(), world))
        return self.u, StepInfo(verdict="feasible", reason="feasible", box=Box.around(x[:3], 1.0))


def test_the_loop_gives_the_controller_only_what_was_sensed_and_checks_collisions_against_the_truth():
    # the vehicle drifts along +x (initial velocity, hover thrust) through the far box: sensed on the way,
    # and its collision counts although the controller only learned of the box late
    x0 = np.zeros(12)
    x0[6] = 3.0
    plant = Plant(PlatformConfig(), PlantConfig(), 0.02, x0)
    ctrl, R = Recorder(), 1.5
    sensor = Sensor(WORLD, R)
    episode = fly(ctrl, plant, WORLD, 60, radius=0.1, sensor=sensor)
    assert ctrl.seen[0][0] == "prepare"
    positions = np.array([p for _, p, _ in ctrl.seen])
    for k, (_, p, given) in enumerate(ctrl.seen):
        # every obstacle given was inside p_j +- R at some call j <= k (never one not sensed yet) ...
        for box in given:
            assert any(box.overlaps(Box.around(q, R)) for q in positions[: k + 1])
        # ... and every obstacle inside the current cube is given
        assert WORLD.overlapping(Box.around(p, R)).sum() <= len(given)
        assert not any(box.overlaps(WORLD[2]) for box in given)  # never within range
    sizes = [len(g) for _, _, g in ctrl.seen]
    assert sizes[0] == 1 and sizes[-1] == 2 and sizes == sorted(sizes)
    assert ctrl.seen[1][2] is ctrl.seen[0][2]  # identical between steps while nothing new is sensed
    clearance = np.array([r.clearance for r in episode])
    assert clearance.min() < 0  # flew through the far box: the plant and the check use the true obstacles


def test_without_a_sensor_the_controller_gets_the_world_itself():
    ctrl = Recorder()
    fly(ctrl, Plant(PlatformConfig(), PlantConfig(), 0.02, np.zeros(12)), WORLD, 3)
    assert all(g is WORLD for _, _, g in ctrl.seen)
