"""Simulation (paper Sec. V-A): the true vehicle (plant), the closed loop, range-limited sensing and the episode
metrics."""

from vk.simulation.loop import Controller, Episode, StepInfo, StepRecord, fly, trajectory_frame
from vk.simulation.plant import STATE_COLUMNS, Plant, path_clearance, replace_platform
from vk.simulation.sensing import Sensor, check_sensing

__all__ = [
    "STATE_COLUMNS",
    "Controller",
    "Episode",
    "Plant",
    "Sensor",
    "StepInfo",
    "StepRecord",
    "check_sensing",
    "fly",
    "path_clearance",
    "replace_platform",
    "trajectory_frame",
]
