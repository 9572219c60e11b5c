"""Simulation (paper Sec. V-A): the true vehicle (plant), the closed loop and the episode metrics."""

from vk.simulation.loop import closed_loop
from vk.simulation.plant import STATE_COLUMNS, Plant, path_clearance, replace_platform

__all__ = ["STATE_COLUMNS", "Plant", "closed_loop", "path_clearance", "replace_platform"]
