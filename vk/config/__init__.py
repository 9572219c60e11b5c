"""Typed, frozen, validated configuration loaded from YAML.

Every problem in vk is described as data: a frozen pydantic model that rejects
unknown keys, wrong types and out-of-range values when it is loaded.  Errors
are raised as :class:`ConfigError`, which names the file, the dotted path of the
offending field and the reason.

Presets are YAML files under ``experiments/<kind>/<name>.yaml``; a reference to a
config is either such a preset name (``"paper"``) or a path to a YAML file.

One module per kind, mirroring ``experiments/<kind>/``: :mod:`~vk.config.platform`,
:mod:`~vk.config.scenario`, :mod:`~vk.config.vboc`, :mod:`~vk.config.train`,
:mod:`~vk.config.mpc`, :mod:`~vk.config.plant`, :mod:`~vk.config.eval`; the schema base in
:mod:`~vk.config.base`, presets and files in :mod:`~vk.config.source`, and
:func:`~vk.config.load.load` ``(kind, ref)``.  The package imports nothing else from vk; checks
that need the model are registered from outside (:func:`register_check`).
"""

from vk.config.base import (
    MAX_COORDINATE_M,
    MAX_SIZE_M,
    ConfigError,
    Coordinate,
    Fraction,
    Frozen,
    Name,
    NonNegReal,
    PosInt,
    Position,
    PosReal,
    PosVec3,
    Real,
    Size,
    Size3,
    Vec6,
    Weights12,
    register_check,
    validate,
)
from vk.config.eval import EvalConfig, LayoutFamilySpec, VariantSpec
from vk.config.load import (
    KINDS,
    load,
    load_config,
    load_eval,
    load_mpc,
    load_plant,
    load_platform,
    load_scenario,
    load_train,
    load_vboc,
)
from vk.config.mpc import AbortConfig, FeasibilityConfig, MpcConfig, SolverConfig, TerminalConfig, TubeConfig
from vk.config.plant import PlantConfig
from vk.config.platform import PlatformConfig, PlatformRef
from vk.config.route import RouteConfig
from vk.config.scenario import BoxConfig, ObstacleSpec, ScenarioConfig, SuccessConfig
from vk.config.source import preset_path, presets
from vk.config.train import (
    KernelArchConfig,
    KernelOptimConfig,
    KernelSplitConfig,
    MlflowConfig,
    SelectionConfig,
    TrainConfig,
    TrialConfig,
    TrialSpec,
)
from vk.config.vboc import VbocDatasetConfig, VbocOcpConfig, VbocSamplingConfig

__all__ = [
    "KINDS",
    "MAX_COORDINATE_M",
    "MAX_SIZE_M",
    "AbortConfig",
    "BoxConfig",
    "ConfigError",
    "Coordinate",
    "EvalConfig",
    "FeasibilityConfig",
    "Fraction",
    "Frozen",
    "KernelArchConfig",
    "KernelOptimConfig",
    "KernelSplitConfig",
    "LayoutFamilySpec",
    "MlflowConfig",
    "MpcConfig",
    "Name",
    "NonNegReal",
    "ObstacleSpec",
    "PlantConfig",
    "PlatformConfig",
    "PlatformRef",
    "PosInt",
    "PosReal",
    "PosVec3",
    "Position",
    "Real",
    "RouteConfig",
    "ScenarioConfig",
    "SelectionConfig",
    "Size",
    "Size3",
    "SolverConfig",
    "SuccessConfig",
    "TerminalConfig",
    "TrainConfig",
    "TrialConfig",
    "TrialSpec",
    "TubeConfig",
    "VariantSpec",
    "VbocDatasetConfig",
    "VbocOcpConfig",
    "VbocSamplingConfig",
    "Vec6",
    "Weights12",
    "load",
    "load_config",
    "load_eval",
    "load_mpc",
    "load_plant",
    "load_platform",
    "load_scenario",
    "load_train",
    "load_vboc",
    "preset_path",
    "presets",
    "register_check",
    "validate",
]
