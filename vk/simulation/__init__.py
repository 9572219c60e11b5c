"""Simulation (paper Sec. V-A): the true vehicle (plant), the closed loop and the episode metrics."""

from vk.simulation.loop import Controller, Episode, StepInfo, StepRecord, closed_loop, fly, trajectory_frame
from vk.simulation.plant import STATE_COLUMNS, Plant, path_clearance, replace_platform

__all__ = [
    "STATE_COLUMNS",
    "Controller",
    "Episode",
    "Plant",
    "StepInfo",
    "StepRecord",
    "closed_loop",
    "fly",
    "path_clearance",
    "replace_platform",
    "trajectory_frame",
]
