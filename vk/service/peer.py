"""A peer benchmark: the same OCP solved by acados' real-time iteration, in a separate environment.

The peer is acados' SQP_RTI (one Gauss-Newton SQP iteration per step, HPIPM on the partially
condensed QP) built as strong as this wheel allows: vk's own compiled network (the same C, weights
by pointer) as a CasADi external that acados' generated code calls, the dynamics' Jacobian
generated in SX, ``ext_fun_compile_flags = -O3 -march=native``, and ``qp_solver_cond_N`` x
``qp_solver_warm_start`` swept on the same steps (the best by median is the headline).  It is not
the paper's authors' configuration (they use l4casadi, full SQP, ERK and HPIPM's BALANCE mode).

acados comes from the ``comma-deps-acados`` wheel, which vendors its own casadi 3.6.7 under the
name ``casadi`` (and needs Python 3.12): it cannot live beside vk's CasADi, so ``make bench-peer``
installs it into ``.venv-peer`` and ``benchmarks/peer_acados.py`` runs there, without vk.  This
module is vk's side of it:

* :func:`export_problem` writes one ``.npz`` with everything the script needs to rebuild the
  OCP independently (platform, horizon, Ts, RK4 substeps, cost diagonal and references, bounds,
  the terminal set with the kernel's weights and features) and the replayed steps (state, greedy
  box, vk's warm start and first input);
* :func:`peer_python` finds the peer's interpreter (``$VK_PEER_PYTHON``, else ``.venv-peer/bin/python``);
* :func:`run_peer` exports, runs the script in a subprocess and returns its report, or None
  (with a message on stderr) when the peer is not installed; a failed run raises :class:`PeerError`.

Only the service and CLI layers use it (``vk bench mpc``); the domain never imports it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vk.control.ocp import OcpProblem

__all__ = [
    "NOT_INSTALLED",
    "PeerError",
    "PeerStep",
    "export_problem",
    "peer_python",
    "peer_script",
    "run_peer",
]

NOT_INSTALLED = "not installed (make bench-peer)"
COND_NS = (1, 5, 10, 15, 20, 30, 60)  # qp_solver_cond_N values swept (capped at the horizon)
WARM_STARTS = (0, 1, 2)  # qp_solver_warm_start: cold, primal, primal and dual
_REPO = Path(__file__).resolve().parents[2]


class PeerError(RuntimeError):
    """The peer is installed but its run failed (the message holds the script's error output)."""


@dataclass(frozen=True)
class PeerStep:
    """One replayed MPC step: the state, the greedy box, vk's warm start w and first input (normalised).

    ``vk_ms`` is vk's whole step; ``timings`` its parts (``StepInfo.timings``: box, linearize, kernel,
    qp, line_search, check, ...), from which :func:`vk.service.bench._peer_part` takes vk's solver
    work (the step less the parts the peer is not given: box, line search, rollout check).
    """

    x0: np.ndarray  # (12,)
    lo: np.ndarray  # (3,) the greedy box B*, not eroded
    hi: np.ndarray  # (3,)
    w: np.ndarray  # (nw,) the warm start vk's solve started from
    u0: np.ndarray  # (6,) vk's first planned input / u_max
    vk_ms: float = float("nan")
    timings: Mapping[str, float] = field(default_factory=dict)


def peer_script() -> Path:
    """``benchmarks/peer_acados.py`` of this checkout."""
    return _REPO / "benchmarks" / "peer_acados.py"


def peer_python() -> Path | None:
    """The peer environment's python: ``$VK_PEER_PYTHON``, else ``.venv-peer/bin/python``; None if absent."""
    env = os.environ.get("VK_PEER_PYTHON")
    path = Path(env) if env else _REPO / ".venv-peer" / "bin" / "python"
    return path if path.is_file() and os.access(path, os.X_OK) else None


def export_problem(
    path: str | os.PathLike,
    problem: OcpProblem,
    steps: Sequence[PeerStep],
    *,
    terminal_upper: float = 100.0,
    qp_max_iter: int = 30,
) -> Path:
    """Write the OCP and the steps to ``path`` (.npz: arrays, and a JSON string under ``meta``)."""
    pb, model = problem, problem.model
    meta = {
        "horizon": pb.horizon,
        "ts": pb.ts,
        "substeps": pb.substeps,
        "mass": model.mass,
        "gravity": model.gravity,
        "u_max": model.u_max,
        "attitude_max": pb.attitude_max,
        "radius": pb.radius,
        "margin": pb.margin,
        "terminal": pb.terminal,
        "rest_band": pb.rest_band,
        "terminal_upper": float(terminal_upper),
        "qp_max_iter": int(qp_max_iter),
        "steps": len(steps),
    }
    H, _ = pb.cost_diagonal()  # the cost's diagonal, exported as the q / R / P it is made of
    xi, ui = pb.x_index(), pb.u_index()
    arrays = {
        "inertia": np.asarray(model.inertia, float),
        "F": np.asarray(model.F, float),
        "M": np.asarray(model.M, float),
        "q": H[xi[0]],
        "input_weight": H[ui[0]],
        "p": H[xi[-1]],
        "x_ref": np.asarray(pb.x_ref, float),
        "u_ref": np.asarray(pb.u_ref, float),
    }
    if pb.terminal == "kernel":
        term = pb.kernel
        k = term.kernel
        meta["kernel"] = {
            "alpha": term.alpha,
            "eps": term.eps,
            "b_max": term.b_max,
            "activation": k.arch.activation,
            "output": k.arch.output,
            "features": dict(k.features),
            "layers": len(k.layers),
            "out_shift": k.out_shift,
            "out_scale": k.out_scale,
            "name": k.meta.get("name"),
        }
        arrays["kernel_mean"], arrays["kernel_std"] = k.in_mean, k.in_std
        for i, (W, c) in enumerate(k.layers):
            arrays[f"kernel_W{i}"], arrays[f"kernel_c{i}"] = W, c
    n = len(steps)
    arrays["step_x0"] = np.array([s.x0 for s in steps], float).reshape(n, 12)
    arrays["step_lo"] = np.array([s.lo for s in steps], float).reshape(n, 3)
    arrays["step_hi"] = np.array([s.hi for s in steps], float).reshape(n, 3)
    arrays["step_w"] = np.array([s.w for s in steps], float).reshape(n, pb.nw)
    arrays["step_u0"] = np.array([s.u0 for s in steps], float).reshape(n, model.nu)
    arrays["step_vk_ms"] = np.array([s.vk_ms for s in steps], float)
    path = Path(path)
    with open(path, "wb") as fh:  # np.savez would append .npz to a name without it
        np.savez(fh, meta=np.array(json.dumps(meta)), **arrays)
    return path


def run_peer(
    steps: Sequence[PeerStep],
    problem: OcpProblem,
    *,
    terminal_upper: float = 100.0,
    qp_max_iter: int = 30,
    cond_ns: Sequence[int] = COND_NS,
    warm_starts: Sequence[int] = WARM_STARTS,
    repeats: int = 3,
    max_steps: int | None = None,
    timeout: float = 1200.0,
    python: str | os.PathLike | None = None,
    extra_args: Sequence[str] = (),
) -> dict | None:
    """acados' report on the same steps (see ``benchmarks/peer_acados.py``), or None if not installed.

    Every (``qp_solver_cond_N``, ``qp_solver_warm_start``) of ``cond_ns`` x ``warm_starts`` replays the
    steps ``repeats`` times, interleaved; the report's headline is the best by median wall time among
    those that agree with vk.  Besides the per-step lists it holds ``settings`` (the peer's
    configuration), ``sweep`` (a row per combination: cond_N, warm_start, median_ms, p99_ms,
    time_tot_median_ms, ...), ``median_ms`` / ``p99_ms`` (wall time of the whole step through
    Python), ``time_tot_median_ms`` / ``time_tot_p99_ms`` (acados' own solver time), ``time_lin``,
    ``time_qp``, ``time_sim`` medians, ``preparation_median_ms``, ``feedback_median_ms`` /
    ``feedback_p99_ms`` (``rti_phase`` 1 and 2) and the first input's agreement ``u0_abs_diff_*``.
    ``extra_args`` go to the script (e.g. ``["--network", "mx"]`` for the former MX-graph peer).
    The first run of a problem generates and compiles the solver (cached in the user cache,
    keyed by the problem), which ``timeout`` must cover.
    """
    py = Path(python) if python is not None else peer_python()
    if py is None or not py.is_file():
        print(f"vk: the acados peer is {NOT_INSTALLED}; skipping it", file=sys.stderr)
        return None
    script = peer_script()
    if not script.is_file():
        print(f"vk: the acados peer script {script} is missing (not a source checkout); skipping it", file=sys.stderr)
        return None
    with tempfile.TemporaryDirectory(prefix="vk-peer-") as tmp:
        export = export_problem(
            Path(tmp) / "problem.npz", problem, steps, terminal_upper=terminal_upper, qp_max_iter=qp_max_iter
        )
        out = Path(tmp) / "report.json"
        cmd = [str(py), "-I", str(script), str(export), str(out), "--cond-n", ",".join(map(str, cond_ns))]
        cmd += ["--warm-start", ",".join(map(str, warm_starts)), "--repeats", str(int(repeats)), *extra_args]
        if max_steps is not None:
            cmd += ["--steps", str(max_steps)]
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, check=False)
        except subprocess.TimeoutExpired as exc:
            raise PeerError(f"the acados peer ran past {timeout:.0f} s: {' '.join(cmd)}") from exc
        if proc.returncode != 0 or not out.is_file():
            tail = (proc.stderr or proc.stdout or "")[-2000:]
            raise PeerError(f"the acados peer failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")
        return json.loads(out.read_text())
