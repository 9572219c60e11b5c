"""Greedy shrinking of an obstacle-free box around p0 (paper Sec. IV-A).

Start from B_0 = p0 +- h.  While some obstacle overlaps the box, move one face
inward and repeat.  Every obstacle o that overlaps the box has up to six *cuts*:
put face x_hi at o.lo_x, face x_lo at o.hi_x, and so on; a cut is *valid* when p0
stays strictly inside (o.lo_x > p0_x for x_hi, ...).

``method="paper"`` (the paper as written): an obstacle is associated with face p
when it sticks out through that face and the cut on p is valid; each face with
associated obstacles is a candidate move, displaced by the smallest amount that
excludes all of them (d_p).  The candidate giving the largest volume is applied.
When no face is crossed by an overlapping obstacle (an obstacle wholly inside
the box along every axis where it could be cut), each valid single cut of each
overlapping obstacle is a candidate instead, so that such obstacles are still
excluded.

``method="robust"`` (default; two documented deviations from the paper):

1. *Keep the core.*  The core is the cube p0 +- r: p0 lies in the box eroded by
   r exactly when the box contains the core.  Among the candidates, those that
   keep the core are preferred; when no face move keeps it, single cuts that
   keep it are tried before giving up on the core.  Whenever the core overlaps
   no obstacle (and h >= r), the result therefore contains p0 in its eroded form.
2. *Re-grow.*  After shrinking, each face in turn is pushed back outward as far
   as obstacles and the initial box allow, so the result is tight: no face can
   move outward without overlapping an obstacle or leaving B_0.

Ties (equal volumes) go to the first candidate in face order
(x_lo, x_hi, y_lo, y_hi, z_lo, z_hi), then in obstacle order: deterministic.
An obstacle containing p0 (closed box) raises :class:`PositionInObstacleError`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from vk.geometry.boxes import FACES, Box, ObstacleSet, b_from_box

__all__ = ["GreedyBox", "Move", "PositionInObstacleError", "greedy_box"]

Method = Literal["robust", "paper"]

#: At most this many obstacles overlapping B_0: the scalar path (:func:`_shrink_small`, same result exactly).
SMALL_N = 30


class PositionInObstacleError(ValueError):
    """The reference position lies inside (or on the boundary of) an obstacle."""

    def __init__(self, p0: np.ndarray, index: int):
        self.index = index
        super().__init__(f"position {np.round(p0, 6).tolist()} lies inside obstacle {index}: no free box contains it")


@dataclass(frozen=True)
class Move:
    """One applied face move: the face, its new coordinate, the obstacles it excluded."""

    face: str
    coordinate: float
    obstacles: tuple[int, ...]
    kind: Literal["shrink", "regrow"]


@dataclass(frozen=True, eq=False)
class GreedyBox:
    """Result of :func:`greedy_box`."""

    box: Box
    initial: Box
    p0: np.ndarray
    moves: tuple[Move, ...]
    method: Method

    @property
    def b(self) -> np.ndarray:
        """Face distances of the box from p0."""
        return b_from_box(self.box, self.p0)

    def eroded(self, r: float) -> Box:
        return self.box.eroded(r)


def _checked_box(lo: np.ndarray, hi: np.ndarray) -> Box:
    """``Box(lo, hi)`` for float arrays (3,) already known finite (from a finite p0 and h, or obstacle
    corners): the same box without :class:`Box`'s per-field validation (~8 us of the small path's ~30)."""
    box = object.__new__(Box)
    lo.setflags(write=False)
    hi.setflags(write=False)
    object.__setattr__(box, "lo", lo)
    object.__setattr__(box, "hi", hi)
    return box


def _volume_if(lo: np.ndarray, hi: np.ndarray, face: np.ndarray, coord: np.ndarray) -> np.ndarray:
    """Volume of the box after moving each ``face[i]`` to ``coord[i]``."""
    size = hi - lo
    axis = face // 2
    new_side = np.where(face % 2 == 0, hi[axis] - coord, coord - lo[axis])
    return np.prod(size) / size[axis] * new_side


def _single_cuts(mask: np.ndarray, cut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(face, coordinate) of every cut selected by ``mask`` (m, 6), face-major order."""
    p_idx, j_idx = np.nonzero(mask.T)
    return p_idx, cut[j_idx, p_idx]


