"""vk: safe flight by learned viability kernels (viability-kernel MPC for a tilted hexarotor)."""

from vk.config import ConfigError, PlatformConfig, ScenarioConfig, load_platform, load_scenario
from vk.geometry.boxes import FACES, Box, ObstacleSet, b_from_box, box_from_b, reexpress_b
from vk.geometry.shrinking import GreedyBox, PositionInObstacleError, greedy_box
from vk.model.dynamics import RigidBodyModel, discretize, euler_rate_matrix, rk4, rotation
from vk.model.equilibria import hover_input, max_hover_tilt
from vk.model.hexarotor import allocation, allocation_closed_form, hexarotor_model

__version__ = "0.1.0"

__all__ = [
    "FACES",
    "Box",
    "ConfigError",
    "GreedyBox",
    "ObstacleSet",
    "PlatformConfig",
    "PositionInObstacleError",
    "RigidBodyModel",
    "ScenarioConfig",
    "allocation",
    "allocation_closed_form",
    "b_from_box",
    "box_from_b",
    "discretize",
    "euler_rate_matrix",
    "greedy_box",
    "hexarotor_model",
    "hover_input",
    "load_platform",
    "load_scenario",
    "max_hover_tilt",
    "reexpress_b",
    "rk4",
    "rotation",
]
