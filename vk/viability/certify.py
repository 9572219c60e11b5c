"""The kernel checked against VBOC on visited states: is a state the kernel calls viable truly viable?

For a state x = [p, eta, nu] (12) in a box [lo, hi] the kernel is asked about (eta, d, b) with
d = nu / ||nu|| and b = [lo - p, hi - p] per axis, faces farther than the kernel's sampling range
b_max clipped to it: the inputs of :func:`vk.viability.kernel.kernel_inputs` (a smaller box is a
subset, so the clipped problem is the one the kernel answered, and viable there is viable in the
box).  :func:`state_problem` builds that VBOC problem and :func:`viability_gap` solves it with a
:class:`vk.viability.vboc.VbocSolver` of the nominal platform or of a mismatched one (the true
vehicle of a plant preset: heavier, weaker rotors), giving the VBOC label gamma* (the largest
viable twist norm along d) beside ||nu||:

* ``viable``: ||nu|| <= gamma*, or (``confirm``) a trajectory from x itself that comes to rest in
  the eroded box was found (the solve with gamma fixed at ||nu||: a witness, since gamma* is a local
  optimum of a non-convex problem and may undershoot);
* ``not_viable``: gamma* < ||nu|| and (``confirm``) no witness was found;
* ``failed``: the VBOC solve failed (status kept) and no witness was found: neither viable nor
  not viable, never counted as either;
* ``outside``: the position is outside [lo, hi] (b has a face on the wrong side): no VBOC problem.

A state at rest has no direction; it is posed along +v_x (gamma* >= 0 = ||nu|| then says that it
can stay in the box).  :func:`kernel_margins` is the kernel's exact margin
h = (1 - alpha) phi(eta, d, b) - ||nu|| (:meth:`vk.control.terminal.KernelTerminal.margin`,
+inf at rest) for many states at once, and :func:`sample_visited` draws, with a seed, states of a
closed loop's per-step tables where the kernel said viable (h >= 0 with the step's own box).

The counterexample loop (``vk kernel certify``, ``vk generate --from-certify``; ``docs/kernel.md``)
draws its problems here: :func:`clearance` (the distance from the position to the nearest face of
the box eroded by r, min_j |b_j| - r: a problem is *near a wall* when it is below a gap),
:func:`near_wall_problem` (a problem of eq. (5) moved next to a wall, its direction turned into it)
and :func:`perturb_problem` (a problem near a counterexample: near the kernel's predicted boundary).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from vk.model.dynamics import STATE_COLUMNS
from vk.viability.kernel import Kernel, kernel_b_max, kernel_inputs
from vk.viability.vboc import VbocProblem, VbocSolver

__all__ = [
    "BOX_COLUMNS",
    "STATE_NAMES",
    "VERDICTS",
    "Certificate",
    "clearance",
    "kernel_b_max",
    "kernel_margins",
    "near_wall_problem",
    "perturb_problem",
    "sample_visited",
    "state_problem",
    "viability_gap",
]

#: the outcomes of :func:`viability_gap` (see the module docstring)
VERDICTS = ("viable", "not_viable", "failed", "outside")

#: the 12 state columns of a per-step table (the names of ``vk.simulation.plant.STATE_COLUMNS``)
STATE_NAMES = STATE_COLUMNS
#: the step's box: lo then hi, per axis x, y, z
BOX_COLUMNS = [f"box_lo_{a}" for a in "xyz"] + [f"box_hi_{a}" for a in "xyz"]

_AT_REST = np.array([1.0, 0, 0, 0, 0, 0])  # the direction a state at rest is posed along


def _inputs(X: np.ndarray, lo: np.ndarray, hi: np.ndarray, b_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(kernel inputs (n, 15), ||nu|| (n,)) of states (n, 12) in boxes (n, 3)."""
    return kernel_inputs(X, lo, hi, b_max), np.linalg.norm(X[:, 6:12], axis=1)


