"""The flight scenario (``experiments/scenario/``): start, target pose, duration, obstacles, the
greedy box (paper Sec. IV-A) and what counts as success (also used by evaluations).

``obstacles`` is a list or the path of an obstacles JSON file, read relative to the YAML file
that names it (the base folder of the validation context).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, ValidationInfo, model_validator

from vk.config.base import (
    MAX_COORDINATE_M,
    MAX_SIZE_M,
    ConfigError,
    Coordinate,
    Frozen,
    Position,
    PosReal,
    Real,
    Size,
    Size3,
    context_base,
    field_errors,
    reference_error,
)
from vk.config.platform import PlatformConfig, PlatformRef
from vk.config.source import read_json_list

__all__ = ["BoxConfig", "ObstacleSpec", "Obstacles", "ScenarioConfig", "SuccessConfig"]


class ObstacleSpec(Frozen):
    """An axis-aligned box obstacle: centre and full side lengths, metres (|coordinate| <= MAX_COORDINATE_M =
    1e4 m, sizes in (0, MAX_SIZE_M = 1e4] m)."""

    center: Annotated[
        Position, Field(description=f"the centre [x, y, z], m; every |coordinate| <= {MAX_COORDINATE_M:g} m")
    ]
    size: Annotated[Size3, Field(description=f"full side lengths [lx, ly, lz], m; each in (0, {MAX_SIZE_M:g}] m")]


def _obstacles_file(value: Any, info: ValidationInfo) -> Any:
    """An obstacles file named by path is read (relative to the file naming it); its entries validate here."""
    if not isinstance(value, str):
        return value
    path = (context_base(info) or Path()) / value
    try:
        return read_json_list(path, "obstacles")
    except ConfigError as exc:
        raise reference_error(str(exc)) from None


Obstacles = Annotated[tuple[ObstacleSpec, ...], BeforeValidator(_obstacles_file)]
"""Obstacles given inline or as the path of an obstacles JSON file (a list of :class:`ObstacleSpec`)."""


class BoxConfig(Frozen):
    """Greedy obstacle-free box settings (:mod:`vk.geometry.shrinking`).

    ``half_width``: the initial box is p0 +- half_width (scalar or per axis), m.
    ``method``: ``robust`` (default, vk's fixes) or ``paper`` (Sec. IV-A as written).
    ``shape``: what the box keeps free.  ``sphere`` (default): every centre in the box eroded by r
    keeps the vehicle's r-sphere clear of obstacles (exact near edges and corners, where the cube is
    stricter: a start 0.1 m sphere-clear of an edge can take off); the box itself may then overlap an
    obstacle's edge or corner.  ``cube`` (the paper): the box itself is obstacle-free, so the cube p +- r
    of every centre is.
    """

    half_width: Annotated[
        Size | Size3,
        Field(description=f"the initial box p0 +- half_width (scalar or per axis), m; in (0, {MAX_SIZE_M:g}] m"),
    ] = 2.0
    method: Literal["robust", "paper"] = "robust"
    shape: Literal["sphere", "cube"] = "sphere"


class SuccessConfig(Frozen):
    """The one definition of success, for flights and evaluations (:func:`vk.simulation.metrics.at_goal` applies it).

    A flight or episode succeeds when its final state is within ``position`` m of the goal
    position and its twist norm ``||[v; omega]||`` is at most ``speed`` (m/s and rad/s mixed).
    The defaults are what the evaluations were measured with; the paper's flight ends far
    inside them (final error ~2e-5 m, at rest).
    """

    position: PosReal = 0.2
    speed: PosReal = 0.5


class ScenarioConfig(Frozen):
    """A flight scenario: start at rest at ``start``, reach pose ``target``.

    ``target`` is the pose xi_r = (p, eta) with eta in radians; ``duration`` in s.
    ``obstacles`` is a list of obstacles or the path of an obstacles JSON file
    (relative to the YAML file that names it).  ``success``: when the flight counts as
    having reached the target (:class:`SuccessConfig`, the same default as evaluations).
    """

    name: str
    platform: PlatformRef = PlatformConfig()
    start: Annotated[
        Position, Field(description=f"the start position [x, y, z], m; every |coordinate| <= {MAX_COORDINATE_M:g} m")
    ] = (0.0, 0.0, 0.0)
    target: Annotated[
        tuple[Coordinate, Coordinate, Coordinate, Real, Real, Real],
        Field(description=f"the target pose (p, eta): p in m (|coordinate| <= {MAX_COORDINATE_M:g}), eta in rad"),
    ]
    duration: PosReal = 5.0
    obstacles: Obstacles = ()
    box: BoxConfig = BoxConfig()
    success: SuccessConfig = SuccessConfig()

    @model_validator(mode="after")
    def _start_free(self) -> ScenarioConfig:
        for i, ob in enumerate(self.obstacles):
            inside = all(abs(s - c) <= h / 2 for s, c, h in zip(self.start, ob.center, ob.size, strict=True))
            if inside:  # named by its field: a --set of it says which option
                reason = f"start {list(self.start)} lies inside obstacles[{i}]"
                field_errors(type(self).__name__, [(("start",), reason, self.start)])
        return self
