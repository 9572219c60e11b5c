"""The MPC's optimal control problem (paper eq. 8) as data, and its reference IPOPT solve.

    min   sum_{k<N} ||x_k - x_r||_Q^2 + ||u_k - u_r||_R^2 + ||x_N - x_r||_P^2
    s.t.  x_0 = current state,  x_{k+1} = F(x_k, u_k)        (RK4 over Ts)
          0 <= u_k <= 1                                       (u / u_max)
          |phi_k|, |theta_k| <= attitude bound                k = 1..N
          lo + r <= p_k <= hi - r                             k = 1..N (greedy box B*, eroded)
          x_N in X_N                                          (vk.control.terminal)

``terminal`` selects X_N: ``kernel`` (h(x_N) >= 0), ``equilibrium`` (nu_N = 0, bounds), ``none``, ``soft``
(h(x_N) >= -s, s >= 0, cost + w1 s + w2 s^2: :class:`vk.control.terminal.SoftTerminal`) or ``receding``
(h(x_r) >= 0 at a stage r given per solve: :class:`vk.control.terminal.RecedingConstraint`).

Decision variables are ordered w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N], the
order HPIPM expects.  :class:`OcpProblem` holds the weights, references and bounds;
:class:`IpoptReference` solves the full NLP (exact Hessian) for tests and as the benchmark's
baseline.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from vk.config import MpcConfig, PlatformConfig
from vk.control.stages import stage_function
from vk.control.terminal import KernelTerminal, SoftTerminal, uses_kernel
from vk.geometry.boxes import Box
from vk.ipopt import ipopt_options
from vk.model.dynamics import NX, RigidBodyModel
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model

__all__ = ["NU", "IpoptReference", "OcpProblem", "OcpSolution", "stage_function"]

NU = 6


@functools.lru_cache(maxsize=64)
def _layout(horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(x index (N+1, 12), u index (N, 6)) of w's stage-wise layout [x_0, u_0, ..., x_N], read-only."""
    xi = np.arange(horizon + 1)[:, None] * (NX + NU) + np.arange(NX)
    ui = np.arange(horizon)[:, None] * (NX + NU) + NX + np.arange(NU)
    xi.setflags(write=False)
    ui.setflags(write=False)
    return xi, ui


