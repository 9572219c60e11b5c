"""Seeded random obstacle layouts for a closed-loop evaluation of the MPC.

A layout is one flight: the vehicle starts at rest, level, at ``start`` and must reach ``goal``; obstacles are
axis-aligned boxes (centre, full side lengths), world z up, metres.  Layout ``i`` of a family is drawn from
``np.random.default_rng([seed, FAMILIES.index(family), i])`` alone, so it does not depend on ``count``, and is named
``f"{family}-{seed}-{i:03d}"``.  Start and goal keep the vehicle's r-sphere at least ``margin`` from every obstacle
(``ObstacleSet.clearance(p, r) >= margin``); a draw that does not is resampled, at most :data:`TRIES` times, then
RuntimeError.  Scenes stay within about 6 m, as the MPC flies 5 s with an obstacle-free box of at most +-2 m around
the vehicle.  The families and their parameters (keywords of :func:`generate_layouts`) are documented on the
``_paper_like``, ``_clutter``, ``_gap``, ``_ceiling`` and ``_moving`` functions below.

``moving`` (issue 26): obstacles that cross the straight line from start to goal at constant velocities
(``ObstacleSpec.velocity``), timed to cross it about where a vehicle cruising at ``cruise`` m/s would be then;
start and goal are clear at t = 0 whatever speed an evaluation's ``obstacle_speeds`` axis gives them
(:func:`vk.geometry.layouts.at_obstacle_speed`).  The ``gap`` family keeps its four wall boxes (no ``workspace``):
closing it with a workspace would change the greedy box near the wall's outer edges and so the existing gap
layouts' outcomes.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vk.config import ObstacleSpec
from vk.config.base import MAX_OBSTACLE_SPEED_MPS
from vk.geometry.boxes import ObstacleSet
from vk.geometry.layouts import Layout

__all__ = ["FAMILIES", "PAPER_GOAL", "TRIES", "generate_family_set", "generate_layouts"]

FAMILIES = ("paper-like", "clutter", "gap", "ceiling", "moving")
TRIES = 200  # rejection-sampling budget per drawn item (an obstacle, a start, a goal)
PAPER_GOAL = (2.0, 0.0, 4.0)
WALL_Y, WALL_Z, WALL_THICKNESS = (-3.0, 3.0), (-1.0, 5.0), 0.3
SLAB_THICKNESS = 0.3

BoxCS = tuple[np.ndarray, ...]  # (centre, full side lengths[, velocity]): the centre where it is at t = 0


@dataclass
class _Draw:
    """The random stream of one layout and the clearance test its start and goal must pass."""

    rng: np.random.Generator
    r: float
    margin: float
    where: str

    def free(self, p: np.ndarray, boxes: list[BoxCS]) -> bool:
        """The r-sphere at p keeps at least ``margin`` from every box (where it is at t = 0)."""
        if not boxes:
            return True
        obs = ObstacleSet.from_specs({"center": b[0], "size": b[1]} for b in boxes)
        return bool(obs.clearance(p, self.r).min() >= self.margin)

    def retry(self, draw: Callable[[], Any], ok: Callable[[Any], bool], what: str) -> Any:
        for _ in range(TRIES):
            item = draw()
            if ok(item):
                return item
        raise RuntimeError(
            f"{self.where}: no {what} with clearance >= {self.margin} m (r = {self.r} m) in {TRIES} tries"
        )


def _paper_like(d: _Draw, *, goal_jitter=0.3, obstacles=3, lateral=1.0, sides=(0.3, 2.0)):
    """As in the authors' Monte Carlo: start (0, 0, 0), goal (2, 0, 4) + U(-goal_jitter, goal_jitter) per axis.

    ``obstacles`` boxes, each centred at a uniform point of the segment start -> goal plus a lateral offset
    (perpendicular to the segment, uniform on a disc of radius ``lateral``), sides uniform in ``sides`` per axis;
    a box that crowds the start or goal is redrawn.  The paper's own boxes, (2, 0, 0.5) size (0.5, 2, 2),
    (-1.5, 0, 1) size (0.5, 3, 3) and (0, 0, 3) size (2, 2, 0.5), are a typical draw (the second lies ~1.8 m off the
    segment, a little wider than ``lateral``).  reachable: None.
    """
    start = np.zeros(3)
    goal = np.array(PAPER_GOAL) + d.rng.uniform(-goal_jitter, goal_jitter, 3)
    axis = goal - start
    u = axis / np.linalg.norm(axis)
    e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)

    def box() -> BoxCS:
        t, rho, phi = d.rng.uniform(), lateral * np.sqrt(d.rng.uniform()), d.rng.uniform(0, 2 * np.pi)
        return start + t * axis + rho * (np.cos(phi) * e1 + np.sin(phi) * e2), d.rng.uniform(*sides, 3)

    def clear(b: BoxCS) -> bool:
        return d.free(start, [b]) and d.free(goal, [b])

    return start, goal, [d.retry(box, clear, "obstacle") for _ in range(obstacles)], None


def _clutter(d: _Draw, *, obstacles=6, extent=(3.0, 3.0, 5.0), sides=(0.3, 1.5), distance=(2.0, 6.0)):
    """``obstacles`` boxes, centres uniform in x, y in [-ex, ex], [-ey, ey], z in [0, ez] (``extent``), sides
    uniform in ``sides``; start and goal uniform in the same x, y range with z in [0.5, ez - 0.5], their distance in
    ``distance`` (at least 2 m apart, at most 6 m so a 5 s flight can make it).  reachable: None.
    """
    ex, ey, ez = extent
    lo, hi = np.array([-ex, -ey, 0.0]), np.array([ex, ey, ez])
    boxes = [(d.rng.uniform(lo, hi), d.rng.uniform(*sides, 3)) for _ in range(obstacles)]
    plo, phi = np.array([-ex, -ey, 0.5]), np.array([ex, ey, ez - 0.5])
    start = d.retry(lambda: d.rng.uniform(plo, phi), lambda p: d.free(p, boxes), "start")

    def goal_ok(p: np.ndarray) -> bool:
        return distance[0] <= np.linalg.norm(p - start) <= distance[1] and d.free(p, boxes)

    return start, d.retry(lambda: d.rng.uniform(plo, phi), goal_ok, "goal"), boxes, None


def _gap(d: _Draw, *, wall_x=1.5, opening=(0.7, 2.0), approach=1.5, jitter=0.5):
    """A wall x in [wall_x -+ 0.15] (thickness 0.3), y in [-3, 3], z in [-1, 5], with a rectangular opening.

    The opening's width w (y) and height h (z) are each uniform in ``opening``; its centre (yc, zc) is uniform
    such that the opening lies inside the wall.  The wall is the 4 boxes around the opening (left, right, below,
    above; one of zero size is omitted).  Start at x = wall_x - ``approach``, goal at x = wall_x + ``approach``,
    each with y = yc + U(-jitter, jitter), z = max(0, zc + U(-jitter, jitter)).  reachable = min(w, h) > 2 r.
    """
    (y0, y1), (z0, z1) = WALL_Y, WALL_Z
    if not (0 < opening[0] <= opening[1] <= min(y1 - y0, z1 - z0)):
        raise ValueError(f"opening must satisfy 0 < low <= high <= {min(y1 - y0, z1 - z0)}, got {opening}")
    w, h = d.rng.uniform(*opening, 2)
    yc, zc = d.rng.uniform(y0 + w / 2, y1 - w / 2), d.rng.uniform(z0 + h / 2, z1 - h / 2)
    ya, yb, za, zb = yc - w / 2, yc + w / 2, zc - h / 2, zc + h / 2
    boxes = []
    for (ylo, yhi), (zlo, zhi) in (
        ((y0, ya), (z0, z1)),
        ((yb, y1), (z0, z1)),
        ((ya, yb), (z0, za)),
        ((ya, yb), (zb, z1)),
    ):
        if yhi - ylo > 1e-9 and zhi - zlo > 1e-9:
            c = np.array([wall_x, (ylo + yhi) / 2, (zlo + zhi) / 2])
            boxes.append((c, np.array([WALL_THICKNESS, yhi - ylo, zhi - zlo])))

    def point(x: float) -> Callable[[], np.ndarray]:
        return lambda: np.array([x, yc + d.rng.uniform(-jitter, jitter), max(0.0, zc + d.rng.uniform(-jitter, jitter))])

    start = d.retry(point(wall_x - approach), lambda p: d.free(p, boxes), "start")
    goal = d.retry(point(wall_x + approach), lambda p: d.free(p, boxes), "goal")
    return start, goal, boxes, bool(min(w, h) > 2 * d.r)


def _ceiling(d: _Draw, *, height=(1.5, 3.0), sides=(1.5, 3.0), offset=0.5, rise=(1.0, 2.0), goal_xy=2.0):
    """As the paper's third obstacle: start (0, 0, 0) under a slab of thickness 0.3 whose underside is at z_c
    uniform in ``height``, side lengths (x, y) uniform in ``sides``, centre (x, y) uniform in +-``offset``.  Goal:
    x, y uniform in +-``goal_xy`` (beyond the slab's edge or above it), z = slab top + U(``rise``).  reachable: None.
    """
    start = np.zeros(3)

    def slab() -> BoxCS:
        zc = d.rng.uniform(*height)
        c = np.array([*d.rng.uniform(-offset, offset, 2), zc + SLAB_THICKNESS / 2])
        return c, np.array([*d.rng.uniform(*sides, 2), SLAB_THICKNESS])

    boxes = [d.retry(slab, lambda b: d.free(start, [b]), "slab")]
    top = boxes[0][0][2] + SLAB_THICKNESS / 2

    def goal() -> np.ndarray:
        return np.array([*d.rng.uniform(-goal_xy, goal_xy, 2), top + d.rng.uniform(*rise)])

    return start, d.retry(goal, lambda p: d.free(p, boxes), "goal"), boxes, None


def _moving(
    d: _Draw,
    *,
    obstacles=3,
    speed=(0.5, 2.0),
    cruise=2.5,
    delay=0.3,
    lag=(-0.5, 0.5),
    distance=(3.5, 5.0),
    height=(1.0, 2.5),
    crossing=(0.3, 0.7),
    sides=(0.3, 0.6),
    approach=(0.0, 0.0),
):
    """Obstacles crossing the straight line from start to goal.

    Start (0, 0, z) with z uniform in ``height``; goal at a horizontal distance uniform in ``distance`` in a
    uniform direction, its z uniform in ``height``.  Each of the ``obstacles`` boxes (sides uniform in
    ``sides`` per axis) moves at a constant velocity perpendicular to the line, in a uniform direction around it,
    at a speed uniform in ``speed`` (m/s); it crosses the line at the point a fraction f (uniform in ``crossing``)
    of the way from start to goal, at time t_c = ``delay`` + f L / ``cruise`` + U(``lag``) s (at least 0.05 s),
    about when a vehicle that takes off in ``delay`` s and then cruises at ``cruise`` m/s gets there (measured on
    three layouts with their obstacles removed: the paper MPC with route guidance reaches 1, 1.5, 2 and 2.5 m along
    the line after 0.70-0.74, 0.88-0.94, 1.06-1.14 and 1.24-1.36 s).  ``approach`` (degrees, in [0, 80]): the
    velocity leans toward the start by an angle uniform in it, out of the plane perpendicular to the line (0: a
    pure crossing; 60: the obstacle comes at the vehicle, its speed along the line sin 60 = 0.87 of its speed), so
    the free box's face ahead of the vehicle moves toward it; (0, 0), the default, draws nothing and leaves the
    layouts as they were.  Its centre at t = 0 is that point minus velocity * t_c.  A box is redrawn unless its
    bounding sphere keeps the start's and goal's r-spheres at least ``margin`` away along its whole track, so start
    and goal are clear at t = 0 at every speed up to MAX_OBSTACLE_SPEED_MPS (the ``obstacle_speeds`` axis keeps the
    crossing and changes the speed).  reachable: None.
    """
    if not 0 < speed[0] <= speed[1] <= MAX_OBSTACLE_SPEED_MPS:
        raise ValueError(f"speed must satisfy 0 < low <= high <= {MAX_OBSTACLE_SPEED_MPS:g} m/s, got {speed}")
    if not 0 < crossing[0] <= crossing[1] < 1:
        raise ValueError(f"crossing must satisfy 0 < low <= high < 1, got {crossing}")
    if not (cruise > 0 and delay >= 0):
        raise ValueError(f"cruise must be > 0 m/s and delay >= 0 s, got cruise={cruise}, delay={delay}")
    if not 0 <= approach[0] <= approach[1] <= 80:
        raise ValueError(f"approach must satisfy 0 <= low <= high <= 80 degrees, got {approach}")
    start = np.array([0.0, 0.0, d.rng.uniform(*height)])
    heading, dist = d.rng.uniform(-np.pi, np.pi), d.rng.uniform(*distance)
    goal = np.array([dist * np.cos(heading), dist * np.sin(heading), d.rng.uniform(*height)])
    axis = goal - start
    length = float(np.linalg.norm(axis))
    u = axis / length
    e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)

    def box() -> BoxCS:
        f, phi = d.rng.uniform(*crossing), d.rng.uniform(0, 2 * np.pi)
        size, v = d.rng.uniform(*sides, 3), d.rng.uniform(*speed)
        t_c = max(0.05, delay + f * length / cruise + d.rng.uniform(*lag))
        across = np.cos(phi) * e1 + np.sin(phi) * e2
        if approach[1] > 0:  # drawn only then: the pure-crossing layouts stay what they were
            a = np.radians(d.rng.uniform(*approach))
            across = np.cos(a) * across - np.sin(a) * u
        velocity = v * across
        return start + f * axis - velocity * t_c, size, velocity

    def clear(b: BoxCS) -> bool:
        # the track is a straight line through the crossing point: its distance from start and from goal
        c, w = _crossing_point(b, start, u), b[2] / np.linalg.norm(b[2])
        f = float(np.dot(c - start, u)) / length
        reach = float(np.linalg.norm(b[1])) / 2 + d.r + d.margin
        far = all(np.linalg.norm(np.cross(p - c, w)) >= reach for p in (start, goal))
        return f * length >= reach and (1 - f) * length >= reach and far and d.free(start, [b]) and d.free(goal, [b])

    return start, goal, [d.retry(box, clear, "obstacle") for _ in range(obstacles)], None


def _crossing_point(b: BoxCS, start: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Where the centre of the moving box ``b`` (centre at t = 0, size, velocity) meets the line start + s u."""
    c, v = b[0], b[2]
    rel = c - start
    perp_c, perp_v = rel - np.dot(rel, u) * u, v - np.dot(v, u) * u
    t = -float(np.dot(perp_c, perp_v) / np.dot(perp_v, perp_v))
    return c + v * t


_GENERATORS = dict(zip(FAMILIES, (_paper_like, _clutter, _gap, _ceiling, _moving), strict=True))


def _vec(a: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(v) for v in a)  # type: ignore[return-value]


def generate_layouts(family: str, count: int, seed: int, r: float, margin: float = 0.1, **params: Any) -> list[Layout]:
    """``count`` layouts of ``family`` (one of :data:`FAMILIES`) for seed ``seed`` and safety radius ``r``.

    ``params`` are the family's keyword parameters (see the module docstring); unknown ones raise TypeError.
    """
    if family not in _GENERATORS:
        raise ValueError(f"unknown layout family {family!r}; families: {', '.join(FAMILIES)}")
    fn = _GENERATORS[family]
    known = [p for p in inspect.signature(fn).parameters if p != "d"]
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise TypeError(f"unknown parameter(s) for family {family!r}: {', '.join(unknown)}; known: {', '.join(known)}")
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if seed < 0 or r < 0:
        raise ValueError(f"seed and r must be >= 0, got seed={seed}, r={r}")
    layouts = []
    for i in range(count):
        name = f"{family}-{seed}-{i:03d}"
        d = _Draw(np.random.default_rng([seed, FAMILIES.index(family), i]), r, margin, f"{family} layout {i} ({name})")
        start, goal, boxes, reachable = fn(d, **params)
        if not (d.free(start, boxes) and d.free(goal, boxes)):  # guaranteed by the families; kept as a guard
            raise RuntimeError(f"{d.where}: start or goal closer than margin {margin} m to an obstacle")
        obstacles = tuple(
            ObstacleSpec(center=_vec(b[0]), size=_vec(b[1]), **({"velocity": _vec(b[2])} if len(b) > 2 else {}))
            for b in boxes
        )
        layouts.append(
            Layout(
                name=name, start=_vec(start), goal=_vec(goal), obstacles=obstacles, family=family, reachable=reachable
            )
        )
    return layouts


def generate_family_set(specs: list[dict], seed: int, r: float, margin: float = 0.1) -> list[Layout]:
    """Concatenate :func:`generate_layouts` over ``specs``, each ``{"family": str, "count": int, **params}``.

    A family may appear once (its layout names would repeat otherwise).
    """
    layouts: list[Layout] = []
    for spec in specs:
        spec = dict(spec)
        family, count = spec.pop("family"), spec.pop("count")
        layouts += generate_layouts(family, count, seed, r, margin, **spec)
    names = [lay.name for lay in layouts]
    if len(set(names)) != len(names):
        families = [s["family"] for s in specs]
        raise ValueError(f"duplicate layout names: a family is listed more than once in {families}")
    return layouts
