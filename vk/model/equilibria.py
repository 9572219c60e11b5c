"""Equilibria of the multirotor: hover inputs and the hover-feasible attitudes.

A state is an equilibrium (paper Sec. III, the set S) when it is at rest at an
attitude eta where some admissible input cancels gravity and every moment:

    F u = m g R(eta)^T e3,    M u = 0,    0 <= u <= u_max.

This is a linear program over u.  Yaw does not change feasibility (R^T e3 does
not depend on psi), so feasibility is a property of roll and pitch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from vk.model.dynamics import RigidBodyModel, rotation

__all__ = ["HoverTilt", "hover_feasible", "hover_input", "max_hover_tilt"]


def _hover_wrench(model: RigidBodyModel, eta: Sequence[float]) -> np.ndarray:
    w = np.zeros(6)
    w[:3] = model.mass * model.gravity * rotation(np.asarray(eta, dtype=float))[2, :]
    return w


def _wrench_inverse(model: RigidBodyModel) -> np.ndarray | None:
    """[F; M]^-1 when the wrench map is square and invertible (the hexarotor's), else None; computed once per model."""
    cache = model.__dict__.get("_wrench_inverse")
    if cache is None:
        W = model.wrench_map
        cache = (np.linalg.inv(W) if W.shape == (6, 6) and np.linalg.matrix_rank(W) == 6 else None,)
        object.__setattr__(model, "_wrench_inverse", cache)
    return cache[0]


def hover_input(model: RigidBodyModel, eta: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """The least-total-effort input that holds attitude ``eta`` at rest (Hz^2 per rotor).

    Solves  min 1'u  s.t.  [F; M] u = [m g R(eta)' e3; 0],  0 <= u <= u_max.
    With a square invertible wrench map the equality constraints fix u: it is solved directly (the LP's
    solution to rounding, without the LP's ~1.6 ms), and the LP runs only for an input outside the bounds.
    Raises ``ValueError`` when no admissible input exists.
    """
    inv = _wrench_inverse(model)
    if inv is not None:
        u = inv @ _hover_wrench(model, eta)
        tol = 1e-9 * model.u_max
        if np.all(u >= -tol) and np.all(u <= model.u_max + tol):
            return np.clip(u, 0.0, model.u_max)
    return _hover_lp(model, eta)


def _hover_lp(model: RigidBodyModel, eta: Sequence[float]) -> np.ndarray:
    """:func:`hover_input` by the LP (any wrench map)."""
    res = linprog(
        np.ones(model.nu),
        A_eq=model.wrench_map,
        b_eq=_hover_wrench(model, eta),
        bounds=[(0.0, model.u_max)] * model.nu,
        method="highs",
    )
    if res.status != 0:
        raise ValueError(f"no admissible hover input at eta = {list(eta)} (rad): {res.message}")
    return np.clip(res.x, 0.0, model.u_max)


def _feasible_grid(model: RigidBodyModel, phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Hover feasibility at each (phi, theta) pair (arrays of equal shape)."""
    inv = _wrench_inverse(model)
    if inv is not None:
        # The LP's equality constraints fix u uniquely: solve them, then check the bounds.
        g = np.stack([-np.sin(theta), np.sin(phi) * np.cos(theta), np.cos(phi) * np.cos(theta)], axis=-1)
        u = (model.mass * model.gravity * g) @ inv[:, :3].T
        tol = 1e-9 * model.u_max
        return np.all((u >= -tol) & (u <= model.u_max + tol), axis=-1)
    out = np.empty(phi.shape, dtype=bool)
    for idx in np.ndindex(phi.shape):
        out[idx] = hover_feasible(model, (phi[idx], theta[idx], 0.0))
    return out


def hover_feasible(model: RigidBodyModel, eta: Sequence[float]) -> bool:
    """True when some 0 <= u <= u_max holds attitude ``eta`` at rest."""
    try:
        hover_input(model, eta)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class HoverTilt:
    """Hover-feasible tilt limits, radians.

    ``roll``: (lowest, highest) phi at theta = 0; ``pitch``: the same for theta at
    phi = 0; ``square``: largest a such that every |phi|, |theta| <= a is
    feasible (the range VBOC samples initial attitudes from).
    """

    roll: tuple[float, float]
    pitch: tuple[float, float]
    square: float

    def as_degrees(self) -> dict[str, object]:
        return {
            "roll": [float(np.degrees(a)) for a in self.roll],
            "pitch": [float(np.degrees(a)) for a in self.pitch],
            "square": float(np.degrees(self.square)),
        }


def _first_infeasible(ok, cap: float, step: float, tol: float) -> float:
    """Largest a in [0, cap] with ok(s) for all s in [0, a]: scan in ``step``, then bisect."""
    if not ok(0.0):
        return 0.0
    lo = 0.0
    while lo < cap:
        hi = min(lo + step, cap)
        if not ok(hi):
            break
        lo = hi
    else:
        return cap
    while hi - lo > tol:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def max_hover_tilt(model: RigidBodyModel, tol: float = 1e-7, grid: int = 41) -> HoverTilt:
    """Roll and pitch limits, and the largest square roll/pitch range, at which hover is feasible.

    Each limit is found by scanning the tilt outward in 0.25 deg steps and
    bisecting the first infeasible step; each trial is an LP feasibility check
    (``grid`` x ``grid`` attitudes for the square range).  Capped at the model's
    attitude bound.
    """
    cap, step = float(model.attitude_max), np.radians(0.25)
    one = np.ones(1)

    def along(sign: float, axis: int):
        def ok(a: float) -> bool:
            angles = [0 * one, 0 * one]
            angles[axis] = sign * a * one
            return bool(_feasible_grid(model, *angles).all())

        return ok

    def square_ok(a: float) -> bool:
        phi, theta = np.meshgrid(np.linspace(-a, a, grid), np.linspace(-a, a, grid))
        return bool(_feasible_grid(model, phi, theta).all())

    def limits(axis: int) -> tuple[float, float]:
        return (
            -_first_infeasible(along(-1.0, axis), cap, step, tol),
            _first_infeasible(along(1.0, axis), cap, step, tol),
        )

    return HoverTilt(limits(0), limits(1), _first_infeasible(square_ok, cap, step, tol))
