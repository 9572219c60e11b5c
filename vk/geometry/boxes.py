"""Axis-aligned boxes (AABB), obstacle sets and the face-distance vector b.

Conventions (paper Sec. III, docs/platform.md):

* A box is the closed set ``lo <= p <= hi``.  Two boxes *overlap* when their
  interiors intersect; boxes that only touch along a face do not overlap.
* b = [dx_lo, dx_hi, dy_lo, dy_hi, dz_lo, dz_hi] are the signed distances from a
  reference position p0 to the six faces: ``lo = p0 + b[0::2]``, ``hi = p0 + b[1::2]``.
* The box eroded by r, ``B(p0, b, r) = {p | p0 + b_lo + r <= p <= p0 + b_hi - r}``,
  is where the centre of an r-sphere may be without leaving the box.

**Moving obstacles** (issue 26; docs/formats.md, "Moving obstacles").  An :class:`ObstacleSet` has a time
origin, ``time`` (s since the start of the flight, 0 for a set built from a layout), and its obstacles may move:

* ``lo``, ``hi``: the boxes where they are at the set's origin.  Every method of a static set (``overlapping``,
  ``admits``, ``box_distance``, ``clearance``, ``min_clearance``, ``containing``, ``__iter__``, ``__getitem__``,
  ``len``) works on these positions, so a static set behaves bit for bit as before.
* ``velocity`` (n, 3), m/s: each obstacle's velocity at the origin (zeros by default; a constant velocity, or
  the current segment's velocity of an obstacle with a ``path``); ``paths``: per obstacle None or its
  piecewise-linear path ``(times, offsets)`` in absolute time (s since the flight start) with the centre's
  offsets from where it is at time 0, held before the first and after the last knot.
* ``moving`` (bool): whether any obstacle moves; ``max_speed`` (float, m/s): the fastest any obstacle moves.
* ``at(t)``: the obstacles t seconds after this set's origin, as a set whose own origin is that time
  (``world.at(t1).at(t2)`` is ``world.at(t1 + t2)``: positions are computed from absolute time, never
  accumulated); a static set returns itself.
* ``swept(t0, t1)``: static boxes, each the exact bounding box of everything its obstacle occupies for times in
  [t0, t1] after the origin (a box moving linearly, or along a piecewise-linear path: the boxes at t0, t1 and at
  every path knot in between); a static set returns itself.
* ``corners_at(times)``: ``(lo, hi)`` of shape (len(times), n, 3) at those times after the origin (the plant's
  substep clearance, :func:`vk.simulation.plant.path_clearance`); ``subset(mask)``: the obstacles of a mask with
  their motion (the sensed map of :mod:`vk.simulation.sensing`).
* ``from_specs`` reads ``velocity`` / ``path`` from the specs (:class:`vk.config.scenario.ObstacleSpec`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FACES",
    "Box",
    "ObstacleSet",
    "b_from_box",
    "box_from_b",
    "reexpress_b",
    "signed_distance",
]

FACES = ("x_lo", "x_hi", "y_lo", "y_hi", "z_lo", "z_hi")


def _vec3(value: Sequence[float] | np.ndarray | float, name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (3,):
        try:
            arr = np.array(np.broadcast_to(arr, (3,)))
        except ValueError:
            raise ValueError(f"{name} must have 3 entries, got shape {arr.shape}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Box:
    """Closed axis-aligned box [lo, hi] in R^3 (may be empty after erosion)."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", _vec3(self.lo, "lo"))
        object.__setattr__(self, "hi", _vec3(self.hi, "hi"))

    @classmethod
    def from_center_size(cls, center: Sequence[float], size: Sequence[float]) -> Box:
        """Box from centre and full side lengths (all > 0)."""
        c, s = _vec3(center, "center"), _vec3(size, "size")
        if np.any(s <= 0):
            raise ValueError(f"size must be > 0 on every axis, got {s.tolist()}")
        return cls(c - s / 2, c + s / 2)

    @classmethod
    def around(cls, p0: Sequence[float], half_width: float | Sequence[float]) -> Box:
        """p0 +- half_width (scalar or per axis)."""
        p, h = _vec3(p0, "p0"), _vec3(half_width, "half_width")
        if np.any(h <= 0):
            raise ValueError(f"half_width must be > 0, got {h.tolist()}")
        return cls(p - h, p + h)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Box) and np.array_equal(self.lo, other.lo) and np.array_equal(self.hi, other.hi)

    def __repr__(self) -> str:
        return f"Box(lo={self.lo.tolist()}, hi={self.hi.tolist()})"

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def is_empty(self) -> bool:
        return bool(np.any(self.lo > self.hi))

    @property
    def volume(self) -> float:
        return 0.0 if self.is_empty else float(np.prod(self.size))

    def eroded(self, r: float) -> Box:
        """The box shrunk by r on every face (empty if a side is shorter than 2r)."""
        return Box(self.lo + r, self.hi - r)

    def grown(self, r: float) -> Box:
        """The box grown by r on every face (the inverse of :meth:`eroded`, up to rounding)."""
        return Box(self.lo - r, self.hi + r)

    def contains(self, p: Sequence[float], tol: float = 0.0) -> bool:
        """p inside the closed box, up to ``tol``."""
        p = np.asarray(p, dtype=float)
        return bool(np.all(self.lo - tol <= p) and np.all(p <= self.hi + tol))

    def contains_box(self, other: Box, tol: float = 0.0) -> bool:
        return bool(np.all(self.lo - tol <= other.lo) and np.all(other.hi <= self.hi + tol))

    def overlaps(self, other: Box) -> bool:
        """Interiors intersect (touching faces do not count)."""
        return bool(np.all(self.lo < other.hi) and np.all(other.lo < self.hi))


