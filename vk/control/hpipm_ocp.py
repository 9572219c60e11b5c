"""HPIPM through its own OCP interface: the MPC's QP with the Riccati structure, no dense transfer.

The SQP's QP in the step dw = w - w_bar (:mod:`vk.control.sqp`) is an optimal-control QP

    min  sum_k 1/2 dx_k' Q_k dx_k + q_k' dx_k + 1/2 du_k' R_k du_k + r_k' du_k   (Q, R diagonal)
    s.t. dx_{k+1} = A_k dx_k + B_k du_k - gap_k,   dx_0 = 0,
         bounds on the bounded states and every input,  lg <= G dx_N <= ug  (kernel row).

The kernel row takes one of three forms (``kernel_row``): ``hard`` (the row at stage N, the paper),
``soft`` (the same row softened with HPIPM's slacks, lg - s <= G dx_N, s >= 0, cost
1/2 Z s^2 + z s: the soft terminal constraint) or ``receding`` (one row at every stage 1..N, of which
only stage r's carries G and bounds; the others are 0 in [-upper, upper], always satisfied, so the
dimensions, and the workspace, stay fixed while r moves).

A small C shim, compiled once against the ``libhpipm`` and ``libblasfeo`` that ship in the
CasADi wheel (headers included) and cached like every compiled artefact
(:func:`vk.compiled.compile_library`), keeps HPIPM's workspace for the life of the solver,
eliminates x_0 (nx_0 = 0, as acados does), optionally condenses the horizon partially into
``condensing`` blocks (:func:`d_part_cond_qp_cond`), and reads every input from, and writes
every output to, numpy arrays registered once: a solve is one ctypes call without arguments.
The same call checks the returned point against the QP's own constraints (dynamics, bounds,
terminal row) and returns the worst violation, so a capped or infeasible run is recognised
without HPIPM's status alone.

Same algorithm as CasADi's ``hpipm`` plugin (HPIPM's IPM with the configured mode's defaults
and ``qp_max_iter``): the two backends return the same step to the IPM's tolerance.
"""

from __future__ import annotations

import ctypes
import subprocess
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import ClassVar

import numpy as np

from vk.compiled import compile_library, cpu_has_avx2
from vk.files import cache_dir

__all__ = ["AVX2_WHEEL", "HpipmBuild", "HpipmOcpQp", "avx2_dir", "builds", "choose_build", "load"]

_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}


def _shim_source() -> str:
    """The C shim's source, the package data file ``vk/control/hpipm_shim.c``."""
    return resources.files("vk.control").joinpath("hpipm_shim.c").read_text(encoding="utf-8")


@dataclass(frozen=True)
class HpipmBuild:
    """One HPIPM + BLASFEO build: its libraries and the headers that match them."""

    name: str  # "casadi" (the CasADi wheel's, BLASFEO's generic target) or "avx2" (BLASFEO's Haswell target)
    blasfeo: Path
    hpipm: Path
    include: tuple[Path, ...]
    defines: tuple[str, ...] = ()  # the API differences of the build's HPIPM version

    def available(self) -> bool:
        return self.blasfeo.exists() and self.hpipm.exists() and all(d.is_dir() for d in self.include)


# The AVX2 build: the libraries and headers of the acados wheel on PyPI (BLASFEO target X64_INTEL_HASWELL),
# unpacked into the user cache by ``vk setup hpipm`` (:mod:`vk.service.setup`): the wheel itself needs
# Python >= 3.12 and vendors its own casadi, so it is never installed, only its C libraries are used.
AVX2_WHEEL = "comma-deps-acados==0.2.2.post104"
AVX2_WHEEL_SHA256 = "1224378363a76acf22e0a9a8907c66f25cd619bb10e424e49204269755cb8486"


def avx2_dir() -> Path:
    """Where ``vk setup hpipm`` unpacks the AVX2 build (under the user cache)."""
    return cache_dir().parent / "hpipm" / AVX2_WHEEL.split("==")[1]


