"""The controller's view of moving obstacles (issue 26; the safety argument: docs/moving.md).

The loop hands the controller ``world.at(t_k)`` at step k: the obstacles where they are now, with their motion
(:class:`vk.geometry.boxes.ObstacleSet`: ``moving``, ``at``, ``swept``).  The safe MPC keeps the paper's
construction with the obstacles replaced by their sweep over the window T_w = (N + M) Ts + T_hold
(:attr:`vk.config.mpc.MpcConfig.window_s`): the greedy box B* (paper eq. 7) among the swept boxes is free of every
obstacle, wherever it is over [t_k, t_k + T_w], so the plan (eq. 8), the kernel's b (eq. 9) and the abort's stop
and hold (eq. 10) inside B* meet none of them while they move as predicted.

A static world (``moving`` false, or an object without the attribute) is returned as it is: the paper's code
path, to the bit.
"""

from __future__ import annotations

import itertools

import numpy as np

from vk.geometry.boxes import Box, ObstacleSet

__all__ = [
    "ROUNDING_M",
    "STATIC_HORIZON_S",
    "box_free_over",
    "box_world",
    "is_moving",
    "static_part",
    "static_set",
    "window_knots",
]

#: s: an obstacle is part of the static world when its sweep over this long does not move it (a constant velocity
#: 0, or a path that has ended)
STATIC_HORIZON_S = 1e4
#: m: the pieces of a constant-velocity sweep are grown by this much, to cover the rounding between their
#: arithmetic (from the set's origin) and that of ``ObstacleSet.at`` (from absolute time)
ROUNDING_M = 1e-9


#: what :func:`static_set` fills in, for a static set of boxes [lo, hi]: every attribute a validated static
#: ObstacleSet has (checked against one on first use; any other attribute: the validated constructor)
_STATIC_ATTRS = ("lo", "hi", "velocity", "paths", "time", "_lo0", "_hi0", "_moving")
_trusted: list[bool] = []


def static_set(lo: np.ndarray, hi: np.ndarray) -> ObstacleSet:
    """A static :class:`ObstacleSet` of the boxes [lo, hi] (n, 3) built without its validation (the sweep is
    finite and well-formed by construction; this saves most of the sweep's time per control step).  It fills in
    exactly the attributes a validated static set has, checked once against one (same names, same values); when
    they differ (the class changed), every call takes the validated constructor, so it cannot go stale silently."""
    if not _trusted:
        lo1, hi1 = np.zeros((2, 3)), np.ones((2, 3))
        ref, mine = vars(ObstacleSet(lo1, hi1)), vars(_fill(lo1, hi1))
        _trusted.append(
            set(ref) == set(mine) and all(np.array_equal(ref[k], mine[k]) for k in ref if k not in ("paths",))
        )
    return _fill(lo, hi) if _trusted[0] else ObstacleSet(lo, hi)


def _fill(lo: np.ndarray, hi: np.ndarray) -> ObstacleSet:
    lo, hi = np.array(lo, dtype=float).reshape(-1, 3), np.array(hi, dtype=float).reshape(-1, 3)
    v = np.zeros_like(lo)
    for a in (lo, hi, v):
        a.setflags(write=False)
    out = object.__new__(ObstacleSet)
    values = (lo, hi, v, None, 0.0, lo, hi, False)  # a static set's boxes at time 0 are its own; it does not move
    for name, value in zip(_STATIC_ATTRS, values, strict=True):
        object.__setattr__(out, name, value)
    return out


def is_moving(world: ObstacleSet) -> bool:
    """Whether any obstacle of ``world`` moves (False for a static set, or a set without motion)."""
    return bool(getattr(world, "moving", False))


