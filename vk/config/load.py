"""One entry point, :func:`load` ``(kind, ref)``, for every kind of config under
``experiments/<kind>/`` (a preset name or the path of a YAML file), and the ``load_<kind>``
wrappers kept for callers.
"""

from __future__ import annotations

import os
from typing import Literal

from pydantic import BaseModel

from vk.config.base import ModelT
from vk.config.eval import EvalConfig
from vk.config.mpc import MpcConfig
from vk.config.plant import PlantConfig
from vk.config.platform import PlatformConfig
from vk.config.scenario import ScenarioConfig
from vk.config.source import load_model, preset_path
from vk.config.train import TrainConfig
from vk.config.vboc import VbocDatasetConfig

__all__ = [
    "KINDS",
    "Kind",
    "load",
    "load_config",
    "load_eval",
    "load_mpc",
    "load_plant",
    "load_platform",
    "load_scenario",
    "load_train",
    "load_vboc",
]

Kind = Literal["platform", "scenario", "vboc", "train", "mpc", "plant", "eval"]

KINDS: dict[str, type[BaseModel]] = {
    "platform": PlatformConfig,
    "scenario": ScenarioConfig,
    "vboc": VbocDatasetConfig,
    "train": TrainConfig,
    "mpc": MpcConfig,
    "plant": PlantConfig,
    "eval": EvalConfig,
}
"""The config class of each kind (the folder name under ``experiments/``)."""


def load(kind: Kind, ref: str | os.PathLike) -> BaseModel:
    """Load a config of one kind from a preset name or YAML path (see :data:`KINDS`)."""
    if kind not in KINDS:
        raise ValueError(f"unknown config kind {kind!r} (kinds: {', '.join(KINDS)})")
    return load_model(KINDS[kind], preset_path(kind, ref))


def load_config(cls: type[ModelT], ref: str | os.PathLike) -> ModelT:
    """Load a config of type ``cls`` from a preset name or YAML path."""
    kind = next((k for k, c in KINDS.items() if c is cls), cls.__name__.lower())
    return load_model(cls, preset_path(kind, ref))


def load_platform(ref: str | os.PathLike = "alpha-ted6r") -> PlatformConfig:
    """Load a platform preset (default: the paper's alpha-Ted6R) or YAML file."""
    return load("platform", ref)


def load_vboc(ref: str | os.PathLike = "quick") -> VbocDatasetConfig:
    """Load a VBOC dataset preset (``quick``, ``paper``) or YAML file."""
    return load("vboc", ref)


def load_train(ref: str | os.PathLike = "quick") -> TrainConfig:
    """Load a training sweep preset (``quick``, ``paper``) or YAML file."""
    return load("train", ref)


def load_mpc(ref: str | os.PathLike = "paper") -> MpcConfig:
    """Load an MPC preset (default: the paper's controller) or YAML file."""
    return load("mpc", ref)


def load_plant(ref: str | os.PathLike = "nominal") -> PlantConfig:
    """Load a plant preset (``nominal``, ``mismatch``) or YAML file."""
    return load("plant", ref)


def load_eval(ref: str | os.PathLike = "quick") -> EvalConfig:
    """Load an evaluation preset (``quick``, ``default``) or YAML file."""
    return load("eval", ref)


def load_scenario(ref: str | os.PathLike = "paper") -> ScenarioConfig:
    """Load a scenario preset (default: the paper's flight) or YAML file."""
    return load("scenario", ref)
