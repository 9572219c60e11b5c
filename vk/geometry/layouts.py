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
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from pydantic import model_validator

from vk.config import ConfigError, Frozen, ObstacleSpec, validate
from vk.config.base import Position
from vk.config.source import read_json_list
from vk.files import atomic_write_text
from vk.geometry.boxes import ObstacleSet

__all__ = [
    "Layout",
    "load_layouts",
    "load_obstacles",
    "read_obstacles_json",
    "write_layouts",
    "write_obstacles",
]


class Layout(Frozen):
    """One scene: a start position, a goal position and obstacles.

    Optional: ``family`` (the generator that made it) and ``reachable`` (False when the goal
    is known to be unreachable, e.g. a gap narrower than the vehicle; None: not known).
    """

    name: str
    start: Position
    goal: Position
    obstacles: tuple[ObstacleSpec, ...] = ()
    family: str | None = None
    reachable: bool | None = None

    @model_validator(mode="after")
    def _points_free(self) -> Layout:
        obs = self.obstacle_set()
        for what, point in (("start", self.start), ("goal", self.goal)):
            hit = obs.containing(point) if len(obs) else []
            for i, inside in enumerate(hit):
                if inside:
                    raise ValueError(f"{what} {list(point)} lies inside obstacles[{i}]")
        return self

    def obstacle_set(self) -> ObstacleSet:
        return ObstacleSet.from_specs(self.obstacles)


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
        obs = lay.obstacle_set()
        if safety_radius > 0 and len(obs):
            for what, point in (("start", lay.start), ("goal", lay.goal)):
                c = obs.clearance(point, safety_radius)
                j = int(c.argmin())
                if c[j] < 0:
                    errors.append(
                        (f"[{i}].{what}", f"the r-sphere (r = {safety_radius} m) at the {what} overlaps obstacles[{j}]")
                    )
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