def box_world(
    world: ObstacleSet, window: float, predict: str = "swept", t0: float = 0.0, pieces: int = 1
) -> ObstacleSet:
    """The obstacles the greedy box is computed among at this step: ``world`` itself when it is static or
    ``predict`` is ``current`` (the snapshot, as if static); else every obstacle swept over [t0, t0 + ``window``]
    after the world's origin (``swept``), as static boxes: with ``pieces`` = K, each moving obstacle's sweep is
    the union of K boxes, the exact bounding boxes of its motion over K equal parts of the window (much tighter than
    one box for a diagonal motion; the same set for a motion along an axis); the static obstacles once."""
    if predict == "current" or not is_moving(world):
        return world
    t0, t1 = float(t0), float(t0) + float(window)
    if pieces <= 1:
        return world.swept(t0, t1)
    times = t0 + np.arange(int(pieces) + 1) * ((t1 - t0) / int(pieces))
    times[-1] = t1
    if getattr(world, "paths", None) is None:  # constant velocities: the boxes at the knots say it all
        v = world.velocity
        move = np.any(v != 0.0, axis=1)
        d = times[:, None, None] * v[move][None]  # (K + 1, m, 3): the movers' displacements at the knots
        dlo, dhi = np.minimum(d[:-1], d[1:]), np.maximum(d[:-1], d[1:])
        # grown by ROUNDING_M: the positions of ``world.at`` are computed from absolute time, not from here
        plo = (world.lo[move][None] + dlo - ROUNDING_M).reshape(-1, 3)
        phi = (world.hi[move][None] + dhi + ROUNDING_M).reshape(-1, 3)
        return static_set(np.concatenate([world.lo[~move], plo]), np.concatenate([world.hi[~move], phi]))
    # a path may turn inside a piece: its exact sweep per piece
    parts = [world.swept(a, b) for a, b in itertools.pairwise(times)]
    plo, phi = np.stack([p.lo for p in parts]), np.stack([p.hi for p in parts])
    still = np.all(plo == plo[:1], axis=(0, 2)) & np.all(phi == phi[:1], axis=(0, 2))  # does not move in the window
    moving_lo, moving_hi = plo[:, ~still].reshape(-1, 3), phi[:, ~still].reshape(-1, 3)
    return ObstacleSet(np.vstack([plo[0, still], moving_lo]), np.vstack([phi[0, still], moving_hi]))


def window_knots(window: float, pieces: int, since: float = 0.0) -> np.ndarray:
    """The times (s after now) that cut what is left of a window into the parts of its sweep: a window of
    ``window`` s cut into ``pieces`` equal parts (:func:`box_world`) that began ``since`` s ago; now (0) first, the
    window's end last.  A sweep over each part is within that of the part of the full window it lies in, so a box
    free of the window's pieces is free of these."""
    knots = np.linspace(0.0, float(window), int(pieces) + 1) - float(since)
    return np.concatenate([[0.0], knots[knots > 0.0]]) if knots[-1] > 0.0 else np.zeros(1)


def box_free_over(box: Box, world: ObstacleSet, knots, r: float, shape: str) -> bool:
    """Whether ``box`` stays free of every obstacle of ``world`` for times between the first and the last of
    ``knots`` (s after the world's origin, increasing; :func:`window_knots`), for the box ``shape``
    (:meth:`vk.geometry.boxes.ObstacleSet.admits`: ``cube``, no overlap; ``sphere``, its erosion by r at least r
    from every obstacle): exact, one sweep per part between knots.  One knot: the obstacles at that time."""
    knots = np.asarray(knots, dtype=float).reshape(-1)
    if not is_moving(world):
        return bool(world.admits(box, r, shape))
    if len(knots) == 1:
        return bool(world.at(float(knots[0])).admits(box, r, shape))
    return all(world.swept(float(a), float(b)).admits(box, r, shape) for a, b in itertools.pairwise(knots))


def static_part(world: ObstacleSet) -> ObstacleSet:
    """The obstacles of ``world`` that do not move from its origin on (the workspace slabs included), as a static
    set; ``world`` itself when nothing moves."""
    if not is_moving(world):
        return world
    far = world.swept(0.0, STATIC_HORIZON_S)
    still = np.all(far.lo == world.lo, axis=1) & np.all(far.hi == world.hi, axis=1)
    return ObstacleSet(world.lo[still], world.hi[still])