@dataclass(frozen=True, eq=False)
class OcpProblem:
    """One MPC problem: model, horizon, weights, reference and terminal set (built from config)."""

    model: RigidBodyModel
    horizon: int
    ts: float
    substeps: int
    q: np.ndarray  # (12,)
    input_weight: np.ndarray  # (6,): the diagonal of R (not the safety radius, which is ``radius``)
    p: np.ndarray  # (12,)
    x_ref: np.ndarray  # (12,)
    u_ref: np.ndarray  # (6,), normalised
    radius: float
    attitude_max: float
    margin: float  # extra erosion of the box in the solver (m)
    terminal: str  # kernel | equilibrium | none | soft | receding
    kernel: KernelTerminal | None = None
    rest_band: float = 1e-3  # |nu_N| per component for "equilibrium" (an interior point needs a band)
    soft: SoftTerminal | None = None  # the penalty weights of "soft"
    tube: np.ndarray | None = None  # (N+1,): the tube's position margin e_k per stage (m; None: no tube)
    reserve: np.ndarray | None = None  # (N,): the tube's input reserve rho_k per stage (fraction of u_max)
    tube_bound: float = 0.0  # m: the whole position bound (the kernel's box shrink, the abort's margin)
    reserve_bound: float = 0.0  # the whole input reserve (the abort's)

    @classmethod
    def build(
        cls,
        cfg: MpcConfig,
        platform: PlatformConfig,
        target: np.ndarray,
        kernel: KernelTerminal | None = None,
    ) -> OcpProblem:
        """``target``: the pose [p, eta] (6,) or a full state (12,)."""
        if uses_kernel(cfg.terminal.kind) and kernel is None:
            raise ValueError(f"terminal.kind {cfg.terminal.kind!r} needs a kernel")
        model = hexarotor_model(platform)
        x_ref = np.zeros(NX)
        target = np.asarray(target, dtype=float)
        if target.shape not in ((6,), (NX,)):
            raise ValueError(f"target must be a pose (6) or a state (12), got shape {target.shape}")
        x_ref[: target.size] = target
        u_ref = hover_input(model) / model.u_max if cfg.input_reference == "hover" else np.zeros(model.nu)
        q = np.array(cfg.q, dtype=float)
        tube = reserve = None
        if cfg.tube.enabled:
            e, rho = cfg.tube.profile(cfg.horizon, cfg.ts)
            tube, reserve = np.array(e), np.array(rho)
            tube.setflags(write=False)
            reserve.setflags(write=False)
        return cls(
            model=model,
            horizon=cfg.horizon,
            ts=cfg.ts,
            substeps=cfg.substeps,
            q=q,
            input_weight=np.full(model.nu, cfg.input_weight),
            p=q.copy() if cfg.p is None else np.array(cfg.p, dtype=float),
            x_ref=x_ref,
            u_ref=u_ref,
            radius=platform.safety_radius,
            attitude_max=platform.attitude_max,
            margin=cfg.box_margin,
            terminal=cfg.terminal.kind,
            kernel=kernel if uses_kernel(cfg.terminal.kind) else None,
            soft=(
                SoftTerminal(cfg.terminal.soft_weight_l1, cfg.terminal.soft_weight_l2)
                if cfg.terminal.kind == "soft"
                else None
            ),
            tube=tube,
            reserve=reserve,
            tube_bound=float(cfg.tube.position_error),
            reserve_bound=float(cfg.tube.input_reserve),
        )

    def with_target(self, target: np.ndarray) -> OcpProblem:
        """The same problem with another reference: a pose (6) or a full state (12)."""
        target = np.asarray(target, dtype=float)
        if target.shape not in ((6,), (NX,)):
            raise ValueError(f"target must be a pose (6) or a state (12), got shape {target.shape}")
        x_ref = np.zeros(NX)
        x_ref[: target.size] = target
        new = dataclasses.replace(self, x_ref=x_ref)
        if "_bounds_cache" in self.__dict__:  # the static bounds do not depend on the reference
            object.__setattr__(new, "_bounds_cache", self.__dict__["_bounds_cache"])
        return new

    # --- layout of w ----------------------------------------------------------------------

    @property
    def nw(self) -> int:
        return self.horizon * (NX + NU) + NX

    def x_index(self) -> np.ndarray:
        """Indices of x_0..x_N in w, shape (N+1, 12) (read-only, shared)."""
        return _layout(self.horizon)[0]

    def u_index(self) -> np.ndarray:
        """Indices of u_0..u_{N-1} in w, shape (N, 6) (read-only, shared)."""
        return _layout(self.horizon)[1]

    def shifted(self, w: np.ndarray) -> np.ndarray:
        """w shifted by one stage: x_k <- x_{k+1}, u_k <- u_{k+1}, the last state and input repeated."""
        ns = NX + NU
        return np.concatenate([w[ns:], w[-ns:]])

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        w = np.empty(self.nw)
        w[self.x_index()] = X
        w[self.u_index()] = U
        return w

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return w[self.x_index()], w[self.u_index()]

    # --- cost and bounds --------------------------------------------------------------------

    def cost_diagonal(self) -> tuple[np.ndarray, np.ndarray]:
        """(H diagonal, g) of 1/2 w'Hw + g'w, equal to the cost up to a constant (factor 2 absorbed)."""
        H = self.pack(
            np.vstack([np.tile(self.q, (self.horizon, 1)), self.p]), np.tile(self.input_weight, (self.horizon, 1))
        )
        ref = self.pack(np.tile(self.x_ref, (self.horizon + 1, 1)), np.tile(self.u_ref, (self.horizon, 1)))
        return H, -H * ref

    def bounds(self, x0: np.ndarray, box: Box, inf: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """lbw, ubw: x_0 fixed, inputs in [0, 1], attitude, position in the box eroded by r + margin on x_1..x_N.

        A face whose margin band already holds the vehicle is relaxed to the vehicle's position
        (never past the box eroded by r).  With a tube (:class:`vk.config.TubeConfig`), stage k's positions
        keep r + margin + e_k and its inputs [rho_k, 1 - rho_k].
        """
        lb, ub = self._static_bounds(inf)
        lo, hi = self.position_limits(x0, box, self.margin)
        # w is stage-wise [x_0, u_0, x_1, ..., x_N] (18 per stage): the positions of x_1..x_N as strided views
        N, ns = self.horizon, NX + NU
        if lo.ndim == 2:  # a tube: limits per stage (N, 3)
            parts = ((lb, lo[:-1], lo[-1]), (ub, hi[:-1], hi[-1]))
        else:
            parts = ((lb, lo, lo), (ub, hi, hi))
        for v, mid, last in parts:
            v[ns : ns * N].reshape(N - 1, ns)[:, 0:3] = mid
            v[ns * N : ns * N + 3] = last
        lb[:NX], ub[:NX] = x0, x0
        return lb, ub

    def position_limits(self, x0: np.ndarray, box: Box, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """Position bounds of x_1..x_N: the box eroded by r + ``margin`` (+ e_k with a tube); a face whose band
        already holds the vehicle relaxes to where it is, never beyond the box eroded by r.

        (lo, hi) of shape (3,) without a tube, (N, 3) with one.  Where the vehicle already is inside the band
        (pushed there by a disturbance), the relaxed bound keeps the QP feasible and the MPC in closed-loop
        control (the arithmetic of Box.eroded on the raw corners: no Box objects in the MPC's step).
        """
        r, rm = self.radius, self.radius + margin
        p0 = np.asarray(x0, dtype=float)[:3]
        if self.tube is not None:
            rm = rm + self.tube[1:, None]
        lo = np.minimum(box.lo + rm, np.maximum(p0, box.lo + r))
        hi = np.maximum(box.hi - rm, np.minimum(p0, box.hi - r))
        return lo, hi

    def kernel_box(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The box the terminal constraint is certified in: the box shrunk by the tube's whole position bound
        (the abort that may follow keeps it), the box itself without a tube."""
        if self.tube_bound <= 0:
            return lo, hi
        return lo + self.tube_bound, hi - self.tube_bound

    def _static_bounds(self, inf: float) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the bounds that do not depend on the state or the box (inputs, attitude, rest band)."""
        cache = self.__dict__.get("_bounds_cache")
        if cache is None or cache[0] != inf:
            lb, ub = np.full(self.nw, -inf), np.full(self.nw, inf)
            xi, ui = self.x_index(), self.u_index()
            lb[ui], ub[ui] = 0.0, 1.0
            if self.reserve is not None:  # the tube's input reserve: room for the tracking feedback
                lb[ui], ub[ui] = self.reserve[:, None], 1.0 - self.reserve[:, None]
            lb[xi[1:, 3:5]], ub[xi[1:, 3:5]] = -self.attitude_max, self.attitude_max
            if self.terminal == "equilibrium":
                lb[xi[-1, 6:12]], ub[xi[-1, 6:12]] = -self.rest_band, self.rest_band
            cache = (inf, lb, ub)
            object.__setattr__(self, "_bounds_cache", cache)
        return cache[1].copy(), cache[2].copy()

    def hover_guess(self, x0: np.ndarray) -> np.ndarray:
        """w at rest at x0's pose with the level hover input (the cold start)."""
        X = np.tile(x0, (self.horizon + 1, 1))
        X[1:, 6:] = 0.0
        uh = hover_input(self.model) / self.model.u_max
        return self.pack(X, np.tile(uh, (self.horizon, 1)))

    def cost(self, w: np.ndarray) -> float:
        """The OCP's cost of w."""
        H, _ = self.cost_diagonal()
        ref = self.pack(np.tile(self.x_ref, (self.horizon + 1, 1)), np.tile(self.u_ref, (self.horizon, 1)))
        return float(np.sum(H * (w - ref) ** 2))


@dataclass
class OcpSolution:
    """A solve of the OCP: states (N+1, 12), normalised inputs (N, 6), status and time."""

    X: np.ndarray
    U: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_ms: float


class IpoptReference:
    """The full NLP of an :class:`OcpProblem` solved by IPOPT (exact Hessian), built once (per row stage).

    Parameters per solve: the current state and the greedy box (and, for ``receding``, the stage
    of the kernel row: one NLP per stage, built the first time it is asked for).  Multiple shooting
    with the same RK4 stage as the real-time solver; the kernel constraint uses the kernel's CasADi
    graph (second derivatives by CasADi's AD).  ``soft``: the slack s is one more variable, after w,
    with its penalty in the cost.
    """

    def __init__(self, problem: OcpProblem, tol: float = 1e-8, max_iter: int = 500):
        self.problem = problem
        self._opts = ipopt_options(tol, max_iter)
        self._nlps: dict[int, ca.Function] = {}
        self._ng_dyn = NX * problem.horizon
        self._ns = 1 if problem.terminal == "soft" else 0
        self._ng = self._ng_dyn + (1 if problem.kernel is not None else 0)
        self._build(problem.horizon)

    def _build(self, stage: int) -> ca.Function:
        if stage in self._nlps:
            return self._nlps[stage]
        pb = self.problem
        N = pb.horizon
        F = stage_function(pb.model, pb.ts, pb.substeps)
        w = ca.MX.sym("w", pb.nw)
        slack = ca.MX.sym("s", self._ns)
        lo, hi = ca.MX.sym("lo", 3), ca.MX.sym("hi", 3)
        xi, ui = pb.x_index(), pb.u_index()
        Xs = ca.horzcat(*[w[xi[k, 0] : xi[k, 0] + NX] for k in range(N + 1)])
        Us = ca.horzcat(*[w[ui[k, 0] : ui[k, 0] + NU] for k in range(N)])
        gaps = F.map(N, "serial")(Xs[:, :N], Us) - Xs[:, 1:]
        g = [ca.vec(gaps)]
        if pb.kernel is not None:  # kernel (x_N), soft (x_N, slack) or receding (x_stage)
            row = pb.kernel.casadi(Xs[:, stage], lo, hi)
            g.append(row + ca.sum1(slack) if self._ns else row)
        H, lin = pb.cost_diagonal()
        f = 0.5 * ca.dot(ca.DM(H) * w, w) + ca.dot(ca.DM(lin), w)
        if self._ns:  # the QP's convention: half the cost
            f += 0.5 * (pb.soft.l1 * ca.sum1(slack) + pb.soft.l2 * ca.sumsqr(slack))
        nlp = {"x": ca.vertcat(w, slack), "p": ca.vertcat(lo, hi), "f": f, "g": ca.vertcat(*g)}
        self._nlps[stage] = ca.nlpsol("mpc_ref", "ipopt", nlp, self._opts)
        return self._nlps[stage]

    def solve(self, x0: np.ndarray, box: Box, w0: np.ndarray | None = None, stage: int | None = None) -> OcpSolution:
        """``stage``: the kernel row's stage for ``receding`` (default N)."""
        pb = self.problem
        r = pb.horizon if stage is None or pb.terminal != "receding" else int(stage)
        nlp = self._build(r)
        lbw, ubw = pb.bounds(x0, box)
        lbg, ubg = np.zeros(self._ng), np.zeros(self._ng)
        if self._ng > self._ng_dyn:
            ubg[-1] = np.inf
        w0 = pb.hover_guess(x0) if w0 is None else w0
        lbx, ubx = np.concatenate([lbw, np.zeros(self._ns)]), np.concatenate([ubw, np.full(self._ns, np.inf)])
        t0 = time.perf_counter()
        sol = nlp(
            x0=np.concatenate([w0, np.zeros(self._ns)]), p=np.concatenate(pb.kernel_box(box.lo, box.hi)),
            lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
        )  # fmt: skip
        ms = (time.perf_counter() - t0) * 1e3
        st = nlp.stats()
        X, U = pb.unpack(np.asarray(sol["x"]).ravel()[: pb.nw])
        return OcpSolution(X, U, bool(st["success"]), str(st["return_status"]), int(st["iter_count"]), ms)