def kernel_margins(
    kernel: Kernel, alpha: float, X, lo, hi, b_max: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(h, phi) at states X (n, 12) in boxes [lo, hi] (n, 3 each): the exact margin
    h = (1 - alpha) phi(eta, d, b) - ||nu|| (+inf at rest), batched; ``b_max``: the kernel's by default."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (len(X), 3))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (len(X), 3))
    if not len(X):
        return np.empty(0), np.empty(0)
    z, speed = _inputs(X, lo, hi, kernel_b_max(kernel) if b_max is None else b_max)
    phi = np.atleast_1d(kernel(z))
    h = np.where(speed > 0, (1.0 - alpha) * phi - speed, np.inf)
    return h, phi


def clearance(b, r: float) -> np.ndarray:
    """min_j |b_j| - r per problem (b: (6,) or (n, 6) face distances, eq. (5)'s box): how far the position is
    from the nearest face of the box eroded by the safety radius r (m; >= 0 for a valid problem)."""
    b = np.atleast_2d(np.asarray(b, dtype=float))
    return np.abs(b).min(axis=1) - r


def near_wall_problem(rng: np.random.Generator, problem: VbocProblem, r: float, gap: float) -> VbocProblem:
    """``problem`` moved next to a wall: one face j, drawn from ``rng``, gets |b_j| = r + U(0, gap), and the
    direction's component along j's axis is turned to point into that face (sign of the face), d stays a
    unit vector.  The other faces, eta and the rest of d are kept."""
    b = np.array(problem.b, dtype=float)
    d = np.array(problem.d, dtype=float)
    j = int(rng.integers(6))
    sign = -1.0 if j % 2 == 0 else 1.0  # lo faces are negative distances
    b[j] = sign * (r + rng.uniform(0.0, gap))
    axis = j // 2  # v_x, v_y, v_z: the world velocity components of d
    d[axis] = sign * abs(d[axis])
    return VbocProblem(np.array(problem.eta0, dtype=float), d / np.linalg.norm(d), b)


def perturb_problem(
    rng: np.random.Generator, z, scale: float, r: float, roll_pitch_max: float, b_max: float
) -> VbocProblem:
    """A problem near the 15 inputs ``z`` (eta, d, b): roll and pitch moved by U(-scale, scale) rad (kept within
    +-``roll_pitch_max``), yaw likewise (wrapped), d by a normal step of norm ~``scale`` then normalised, each face
    by U(-scale, scale) m kept within [r, b_max] in magnitude on its own side."""
    z = np.asarray(z, dtype=float).reshape(15)
    eta = z[0:3] + rng.uniform(-scale, scale, 3)
    eta[:2] = np.clip(eta[:2], -roll_pitch_max, roll_pitch_max)
    eta[2] = (eta[2] + np.pi) % (2 * np.pi) - np.pi
    d = z[3:9] + rng.normal(size=6) * scale / np.sqrt(6)
    d /= np.linalg.norm(d)
    b = z[9:15] + rng.uniform(-scale, scale, 6)
    b[0::2] = np.clip(b[0::2], -b_max, -r)
    b[1::2] = np.clip(b[1::2], r, b_max)
    return VbocProblem(eta, d, b)


def state_problem(x, lo, hi, b_max: float = 2.0) -> VbocProblem | None:
    """The VBOC problem the kernel answers at state x (12) in the box [lo, hi], b clipped to ``b_max``
    (see the module docstring); None when the position is outside the box."""
    x = np.asarray(x, dtype=float).reshape(12)
    z, speed = _inputs(x[None], np.asarray(lo, dtype=float)[None], np.asarray(hi, dtype=float)[None], b_max)
    z = z[0]
    b = z[9:15]
    if np.any(b[0::2] > 0) or np.any(b[1::2] < 0):
        return None
    d = z[3:9] if speed[0] > 0 else _AT_REST
    return VbocProblem(z[0:3], d, b)


@dataclass(frozen=True)
class Certificate:
    """The VBOC verdict on one state (see the module docstring).

    ``gamma``: gamma* (NaN when the solve failed or there is no problem); ``speed``: ||nu||;
    ``status``: the gamma* solve's status (``outside`` without a problem); ``witness``: whether the
    solve with gamma fixed at ||nu|| found a trajectory (None when not tried); ``solves``: solver calls
    made (each with its own retries); times and iterations summed over them."""

    verdict: str
    gamma: float
    speed: float
    status: str
    witness: bool | None
    problem: VbocProblem | None
    solves: int = 0
    solve_time: float = 0.0
    iterations: int = 0
    attempts: int = 0

    @property
    def viable(self) -> bool | None:
        """True / False when decided; None for ``failed`` and ``outside``."""
        return {"viable": True, "not_viable": False}.get(self.verdict)

    @property
    def gap(self) -> float:
        """gamma* - ||nu|| (>= 0: viable by the label; NaN without a label)."""
        return self.gamma - self.speed


def viability_gap(
    solver: VbocSolver,
    x,
    lo,
    hi,
    b_max: float = 2.0,
    *,
    confirm: bool = True,
    key: tuple[int, ...] = (0,),
) -> Certificate:
    """Solve the VBOC problem of state x in the box [lo, hi] (:func:`state_problem`) with ``solver``.

    ``solver``: the nominal model's, or one built on ``replace_platform(platform, plant)`` for the true
    vehicle.  ``confirm``: when the label does not cover ||nu|| (or the solve failed), solve again with
    gamma fixed at ||nu||; a solution is a witness that x is viable.  ``key``: seeds the solver's retries.
    """
    x = np.asarray(x, dtype=float).reshape(12)
    speed = float(np.linalg.norm(x[6:12]))
    problem = state_problem(x, lo, hi, b_max)
    if problem is None:
        return Certificate("outside", float("nan"), speed, "outside", None, None)
    res = solver.solve(problem, key=key)
    solves, time_s, iters, attempts = 1, res.solve_time, res.iterations, res.attempts
    if res.success and speed <= res.gamma:
        return Certificate("viable", res.gamma, speed, res.status, None, problem, solves, time_s, iters, attempts)
    witness = None
    if confirm:
        fixed = solver.solve(problem, fixed_gamma=speed, key=(*key, 1))
        solves, time_s = solves + 1, time_s + fixed.solve_time
        iters, attempts = iters + fixed.iterations, attempts + fixed.attempts
        witness = bool(fixed.success)
    if witness:
        verdict = "viable"
    else:
        verdict = "not_viable" if res.success else "failed"
    return Certificate(verdict, res.gamma, speed, res.status, witness, problem, solves, time_s, iters, attempts)


def sample_visited(
    steps: pd.DataFrame | Iterable[pd.DataFrame],
    kernel: Kernel,
    alpha: float,
    n: int,
    seed: int | Sequence[int],
    *,
    modes: Sequence[str] | None = ("nominal",),
    b_max: float | None = None,
    strategy: str = "uniform",
) -> pd.DataFrame:
    """Up to ``n`` visited states where the kernel said viable, drawn uniformly without replacement
    (``strategy="uniform"``), or the ``n`` nearest the kernel's boundary (``"boundary"``: the smallest relative
    margin h / phi, i.e. ||nu|| nearest (1 - alpha) phi; ties in table order): the states where a false-safe
    kernel would show, most of the uniform sample being near hover, far inside.

    ``steps``: per-step tables (one episode each, or already concatenated) with the 12 state columns
    (:data:`STATE_NAMES`), the step's box (:data:`BOX_COLUMNS`) and ``mode``.  Eligible: steps with a
    box and a finite state, in one of ``modes`` (default: ``nominal``, the MPC's own steps; None: every
    mode), with h(x_k, box_k) >= 0 (:func:`kernel_margins`, the step's own box, alpha ``alpha``).
    All eligible states when there are fewer than ``n``.  The same tables and seed give the same rows.
    Returns the chosen rows in table order with their columns plus ``margin``, ``phi`` and ``speed``,
    and the attribute ``attrs["eligible"]`` / ``attrs["steps"]``: how many were eligible / there were.
    """
    frames = [steps] if isinstance(steps, pd.DataFrame) else list(steps)
    frames = [f for f in frames if len(f)]
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=[*STATE_NAMES, *BOX_COLUMNS])
    total = len(df)
    missing = [c for c in (*STATE_NAMES, *BOX_COLUMNS) if c not in df.columns]
    if missing and total:
        raise ValueError(f"per-step tables lack the columns {', '.join(missing)}")
    if total:
        X = df[STATE_NAMES].to_numpy(dtype=float)
        B = df[BOX_COLUMNS].to_numpy(dtype=float)
        keep = np.isfinite(X).all(axis=1) & np.isfinite(B).all(axis=1)
        if modes is not None:
            keep &= df["mode"].isin(list(modes)).to_numpy() if "mode" in df.columns else False
        df, X, B = df[keep].reset_index(drop=True), X[keep], B[keep]
        h, phi = kernel_margins(kernel, alpha, X, B[:, :3], B[:, 3:], b_max)
        df = df.assign(margin=h, phi=phi, speed=np.linalg.norm(X[:, 6:12], axis=1))
        df = df[df["margin"] >= 0].reset_index(drop=True)
    else:
        df = df.assign(margin=np.empty(0), phi=np.empty(0), speed=np.empty(0))
    eligible = len(df)
    if strategy not in ("uniform", "boundary"):
        raise ValueError(f"strategy must be 'uniform' or 'boundary', got {strategy!r}")
    if eligible > n:
        if strategy == "boundary":
            rel = df["margin"].to_numpy(dtype=float) / np.maximum(df["phi"].to_numpy(dtype=float), 1e-12)
            pick = np.sort(np.argsort(rel, kind="stable")[:n])
        else:
            rng = np.random.default_rng(seed)
            pick = np.sort(rng.choice(eligible, size=n, replace=False))
        df = df.iloc[pick].reset_index(drop=True)
    df.attrs.update(eligible=eligible, steps=total)
    return df