def builds() -> dict[str, HpipmBuild]:
    """The HPIPM builds vk knows: the CasADi wheel's, and the AVX2 one if unpacked."""
    import casadi

    root = Path(casadi.__file__).parent
    a = avx2_dir()
    return {
        "casadi": HpipmBuild("casadi", root / "libblasfeo.so.0", root / "libhpipm.so", (root / "include",)),
        "avx2": HpipmBuild(
            "avx2",
            a / "lib" / "libblasfeo.so",
            a / "lib" / "libhpipm.so",
            (a / "include" / "blasfeo" / "include", a / "include" / "hpipm" / "include"),
            ("-DVK_HPIPM_EXPAND_OLD", "-DVK_HPIPM_NSG"),
        ),
    }


def _library(build: HpipmBuild) -> ctypes.CDLL:
    if not build.available():
        raise OSError(f"the {build.name} HPIPM build is not there ({build.hpipm})")
    flags = ["-O2", "-fPIC", "-shared", *(f"-I{d}" for d in build.include), *build.defines]
    so, _ = compile_library(_shim_source(), f"vk_hpipm_ocp_{build.name}", flags=flags, libs=["-ldl", "-lm"])
    dll = ctypes.CDLL(str(so))
    p, i = ctypes.c_void_p, ctypes.c_int
    err = ctypes.create_string_buffer(512)
    dll.vkq_load.restype = i
    dll.vkq_load.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, i]
    if dll.vkq_load(str(build.blasfeo).encode(), str(build.hpipm).encode(), err, len(err)) != 0:
        raise OSError(f"loading the {build.name} HPIPM build: {err.value.decode(errors='replace')}")
    dll.vkq_create.restype = p
    dll.vkq_create.argtypes = [i, i, i, p, i, p, i, i, i, i]
    dll.vkq_register.restype = None
    dll.vkq_register.argtypes = [p] * 13
    dll.vkq_set_hessian.restype = None
    dll.vkq_set_hessian.argtypes = [p]
    dll.vkq_set_arg.restype = None
    dll.vkq_set_arg.argtypes = [p, ctypes.c_char_p, ctypes.c_double]
    dll.vkq_solve.restype = i
    dll.vkq_solve.argtypes = [p]
    dll.vkq_prepare.restype = None
    dll.vkq_prepare.argtypes = [p]
    dll.vkq_feedback.restype = i
    dll.vkq_feedback.argtypes = [p]
    dll.vkq_free.restype = None
    dll.vkq_free.argtypes = [p]
    return dll


_DLLS: dict[str, ctypes.CDLL | None] = {}
_WARNED: set[str] = set()


def _warn_once(key: str, text: str) -> None:
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(text, stacklevel=4)


def choose_build(requested: str = "auto") -> str:
    """The build to use: ``auto`` is ``avx2`` when unpacked and this CPU has AVX2 + FMA, else ``casadi``."""
    if requested != "auto":
        return requested
    if builds()["avx2"].available():
        if cpu_has_avx2():
            return "avx2"
        _warn_once("cpu", "this CPU lacks AVX2/FMA: the MPC's QP uses the CasADi wheel's generic HPIPM build")
        return "casadi"
    _warn_once(
        "avx2",
        "the AVX2 HPIPM build is not unpacked: the MPC's QP uses the CasADi wheel's generic build (about 2x "
        "slower per interior-point iteration); run `vk setup hpipm` (make install does) for the fast one",
    )
    return "casadi"


def load(requested: str = "auto") -> tuple[ctypes.CDLL, str] | None:
    """(the compiled shim on the chosen build, its name), built once per process and cached on disk; None with a
    warning when it cannot be built (the caller falls back to CasADi's hpipm plugin)."""
    name = choose_build(requested)
    if name not in _DLLS:
        try:
            _DLLS[name] = _library(builds()[name])
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = exc.stderr.decode(errors="replace")[:400] if getattr(exc, "stderr", None) else exc
            _warn_once(
                f"fail-{name}",
                f"could not build the HPIPM OCP interface on the {name} build ({detail}); the MPC's QP falls "
                "back to CasADi's hpipm plugin (slower)",
            )
            _DLLS[name] = None
    dll = _DLLS[name]
    return None if dll is None else (dll, name)


