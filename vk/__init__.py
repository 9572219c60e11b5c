"""vk: safe flight by learned viability kernels (viability-kernel MPC for a tilted hexarotor)."""

from vk.boxes import FACES, Box, ObstacleSet, b_from_box, box_from_b, reexpress_b
from vk.config import ConfigError, PlatformConfig, ScenarioConfig, load_platform, load_scenario
from vk.dynamics import RigidBodyModel, discretize, euler_rate_matrix, rk4, rotation
from vk.equilibria import hover_input, max_hover_tilt
from vk.platforms.hexarotor import allocation, allocation_closed_form, hexarotor_model
from vk.shrinking import GreedyBox, PositionInObstacleError, greedy_box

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
