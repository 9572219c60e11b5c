"""Rigid-body multirotor dynamics (paper eq. 1) and RK4 discretisation.

State x = [p, eta, v, omega] in R^12: world position p, ZYX Euler angles
eta = (phi, theta, psi), world linear velocity v, body angular velocity omega.
Input u in R^n: squared rotor spin rates (Hz^2), 0 <= u_i <= u_max.

    p_dot     = v
    eta_dot   = T(eta) omega
    v_dot     = -g e3 + R(eta) F u / m          (world z up)
    omega_dot = J^-1 (-omega x J omega + M u)

with R(eta) = Rz(psi) Ry(theta) Rx(phi).  The same equations are available as
CasADi expressions (for OCPs) and as a batched numpy function (fast numeric path).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "NX",
    "STATE_COLUMNS",
    "RigidBodyModel",
    "discretize",
    "euler_rate_matrix",
    "rk4",
    "rotation",
]

NX = 12

#: Names of the 12 state components in tables (trajectories, episodes): x = [p, eta, v, omega].
STATE_COLUMNS = [
    "p_x", "p_y", "p_z", "eta_phi", "eta_theta", "eta_psi", "v_x", "v_y", "v_z", "omega_x", "omega_y", "omega_z",
]  # fmt: skip

_NP = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, mat=lambda rows: np.array(rows, dtype=float))
_CA = SimpleNamespace(sin=ca.sin, cos=ca.cos, tan=ca.tan, mat=lambda rows: ca.vertcat(*[ca.horzcat(*r) for r in rows]))


def _ops(eta: Any) -> SimpleNamespace:
    return _CA if isinstance(eta, (ca.SX, ca.MX, ca.DM)) else _NP


def rotation(eta: Any) -> Any:
    """R(eta) = Rz(psi) Ry(theta) Rx(phi), body to world.  numpy (3,) or CasADi."""
    o = _ops(eta)
    cf, sf = o.cos(eta[0]), o.sin(eta[0])
    ct, st = o.cos(eta[1]), o.sin(eta[1])
    cp, sp = o.cos(eta[2]), o.sin(eta[2])
    return o.mat(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_rate_matrix(eta: Any) -> Any:
    """T(eta) with eta_dot = T(eta) omega (ZYX angles, body rates); singular at theta = +-90 deg."""
    o = _ops(eta)
    cf, sf = o.cos(eta[0]), o.sin(eta[0])
    ct, tt = o.cos(eta[1]), o.tan(eta[1])
    zero = 0 * cf
    return o.mat(
        [
            [1 + zero, sf * tt, cf * tt],
            [zero, cf, -sf],
            [zero, sf / ct, cf / ct],
        ]
    )


@dataclass(frozen=True, eq=False)
class RigidBodyModel:
    """A fully or under-actuated multirotor: m, J, allocation F (3xn), M (3xn)."""

    mass: float
    inertia: np.ndarray  # (3, 3)
    F: np.ndarray  # (3, n) force allocation, body frame, N per Hz^2
    M: np.ndarray  # (3, n) moment allocation, body frame, N m per Hz^2
    u_max: float
    gravity: float
    attitude_max: float  # roll/pitch bound, rad

    @property
    def nu(self) -> int:
        """Number of rotors (input dimension)."""
        return self.F.shape[1]

    @property
    def wrench_map(self) -> np.ndarray:
        """[F; M], the 6xn map from u to the body wrench."""
        return np.vstack([self.F, self.M])

    def is_fully_actuated(self, tol: float = 1e-9) -> bool:
        """rank([F; M]) == 6."""
        return bool(np.linalg.matrix_rank(self.wrench_map, tol=tol * np.abs(self.wrench_map).max()) == 6)

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x_dot for numpy arrays; batched over leading axes (x (...,12), u (...,n))."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        eta, v, w = x[..., 3:6], x[..., 6:9], x[..., 9:12]
        phi, theta, psi = eta[..., 0], eta[..., 1], eta[..., 2]
        cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
        force = u @ self.F.T  # body force, (..., 3)
        fx, fy, fz = force[..., 0], force[..., 1], force[..., 2]
        acc = (
            np.stack(
                [
                    (cp * ct) * fx + (cp * st * sf - sp * cf) * fy + (cp * st * cf + sp * sf) * fz,
                    (sp * ct) * fx + (sp * st * sf + cp * cf) * fy + (sp * st * cf - cp * sf) * fz,
                    -st * fx + (ct * sf) * fy + (ct * cf) * fz,
                ],
                axis=-1,
            )
            / self.mass
        )
        acc[..., 2] -= self.gravity
        wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
        eta_dot = np.stack(
            [wx + (sf * wy + cf * wz) * st / ct, cf * wy - sf * wz, (sf * wy + cf * wz) / ct],
            axis=-1,
        )
        Jw = w @ self.inertia.T
        w_dot = (np.cross(Jw, w) + u @ self.M.T) @ np.linalg.inv(self.inertia).T
        return np.concatenate([v, eta_dot, acc, w_dot], axis=-1)

    def f_casadi(self, x: Any, u: Any) -> Any:
        """x_dot as a CasADi expression (SX or MX), for OCP transcription."""
        eta, v, w = x[3:6], x[6:9], x[9:12]
        J = ca.DM(self.inertia)
        acc = ca.mtimes(rotation(eta), ca.mtimes(ca.DM(self.F), u)) / self.mass - ca.vertcat(0, 0, self.gravity)
        w_dot = ca.solve(J, -ca.cross(w, ca.mtimes(J, w)) + ca.mtimes(ca.DM(self.M), u))
        return ca.vertcat(v, ca.mtimes(euler_rate_matrix(eta), w), acc, w_dot)

    def casadi_function(self) -> ca.Function:
        """f as a CasADi Function ``f(x, u) -> x_dot``."""
        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", self.nu)
        return ca.Function("f", [x, u], [self.f_casadi(x, u)], ["x", "u"], ["x_dot"])


def rk4(f: Callable[[Any, Any], Any], x: Any, u: Any, dt: float, substeps: int = 1) -> Any:
    """Classic RK4 over ``dt`` in ``substeps`` equal steps, u held constant (ZOH).

    Works for numpy arrays and CasADi expressions alike.
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def discretize(
    model: RigidBodyModel,
    dt: float,
    substeps: int = 1,
    *,
    normalised: bool = False,
    unrolled: bool = False,
    trajectory: bool = False,
    name: str = "F",
    io_names: bool = True,
) -> ca.Function:
    """x_{k+1} = F(x_k, u_k) = RK4(f, x_k, s u_k, dt, n): ``dt`` in n = ``substeps`` steps, a CasADi Function.

    With h = dt / n and u held over the interval (zero-order hold), each substep is

        k1 = f(x, u),  k2 = f(x + h/2 k1, u),  k3 = f(x + h/2 k2, u),  k4 = f(x + h k3, u)
        x <- x + h/6 (k1 + 2 k2 + 2 k3 + k4)

    The one stage builder of vk, in two forms of the same arithmetic:

    * ``unrolled``: the n substeps as one SX expression (the OCP stages, which the NLP and
      the SQP differentiate: :func:`vk.control.stages.stage_function`, the VBOC NLP);
    * otherwise a CasADi ``mapaccum`` over one RK4 step, so a plant interval of 200 substeps
      (20 ms at 0.1 ms) stays one cheap call; with ``trajectory`` the Function returns the
      states after every substep, (12, n), instead of the last (the plant, which checks the
      path between samples for collisions).

    ``normalised``: the input is u / u_max (s = u_max, the solvers' scaling), else Hz^2 (s = 1).
    Inputs are named ``x``, ``u``; the output ``x_next`` (``path`` with ``trajectory``); with
    ``io_names=False`` CasADi's defaults (i0, i1, o0), as in the VBOC NLP, whose generated C
    (and so its compile cache key) names them.
    """
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    if unrolled and trajectory:
        raise ValueError("trajectory needs the mapaccum form (unrolled=False)")
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", model.nu)
    us = u * model.u_max if normalised else u
    names = (["x", "u"], ["path" if trajectory else "x_next"]) if io_names else ()
    if unrolled:
        return ca.Function(name, [x, u], [rk4(model.f_casadi, x, us, dt, substeps)], *names)
    h = dt / substeps
    one = ca.Function("rk4_step", [x, u], [rk4(model.f_casadi, x, us, h)])
    acc = one.mapaccum("rk4_acc", substeps)
    if trajectory:
        # a separate input symbol: the expression graph the plant has always had (sharing u
        # with the inner step lets CasADi fold it to a different, smaller graph)
        U = ca.SX.sym("u", model.nu)
        return ca.Function(name, [x, U], [acc(x, ca.repmat(U, 1, substeps))], *names)
    out = one(x, u) if substeps == 1 else acc(x, ca.repmat(u, 1, substeps))[:, -1]
    return ca.Function(name, [x, u], [out], *names)
