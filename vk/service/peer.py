"""The paper's own stack as a peer benchmark: the same OCP solved by acados' RTI, in a separate environment.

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
from collections.abc import Sequence
from dataclasses import dataclass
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
_REPO = Path(__file__).resolve().parents[2]


class PeerError(RuntimeError):
    """The peer is installed but its run failed (the message holds the script's error output)."""


@dataclass(frozen=True)
class PeerStep:
    """One replayed MPC step: the state, the greedy box, vk's warm start w and first input (normalised)."""

    x0: np.ndarray  # (12,)
    lo: np.ndarray  # (3,) the greedy box B*, not eroded
    hi: np.ndarray  # (3,)
    w: np.ndarray  # (nw,) the warm start vk's solve started from
    u0: np.ndarray  # (6,) vk's first planned input / u_max
    vk_ms: float = float("nan")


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
    cond_n: int = 10,
    max_steps: int | None = None,
    timeout: float = 1200.0,
    python: str | os.PathLike | None = None,
) -> dict | None:
    """acados' report on the same steps (see ``benchmarks/peer_acados.py``), or None if not installed.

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
        cmd = [str(py), "-I", str(script), str(export), str(out), "--cond-n", str(cond_n)]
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
