"""One entry point, :func:`load` ``(kind, ref)``, for every kind of config under
``experiments/<kind>/`` (a preset name or the path of a YAML file), and the ``load_<kind>``
wrappers kept for callers.

A plant may also be given inline (:func:`plant_from_spec`): ``<base>+<field>=<value>[+...]``, a plant preset
or YAML file with some fields changed (``mismatch+input_delay=1``, ``nominal+wind_x=2``), or a bare
``<field>=<value>[+...]``, which means ``nominal+...``.  The config's ``name`` is the spec as written.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Literal

from pydantic import BaseModel

from vk.config.base import ConfigError, ModelT, check_problems, validate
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
    "is_plant_spec",
    "load",
    "load_config",
    "load_eval",
    "load_mpc",
    "load_plant",
    "load_platform",
    "load_scenario",
    "load_train",
    "load_vboc",
    "plant_from_spec",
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
    if kind == "plant" and is_plant_spec(ref):
        return plant_from_spec(str(ref))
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
    """Load a plant preset (``nominal``, ``mismatch``), a YAML file or an inline spec (:func:`plant_from_spec`:
    ``mismatch+input_delay=1``, ``wind_x=2``)."""
    return load("plant", ref)


#: Base of a bare inline plant spec (``wind_x=2`` is ``nominal+wind_x=2``).
PLANT_SPEC_BASE = "nominal"


def is_plant_spec(ref: str | os.PathLike) -> bool:
    """Whether ``ref`` is an inline plant spec (holds ``=`` or ``+`` and names no existing file or ``*.yaml``)."""
    text = str(ref)
    return ("=" in text or "+" in text) and not text.endswith((".yaml", ".yml")) and not Path(text).exists()


def plant_from_spec(spec: str) -> PlantConfig:
    """The plant of an inline spec: ``<base>+<field>=<value>[+<field>=<value>...]``, the plant ``<base>`` (a
    preset name or YAML file) with those fields changed, or ``<field>=<value>[+...]`` (base ``nominal``).

    Values are numbers (an integer for integer fields such as ``input_delay``); the result is validated as a
    :class:`PlantConfig` (ranges included) and named ``spec``.  A bad spec is a :class:`ConfigError` naming the
    field and the reason: an unknown field, a value that is not a number, one given twice, one out of range.
    """
    parts = spec.split("+")
    base = PLANT_SPEC_BASE if "=" in parts[0] else parts.pop(0).strip()
    if not base or not parts:
        raise ConfigError(spec, [("", "expected <base>+<field>=<value>[+...] or <field>=<value>[+...]")])
    fields = PlantConfig.model_fields
    changes: dict[str, object] = {}
    errors: list[tuple[str, str]] = []
    for part in parts:
        field, sep, text = (x.strip() for x in part.partition("="))
        if not sep or not field:
            errors.append((part or "<empty>", "expected <field>=<value>"))
        elif field == "name":
            errors.append((field, "an inline plant is named by its spec; name cannot be set"))
        elif field not in fields:
            known = ", ".join(f for f in fields if f != "name")
            errors.append((field, f"unknown field (fields: {known})"))
        elif field in changes:
            errors.append((field, "given twice"))
        else:
            integer = fields[field].annotation is int
            try:
                value = int(text) if integer else float(text)
            except ValueError:
                errors.append((field, f"not {'an integer' if integer else 'a number'} (got {text!r})"))
                continue
            if not integer and not math.isfinite(value):
                errors.append((field, f"not a finite number (got {text!r})"))
                continue
            changes[field] = value
    if errors:
        raise ConfigError(spec, errors)
    try:
        start = load_model(PlantConfig, preset_path("plant", base))
    except ConfigError as exc:
        raise ConfigError(spec, [("base" + (f".{p}" if p else ""), r) for p, r in exc.errors]) from None
    cfg = validate(PlantConfig, start.model_dump() | changes | {"name": spec}, spec)
    if problems := check_problems(cfg):
        raise ConfigError(spec, problems)
    return cfg


def load_eval(ref: str | os.PathLike = "quick") -> EvalConfig:
    """Load an evaluation preset (``quick``, ``default``) or YAML file."""
    return load("eval", ref)


def load_scenario(ref: str | os.PathLike = "paper") -> ScenarioConfig:
    """Load a scenario preset (default: the paper's flight) or YAML file."""
    return load("scenario", ref)
