"""Obstacle and layout files (JSON), validated on load.

Obstacles file: a JSON list of ``{"center": [x, y, z], "size": [lx, ly, lz]}``
(metres, full side lengths, every size > 0).

Layout file: a JSON list of ``{"name", "start", "goal", "obstacles"}`` (optionally
``"family"`` and ``"reachable"``) where
``start`` and ``goal`` are positions [x, y, z] (the vehicle starts at rest, level)
and ``obstacles`` is a list as in an obstacles file.  A layout file holds at least
one layout; names are unique; the r-sphere at ``start`` and at ``goal`` must be clear
of every obstacle (a goal whose sphere touches one can never be reached).  Every
problem of a file is reported at once.

**Moving obstacles** (docs/formats.md).  An obstacle may carry ``velocity`` or ``path``
(:class:`vk.config.scenario.ObstacleSpec`); the checks of start and goal above are made where the obstacles are
at t = 0 (the start of the flight).  A moving obstacle may pass over the goal later (the vehicle then has to
wait or dodge); it is not refused.  A layout may carry ``workspace: {lo, hi}``, the box the vehicle must stay in:
start and goal inside it (with the r-sphere when a safety radius is given).  It enters the world as six static
slabs of thickness :data:`WALL_THICKNESS_M` around the box (:meth:`Layout.obstacle_set`), so the greedy box,
the clearance and the collisions see it with no code of their own; the layout's ``obstacles`` stay the listed
ones (``Layout.obstacle_set(walls=False)``, the figures).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import model_serializer, model_validator

from vk.config import ConfigError, Frozen, ObstacleSpec, validate
from vk.config.base import Position, field_errors
from vk.config.source import read_json_list
from vk.files import atomic_write_text
from vk.geometry.boxes import ObstacleSet

__all__ = [
    "WALL_THICKNESS_M",
    "Layout",
    "Workspace",
    "at_obstacle_speed",
    "load_layouts",
    "load_obstacles",
    "read_obstacles_json",
    "write_layouts",
    "write_obstacles",
]


#: m: the thickness of the static slabs that close a layout's workspace (any thickness > 0 closes it; 1 m keeps
#: the clearance of a centre that has left it a plain depth)
WALL_THICKNESS_M = 1.0


class Workspace(Frozen):
    """The box ``lo <= p <= hi`` (m) the vehicle must stay in; ``lo < hi`` on every axis."""

    lo: Position
    hi: Position

    @model_validator(mode="after")
    def _ordered(self) -> Workspace:
        bad = [(("hi", a), f"hi must be > lo on every axis: hi[{a}] = {h:g} <= lo[{a}] = {lo:g}", h)
               for a, (lo, h) in enumerate(zip(self.lo, self.hi, strict=True)) if not h > lo]  # fmt: skip
        if bad:
            field_errors(type(self).__name__, bad[:1])
        return self

    def walls(self, thickness: float = WALL_THICKNESS_M) -> list[tuple[np.ndarray, np.ndarray]]:
        """The six slabs (lo, hi) around the box, each ``thickness`` thick and overlapping at the edges."""
        lo, hi = np.array(self.lo, dtype=float), np.array(self.hi, dtype=float)
        out = []
        for a in range(3):
            for side in (0, 1):
                slo, shi = lo - thickness, hi + thickness
                if side == 0:
                    slo[a], shi[a] = lo[a] - thickness, lo[a]
                else:
                    slo[a], shi[a] = hi[a], hi[a] + thickness
                out.append((slo, shi))
        return out

    def margin(self, p) -> float:
        """How far ``p`` is inside the box (its smallest distance to a face; < 0 outside)."""
        p = np.asarray(p, dtype=float)
        return float(np.minimum(p - np.array(self.lo), np.array(self.hi) - p).min())


class Layout(Frozen):
    """One scene: a start position, a goal position and obstacles.

    Optional: ``family`` (the generator that made it), ``reachable`` (False when the goal
    is known to be unreachable, e.g. a gap narrower than the vehicle; None: not known) and
    ``workspace`` (the box the vehicle must stay in, closed by static slabs: the module docstring).
    Obstacles may move (``velocity``, ``path``); start and goal are checked at t = 0.
    """

    name: str
    start: Position
    goal: Position
    obstacles: tuple[ObstacleSpec, ...] = ()
    family: str | None = None
    reachable: bool | None = None
    workspace: Workspace | None = None

    @model_validator(mode="after")
    def _points_free(self) -> Layout:
        if self.workspace is not None:
            for what, point in (("start", self.start), ("goal", self.goal)):
                if self.workspace.margin(point) < 0:
                    field_errors(type(self).__name__, [((what,), f"{what} {list(point)} lies outside the workspace "
                                                        f"{list(self.workspace.lo)} .. {list(self.workspace.hi)}",
                                                        list(point))])  # fmt: skip
        obs = self.obstacle_set(walls=False)
        for what, point in (("start", self.start), ("goal", self.goal)):
            hit = obs.containing(point) if len(obs) else []
            for i, inside in enumerate(hit):
                if inside:
                    raise ValueError(f"{what} {list(point)} lies inside obstacles[{i}] (at t = 0)")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict:
        data = handler(self)
        if isinstance(data, dict) and self.workspace is None:  # a layout without one dumps (and hashes) as before
            data.pop("workspace", None)
        return data

    @property
    def moving(self) -> bool:
        """Whether any of its obstacles moves."""
        return any(ob.moving for ob in self.obstacles)

    def obstacle_set(self, walls: bool = True) -> ObstacleSet:
        """The world at t = 0: the obstacles (moving ones with their motion) and, with ``walls``, the workspace's
        six static slabs after them (indices ``len(obstacles)`` on)."""
        if not walls or self.workspace is None:
            return ObstacleSet.from_specs(self.obstacles)
        slabs = [{"center": (a + b) / 2, "size": b - a} for a, b in self.workspace.walls()]
        return ObstacleSet.from_specs([*self.obstacles, *slabs])


def at_obstacle_speed(layout: Layout, speed: float | None) -> Layout:
    """``layout`` with every constant-velocity obstacle moving at ``speed`` m/s (the ``obstacle_speeds`` axis of an
    evaluation; None: the layout as it is).

    Each keeps its direction and its crossing: the point where its centre comes closest to the straight line from
    start to goal and the time it gets there (t_c >= 0; an obstacle moving along the line, or away from it, keeps
    its position at t = 0), so its centre at t = 0 becomes ``c(t_c) - speed * t_c * direction``.  Static obstacles
    and obstacles with a ``path`` are unchanged.  The result is validated as a layout (start and goal outside
    every obstacle at t = 0); the ``moving`` family keeps them clear at every speed up to the bound.
    """
    if speed is None or not layout.moving:
        return layout
    start, goal = np.array(layout.start, dtype=float), np.array(layout.goal, dtype=float)
    axis = goal - start
    u = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 0 else np.zeros(3)
    obstacles = []
    for ob in layout.obstacles:
        v = np.array(ob.velocity, dtype=float)
        if ob.path is not None or not v.any():
            obstacles.append(ob)
            continue
        c = np.array(ob.center, dtype=float)
        rel = c - start
        perp_c, perp_v = rel - np.dot(rel, u) * u, v - np.dot(v, u) * u
        denom = float(np.dot(perp_v, perp_v))
        t_c = max(0.0, -float(np.dot(perp_c, perp_v)) / denom) if denom > 1e-12 else 0.0
        new_v = v * (float(speed) / float(np.linalg.norm(v)))
        centre = c + v * t_c - new_v * t_c
        obstacles.append(ob.model_copy(update={"center": tuple(float(x) for x in centre),
                                               "velocity": tuple(float(x) for x in new_v)}))  # fmt: skip
    data = layout.model_dump(mode="json") | {"obstacles": [o.model_dump(mode="json") for o in obstacles]}
    return Layout.model_validate(data)


def read_obstacles_json(path: str | os.PathLike) -> list:
    """The raw list of an obstacles file (checked to be a list; entries validated by the caller)."""
    return read_json_list(path, "obstacles")


def load_obstacles(path: str | os.PathLike) -> ObstacleSet:
    """Read and validate an obstacles file."""
    return ObstacleSet.from_specs(_validate_list(ObstacleSpec, read_obstacles_json(path), path))


def _validate_list(cls: type[Frozen], data: list, path: str | os.PathLike) -> list:
    items, errors = [], []
    for i, entry in enumerate(data):
        try:
            items.append(validate(cls, entry, str(path)))
        except ConfigError as exc:
            errors += [(f"[{i}]" + (f".{p}" if p else ""), reason) for p, reason in exc.errors]
    if errors:
        raise ConfigError(str(path), errors)
    return items


def load_layouts(path: str | os.PathLike, safety_radius: float = 0.0) -> list[Layout]:
    """Read and validate a layout file; every problem is reported at once.

    With ``safety_radius`` r > 0 the r-sphere at every start and every goal must also be
    clear of every obstacle (an episode could not start collision-free, or never succeed).
    """
    data = read_json_list(path, "layouts")
    if not data:
        raise ConfigError(str(path), [("", "holds no layouts: give at least one")])
    errors: list[tuple[str, str]] = []
    seen: dict[str, int] = {}
    layouts = []
    for i, entry in enumerate(data):
        name = entry.get("name") if isinstance(entry, dict) else None
        if isinstance(name, str):
            if name in seen:
                errors.append((f"[{i}].name", f"duplicate name {name!r} (also [{seen[name]}])"))
            seen.setdefault(name, i)
        try:
            lay = validate(Layout, entry, str(path))
        except ConfigError as exc:
            errors += [(f"[{i}]" + (f".{p}" if p else ""), reason) for p, reason in exc.errors]
            continue
        layouts.append(lay)
        obs = lay.obstacle_set(walls=False)
        if safety_radius > 0 and len(obs):
            for what, point in (("start", lay.start), ("goal", lay.goal)):
                c = obs.clearance(point, safety_radius)
                j = int(c.argmin())
                if c[j] < 0:
                    errors.append(
                        (f"[{i}].{what}", f"the r-sphere (r = {safety_radius} m) at the {what} overlaps obstacles[{j}]"
                         + (" at t = 0" if lay.moving else ""))
                    )  # fmt: skip
        if safety_radius > 0 and lay.workspace is not None:
            for what, point in (("start", lay.start), ("goal", lay.goal)):
                if lay.workspace.margin(point) < safety_radius:
                    errors.append((f"[{i}].{what}", f"the r-sphere (r = {safety_radius} m) at the {what} leaves the "
                                                    "workspace"))  # fmt: skip
    if errors:
        raise ConfigError(str(path), errors)
    return layouts


def _write_json(path: str | os.PathLike, data: Any, overwrite: bool) -> Path:
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def write_obstacles(path: str | os.PathLike, obstacles: ObstacleSet, overwrite: bool = False) -> Path:
    """Write an obstacles file (atomic; refuses to replace an existing file unless asked)."""
    data = [{"center": b.center.tolist(), "size": b.size.tolist()} for b in obstacles]
    return _write_json(path, data, overwrite)


def write_layouts(path: str | os.PathLike, layouts: list[Layout], overwrite: bool = False) -> Path:
    """Write a layout file (atomic; refuses to replace an existing file unless asked)."""
    return _write_json(path, [lay.model_dump(mode="json", exclude_none=True) for lay in layouts], overwrite)
