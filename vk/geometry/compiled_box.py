"""The greedy box of :mod:`vk.geometry.shrinking` in compiled C: the whole call in one C function.

``greedy_box.c`` (package data next to this module) is the scalar paths of :mod:`vk.geometry.shrinking`
(``_shrink_small`` for the cube, ``_sphere_small`` for the sphere) transcribed comparison for comparison and
float operation for float operation, in the same order, with the same first-maximum tie rules, compiled
without FMA contraction or fast-math: the box, the centre box and the moves are bit-identical to the Python
reference (``tests/geometry/test_compiled_box.py`` checks it on random scenes).  The C also does what the
Python does before the shrinking (B_0, the obstacles overlapping it, the position check); every case the
Python treats apart (p0 in an obstacle, half_width < r, more than ``SMALL_N`` obstacles overlapping B_0, ...)
comes back as a *fallback* and :func:`vk.geometry.shrinking.greedy_box` runs the Python path, which raises or
computes exactly as without the C.

The C is compiled once (:func:`vk.compiled.compile_library`, cached by source, compiler and flags); when it
cannot be built, :func:`compiled_box` warns once and returns None (the Python path serves every call).
"""

from __future__ import annotations

import ctypes
import subprocess
import threading
import warnings
from importlib import resources

import numpy as np

from vk.compiled import compile_library

__all__ = ["FLAGS", "KINDS", "CompiledBox", "compiled_box"]

#: -ffp-contract=off: no fused multiply-add (gcc contracts a * b + c by default where the target has FMA);
#: no -ffast-math: every operation is the IEEE double one Python does.
FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math"]

#: Move.kind by the C's kind code.
KINDS = ("shrink", "corner", "regrow")

_I64 = ctypes.POINTER(ctypes.c_int64)
_F64 = ctypes.POINTER(ctypes.c_double)


class _Work(ctypes.Structure):
    """``VkBoxWork`` of greedy_box.c."""

    _fields_ = [
        ("inp", ctypes.c_double * 8),
        ("olo", ctypes.c_void_p),
        ("ohi", ctypes.c_void_p),
        ("n", ctypes.c_int64),
        ("mode", ctypes.c_int64),
        ("limit", ctypes.c_int64),
        ("out", ctypes.c_double * 18),
        ("cap", ctypes.c_int64),
        ("cap_m", ctypes.c_int64),
        ("cap_e", ctypes.c_int64),
        ("cap_log", ctypes.c_int64),
        ("log", _F64),
        ("mv", _I64),
        ("mc", _F64),
        ("ex", _I64),
        ("iwork", _I64),
        ("dwork", _F64),
        ("cpw", ctypes.POINTER(ctypes.c_int)),
        ("ccw", _F64),
    ]


class _Workspace:
    """One thread's workspace: the C struct and the numpy arrays behind its pointers (kept alive here)."""

    def __init__(self, cap: int):
        self.cap = cap
        cap_m, cap_e = 6 * cap + 12, cap + 1  # a step clears >= 1 obstacle; <= 6 moves a step, 6 re-grows
        cap_log = 4 * cap_m + 6 * cap_e  # the moves of a corner step share its excluded ids
        self.log = np.zeros(cap_log)
        self.mv = np.zeros(4 * cap_m, np.int64)
        self.mc = np.zeros(cap_m)
        self.ex = np.zeros(cap_e, np.int64)
        self.iwork = np.zeros(3 * cap + 1, np.int64)
        self.dwork = np.zeros(6 * cap + 1)
        self.cpw = np.zeros(6 * cap + 6, np.intc)
        self.ccw = np.zeros(6 * cap + 6)
        w = self.work = _Work()
        w.cap, w.cap_m, w.cap_e, w.cap_log = cap, cap_m, cap_e, cap_log
        w.log, w.mc, w.dwork, w.ccw = (a.ctypes.data_as(_F64) for a in (self.log, self.mc, self.dwork, self.ccw))
        w.mv, w.ex, w.iwork = (a.ctypes.data_as(_I64) for a in (self.mv, self.ex, self.iwork))
        w.cpw = self.cpw.ctypes.data_as(ctypes.POINTER(ctypes.c_int))
        self.ptr = ctypes.addressof(w)
        self.out = np.ctypeslib.as_array(w.out)
        self.inp = np.ctypeslib.as_array(w.inp)
        self.key: tuple | None = None  # the inputs other than p0 last written (most calls repeat them)
        self.obstacles: tuple = ()  # (ObstacleSet, its lo, its hi, the contiguous copies passed to the C)


