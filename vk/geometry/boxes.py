"""Axis-aligned boxes (AABB), obstacle sets and the face-distance vector b.

Conventions (paper Sec. III, docs/platform.md):

* A box is the closed set ``lo <= p <= hi``.  Two boxes *overlap* when their
  interiors intersect; boxes that only touch along a face do not overlap.
* b = [dx_lo, dx_hi, dy_lo, dy_hi, dz_lo, dz_hi] are the signed distances from a
  reference position p0 to the six faces: ``lo = p0 + b[0::2]``, ``hi = p0 + b[1::2]``.
* The box eroded by r, ``B(p0, b, r) = {p | p0 + b_lo + r <= p <= p0 + b_hi - r}``,
  is where the centre of an r-sphere may be without leaving the box.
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


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """n axis-aligned box obstacles stored as arrays lo (n, 3), hi (n, 3)."""

    lo: np.ndarray
    hi: np.ndarray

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

    @classmethod
    def from_boxes(cls, boxes: Iterable[Box]) -> ObstacleSet:
        boxes = list(boxes)
        return cls(np.array([b.lo for b in boxes]).reshape(-1, 3), np.array([b.hi for b in boxes]).reshape(-1, 3))

    @classmethod
    def from_specs(cls, specs: Iterable[object]) -> ObstacleSet:
        """From objects or mappings with ``center`` and ``size`` (full side lengths)."""
        boxes = []
        for s in specs:
            c, z = (s["center"], s["size"]) if isinstance(s, dict) else (s.center, s.size)
            boxes.append(Box.from_center_size(c, z))
        return cls.from_boxes(boxes)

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
