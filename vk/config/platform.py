"""The platform: a star-shaped tilted multirotor (``experiments/platform/``; paper Sec. II, the
alpha-Ted6R), and :data:`PlatformRef`, the type of a ``platform:`` field in other configs.

A platform file, or a ``platform:`` mapping in another file, gives every field or names the
platform it changes with ``extends: <preset or file>`` (a file relative to the one naming it);
the ``extends`` chain is followed here, by :class:`PlatformConfig`'s validator, with the base
folder of the validation context.  A ``platform:`` string is a preset name or a file, loaded
(and checked) as a platform file of its own.

The physics checks of a platform (:func:`vk.model.hexarotor.platform_problems`) need the model,
which this package does not import: :mod:`vk.model.hexarotor` registers them with
:func:`vk.config.base.register_check` when it is imported.  ``vk/__init__.py`` imports
``vk.model.hexarotor``, and Python runs ``vk/__init__.py`` before any ``vk.config`` module, so
the check is registered before any config can be loaded.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import BeforeValidator, Field, ValidationError, ValidationInfo, field_validator, model_validator

from vk.config.base import ConfigError, Frozen, PosReal, PosVec3, context_base, raise_errors
from vk.config.source import is_file_ref, load_model, preset_path, read_yaml

__all__ = ["PlatformConfig", "PlatformRef"]


class PlatformConfig(Frozen):
    """A star-shaped tilted multirotor (defaults: the paper's alpha-Ted6R).

    Units: kg, kg m^2, m, Hz^2 (squared spin rates), N/Hz^2, N m/Hz^2, deg, m/s^2.
    A platform *file* (or a ``platform:`` mapping in another config) gives every field, or
    names the platform it changes with ``extends: <preset or file>`` and gives only what
    differs; ``extends`` is kept for display and is not part of any config hash.  Loading
    also checks the physics (:func:`vk.model.hexarotor.platform_problems`).
    """

    name: str = "alpha-ted6r"
    extends: str | None = Field(default=None, exclude=True)
    mass: PosReal = 3.5
    inertia: PosVec3 = (0.155, 0.147, 0.251)
    arm_length: PosReal = 0.385
    propeller_radius: PosReal = 0.172
    safety_radius: PosReal = 0.557
    n_rotors: Annotated[int, Field(strict=True, ge=4, le=12)] = 6
    u_max: PosReal = 108.0**2
    thrust_coefficient: PosReal = 1.5e-3
    torque_coefficient: PosReal = 4.59e-5
    tilt_deg: Annotated[float, Field(strict=True, ge=0, lt=90)] = 20.0
    gravity: PosReal = 9.81
    attitude_max_deg: Annotated[float, Field(strict=True, gt=0, lt=90)] = 60.0

    @model_validator(mode="wrap")
    @classmethod
    def _complete(cls, data: Any, handler, info: ValidationInfo) -> PlatformConfig:
        """In a file (a validation context is given): follow ``extends``, or require every field."""
        if not isinstance(data, dict) or not isinstance(info.context, dict):
            return handler(data)
        seen = tuple(info.context.get("seen", ()))
        data, problems = _platform_mapping(data, context_base(info) or Path(), seen)
        if not problems:
            return handler(data)
        try:
            handler(data)
        except ValidationError as exc:
            raise_errors(cls.__name__, problems, data, exc)
        raise_errors(cls.__name__, problems, data)

    @field_validator("n_rotors")
    @classmethod
    def _even(cls, n: int) -> int:
        if n % 2:
            raise ValueError("must be even (adjacent rotors tilt and spin in opposite directions)")
        return n

    @property
    def tilt(self) -> float:
        """Tilt angle alpha in radians."""
        return math.radians(self.tilt_deg)

    @property
    def attitude_max(self) -> float:
        """Roll/pitch bound in radians."""
        return math.radians(self.attitude_max_deg)


_PLATFORM_FIELDS = [f for f in PlatformConfig.model_fields if f != "extends"]


def _loc(path: str) -> tuple:
    return (path,) if path else ()


def _platform_mapping(data: dict, base: Path, seen: tuple[Path, ...] = ()) -> tuple[dict, list[tuple[tuple, str]]]:
    """A platform mapping with its ``extends`` base merged in, and the fields it lacks.

    Returns ``(data, errors)``: errors are ``(loc, reason)`` pairs (locations inside the mapping)
    for missing fields (a mapping without ``extends`` must give them all) or a base that cannot
    be loaded.  ``seen``: the platform files on the way (a file met twice is a cycle).
    """
    if "extends" not in data:
        missing = [f for f in _PLATFORM_FIELDS if f not in data]
        if not missing:
            return data, []
        reason = (
            f"missing fields {', '.join(missing)}: a platform gives every field, "
            "or names the platform it changes with `extends: alpha-ted6r` (a preset or a YAML file)"
        )
        return data, [((), reason)]
    ref = data["extends"]
    if not isinstance(ref, str) or not ref:
        return data, [(("extends",), f"must be a platform preset name or YAML file, got {ref!r}")]
    path = (base / ref) if is_file_ref(ref) and not Path(ref).is_absolute() else Path(ref)
    try:
        path = preset_path("platform", path if is_file_ref(ref) else ref).resolve()
        if path in seen:
            chain = " -> ".join(p.name for p in (*seen, path))
            return data, [(("extends",), f"platforms extend each other in a circle: {chain}")]
        raw = read_yaml(path)
        if not isinstance(raw, dict):
            return data, [(("extends",), f"{path}: top level must be a mapping")]
        parent, errors = _platform_mapping(raw, path.parent, (*seen, path))
        if errors:
            return data, [(("extends",), f"{path}: {'.'.join(loc)}: {r}") for loc, r in errors]
    except ConfigError as exc:
        return data, [(("extends",), "; ".join(f"{p or exc.source}: {r}" for p, r in exc.errors))]
    merged = {k: v for k, v in parent.items() if k != "extends"} | data
    return merged, []


def _platform_ref(value: Any, info: ValidationInfo) -> Any:
    """A platform given by preset name or path is loaded (a path relative to the file naming it)."""
    if not isinstance(value, str):
        return value
    base = context_base(info)
    if base is not None and is_file_ref(value):
        value = str(base / value)
    return load_model(PlatformConfig, preset_path("platform", value))


PlatformRef = Annotated[PlatformConfig, BeforeValidator(_platform_ref)]
"""A ``platform:`` field: a preset name, a platform file or a mapping (see :class:`PlatformConfig`)."""
