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

Shapes (``shape``).  The vehicle is a sphere of radius r, and the MPC keeps its centre in
the box eroded by r.

* ``"cube"`` (the paper, all of the above): the box itself is obstacle-free, so the cube
  p +- r of every centre p in the eroded box is free.  Near an obstacle's edge or corner that
  is stricter than the sphere: a start whose r-sphere is clear but whose r-cube is not has
  no box with p0 in its eroded form.
* ``"sphere"``: the shrinking works on the *centre box* P, the set the centre may occupy,
  against the obstacles grown by the r-sphere (their Minkowski sums with a ball of radius r:
  boxes with rounded edges and corners).  P starts as B_0 eroded by r and is free when its
  Euclidean distance to every obstacle O is at least r,
  ``dist(P, O)^2 = sum_a max(0, O.lo_a - P.hi_a, P.lo_a - O.hi_a)^2 >= r^2``.
  **Guarantee: for every centre p in P the r-sphere around p is free of obstacles.**  The
  test is exact (dist(P, O) is the smallest distance from any centre in P to O), not a
  conservative bound, up to a relative rounding tolerance of 1e-12 on r^2.
  A cut is the smallest move of one face that clears an obstacle: with other^2 the squared
  gaps on the two other axes (other^2 < r^2, or the obstacle is clear), face x_hi goes to
  ``O.lo_x - sqrt(r^2 - other^2)`` and face x_lo to ``O.hi_x + sqrt(r^2 - other^2)``;
  moving one face changes the gaps the other obstacles see, so cuts are recomputed at every
  step.  A cut is valid when it keeps p0 in P: P is where the centre may be, so a box that
  loses p0 leaves the MPC infeasible at once, and as p0's r-sphere is free such a cut is
  never needed.  The candidates are as in the cube: per face, the obstacles sticking out
  through it (through the implied box below, as the cube's obstacles through the box) with
  valid cuts, the face moved to exclude all of them; when no face has one, every valid
  single cut.  Near an edge or corner no single cut may keep p0 (P's corner must sit inside
  the rounded corner); then the *corner move* of an obstacle moves the faces toward it at
  once to ``q + r (p0 - q) / |p0 - q|`` (q: the obstacle's point nearest to p0), which
  clears it and keeps p0; the largest volume wins among those.  Since validity already keeps
  p0, ``"robust"`` differs from ``"paper"`` by the re-grow only (each face pushed out to the
  nearest rounded obstacle or B_0 eroded by r).  Volumes are those of the implied box.
  A position whose r-sphere is not free (``dist(p0, O) < r``) raises
  :class:`PositionInObstacleError`.  With r = 0 the sphere is a point and the cube's rule
  is used.

  The result's :attr:`GreedyBox.box` is the *implied box* P grown by r (clipped to B_0), so
  that every consumer that erodes the box by r gets P: the MPC's position bounds, the
  kernel's b (the kernel's training constraint is "p in the box eroded by r"), the abort OCP.
  The implied box is **not** obstacle-free at its edges and corners (only its erosion is
  sphere-free): check it with :meth:`GreedyBox.is_free` or
  :meth:`vk.geometry.boxes.ObstacleSet.box_distance`, not ``overlapping``.

Paths.  With at most :data:`SMALL_N` obstacles overlapping B_0 (the MPC's scenes) the *scalar path* runs:
in compiled C (:mod:`vk.geometry.compiled_box`, ``greedy_box.c``: the whole call, ~10x faster) where a C
compiler is available, else (one warning) in Python (:func:`_shrink_small`, :func:`_sphere_small`, the
reference the C transcribes).  More obstacles: the numpy path.  All three give the same box and moves bit for
bit (``tests/geometry/test_shrinking.py``, ``test_sphere_shrinking.py``, ``test_compiled_box.py``);
:data:`COMPILED` = False forces the Python paths, :data:`SMALL_N` = -1 the numpy path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from vk.geometry.boxes import FACES, Box, ObstacleSet, b_from_box
from vk.geometry.compiled_box import KINDS, compiled_box

__all__ = [
    "GreedyBox",
    "Move",
    "PositionInObstacleError",
    "Shape",
    "greedy_box",
    "sphere_core_box",
    "sphere_corner",
    "sphere_cuts",
    "sphere_free_boxes",
]

Method = Literal["robust", "paper"]
Shape = Literal["sphere", "cube"]

#: At most this many obstacles overlapping B_0: the scalar path (compiled, or :func:`_shrink_small` /
#: :func:`_sphere_small`; the numpy path's result exactly).  -1: always the numpy path.
SMALL_N = 30

#: The scalar path in compiled C (:mod:`vk.geometry.compiled_box`, the Python scalar path's box and moves bit for
#: bit) where a C compiler is available (else, with one warning, the Python one).  False: the Python paths only
#: (the reference, e.g. for tests).
COMPILED = True

_FLOAT = np.dtype(float)
_FACE_OF = dict(enumerate(FACES))  # by the C's face code (a float: the same key)
_KIND_OF = dict(enumerate(KINDS))


class PositionInObstacleError(ValueError):
    """The reference position lies inside (or on the boundary of) an obstacle; for the ``sphere`` shape:
    its r-sphere meets one (``distance`` < r)."""

    def __init__(self, p0: np.ndarray, index: int, r: float | None = None, distance: float | None = None):
        self.index = index
        self.distance = distance
        where = np.round(p0, 6).tolist()
        if distance is None:
            super().__init__(f"position {where} lies inside obstacle {index}: no free box contains it")
        else:
            super().__init__(
                f"position {where}: its r-sphere (r = {r:.3f} m) meets obstacle {index} (distance {distance:.4f} m):"
                " no box keeps it free"
            )


@dataclass(frozen=True)
class Move:
    """One applied face move: the face, its new coordinate, the obstacles it excluded."""

    face: str
    coordinate: float  # of the face of GreedyBox.box (for the sphere: of the implied box)
    obstacles: tuple[int, ...]
    kind: Literal["shrink", "corner", "regrow"]  # corner: one of the faces of a sphere corner move


@dataclass(frozen=True, eq=False)
class GreedyBox:
    """Result of :func:`greedy_box`."""

    box: Box  # the box the consumers see (sphere: the implied box, P grown by r)
    initial: Box  # B_0 = p0 +- half_width
    p0: np.ndarray
    moves: tuple[Move, ...]
    method: Method
    shape: Shape = "cube"
    r: float = 0.0
    centers: Box | None = field(default=None, repr=False)  # sphere: P as computed (not re-derived from box)

    @property
    def b(self) -> np.ndarray:
        """Face distances of the box from p0."""
        return b_from_box(self.box, self.p0)

    @property
    def center_box(self) -> Box:
        """P: where the vehicle's centre may be (the box eroded by r; for the sphere, exactly as computed)."""
        return self.centers if self.centers is not None else self.box.eroded(self.r)

    def eroded(self, r: float) -> Box:
        return self.box.eroded(r)

    def is_free(self, obstacles: ObstacleSet, tol: float = 1e-9) -> bool:
        """The result's guarantee, checked: cube: the box overlaps no obstacle; sphere: every centre in
        :attr:`center_box` keeps its r-sphere free (up to ``tol``)."""
        if self.shape == "cube" or self.r <= 0:
            return obstacles.admits(self.box, self.r, "cube")
        p = self.center_box
        return not len(obstacles) or bool(obstacles.box_distance(p).min() >= self.r - tol)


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
    shape: Shape = "cube",
) -> GreedyBox:
    """Largest-volume-first greedy box around ``p0`` (see the module docstring).

    ``shape="cube"`` (the paper's box, the default of this function): an obstacle-free box; ``r`` (the
    safety radius) is used only by ``method="robust"`` to prefer moves that keep p0 inside the eroded box.
    ``shape="sphere"``: the implied box of a centre box P whose every centre keeps its r-sphere free.
    """
    if method not in ("robust", "paper"):
        raise ValueError(f"method must be 'robust' or 'paper', got {method!r}")
    if shape not in ("sphere", "cube"):
        raise ValueError(f"shape must be 'sphere' or 'cube', got {shape!r}")
    if type(p0) is not np.ndarray or p0.dtype is not _FLOAT:  # np.asarray's result, without its call
        p0 = np.asarray(p0, dtype=float)
    if COMPILED and p0.shape == (3,) and (g := _greedy_compiled(p0, obstacles, half_width, r, method, shape)):
        return g
    if isinstance(half_width, float | int) and half_width > 0 and p0.shape == (3,) and np.isfinite(p0).all():
        initial = _checked_box(p0 - half_width, p0 + half_width)  # what Box.around gives, validated here
    else:
        initial = Box.around(p0, half_width)
    if shape == "sphere" and r > 0:
        return _greedy_sphere(p0, initial, obstacles, float(r), method)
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
        return GreedyBox(_checked_box(lo, hi), initial, p0, tuple(moves), method, "cube", r)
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
    return GreedyBox(Box(lo, hi), initial, p0, tuple(moves), method, "cube", r)


def _greedy_compiled(
    p0: np.ndarray, obstacles: ObstacleSet, half_width, r, method: Method, shape: Shape
) -> GreedyBox | None:
    """:func:`greedy_box` in compiled C (:mod:`vk.geometry.compiled_box`): the scalar paths' box and moves bit for
    bit, or None where the Python path is to run (no C compiler; more than :data:`SMALL_N` obstacles overlapping
    B_0; an error to raise; an ``r`` or ``half_width`` of another type than Python's or numpy's float or int)."""
    lib = compiled_box()
    if lib is None or not isinstance(r, float | int):
        return None
    initial = None
    if isinstance(half_width, float | int) and half_width > 0:
        h = (float(half_width),) * 3  # B_0 = p0 -+ h, computed by the C as Python computes it
    else:
        initial = Box.around(p0, half_width)  # validates half_width (raises as the Python path)
        h = tuple(np.broadcast_to(np.array(half_width, dtype=float), (3,)).tolist())
    sphere = shape == "sphere" and r > 0
    res = lib(p0, h, obstacles, float(r), SPHERE_REL_TOL, (method == "robust") | (sphere << 1), SMALL_N)
    if res is None:
        return None
    out, log = res
    moves, i, k = [], 0, len(log)
    while i < k:  # face, kind, coordinate, n, then n excluded ids
        n = int(log[i + 3])
        m = object.__new__(Move)  # Move(face, coordinate, obstacles, kind): the same __dict__, without __init__
        m.__dict__.update(
            face=_FACE_OF[log[i]],
            coordinate=log[i + 2],
            obstacles=tuple(map(int, log[i + 4 : i + 4 + n])),
            kind=_KIND_OF[log[i + 1]],
        )
        moves.append(m)
        i += 4 + n
    moves = tuple(moves)
    if initial is None:
        initial = _view_box(out[0:3], out[3:6])
    box = _view_box(out[6:9], out[9:12])
    # GreedyBox(box, initial, p0, moves, method, shape, r, centers) without the frozen dataclass's eight
    # object.__setattr__ calls: the same instance __dict__ (test_compiled_box.py compares vars())
    g = object.__new__(GreedyBox)
    g.__dict__.update(
        box=box,
        initial=initial,
        p0=p0,
        moves=moves,
        method=method,
        shape="sphere" if sphere else "cube",
        r=float(r) if sphere else r,
        centers=_view_box(out[12:15], out[15:18]) if sphere else None,
    )
    return g


def _view_box(lo: np.ndarray, hi: np.ndarray) -> Box:
    """``Box(lo, hi)`` for read-only float arrays (3,) already known finite: :func:`_checked_box` without its
    ``setflags`` calls."""
    box = object.__new__(Box)
    object.__setattr__(box, "lo", lo)
    object.__setattr__(box, "hi", hi)
    return box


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


# --- the sphere shape -------------------------------------------------------------------------------

#: Relative tolerance on r^2 of the sphere's distance test: a cut puts a face where the distance is r
#: exactly, which rounding may leave an ulp short; without it such an obstacle would be cut again.
SPHERE_REL_TOL = 1e-12

_AXIS = np.array([0, 0, 1, 1, 2, 2])
_IS_LO = np.array([True, False, True, False, True, False])


def sphere_cuts(
    lo: np.ndarray, hi: np.ndarray, o_lo: np.ndarray, o_hi: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """The centre box [lo, hi] against obstacles (m, 3) grown by the r-sphere.

    Returns ``(violating (m,), cut (m, 6))``: which obstacles are closer than r to the box (up to
    :data:`SPHERE_REL_TOL`), and ``cut[j, p]``, the coordinate face p (x_lo, x_hi, ...) takes to clear
    obstacle j, the other faces staying: ``O.hi_a + sqrt(r^2 - other^2)`` for a lo face,
    ``O.lo_a - sqrt(r^2 - other^2)`` for a hi face (other^2: the squared gaps on the two other axes).
    For a violating obstacle a cut that keeps some point of the box (p0, a core) is an inward move.
    """
    g = np.maximum(np.maximum(o_lo - hi, lo - o_hi), 0.0)
    sq = g * g
    other = np.empty_like(sq)
    other[:, 0] = sq[:, 1] + sq[:, 2]
    other[:, 1] = sq[:, 0] + sq[:, 2]
    other[:, 2] = sq[:, 0] + sq[:, 1]
    r2 = r * r
    violating = sq[:, 0] + other[:, 0] < r2 * (1.0 - SPHERE_REL_TOL)
    root = np.sqrt(np.maximum(r2 - other, 0.0))
    cut = np.empty((len(g), 6))
    cut[:, 0::2] = o_hi + root
    cut[:, 1::2] = o_lo - root
    return violating, cut


def sphere_corner(
    core_lo: np.ndarray, core_hi: np.ndarray, o_lo: np.ndarray, o_hi: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Corner moves: for each obstacle (m, 3) at distance >= r from the core box [core_lo, core_hi], the
    face targets ``(t_lo (m, 3), t_hi (m, 3))`` that clear it while keeping the core: the centre box
    ``[max(lo, t_lo), min(hi, t_hi)]`` is at distance >= r from the obstacle and contains the core.

    With u the separation of core and obstacle (per axis, the gap between them, signed: positive when the
    obstacle lies above) and n = |u| >= r, each face facing the obstacle goes to ``r |u_a| / n`` from it:
    the gaps then add up to r exactly, and as r / n <= 1 the face stays outside the core.  Faces not
    facing the obstacle get -inf / +inf (no move).
    """
    above = o_lo - core_hi
    below = core_lo - o_hi
    u = np.where(above > 0, above, np.where(below > 0, below, 0.0))  # |u_a|
    n = np.sqrt((u * u).sum(axis=1))
    f = np.minimum(r / np.where(n > 0, n, np.inf), 1.0)[:, None]
    t_hi = np.where(above > 0, np.maximum(o_lo - u * f, core_hi), np.inf)
    t_lo = np.where(below > 0, np.minimum(o_hi + u * f, core_lo), -np.inf)
    return t_lo, t_hi


def sphere_free_boxes(lo: np.ndarray, hi: np.ndarray, obstacles: ObstacleSet, r: float) -> np.ndarray:
    """For centre boxes [lo, hi] (n, 3): whether every centre in each keeps its r-sphere free, i.e. the box is
    at least r from every obstacle (up to :data:`SPHERE_REL_TOL`, as :func:`sphere_cuts`) -> (n,) bool."""
    lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
    if not len(obstacles):
        return np.ones(len(lo), dtype=bool)
    g = np.maximum(np.maximum(obstacles.lo[None] - hi[:, None], lo[:, None] - obstacles.hi[None]), 0.0)
    return ((g * g).sum(axis=2) >= r * r * (1.0 - SPHERE_REL_TOL)).all(axis=1)


def sphere_core_box(core_lo: np.ndarray, core_hi: np.ndarray, initial: Box, obstacles: ObstacleSet, r: float) -> Box:
    """The implied box of a greedy centre box that keeps the core box [core_lo, core_hi] (e.g. the route ahead).

    The centre box starts as B_0 = ``initial`` eroded by r; while it is closer than r to an obstacle, the cut
    (:func:`sphere_cuts`) that keeps the core with the largest implied volume is applied, or, when no cut keeps
    it (near an edge or corner), the corner move of the core (:func:`sphere_corner`) with the largest volume.
    Each step clears an obstacle for good.  The core must lie in B_0 eroded by r and be sphere-free
    (:func:`sphere_free_boxes`); the result's erosion by r contains it and keeps every centre's r-sphere free.
    """
    lo, hi = initial.lo + r, initial.hi - r
    if not (np.all(lo <= core_lo) and np.all(core_hi <= hi) and sphere_free_boxes(core_lo, core_hi, obstacles, r)[0]):
        raise ValueError("sphere_core_box: the core must lie in B_0 eroded by r and keep r from every obstacle")
    near, _ = sphere_cuts(lo, hi, obstacles.lo, obstacles.hi, r)
    o_lo, o_hi = obstacles.lo[near], obstacles.hi[near]
    corner: tuple[np.ndarray, np.ndarray] | None = None
    while len(o_lo):
        viol, cut = sphere_cuts(lo, hi, o_lo, o_hi, r)
        if not viol.any():
            break
        keep = viol[:, None] & np.where(_IS_LO, cut <= core_lo[_AXIS], cut >= core_hi[_AXIS])
        if keep.any():
            size = hi - lo + 2 * r
            side = np.where(_IS_LO, hi[_AXIS] - cut, cut - lo[_AXIS]) + 2 * r
            vol = np.where(keep, side * (size.prod() / size[_AXIS]), -np.inf)
            j, f = divmod(int(np.argmax(vol)), 6)
            (lo if f % 2 == 0 else hi)[f // 2] = cut[j, f]
            continue
        if corner is None:
            corner = sphere_corner(core_lo, core_hi, o_lo, o_hi, r)
        new_lo, new_hi = np.maximum(lo, corner[0][viol]), np.minimum(hi, corner[1][viol])
        k = int(np.argmax(np.prod(new_hi - new_lo + 2 * r, axis=1)))
        lo, hi = new_lo[k], new_hi[k]
    return _implied(lo, hi, r, initial)


def _implied(lo: np.ndarray, hi: np.ndarray, r: float, initial: Box) -> Box:
    """The implied box of the centre box [lo, hi]: grown by r, clipped to B_0 (rounding only)."""
    return _checked_box(np.maximum(lo - r, initial.lo), np.minimum(hi + r, initial.hi))


def _face_coord(p: int, c: float, r: float, initial: Box) -> float:
    """The implied box's coordinate of face p at centre-box coordinate c."""
    a = p // 2
    return float(max(c - r, initial.lo[a]) if p % 2 == 0 else min(c + r, initial.hi[a]))


def _greedy_sphere(p0: np.ndarray, initial: Box, obstacles: ObstacleSet, r: float, method: Method) -> GreedyBox:
    """:func:`greedy_box` for ``shape="sphere"`` (the module docstring's rules)."""
    IL, IH = initial.lo.tolist(), initial.hi.tolist()
    L0, H0 = [v + r for v in IL], [v - r for v in IH]  # P_0 = B_0 eroded by r (as numpy would round it)
    if L0[0] > H0[0] or L0[1] > H0[1] or L0[2] > H0[2]:
        raise ValueError(f"shape 'sphere': half_width must be >= r = {r} on every axis, got {initial.size / 2}")
    # the obstacles within r of p0 overlap B_0 (half_width >= r), and so do those within r of P_0
    ids = np.flatnonzero(obstacles.overlapping(initial))
    if len(ids) <= SMALL_N:
        L, H, moves = _sphere_small(p0, initial, L0, H0, obstacles.lo[ids], obstacles.hi[ids], ids, r, method)
        implied = _checked_box(
            np.array([max(L[a] - r, IL[a]) for a in range(3)]), np.array([min(H[a] + r, IH[a]) for a in range(3)])
        )
        centers = _checked_box(np.array(L), np.array(H))
        return GreedyBox(implied, initial, p0, tuple(moves), method, "sphere", r, centers)
    lo0, hi0 = np.array(L0), np.array(H0)
    o_lo, o_hi = obstacles.lo[ids], obstacles.hi[ids]
    r2t = r * r * (1.0 - SPHERE_REL_TOL)
    gp = np.maximum(np.maximum(o_lo - p0, p0 - o_hi), 0.0)
    dp = (gp * gp).sum(axis=1)
    bad = dp < r2t
    if bad.any():
        j = int(np.argmax(bad))
        raise PositionInObstacleError(p0, int(ids[j]), r, float(np.sqrt(dp[j])))
    lo, hi = lo0.copy(), hi0.copy()
    # P only shrinks, so an obstacle clear of P_0 stays clear (and never blocks the re-grow inside P_0)
    near, _ = sphere_cuts(lo, hi, o_lo, o_hi, r)
    ids, o_lo, o_hi = ids[near], o_lo[near], o_hi[near]
    moves: list[Move] = []
    corner: tuple[np.ndarray, np.ndarray] | None = None
    pending: tuple[list[Move], np.ndarray] | None = None  # the last step's moves, their obstacles still open
    while True:
        viol, cut = sphere_cuts(lo, hi, o_lo, o_hi, r)
        if pending is not None:
            done = tuple(int(i) for i in ids[pending[1] & ~viol])
            moves.extend(Move(m.face, m.coordinate, done, m.kind) for m in pending[0])
            pending = None
        if not viol.any():
            break
        valid = viol[:, None] & np.where(_IS_LO, cut <= p0[_AXIS], cut >= p0[_AXIS])
        crosses = np.empty(valid.shape, dtype=bool)
        crosses[:, 0::2], crosses[:, 1::2] = o_lo < lo - r, o_hi > hi + r
        assoc = valid & crosses
        size = hi - lo + 2 * r  # the implied box's
        if assoc.any():
            d = np.where(assoc, cut, np.where(_IS_LO, -np.inf, np.inf))
            coord6 = np.where(_IS_LO, d.max(axis=0), d.min(axis=0))
            faces = np.flatnonzero(assoc.any(axis=0))
            coords = coord6[faces]
        elif valid.any():
            faces, coords = _single_cuts(valid, cut)
        else:  # near an edge or corner: no single face move clears an obstacle and keeps p0
            if corner is None:
                corner = sphere_corner(p0, p0, o_lo, o_hi, r)
            new_lo = np.maximum(lo, corner[0][viol])
            new_hi = np.minimum(hi, corner[1][viol])
            k = int(np.argmax(np.prod(new_hi - new_lo + 2 * r, axis=1)))
            step = []
            for p in range(6):
                a, new = p // 2, (new_lo[k] if p % 2 == 0 else new_hi[k])[p // 2]
                if new != (lo if p % 2 == 0 else hi)[a]:
                    (lo if p % 2 == 0 else hi)[a] = new
                    step.append(Move(FACES[p], _face_coord(p, float(new), r, initial), (), "corner"))
            pending = (step, viol)
            continue
        side = np.where(faces % 2 == 0, hi[faces // 2] - coords, coords - lo[faces // 2]) + 2 * r
        best = int(np.argmax(np.prod(size) / size[faces // 2] * side))
        p, c = int(faces[best]), float(coords[best])
        (lo if p % 2 == 0 else hi)[p // 2] = c
        pending = ([Move(FACES[p], _face_coord(p, c, r, initial), (), "shrink")], viol)

    if method == "robust" and moves:
        _regrow_sphere(lo, hi, lo0, hi0, o_lo, o_hi, r, initial, moves)
    centers = _checked_box(lo, hi)
    return GreedyBox(_implied(lo, hi, r, initial), initial, p0, tuple(moves), method, "sphere", r, centers)


def _regrow_sphere(
    lo: np.ndarray,
    hi: np.ndarray,
    lo0: np.ndarray,
    hi0: np.ndarray,
    o_lo: np.ndarray,
    o_hi: np.ndarray,
    r: float,
    initial: Box,
    moves: list[Move],
) -> None:
    """Push each face of the centre box outward (in face order) to the nearest rounded obstacle or P_0.

    An obstacle limits face x_hi when it lies ahead (O.lo_x >= hi_x) with other^2 < r^2 on the two other
    axes, at ``O.lo_x - sqrt(r^2 - other^2)``.  Growing a face only narrows the gaps the other faces see,
    which can lower their limits but never raise one: a single pass leaves every face tight.
    """
    r2 = r * r
    for p in range(6):
        a = p // 2
        if (hi if p % 2 else lo)[a] == (hi0 if p % 2 else lo0)[a]:
            continue
        b, c = [k for k in range(3) if k != a]
        gb = np.maximum(np.maximum(o_lo[:, b] - hi[b], lo[b] - o_hi[:, b]), 0.0)
        gc = np.maximum(np.maximum(o_lo[:, c] - hi[c], lo[c] - o_hi[:, c]), 0.0)
        other = gb * gb + gc * gc
        shadow = other < r2
        root = np.sqrt(np.maximum(r2 - other, 0.0))
        if p % 2:
            block = shadow & (o_lo[:, a] >= hi[a])
            new = min(hi0[a], (o_lo[block, a] - root[block]).min(initial=np.inf))
            grows = new > hi[a]
        else:
            block = shadow & (o_hi[:, a] <= lo[a])
            new = max(lo0[a], (o_hi[block, a] + root[block]).max(initial=-np.inf))
            grows = new < lo[a]
        if grows:
            (hi if p % 2 else lo)[a] = new
            moves.append(Move(FACES[p], _face_coord(p, float(new), r, initial), (), "regrow"))


def _sphere_small(
    p0: np.ndarray,
    initial: Box,
    L0: list[float],
    H0: list[float],
    o_lo: np.ndarray,
    o_hi: np.ndarray,
    ids: np.ndarray,
    r: float,
    method: Method,
) -> tuple[list[float], list[float], list[Move]]:
    """:func:`_greedy_sphere` on Python floats, for a few obstacles: the same comparisons and the same float
    operations in the same order as :func:`sphere_cuts`, :func:`sphere_corner` and :func:`_regrow_sphere`,
    the same first-maximum tie rule: the same box and moves exactly (``tests/geometry/test_sphere_shrinking.py``).
    Only the obstacles still violating are re-evaluated (P only shrinks, so a cleared one stays clear)."""
    P, L, H = p0.tolist(), list(L0), list(H0)
    OL, OH, gid = o_lo.tolist(), o_hi.tolist(), ids.tolist()
    r2 = r * r
    r2t = r2 * (1.0 - SPHERE_REL_TOL)
    r_2 = 2 * r
    sqrt, inf = math.sqrt, math.inf

    def sq_gap(ol: float, oh: float, lo: float, hi: float) -> float:
        a, b = ol - hi, lo - oh  # np.maximum(np.maximum(a, b), 0.0), squared
        g = a if a > b else b
        return g * g if g > 0.0 else 0.0

    for j in range(len(OL)):
        ol, oh = OL[j], OH[j]
        d2 = sq_gap(ol[0], oh[0], P[0], P[0]) + sq_gap(ol[1], oh[1], P[1], P[1]) + sq_gap(ol[2], oh[2], P[2], P[2])
        if d2 < r2t:
            raise PositionInObstacleError(p0, gid[j], r, sqrt(d2))

    def cuts(j: int) -> list[float] | None:
        """sphere_cuts for obstacle j: its cut (6) when it is violating, else None."""
        ol, oh = OL[j], OH[j]
        s0 = sq_gap(ol[0], oh[0], L[0], H[0])
        s1 = sq_gap(ol[1], oh[1], L[1], H[1])
        s2 = sq_gap(ol[2], oh[2], L[2], H[2])
        t0 = s1 + s2
        if not s0 + t0 < r2t:
            return None
        t0, t1, t2 = r2 - t0, r2 - (s0 + s2), r2 - (s0 + s1)
        q0 = sqrt(t0 if t0 > 0.0 else 0.0)
        q1 = sqrt(t1 if t1 > 0.0 else 0.0)
        q2 = sqrt(t2 if t2 > 0.0 else 0.0)
        return [oh[0] + q0, ol[0] - q0, oh[1] + q1, ol[1] - q1, oh[2] + q2, ol[2] - q2]

    C = {j: c for j in range(len(OL)) if (c := cuts(j)) is not None}
    near = list(C)  # P only shrinks: the others stay clear
    V = near
    corner: dict[int, tuple[list[float], list[float]]] = {}
    moves: list[Move] = []
    while V:
        cands = []
        for p in range(6):
            a = p // 2
            pa = P[a]
            best_c = None
            if p % 2 == 0:
                la = L[a] - r
                for j in V:
                    c = C[j][p]
                    if c <= pa and OL[j][a] < la and (best_c is None or c > best_c):
                        best_c = c
            else:
                ha = H[a] + r
                for j in V:
                    c = C[j][p]
                    if c >= pa and OH[j][a] > ha and (best_c is None or c < best_c):
                        best_c = c
            if best_c is not None:
                cands.append((p, best_c))
        if not cands:
            # every valid single cut, face-major then obstacle order (_single_cuts)
            cands = [
                (p, C[j][p])
                for p in range(6)
                for j in V
                if (C[j][p] <= P[p // 2] if p % 2 == 0 else C[j][p] >= P[p // 2])
            ]
        if cands:
            size = [H[0] - L[0] + r_2, H[1] - L[1] + r_2, H[2] - L[2] + r_2]
            vol = size[0] * size[1] * size[2]
            best, best_v = cands[0], -inf
            for k, (p, c) in enumerate(cands):
                a = p // 2
                v = vol / size[a] * ((H[a] - c if p % 2 == 0 else c - L[a]) + r_2)
                if k == 0 or v > best_v:  # first maximum, like np.argmax
                    best, best_v = (p, c), v
            p, c = best
            (L if p % 2 == 0 else H)[p // 2] = c
            step = [Move(FACES[p], _face_coord(p, c, r, initial), (), "shrink")]
        else:  # the corner move (sphere_corner with the core p0)
            for j in V:
                if j not in corner:
                    ol, oh = OL[j], OH[j]
                    ab = [ol[0] - P[0], ol[1] - P[1], ol[2] - P[2]]
                    be = [P[0] - oh[0], P[1] - oh[1], P[2] - oh[2]]
                    u = [ab[a] if ab[a] > 0 else (be[a] if be[a] > 0 else 0.0) for a in range(3)]
                    n = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
                    f = min(r / (n if n > 0 else inf), 1.0)
                    t_lo = [min(oh[a] + u[a] * f, P[a]) if be[a] > 0 else -inf for a in range(3)]
                    t_hi = [max(ol[a] - u[a] * f, P[a]) if ab[a] > 0 else inf for a in range(3)]
                    corner[j] = (t_lo, t_hi)
            best, best_v = None, -inf
            for j in V:
                nl = [max(L[a], corner[j][0][a]) for a in range(3)]
                nh = [min(H[a], corner[j][1][a]) for a in range(3)]
                v = (nh[0] - nl[0] + r_2) * (nh[1] - nl[1] + r_2) * (nh[2] - nl[2] + r_2)
                if best is None or v > best_v:
                    best, best_v = (nl, nh), v
            nl, nh = best
            step = []
            for p in range(6):
                a = p // 2
                new = nl[a] if p % 2 == 0 else nh[a]
                if new != (L if p % 2 == 0 else H)[a]:
                    (L if p % 2 == 0 else H)[a] = new
                    step.append(Move(FACES[p], _face_coord(p, new, r, initial), (), "corner"))
        C = {j: c for j in V if (c := cuts(j)) is not None}
        done = tuple(gid[j] for j in V if j not in C)
        moves.extend(Move(mv.face, mv.coordinate, done, mv.kind) for mv in step)
        V = list(C)

    if method == "robust" and moves:
        for p in range(6):
            a = p // 2
            if (H if p % 2 else L)[a] == (H0 if p % 2 else L0)[a]:
                continue
            b, c = [k for k in range(3) if k != a]
            lim = []
            for j in near:
                ol, oh = OL[j], OH[j]
                other = sq_gap(ol[b], oh[b], L[b], H[b]) + sq_gap(ol[c], oh[c], L[c], H[c])
                if other < r2 and (ol[a] >= H[a] if p % 2 else oh[a] <= L[a]):
                    q = r2 - other
                    q = sqrt(q if q > 0.0 else 0.0)
                    lim.append(ol[a] - q if p % 2 else oh[a] + q)
            if p % 2:
                new = min(H0[a], min(lim, default=inf))
                grows = new > H[a]
            else:
                new = max(L0[a], max(lim, default=-inf))
                grows = new < L[a]
            if grows:
                (H if p % 2 else L)[a] = new
                moves.append(Move(FACES[p], _face_coord(p, new, r, initial), (), "regrow"))
    return L, H, moves
