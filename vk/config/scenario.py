"""The flight scenario (``experiments/scenario/``): start, target pose, duration, obstacles, the
greedy box (paper Sec. IV-A) and what counts as success (also used by evaluations).

``obstacles`` is a list or the path of an obstacles JSON file, read relative to the YAML file
that names it (the base folder of the validation context).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, ValidationInfo, model_serializer, model_validator

from vk.config.base import (
    MAX_COORDINATE_M,
    MAX_OBSTACLE_SPEED_MPS,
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

__all__ = ["BoxConfig", "ObstaclePath", "ObstacleSpec", "Obstacles", "ScenarioConfig", "SuccessConfig"]

#: m: two path points closer than this are the same point (the path's first point and the obstacle's centre)
PATH_TOL_M = 1e-9


class ObstaclePath(Frozen):
    """A piecewise-linear path of an obstacle's centre: ``points`` (at least 2) reached at ``times`` (s from the
    start of the flight; the first 0, strictly increasing), or at a constant ``speed`` (m/s) along the polyline
    (give exactly one of ``times`` and ``speed``).  Before the first time the centre is at the first point, after
    the last time it stays at the last point.  Every segment's speed is at most MAX_OBSTACLE_SPEED_MPS."""

    points: Annotated[
        tuple[Position, ...],
        Field(min_length=2, description="the waypoints of the centre [[x, y, z], ...], m (at least 2)"),
    ]
    times: Annotated[
        tuple[Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)], ...] | None,
        Field(description="s from the start of the flight at which each point is reached: 0 first, increasing"),
    ] = None
    speed: Annotated[
        float | None,
        Field(strict=True, gt=0, le=MAX_OBSTACLE_SPEED_MPS, allow_inf_nan=False,
              description=f"m/s along the polyline, in (0, {MAX_OBSTACLE_SPEED_MPS:g}] (instead of times)"),
    ] = None  # fmt: skip

    @model_validator(mode="after")
    def _timing(self) -> ObstaclePath:
        problems: list[tuple[tuple, str, Any]] = []
        if (self.times is None) == (self.speed is None):
            problems.append((("times",), "give exactly one of times and speed", self.times))
        elif self.times is not None:
            t = self.times
            if len(t) != len(self.points):
                problems.append((("times",), f"has {len(t)} entries for {len(self.points)} points", list(t)))
            elif t[0] != 0:
                problems.append((("times", 0), f"the path starts at t = 0, got {t[0]:g}", t[0]))
            else:
                for i in range(1, len(t)):
                    if not t[i] > t[i - 1]:
                        why = (f"times must increase: t[{i}] = {t[i]:g} <= t[{i - 1}] = {t[i - 1]:g} (the path "
                               "would jump)")  # fmt: skip
                        problems.append((("times", i), why, t[i]))
                        break
                    v = math.dist(self.points[i], self.points[i - 1]) / (t[i] - t[i - 1])
                    if v > MAX_OBSTACLE_SPEED_MPS:
                        why = (f"segment {i - 1} -> {i} is flown at {v:.4g} m/s, above the bound "
                               f"MAX_OBSTACLE_SPEED_MPS = {MAX_OBSTACLE_SPEED_MPS:g} m/s")  # fmt: skip
                        problems.append((("times", i), why, t[i]))
                        break
        if not problems and self.speed is not None and self.length() == 0:
            problems.append((("points",), "every point is the same: a path with a speed must move", None))
        if problems:
            field_errors(type(self).__name__, problems)
        return self

    def length(self) -> float:
        """The polyline's length, m."""
        return sum(math.dist(a, b) for a, b in zip(self.points, self.points[1:], strict=False))

    def knots(self) -> tuple[tuple[float, ...], tuple[Position, ...]]:
        """(times, points): the times at which the centre is at each point (from ``speed`` when given; a
        repeated point with a speed is passed through, no wait)."""
        if self.times is not None:
            return tuple(self.times), self.points
        times, points = [0.0], [self.points[0]]
        for a, b in zip(self.points, self.points[1:], strict=False):
            d = math.dist(a, b)
            if d > 0:
                times.append(times[-1] + d / self.speed)
                points.append(b)
        return tuple(times), tuple(points)


class ObstacleSpec(Frozen):
    """An axis-aligned box obstacle: centre and full side lengths, metres (|coordinate| <= MAX_COORDINATE_M =
    1e4 m, sizes in (0, MAX_SIZE_M = 1e4] m).

    A moving obstacle (docs/formats.md, "Moving obstacles"): ``velocity`` [vx, vy, vz] m/s, constant, so its centre
    at time t from the start of the flight is ``center + velocity * t`` (default 0: static; ``|velocity|`` at most
    MAX_OBSTACLE_SPEED_MPS = 10 m/s), or a piecewise-linear ``path`` (:class:`ObstaclePath`) that starts at
    ``center`` (not both).  Dumped without ``velocity`` / ``path`` when static, so static files and their hashes
    are unchanged.
    """

    center: Annotated[
        Position, Field(description=f"the centre [x, y, z], m; every |coordinate| <= {MAX_COORDINATE_M:g} m")
    ]
    size: Annotated[Size3, Field(description=f"full side lengths [lx, ly, lz], m; each in (0, {MAX_SIZE_M:g}] m")]
    velocity: Annotated[
        tuple[Real, Real, Real],
        Field(description=f"constant velocity [vx, vy, vz], m/s; |velocity| <= {MAX_OBSTACLE_SPEED_MPS:g} m/s"),
    ] = (0.0, 0.0, 0.0)
    path: ObstaclePath | None = None

    @model_validator(mode="after")
    def _motion(self) -> ObstacleSpec:
        problems: list[tuple[tuple, str, Any]] = []
        speed = math.hypot(*self.velocity)
        if speed > MAX_OBSTACLE_SPEED_MPS * (1 + 1e-12):  # (a velocity scaled to the bound may round above it)
            why = (f"speed |velocity| = {speed:.4g} m/s is above the bound MAX_OBSTACLE_SPEED_MPS = "
                   f"{MAX_OBSTACLE_SPEED_MPS:g} m/s")  # fmt: skip
            problems.append((("velocity",), why, list(self.velocity)))
        if self.path is not None:
            if any(self.velocity):
                problems.append((("path",), "give either a nonzero velocity or a path, not both", None))
            elif math.dist(self.path.points[0], self.center) > PATH_TOL_M:
                why = (f"the path must start at the centre {list(self.center)}: its first point "
                       f"{list(self.path.points[0])} would be a jump at t = 0")  # fmt: skip
                problems.append((("path", "points", 0), why, list(self.path.points[0])))
        if problems:
            field_errors(type(self).__name__, problems)
        return self

    @property
    def moving(self) -> bool:
        """Whether the obstacle moves (a nonzero velocity, or a path through more than one point)."""
        return any(self.velocity) or (self.path is not None and self.path.length() > 0)

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict:
        data = handler(self)
        if isinstance(data, dict):
            if not any(self.velocity):
                data.pop("velocity", None)
            if self.path is None:
                data.pop("path", None)
        return data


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