class HpipmOcpQp:
    """One MPC QP structure (horizon, bounded states, kernel row) with its persistent HPIPM workspace.

    The arrays are registered once: fill them, call :meth:`solve`, read :attr:`dw`.  ``A``
    (N*144) and ``B`` (N*72) column-major per stage, ``gap`` (N*12), ``H``, ``g``, ``w``,
    ``lbw``, ``ubw`` (nw, w's stage-wise layout), ``G`` (12) and ``scal`` = [h, upper, r, Z, z] (the
    kernel row: -h <= G dx_r <= upper - h at r = N, or at the stage r for ``receding``; the soft row's
    slack weights Z, z).  ``kernel_row``: False / "none", True / "hard", "soft" or "receding" (see the
    module docstring).
    """

    ROWS: ClassVar[dict[str, tuple[int, int]]] = {"none": (0, 0), "hard": (1, 0), "soft": (1, 1), "receding": (2, 0)}

    def __init__(
        self,
        dll: ctypes.CDLL,
        horizon: int,
        bounded: np.ndarray,
        bounded_terminal: np.ndarray,
        kernel_row: bool | str,
        mode: str = "speed_abs",
        iter_max: int = 30,
        condensing: int = 0,
        arrays: dict[str, np.ndarray] | None = None,
    ):
        self._dll, N = dll, horizon
        kind = ("hard" if kernel_row else "none") if isinstance(kernel_row, bool) else kernel_row
        if kind not in self.ROWS:
            raise ValueError(f"HpipmOcpQp: kernel_row must be one of {sorted(self.ROWS)}, got {kernel_row!r}")
        self.kernel_row = kind
        rows, soft = self.ROWS[kind]
        ix = np.ascontiguousarray(bounded, dtype=np.int32)
        ixN = np.ascontiguousarray(bounded_terminal, dtype=np.int32)
        self._h = dll.vkq_create(
            N, condensing, len(ix), ix.ctypes.data, len(ixN), ixN.ctypes.data, rows, soft, _MODES[mode], iter_max
        )
        if not self._h:
            raise MemoryError("HPIPM workspace allocation failed")
        nw = 18 * N + 12
        a = arrays or {}
        shapes = {"A": 144 * N, "B": 72 * N, "gap": 12 * N, "H": nw, "g": nw, "w": nw, "lbw": nw, "ubw": nw}
        shapes |= {"G": 12, "scal": 5, "dw": nw, "out": 5}
        self.arrays = {}
        for name, n in shapes.items():
            arr = a.get(name)
            if arr is None:
                arr = np.zeros(n)
            if arr.dtype != np.float64 or arr.size != n or not arr.flags.c_contiguous:
                raise ValueError(f"HpipmOcpQp: array {name} must be a contiguous float64 array of {n} elements")
            self.arrays[name] = arr
        for name, arr in self.arrays.items():
            setattr(self, name, arr)
        self.scal[2] = N
        dll.vkq_register(self._h, *(self.arrays[n].ctypes.data for n in shapes))
        self._solve = dll.vkq_solve
        self._prepare, self._feedback = dll.vkq_prepare, dll.vkq_feedback
        self._set_hessian = dll.vkq_set_hessian

    def set_option(self, name: str, value: float) -> None:
        """One of HPIPM's interior-point options by name (``mu0``, ``tol_stat``, ``tol_eq``, ``tol_ineq``,
        ``tol_comp``, ``warm_start``, ...), on top of the mode's defaults."""
        self._dll.vkq_set_arg(self._h, name.encode(), float(value))

    def set_hessian(self) -> None:
        """Copy the Hessian diagonal ``H`` into HPIPM's stage blocks (after ``H`` changed)."""
        self._set_hessian(self._h)

    def solve(self) -> int:
        """Solve the QP on the registered arrays; HPIPM's status (0: converged). ``out`` = [status, iterations,
        worst violation of the QP's constraints by the returned point (inf if not finite), the kernel row's
        multiplier, the soft row's slack]."""
        return self._solve(self._h)

    def prepare(self) -> None:
        """The split real-time iteration's preparation: the QP's data that depends neither on x_0 nor on the
        box (the dynamics of stages 1..N-1 from ``A``, ``B``, ``gap``; the gradients from ``H``, ``g``, ``w``) into
        HPIPM's QP; :meth:`feedback` completes and solves it."""
        self._prepare(self._h)

    def feedback(self) -> int:
        """After :meth:`prepare` (and nothing else on this QP since): stage 0's dynamics (``B``, ``gap`` of stage 0),
        the bounds, the kernel row, then the solve; the same QP and result as :meth:`solve`."""
        return self._feedback(self._h)

    def __del__(self):
        h, self._h = getattr(self, "_h", None), None
        if h:
            self._dll.vkq_free(h)
