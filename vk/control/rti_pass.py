"""The real-time iteration's line search and rollout check in one compiled pass.

After the QP, the SQP's step needs (:mod:`vk.control.sqp`, :mod:`vk.control.mpc`):

1. the backtracking line search on the l1 merit f(w) + mu * violation(w) (violation: the dynamics gaps of
   one shooting pass, weighted, the kernel row's shortfall at its stage, the bounds), full step first,
   halved up to ``line_search_steps`` times;
2. the plan's feasibility check: the accepted iterate's inputs clipped to [0, 1], rolled out from x0 on the
   prediction model, the rollout's excess over the eroded box and the attitude bound, and the terminal
   margin (the kernel's exact margin at x_N, or -||nu_N|| for ``equilibrium``).

In numpy these are ~20 calls of small array operations, two CasADi calls and two or more kernel calls per
step.  :class:`RtiPass` does both in one C call without arguments (arrays registered once): the stage
function F is CasADi's generated C of the same SX expression as the SQP's compiled stage (compiled with the
same flags, so the rollout is the same to the bit), the kernel's terminal function is the compiled network's
own ``vk_terminal`` called through a function pointer.  The arithmetic is the numpy code's, except that sums
run in index order (numpy's are pairwise): the merit values agree to rounding.

Used where it applies: a hard kernel row or none (not ``soft``: its merit adds a penalty), the compiled
kernel evaluator, the compiled stage functions; the check part only for the terminal kinds ``kernel``,
``equilibrium`` and ``none`` without a tube (the receding constraint's safe-stage search and the tube's
per-stage limits stay in numpy).  :func:`build` returns None (the caller keeps the numpy path) otherwise, or
with a warning when the C cannot be built.
"""

from __future__ import annotations

import ctypes
import subprocess
import warnings
from importlib import resources

import casadi as ca
import numpy as np

from vk.compiled import compile_library
from vk.control.stages import CC_FLAGS, linearised_stage
from vk.model.dynamics import NX

__all__ = ["RtiPass", "build"]

NU = 6
_PAR = 14


def _source(step: ca.Function) -> str:
    cg = ca.CodeGenerator("vk_rti_pass.c", {"with_header": False})
    cg.add(step)
    own = resources.files("vk.control").joinpath("rti_pass.c").read_text(encoding="utf-8")
    return cg.dump() + "\n" + own


class RtiPass:
    """The compiled pass of one SQP solver's problem (horizon, model, kernel): fill, :meth:`run`, read."""

    def __init__(self, dll: ctypes.CDLL, horizon: int, terminal, row: bool, kind: int):
        self._dll, self.N = dll, horizon
        N = horizon
        nw = (NX + NU) * N + NX
        net = getattr(terminal, "kernel", None) if terminal is not None else None
        handle = getattr(net, "_h", None)
        fn = ctypes.cast(net._dll.vk_terminal, ctypes.c_void_p).value if handle else None
        self._net = net  # kept alive: the C holds its handle
        self._h = dll.rp_create(N, handle, fn)
        if not self._h:
            raise MemoryError("the RTI pass's buffers could not be allocated")
        shapes = dict.fromkeys(("w", "dw", "H", "g", "lbw", "ubw", "trial"), nw)
        shapes |= {"x0": NX, "klo": 3, "khi": 3, "blo": 3, "bhi": 3, "par": _PAR, "out": 5}
        shapes |= {"X": NX * (N + 1), "U": NU * N, "gap": NX * N}
        self.arrays = {k: np.zeros(n) for k, n in shapes.items()}
        for k, a in self.arrays.items():
            setattr(self, k, a)
        order = ("w", "dw", "H", "g", "lbw", "ubw", "x0", "klo", "khi", "blo", "bhi", "par", "out", "trial", "X", "U")
        dll.rp_register(self._h, *(self.arrays[k].ctypes.data for k in (*order, "gap")))  # rp_register's order
        self.par[10] = 1.0 if row else 0.0
        self.par[12] = kind
        if terminal is not None:
            self.par[5], self.par[6], self.par[7] = terminal.alpha, terminal.eps, terminal.b_max
        self._run = dll.rp_run
        self._runh = self._h

    def run(self) -> None:
        self._run(self._runh)

    def __del__(self):
        h, self._h = getattr(self, "_h", None), None
        if h:
            self._dll.rp_free(h)


_DLL: dict[str, ctypes.CDLL | None] = {}


def build(problem, terminal, row: str) -> RtiPass | None:
    """The pass for ``problem`` (an :class:`vk.control.ocp.OcpProblem`) with the solver's ``terminal`` (its
    compiled kernel evaluator, or None) and kernel ``row`` (``none``, ``hard``, ``soft``, ``receding``); None
    where it does not apply (see the module docstring)."""
    if row == "soft":
        return None
    if row != "none" and not hasattr(getattr(terminal, "kernel", None), "_h"):
        return None  # the kernel without its compiled evaluator: numpy
    _, step = linearised_stage(problem.model, problem.ts, problem.substeps, compile=False)
    src = _source(step)
    if src not in _DLL:
        try:
            so, _ = compile_library(src, "vk_rti_pass", flags=CC_FLAGS, libs=["-lm"])
            dll = ctypes.CDLL(str(so))
            p = ctypes.c_void_p
            dll.rp_create.restype = p
            dll.rp_create.argtypes = [ctypes.c_int, p, p]
            dll.rp_register.restype = None
            dll.rp_register.argtypes = [p] * 18
            dll.rp_run.restype = None
            dll.rp_run.argtypes = [p]
            dll.rp_free.restype = None
            dll.rp_free.argtypes = [p]
            _DLL[src] = dll
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = exc.stderr.decode(errors="replace")[:300] if getattr(exc, "stderr", None) else exc
            warnings.warn(f"could not compile the RTI pass ({detail}); the line search runs in numpy", stacklevel=2)
            _DLL[src] = None
    dll = _DLL[src]
    if dll is None:
        return None
    kind = {"kernel": 1, "equilibrium": 2, "none": 0}.get(problem.terminal, -1)
    if problem.tube is not None:
        kind = -1
    return RtiPass(dll, problem.horizon, terminal, row != "none", kind)
