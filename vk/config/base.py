"""The schema base of every config: :class:`Frozen`, :class:`ConfigError`, the common field types,
:func:`validate`, the base-folder context of file references and the registry of extra checks.

This module imports nothing else from vk: every config group module builds on it, and nothing
it needs lives above it.

**File references.** A config field that names another file (a platform file, an obstacles
file, a layout file) resolves it relative to the YAML file that names it.  The loader passes
that file's folder to pydantic as ``context={"base": folder}``; the field's validator reads it
with :func:`context_base` (no context, e.g. a config built in Python: relative to the cwd).

**Extra checks.** Some checks of a config need code that the config package must not import
(the physics of a platform needs :mod:`vk.model`).  That code registers them with
:func:`register_check`; the loader runs every check registered for the class of a loaded
config, or of any config nested in it, once the config has validated.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo
from pydantic_core import InitErrorDetails, PydanticCustomError

__all__ = [
    "MAX_COORDINATE_M",
    "MAX_OBSTACLE_SPEED_MPS",
    "MAX_SIZE_M",
    "REFERENCE_ERROR",
    "ConfigError",
    "Coordinate",
    "Fraction",
    "Frozen",
    "Name",
    "NonNegReal",
    "PosInt",
    "PosReal",
    "PosVec3",
    "Position",
    "Real",
    "Size",
    "Size3",
    "Vec6",
    "Weights12",
    "checks",
    "context_base",
    "reference_error",
    "register_check",
    "validate",
]

Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]
PosReal = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
NonNegReal = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
PosInt = Annotated[int, Field(strict=True, ge=1)]
Fraction = Annotated[float, Field(strict=True, ge=0, lt=1)]
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
PosVec3 = tuple[PosReal, PosReal, PosReal]

#: m: the bound on every coordinate of a position in a config or a layout / obstacles file (a start, a goal,
#: an obstacle's centre): |coordinate| <= 1e4 m, far beyond any flight and far inside the range where the
#: arithmetic of an episode stays finite; a value outside is refused with the file and the field named.
MAX_COORDINATE_M = 1e4
#: m: the bound on every size in a config or a layout / obstacles file (an obstacle's side lengths, the box's
#: half-width): sizes lie in (0, 1e4] m.
MAX_SIZE_M = 1e4
#: m/s: the bound on a moving obstacle's speed in a layout / obstacles file or a scenario (the norm of its
#: ``velocity``, every segment of its ``path``) and on an evaluation's ``obstacle_speeds``: 10 m/s, well above the
#: 0.5-2 m/s of the ``moving`` family and about what the hexarotor itself can fly; a faster one is refused with
#: the file and the field named.
MAX_OBSTACLE_SPEED_MPS = 10.0
Coordinate = Annotated[
    float,
    Field(
        strict=True,
        ge=-MAX_COORDINATE_M,
        le=MAX_COORDINATE_M,
        allow_inf_nan=False,
        description=f"a coordinate, m; |value| <= MAX_COORDINATE_M = {MAX_COORDINATE_M:g} m",
    ),
]
Size = Annotated[
    float,
    Field(
        strict=True,
        gt=0,
        le=MAX_SIZE_M,
        allow_inf_nan=False,
        description=f"a length, m; in (0, MAX_SIZE_M = {MAX_SIZE_M:g}] m",
    ),
]
Position = tuple[Coordinate, Coordinate, Coordinate]
"""A point [x, y, z], m, every coordinate within +-:data:`MAX_COORDINATE_M`."""
Size3 = tuple[Size, Size, Size]
"""Side lengths [lx, ly, lz], m, each in (0, :data:`MAX_SIZE_M`]."""
Vec6 = tuple[Real, Real, Real, Real, Real, Real]
Weights12 = tuple[
    NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal,
    NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal,
]  # fmt: skip


class ConfigError(ValueError):
    """A configuration could not be loaded.

    ``errors`` is a list of ``(field_path, reason)`` pairs; the message lists
    them all, prefixed by the source (file path or object name).
    """

    def __init__(self, source: str, errors: list[tuple[str, str]]):
        self.source = source
        self.errors = errors
        lines = [f"invalid configuration {source}:"]
        lines += [f"  {path or '<root>'}: {reason}" for path, reason in errors]
        super().__init__("\n".join(lines))


class Frozen(BaseModel):
    """Base of every config: immutable, unknown keys rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