def greedy_box(
    p0: Sequence[float],
    obstacles: ObstacleSet,
    half_width: float | Sequence[float] = 2.0,
    r: float = 0.0,
    method: Method = "robust",
) -> GreedyBox:
    """Largest-volume-first greedy obstacle-free box around ``p0``.

    ``r`` (the safety radius) is used only by ``method="robust"`` to prefer moves
    that keep p0 inside the eroded box.
    """
    if method not in ("robust", "paper"):
        raise ValueError(f"method must be 'robust' or 'paper', got {method!r}")
    p0 = np.asarray(p0, dtype=float)
    if isinstance(half_width, float | int) and half_width > 0 and p0.shape == (3,) and np.isfinite(p0).all():
        initial = _checked_box(p0 - half_width, p0 + half_width)  # what Box.around gives, validated here
    else:
        initial = Box.around(p0, half_width)
    inside = obstacles.containing(p0)
    if inside.any():
        raise PositionInObstacleError(p0, int(np.argmax(inside)))

    # Only obstacles overlapping B_0 can overlap any box inside it.
    ids = np.flatnonzero(obstacles.overlapping(initial))
    o_lo, o_hi = obstacles.lo[ids], obstacles.hi[ids]
    m = len(ids)
    robust = method == "robust"
    if m <= SMALL_N:  # the same algorithm on Python floats: no numpy call per candidate on tiny arrays
        lo, hi, moves = _shrink_small(p0, initial, o_lo, o_hi, ids, r, robust)
        return GreedyBox(_checked_box(lo, hi), initial, p0, tuple(moves), method)
    # cut[j, p]: coordinate face p takes to exclude obstacle j; valid: p0 stays inside.
    cut = np.empty((m, 6))
    cut[:, 0::2], cut[:, 1::2] = o_hi, o_lo
    valid = np.empty((m, 6), dtype=bool)
    valid[:, 0::2], valid[:, 1::2] = o_hi < p0, o_lo > p0
    keeps_core = np.empty((m, 6), dtype=bool)
    keeps_core[:, 0::2], keeps_core[:, 1::2] = o_hi <= p0 - r, o_lo >= p0 + r

    lo, hi = initial.lo.copy(), initial.hi.copy()
    moves: list[Move] = []
    while True:
        over = (o_lo < hi).all(axis=1) & (lo < o_hi).all(axis=1)
        if not over.any():
            break
        crosses = np.empty((m, 6), dtype=bool)
        crosses[:, 0::2], crosses[:, 1::2] = o_lo < lo, o_hi > hi
        assoc = over[:, None] & crosses & valid
        faces = np.flatnonzero(assoc.any(axis=0))
        coords = np.array(
            [cut[assoc[:, p], p].max() if p % 2 == 0 else cut[assoc[:, p], p].min() for p in faces]
        ).reshape(-1)
        core_ok = np.where(faces % 2 == 0, coords <= p0[faces // 2] - r, coords >= p0[faces // 2] + r)
        single = over[:, None] & valid
        if robust and core_ok.any():
            faces, coords = faces[core_ok], coords[core_ok]
        elif robust and (single & keeps_core).any():
            faces, coords = _single_cuts(single & keeps_core, cut)
        elif not faces.size:
            faces, coords = _single_cuts(single, cut)
        best = int(np.argmax(_volume_if(lo, hi, faces, coords)))
        p, c = int(faces[best]), float(coords[best])
        (lo if p % 2 == 0 else hi)[p // 2] = c
        excluded = over & ~((o_lo < hi).all(axis=1) & (lo < o_hi).all(axis=1))
        moves.append(Move(FACES[p], c, tuple(int(i) for i in ids[excluded]), "shrink"))

    if robust and moves:
        _regrow(lo, hi, initial, o_lo, o_hi, ids, moves)
    return GreedyBox(Box(lo, hi), initial, p0, tuple(moves), method)


def _shrink_small(
    p0: np.ndarray, initial: Box, o_lo: np.ndarray, o_hi: np.ndarray, ids: np.ndarray, r: float, robust: bool
) -> tuple[np.ndarray, np.ndarray, list[Move]]:
    """:func:`greedy_box`'s shrink and re-grow on Python floats, for a few obstacles.

    Candidate by candidate the same comparisons, the same volumes (the same float operations
    in the same order as :func:`_volume_if`) and the same first-maximum tie rule as the numpy
    path: the same box and moves exactly (``tests/geometry/test_shrinking.py``).
    """
    P, L, H = p0.tolist(), initial.lo.tolist(), initial.hi.tolist()
    OL, OH, gid = o_lo.tolist(), o_hi.tolist(), ids.tolist()
    m = len(OL)
    # cut[j][p], valid[j][p], keeps[j][p] as in greedy_box, face order x_lo, x_hi, ...
    cut = [[OH[j][0], OL[j][0], OH[j][1], OL[j][1], OH[j][2], OL[j][2]] for j in range(m)]
    valid = [[cut[j][p] < P[p // 2] if p % 2 == 0 else cut[j][p] > P[p // 2] for p in range(6)] for j in range(m)]
    keeps = [
        [cut[j][p] <= P[p // 2] - r if p % 2 == 0 else cut[j][p] >= P[p // 2] + r for p in range(6)] for j in range(m)
    ]

    def overlapping() -> list[int]:
        return [
            j
            for j in range(m)
            if OL[j][0] < H[0] and OL[j][1] < H[1] and OL[j][2] < H[2]
            and L[0] < OH[j][0] and L[1] < OH[j][1] and L[2] < OH[j][2]
        ]  # fmt: skip

    def single_cuts(over: list[int], mask) -> list[tuple[int, float]]:
        return [(p, cut[j][p]) for p in range(6) for j in over if valid[j][p] and mask(j, p)]

    moves: list[Move] = []
    while True:
        over = overlapping()
        if not over:
            break
        cands = []
        for p in range(6):
            a = p // 2
            if p % 2 == 0:
                cs = [cut[j][p] for j in over if valid[j][p] and OL[j][a] < L[a]]
                if cs:
                    cands.append((p, max(cs)))
            else:
                cs = [cut[j][p] for j in over if valid[j][p] and OH[j][a] > H[a]]
                if cs:
                    cands.append((p, min(cs)))
        core = [(p, c) for p, c in cands if (c <= P[p // 2] - r if p % 2 == 0 else c >= P[p // 2] + r)]
        if robust and core:
            cands = core
        elif robust and any(valid[j][p] and keeps[j][p] for j in over for p in range(6)):
            cands = single_cuts(over, lambda j, p: keeps[j][p])
        elif not cands:
            cands = single_cuts(over, lambda j, p: True)
        size = [H[0] - L[0], H[1] - L[1], H[2] - L[2]]
        vol = size[0] * size[1] * size[2]
        best, best_v = None, -np.inf
        for p, c in cands:
            a = p // 2
            v = vol / size[a] * (H[a] - c if p % 2 == 0 else c - L[a])
            if best is None or v > best_v:  # first maximum, like np.argmax
                best, best_v = (p, c), v
        if best is None:
            raise ValueError("attempt to get argmax of an empty sequence")  # np.argmax's error, as the numpy path
        p, c = best
        (L if p % 2 == 0 else H)[p // 2] = c
        still = set(overlapping())
        moves.append(Move(FACES[p], float(c), tuple(gid[j] for j in over if j not in still), "shrink"))

    if robust and moves:
        IL, IH = initial.lo.tolist(), initial.hi.tolist()
        for p in range(6):
            a = p // 2
            if (H if p % 2 else L)[a] == (IH if p % 2 else IL)[a]:
                continue
            b, c = [k for k in range(3) if k != a]
            shadow = [
                j for j in range(m) if OL[j][b] < H[b] and L[b] < OH[j][b] and OL[j][c] < H[c] and L[c] < OH[j][c]
            ]
            if p % 2:
                new = min(IH[a], min((OL[j][a] for j in shadow if OL[j][a] >= H[a]), default=np.inf))
                grows = new > H[a]
            else:
                new = max(IL[a], max((OH[j][a] for j in shadow if OH[j][a] <= L[a]), default=-np.inf))
                grows = new < L[a]
            if grows:
                (H if p % 2 else L)[a] = new
                moves.append(Move(FACES[p], float(new), (), "regrow"))
    return np.array(L), np.array(H), moves


def _regrow(
    lo: np.ndarray,
    hi: np.ndarray,
    initial: Box,
    o_lo: np.ndarray,
    o_hi: np.ndarray,
    ids: np.ndarray,
    moves: list[Move],
) -> None:
    """Push each face outward (in face order) to the nearest blocking obstacle or B_0.

    Growing a face only widens the other faces' cross-sections, which can add
    blockers but never remove one, so a single pass leaves every face tight.
    """
    for p in range(6):
        a = p // 2
        if (hi if p % 2 else lo)[a] == (initial.hi if p % 2 else initial.lo)[a]:
            continue  # still at the initial box: cannot grow
        other = [k for k in range(3) if k != a]
        shadow = (o_lo[:, other] < hi[other]).all(axis=1) & (lo[other] < o_hi[:, other]).all(axis=1)
        if p % 2:
            block = shadow & (o_lo[:, a] >= hi[a])
            new = min(initial.hi[a], o_lo[block, a].min(initial=np.inf))
            grows = new > hi[a]
        else:
            block = shadow & (o_hi[:, a] <= lo[a])
            new = max(initial.lo[a], o_hi[block, a].max(initial=-np.inf))
            grows = new < lo[a]
        if grows:
            (hi if p % 2 else lo)[a] = new
            moves.append(Move(FACES[p], float(new), (), "regrow"))
