"""The MPC's stage functions, built and compiled in one place (paper eq. 8).

    x_{k+1} = F(x_k, u_k) = RK4(f, x_k, u_max u_k, Ts, n)        (u_k normalised to [0, 1])
    A_k = dF/dx (x_k, u_k),   B_k = dF/du (x_k, u_k)             (the SQP's linearisation)

F is :func:`vk.model.dynamics.discretize` (unrolled, normalised input), the same expression
for the reference IPOPT NLP (:mod:`vk.control.ocp`), the abort OCP (:mod:`vk.control.abort`)
and the real-time SQP (:mod:`vk.control.sqp`); the SQP's stage and its Jacobians are
generated as C and compiled once (:func:`compile_function`, through
:func:`vk.compiled.compile_library`: cached by source, compiler and flags in :func:`vk.files.cache_dir`).
"""

from __future__ import annotations

import subprocess
import warnings
from pathlib import Path

import casadi as ca

from vk.compiled import compile_library, cpu_has_avx2
from vk.model.dynamics import NX, RigidBodyModel, discretize

__all__ = ["CC_FLAGS", "compile_function", "linearised_stage", "stage_function"]

# The stages' compiler flags (part of the cache key with the source and the compiler): AVX2 + FMA code where
# the CPU has them (the horizon's linearisation 90 -> 66 us at N = 60; FMA contraction changes F in its last bits,
# the rollout of vk.control.rti_pass is compiled with the same flags, so the two stay the same to the bit).
CC_FLAGS = ["-O2", "-fPIC", "-shared", *(["-mavx2", "-mfma"] if cpu_has_avx2() else [])]


def stage_function(model: RigidBodyModel, ts: float, substeps: int = 1, name: str = "F") -> ca.Function:
    """F(x, u) -> x_next: RK4 over ``ts`` in ``substeps`` steps with the input normalised by u_max (SX)."""
    return discretize(model, ts, substeps, normalised=True, unrolled=True, name=name)


def linearised_stage(
    model: RigidBodyModel, ts: float, substeps: int = 1, *, compile: bool = False
) -> tuple[ca.Function, ca.Function]:
    """(``vk_stage_lin``: (x, u) -> (F, A, B) dense, ``vk_stage``: (x, u) -> F), compiled with ``compile``."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", model.nu)
    xn = stage_function(model, ts, substeps)(x, u)
    lin = ca.Function("vk_stage_lin", [x, u], [xn, ca.densify(ca.jacobian(xn, x)), ca.densify(ca.jacobian(xn, u))])
    step = ca.Function("vk_stage", [x, u], [xn])
    if compile:
        lin, step = compile_function(lin), compile_function(step)
    return lin, step


def compile_function(f: ca.Function, cache: Path | None = None) -> ca.Function:
    """``f`` generated as C, compiled with the system C compiler and loaded (cached by source hash).

    Falls back to ``f`` itself (CasADi's virtual machine) with a warning when compiling fails.
    """
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    try:  # atomic: a concurrent build of the same source is harmless
        so, _ = compile_library(cg.dump(), f.name(), cache, flags=CC_FLAGS)
    except (OSError, subprocess.CalledProcessError) as exc:
        detail = exc.stderr.decode(errors="replace")[:300] if hasattr(exc, "stderr") and exc.stderr else exc
        warnings.warn(f"could not compile {f.name()} ({detail}); using CasADi's VM (slower)", stacklevel=2)
        return f
    return ca.external(f.name(), str(so))