def b_from_box(box: Box, p0: Sequence[float]) -> np.ndarray:
    """Face distances b of ``box`` seen from ``p0`` (order of :data:`FACES`)."""
    p = _vec3(p0, "p0")
    b = np.empty(6)
    b[0::2] = box.lo - p
    b[1::2] = box.hi - p
    return b


def box_from_b(p0: Sequence[float], b: Sequence[float]) -> Box:
    """The box whose faces are at distances b from ``p0``."""
    b = np.asarray(b, dtype=float)
    if b.shape != (6,):
        raise ValueError(f"b must have 6 entries {FACES}, got shape {b.shape}")
    p = _vec3(p0, "p0")
    return Box(p + b[0::2], p + b[1::2])


def reexpress_b(b: Sequence[float], p_from: Sequence[float], p_to: Sequence[float]) -> np.ndarray:
    """b measured from ``p_from`` re-expressed from ``p_to``: b' = b + (p_from - p_to) per face."""
    shift = _vec3(p_from, "p_from") - _vec3(p_to, "p_to")
    return np.asarray(b, dtype=float) + np.repeat(shift, 2)


def signed_distance(p: Sequence[float], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Signed Euclidean distance from p to boxes [lo, hi] (rows), negative inside."""
    p = np.asarray(p, dtype=float)
    lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)
    inside = np.minimum(p - lo, hi - p).min(axis=1)
    return np.where(inside > 0, -inside, outside)


Path = tuple[np.ndarray, np.ndarray]  # (times (k,), offsets (k, 3)): a piecewise-linear path of a centre


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """n axis-aligned box obstacles stored as arrays lo (n, 3), hi (n, 3): where they are at the set's origin
    ``time``; with ``velocity`` (n, 3) and ``paths`` they move (the module docstring, "Moving obstacles")."""

    lo: np.ndarray
    hi: np.ndarray
    velocity: np.ndarray | None = None
    paths: tuple[Path | None, ...] | None = None
    time: float = 0.0

    def __post_init__(self) -> None:
        lo = np.array(self.lo, dtype=float).reshape(-1, 3)
        hi = np.array(self.hi, dtype=float).reshape(-1, 3)
        if lo.shape != hi.shape:
            raise ValueError(f"lo and hi must have the same shape, got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("obstacle corners must be finite")
        if np.any(hi <= lo):
            bad = int(np.argwhere(np.any(hi <= lo, axis=1))[0, 0])
            raise ValueError(f"obstacle {bad} has a side of length <= 0")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        v = np.zeros_like(lo) if self.velocity is None else np.array(self.velocity, dtype=float).reshape(-1, 3)
        if v.shape != lo.shape or not np.all(np.isfinite(v)):
            raise ValueError(f"velocity must be finite, of shape {lo.shape}, got {v.shape}")
        paths = self.paths
        if paths is not None:
            if len(paths) != len(lo):
                raise ValueError(f"paths must have one entry per obstacle ({len(lo)}), got {len(paths)}")
            paths = tuple(None if p is None else _path(p, i) for i, p in enumerate(paths))
            if all(p is None for p in paths):
                paths = None
        if not np.isfinite(self.time):
            raise ValueError(f"time must be finite, got {self.time}")
        object.__setattr__(self, "time", float(self.time))
        object.__setattr__(self, "paths", paths)
        if paths is not None:  # a path's velocity is its current segment's
            for i, p in enumerate(paths):
                if p is not None:
                    v[i] = _path_velocity(p, self.time)
        v.setflags(write=False)
        object.__setattr__(self, "velocity", v)
        object.__setattr__(self, "_moving", self._any_motion())
        # the boxes at absolute time 0, from which every at(t) is computed (no accumulated rounding)
        if self.time == 0.0 or not self.moving:
            lo0, hi0 = lo, hi
        else:
            off = self._offsets(np.array([self.time]))[0]
            lo0, hi0 = lo - off, hi - off
        object.__setattr__(self, "_lo0", lo0)
        object.__setattr__(self, "_hi0", hi0)

    # --- motion ---------------------------------------------------------------------------------------------

    @property
    def moving(self) -> bool:
        """Whether any obstacle moves (a nonzero velocity, or a path that goes somewhere)."""
        return self._moving

    def _any_motion(self) -> bool:
        if self.paths is not None and any(p is not None and np.ptp(p[1], axis=0).any() for p in self.paths):
            return True
        return bool(np.any(self._constant_velocity()))

    @property
    def max_speed(self) -> float:
        """The fastest any obstacle moves, m/s (a constant velocity's norm, a path's fastest segment; 0 static)."""
        speeds = [0.0]
        const = self._constant_velocity()
        if len(const):
            speeds.append(float(np.linalg.norm(const, axis=1).max()))
        for p in self.paths or ():
            if p is not None and len(p[0]) > 1:
                seg = np.linalg.norm(np.diff(p[1], axis=0), axis=1) / np.diff(p[0])
                speeds.append(float(seg.max()))
        return max(speeds)

    def _constant_velocity(self) -> np.ndarray:
        """The velocity of the obstacles without a path (rows of path obstacles zero)."""
        if self.paths is None:
            return self.velocity
        v = np.array(self.velocity)
        v[[p is not None for p in self.paths]] = 0.0
        return v

    def _offsets(self, times: np.ndarray) -> np.ndarray:
        """The centres' offsets (len(times), n, 3) at absolute ``times`` from where they are at time 0."""
        times = np.asarray(times, dtype=float).reshape(-1)
        off = times[:, None, None] * self._constant_velocity()[None]
        for i, p in enumerate(self.paths or ()):
            if p is not None:
                off[:, i] = np.stack([np.interp(times, p[0], p[1][:, a]) for a in range(3)], axis=1)
        return off

    def _moved(self, time: float) -> ObstacleSet:
        """This set with its origin at absolute ``time``."""
        off = self._offsets(np.array([time]))[0]
        out = ObstacleSet(self._lo0 + off, self._hi0 + off, self._constant_velocity(), self.paths, time)
        object.__setattr__(out, "_lo0", self._lo0)
        object.__setattr__(out, "_hi0", self._hi0)
        return out

    def at(self, t: float) -> ObstacleSet:
        """The obstacles ``t`` s after this set's origin, as a set whose origin is that time (itself if static)."""
        if not self.moving:
            return self
        return self._moved(self.time + float(t))

    def corners_at(self, times: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (len(times), n, 3): the boxes at ``times`` s after the origin."""
        times = np.asarray(times, dtype=float).reshape(-1)
        if not self.moving:
            return np.broadcast_to(self.lo, (len(times), *self.lo.shape)), np.broadcast_to(
                self.hi, (len(times), *self.hi.shape)
            )
        off = self._offsets(self.time + times)
        return self._lo0[None] + off, self._hi0[None] + off

    def swept(self, t0: float, t1: float) -> ObstacleSet:
        """Static boxes, each the bounding box of everything its obstacle occupies for times in [t0, t1] after the
        origin (exact: the boxes at t0 and t1 and at every path knot strictly between); itself if static."""
        if not t1 >= t0:
            raise ValueError(f"swept needs t0 <= t1, got t0 = {t0}, t1 = {t1}")
        if not self.moving:
            return self
        lo, hi = self.corners_at([t0, t1])
        lo, hi = lo.min(axis=0), hi.max(axis=0)
        a, b = self.time + t0, self.time + t1
        for i, p in enumerate(self.paths or ()):
            if p is not None:
                inner = p[1][(p[0] > a) & (p[0] < b)]
                if len(inner):
                    lo[i] = np.minimum(lo[i], self._lo0[i] + inner.min(axis=0))
                    hi[i] = np.maximum(hi[i], self._hi0[i] + inner.max(axis=0))
        return ObstacleSet(lo, hi)

    def subset(self, mask: np.ndarray | Sequence[bool]) -> ObstacleSet:
        """The obstacles of ``mask`` (boolean, one per obstacle), with their motion and this set's origin."""
        mask = np.asarray(mask, dtype=bool)
        if not self.moving:
            return ObstacleSet(self.lo[mask], self.hi[mask])
        paths = None if self.paths is None else tuple(p for p, m in zip(self.paths, mask, strict=True) if m)
        out = ObstacleSet(self.lo[mask], self.hi[mask], self._constant_velocity()[mask], paths, self.time)
        object.__setattr__(out, "_lo0", self._lo0[mask])
        object.__setattr__(out, "_hi0", self._hi0[mask])
        return out

    @classmethod
    def from_boxes(cls, boxes: Iterable[Box]) -> ObstacleSet:
        boxes = list(boxes)
        return cls(np.array([b.lo for b in boxes]).reshape(-1, 3), np.array([b.hi for b in boxes]).reshape(-1, 3))

    @classmethod
    def from_specs(cls, specs: Iterable[object]) -> ObstacleSet:
        """From objects or mappings with ``center`` and ``size`` (full side lengths) and, optionally,
        ``velocity`` (m/s) and ``path`` (:class:`vk.config.scenario.ObstaclePath` or its mapping); the set's origin
        is the start of the flight (time 0)."""
        boxes, velocity, paths = [], [], []
        for s in specs:
            get = s.get if isinstance(s, dict) else lambda k, d=None, s=s: getattr(s, k, d)
            c, z = get("center"), get("size")
            boxes.append(Box.from_center_size(c, z))
            v = get("velocity")
            velocity.append(_vec3(0.0 if v is None else v, "velocity"))
            paths.append(_spec_path(get("path"), c))
        out = cls.from_boxes(boxes)
        if not any(v.any() for v in velocity) and all(p is None for p in paths):
            return out  # a static set, exactly as before
        return cls(out.lo, out.hi, np.array(velocity).reshape(-1, 3), tuple(paths))

    def __len__(self) -> int:
        return self.lo.shape[0]

    def __iter__(self) -> Iterator[Box]:
        return (Box(lo, hi) for lo, hi in zip(self.lo, self.hi, strict=True))

    def __getitem__(self, i: int) -> Box:
        return Box(self.lo[i], self.hi[i])

    def overlapping(self, box: Box) -> np.ndarray:
        """Boolean mask of the obstacles whose interior meets the box's interior."""
        return (self.lo < box.hi).all(axis=1) & (box.lo < self.hi).all(axis=1)

    def box_distance(self, box: Box) -> np.ndarray:
        """Euclidean distance from each obstacle to ``box`` (0 where they touch or overlap): the smallest
        distance between a point of the box and a point of the obstacle."""
        gap = np.maximum(np.maximum(self.lo - box.hi, box.lo - self.hi), 0.0)
        return np.sqrt((gap * gap).sum(axis=1))

    def admits(self, box: Box, r: float, shape: str = "cube", tol: float = 1e-9) -> bool:
        """Whether ``box`` is a valid greedy box of ``shape`` (:mod:`vk.geometry.shrinking`) among these obstacles.

        ``cube``: no obstacle overlaps the box.  ``sphere``: every centre in the box eroded by r keeps its
        r-sphere free, i.e. that eroded box is at least ``r - tol`` from every obstacle (``tol`` absorbs the
        rounding of growing a centre box by r and eroding it again); an empty eroded box admits no centre
        and is accepted.
        """
        if shape == "cube":
            return not self.overlapping(box).any()
        if shape != "sphere":
            raise ValueError(f"shape must be 'sphere' or 'cube', got {shape!r}")
        centres = box.eroded(r)
        if centres.is_empty or not len(self):
            return True
        return bool(self.box_distance(centres).min() >= r - tol)

    def containing(self, p: Sequence[float]) -> np.ndarray:
        """Boolean mask of the obstacles that contain p (closed boxes)."""
        p = np.asarray(p, dtype=float)
        return (self.lo <= p).all(axis=1) & (p <= self.hi).all(axis=1)

    def clearance(self, p: Sequence[float], r: float = 0.0) -> np.ndarray:
        """Signed clearance of the r-sphere at p to each obstacle: distance - r (< 0: collision)."""
        return signed_distance(p, self.lo, self.hi) - r

    def min_clearance(self, p: Sequence[float], r: float = 0.0) -> float:
        """Smallest clearance of the r-sphere at p to any obstacle (inf when there are none)."""
        return float(self.clearance(p, r).min()) if len(self) else float("inf")


def _path(p: Path, i: int) -> Path:
    """A checked path (times increasing, offsets (k, 3), all finite), read-only."""
    times, offsets = np.array(p[0], dtype=float).reshape(-1), np.array(p[1], dtype=float).reshape(-1, 3)
    if len(times) != len(offsets) or not len(times):
        raise ValueError(f"obstacle {i}: a path needs as many times as offsets, got {len(times)} and {len(offsets)}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(offsets))) or np.any(np.diff(times) <= 0):
        raise ValueError(f"obstacle {i}: a path's times must be finite and increasing and its offsets finite")
    times.setflags(write=False)
    offsets.setflags(write=False)
    return times, offsets


def _path_velocity(p: Path, time: float) -> np.ndarray:
    """The velocity of a path at absolute ``time`` (zero before its first and from its last knot)."""
    times, offsets = p
    j = int(np.searchsorted(times, time, side="right")) - 1
    if j < 0 or j >= len(times) - 1:
        return np.zeros(3)
    return (offsets[j + 1] - offsets[j]) / (times[j + 1] - times[j])


def _spec_path(path: object, center: Sequence[float]) -> Path | None:
    """The ``(times, offsets)`` of a spec's path (an ObstaclePath or its mapping), offsets from ``center``."""
    if path is None:
        return None
    if isinstance(path, dict):
        from vk.config.scenario import ObstaclePath

        path = ObstaclePath.model_validate(path)
    times, points = path.knots()
    return np.array(times, dtype=float), np.array(points, dtype=float) - _vec3(center, "center")