class CompiledBox:
    """The compiled greedy box (one library per process); see the module docstring.  Thread-safe: each
    thread has its own workspace.  Raises OSError / CalledProcessError when the C cannot be built."""

    def __init__(self):
        src = resources.files("vk.geometry").joinpath("greedy_box.c").read_text(encoding="utf-8")
        so, _ = compile_library(src, "vk_greedy_box", flags=FLAGS, libs=["-lm"])
        self._dll = ctypes.PyDLL(str(so))  # the GIL kept: a few microseconds of C, no release and re-take
        f = self._dll.vk_greedy_box
        f.restype = ctypes.c_int64
        f.argtypes = [ctypes.c_void_p]  # the inputs in the workspace: one argument converts faster than four
        self._f = f
        self._local = threading.local()

    def __call__(
        self, p0: np.ndarray, h: tuple[float, float, float], obstacles, r: float, rel_tol: float, mode: int, limit: int
    ) -> tuple[np.ndarray, list[float]] | None:
        """The box of p0 (3,) in B_0 = p0 -+ h (3 floats) among ``obstacles`` (at most ``limit`` of them overlapping
        B_0), ``mode`` bit 0 robust, bit 1 the sphere: ``(out, log)`` with ``out`` a fresh read-only array (18,):
        B_0 lo, hi; the box lo, hi; for the sphere the centre box lo, hi (else stale), and ``log`` the moves, each
        face, kind (the codes of :data:`vk.geometry.boxes.FACES` and :data:`KINDS`), coordinate, k, then k excluded
        obstacle ids; or None: use the Python path."""
        ws = getattr(self._local, "ws", None)
        if ws is None or (ws.cap < limit and ws.cap < len(obstacles)):
            ws = self._local.ws = _Workspace(max(min(limit, len(obstacles)), 32))
        o = ws.obstacles
        if not o or o[0] is not obstacles or o[1] is not obstacles.lo or o[2] is not obstacles.hi:
            lo = np.ascontiguousarray(obstacles.lo, dtype=np.float64).reshape(-1, 3)
            hi = np.ascontiguousarray(obstacles.hi, dtype=np.float64).reshape(-1, 3)
            ws.obstacles = (obstacles, obstacles.lo, obstacles.hi, lo, hi)
            w = ws.work
            w.olo, w.ohi, w.n = lo.ctypes.data, hi.ctypes.data, len(lo)
        key = (h, r, rel_tol, mode, limit)
        if key != ws.key:
            ws.inp[3:] = (*h, r, rel_tol)
            ws.work.mode, ws.work.limit = mode, limit
            ws.key = key
        ws.inp[:3] = p0
        k = self._f(ws.ptr)
        if k < 0:
            return None
        out = ws.out.copy()
        out.setflags(write=False)  # and so its slices, the boxes' lo and hi
        return out, ws.log[:k].tolist() if k else []


_lock = threading.Lock()
_state: list = []  # [CompiledBox | None] once tried


def compiled_box() -> CompiledBox | None:
    """The process's :class:`CompiledBox`, built on first use; None (with one warning) when the C cannot be built."""
    if _state:
        return _state[0]
    with _lock:
        if not _state:
            try:
                box: CompiledBox | None = CompiledBox()
            except (OSError, subprocess.CalledProcessError) as exc:
                detail = exc.stderr.decode(errors="replace")[:300] if getattr(exc, "stderr", None) else exc
                warnings.warn(f"no compiled greedy box ({detail}); using the Python one (slower)", stacklevel=4)
                box = None
            _state.append(box)
    return _state[0]