ModelT = TypeVar("ModelT", bound=BaseModel)

# --- file references: the base folder and their errors --------------------------------------

REFERENCE_ERROR = "config_reference"
"""The pydantic error type of a file reference that cannot be followed (its reason is shown as is)."""


def context_base(info: ValidationInfo) -> Path | None:
    """The folder relative file references are resolved against (None: the cwd)."""
    context = info.context
    return context.get("base") if isinstance(context, dict) else None


def reference_error(reason: str) -> PydanticCustomError:
    """A validation error that shows ``reason`` as it is (no ``(got ...)``)."""
    return PydanticCustomError(REFERENCE_ERROR, "{reason}", {"reason": reason})


def raise_errors(title: str, errors: list[tuple[tuple, str]], data: Any, exc: ValidationError | None = None):
    """Raise ``errors`` (``(loc, reason)`` pairs, shown as they are) and those of ``exc`` as one error."""
    details = [InitErrorDetails(type=reference_error(reason), loc=loc, input=data) for loc, reason in errors]
    for err in exc.errors() if exc is not None else ():
        kind = PydanticCustomError(err["type"], "{reason}", {"reason": err["msg"]})
        details.append(InitErrorDetails(type=kind, loc=err["loc"], input=err.get("input")))
    raise ValidationError.from_exception_data(title, details)


def field_errors(title: str, errors: list[tuple[tuple, str, Any]]):
    """Raise ``(loc, reason, value)`` triples as one validation error, each at its field's path (a check of a
    model validator that concerns one field: its error names the field, and a ``--set`` of it the option)."""
    details = [InitErrorDetails(type=reference_error(reason), loc=loc, input=value) for loc, reason, value in errors]
    raise ValidationError.from_exception_data(title, details)


# --- extra checks -------------------------------------------------------------------------------

Check = Callable[[Any], list[tuple[str, str]]]
_CHECKS: dict[type, list[Check]] = {}


def register_check(cls: type[BaseModel], check: Check) -> None:
    """Run ``check(cfg)`` on every loaded config of type ``cls``; it returns ``(field, reason)`` pairs."""
    registered = _CHECKS.setdefault(cls, [])
    if check not in registered:
        registered.append(check)


def checks(cls: type) -> list[Check]:
    """The checks registered for ``cls``."""
    return list(_CHECKS.get(cls, ()))


def check_problems(cfg: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Problems the registered checks find in ``cfg`` and every config nested in it, with field paths."""
    problems = []
    if isinstance(cfg, BaseModel):
        for check in checks(type(cfg)):
            problems += [(f"{prefix}{field}", reason) for field, reason in check(cfg)]
        for name in type(cfg).model_fields:
            problems += check_problems(getattr(cfg, name), f"{prefix}{name}.")
    elif isinstance(cfg, tuple):
        for i, item in enumerate(cfg):
            problems += check_problems(item, f"{prefix}{i}.")
    return problems


# --- validation ---------------------------------------------------------------------------------


def validate(cls: type[ModelT], data: Any, source: str, context: dict | None = None) -> ModelT:
    """Validate plain data into ``cls``; failures become :class:`ConfigError`.

    ``context``: pydantic's validation context (the loader passes ``{"base": folder}``).
    """
    try:
        return cls.model_validate(data, context=context)
    except ValidationError as exc:
        errors = []
        for err in exc.errors():
            path = ".".join(str(p) for p in err["loc"])
            reason = err["msg"]
            if err["type"] not in ("missing", "extra_forbidden", REFERENCE_ERROR) and "input" in err:
                reason += f" (got {err['input']!r})"
            if err["type"] == "extra_forbidden":
                reason = "unknown key"
            errors.append((path, reason))
        raise ConfigError(source, errors) from None
