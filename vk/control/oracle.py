"""The oracle: a full-knowledge optimal flight over the whole episode, the normaliser of the closed-loop cost.

The closed-loop cost of a flight of K control steps of Ts seconds (the MPC's stage cost with u_r = 0,
paper eq. 8, summed over the flown steps; no terminal term):

    J = Ts sum_{k<K} ||x_k - x_r||_Q^2 + ||u_k / u_max||_R^2        (:func:`closed_loop_cost`)

The oracle J* (:func:`solve_oracle`) is the least J over piecewise-constant inputs on a coarse grid of dt
(a multiple of Ts), knowing every obstacle from the start:

    min   sum_{k<K} sum_{i<m} Ts (||x_{k,i} - x_r||_Q^2 + ||u_k||_R^2)       m = dt / Ts, K = ceil(T / dt)
    s.t.  x_{k,0} = x_k,  x_{k,i+1} = F_Ts(x_{k,i}, u_k),  x_{k+1} = x_{k,m}  (the MPC's RK4 stage, chained)
          x_0 = rest at the start, level;  0 <= u_k <= 1                      (u / u_max)
          at every point y of the Ts grid after x_0 (nodes and substates):
          |phi|, |theta| <= attitude_max,   ||v||^2 <= speed^2,
          dist^2(p, O) = sum_a max(0, O.lo_a - p_a, p_a - O.hi_a)^2 >= r^2   for each obstacle O near the route

x_r: the goal at rest, level (or the goal pose's attitude when a pose is given).  Samples past T (the
last coarse stage's tail when T is not a multiple of dt) carry no cost.  Because the substates are
exactly the MPC's prediction model on the Ts grid, re-simulating the optimal inputs (each held for m
steps of Ts) reproduces the NLP's states, and J* = :func:`closed_loop_cost` of that re-simulation is the
NLP's optimal value: J / J* compares like with like (same grid, same duration, same cost).  J* is the
optimum over the coarse input class, so a controller that changes its input every Ts may beat it
slightly (J / J* < 1 is possible, by little); and the episode flies the plant, not the prediction model.

dist^2 is C^1 (its Hessian jumps on the box's face planes) and has a zero gradient inside a box, so IPOPT
is started on the free side: positions along the caller's collision-free ``route_points``,
time-parametrised at ``speed`` (a trapezoid with :data:`GUESS_ACCELERATION`), held at the goal.
IPOPT (exact Hessian) is local: J* is optimal within the route's homotopy class, not globally.

What is guaranteed, up to IPOPT's constraint tolerance (1e-4 in dist^2, i.e. ~1e-4 m): the r-sphere
clears every obstacle at every Ts sample of the re-simulated flight.  Between samples, along the
chord of two samples s apart, the distance is at least sqrt(r^2 - s^2 / 4) (the parallelogram law at
the nearest obstacle point, as :func:`vk.geometry.route.segment_free`), with s <= speed Ts (3 mm at
6 m/s and Ts = 20 ms); the curved path in between is not checked.  Obstacles farther than
r + ``obstacle_margin`` + speed dt from the route are left out of the NLP; the flight is then checked
against every obstacle on the Ts grid and, where one is hit, solved again with it (deterministic).
The oracle is a normaliser of the cost, not a safety claim.

Outcomes depend on the inputs only: IPOPT stops on a tolerance or an iteration count, never a clock.
The NLP is built once per structure (platform, Ts, weights, dt, K, number of obstacles) and cached;
goal, speed and obstacles are its parameters.
"""

from __future__ import annotations

import functools
import itertools
import math
import subprocess
import threading
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from vk.compiled import compile_library
from vk.config import MpcConfig, PlatformConfig
from vk.control.stages import stage_function
from vk.geometry.boxes import ObstacleSet
from vk.ipopt import ipopt_options
from vk.model.dynamics import NX, RigidBodyModel
from vk.model.hexarotor import hexarotor_model

__all__ = ["GUESS_ACCELERATION", "OracleResult", "closed_loop_cost", "solve_oracle"]

NU = 6
GUESS_ACCELERATION = 2.0  # m/s^2 of the initial guess's speed ramps (a guess: IPOPT makes it dynamic)
_CLEARANCE_TOL = 1e-3  # m below r on the Ts grid that counts as a hit and triggers a re-solve with that obstacle
_MAX_ROUNDS = 3  # solves with a grown obstacle set before giving up on the flight's clearance
# -O0: the stage Hessian's C (~3 MB) compiles in seconds and runs ~3x faster than CasADi's VM; -O1 takes
# minutes for little more
_CC_FLAGS = ["-O0", "-fPIC", "-shared"]


def closed_loop_cost(
    X: np.ndarray,
    U: np.ndarray,
    x_ref: np.ndarray,
    q: Sequence[float] | np.ndarray,
    input_weight: float,
    u_max: float,
    ts: float,
) -> float:
    """J = ts * sum_k (||x_k - x_ref||_Q^2 + ||u_k / u_max||_R^2), Q = diag(q), R = input_weight I.

    ``X`` (K, 12): the state at the start of each flown step; ``U`` (K, 6): the input applied in it (Hz^2).
    """
    X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
    if X.ndim != 2 or X.shape[1] != NX:
        raise ValueError(f"X must be (K, {NX}), got shape {X.shape}")
    if U.ndim != 2 or len(U) != len(X):
        raise ValueError(f"X and U must have as many steps, got shapes {X.shape} and {U.shape}")
    q = np.asarray(q, dtype=float)
    if q.shape != (NX,):
        raise ValueError(f"q must have {NX} entries, got shape {q.shape}")
    e = X - np.asarray(x_ref, dtype=float).reshape(NX)
    un = U / float(u_max)
    return float(ts * (np.sum(e**2 @ q) + float(input_weight) * np.sum(un**2)))


@dataclass(frozen=True, eq=False)
class OracleResult:
    """The oracle's flight on the MPC's Ts grid and its cost.

    ``J``: :func:`closed_loop_cost` of the flight (NaN when IPOPT failed); ``X`` (K, 12) the state at the start of
    each Ts step, ``U`` (K, 6) the input in Hz^2 (K = round(duration / Ts), as an episode's steps);
    ``final_state`` after the last step; ``status`` IPOPT's return status, ``success`` whether IPOPT
    converged and the flight keeps the clearance; ``iterations`` and ``solve_ms`` summed over the solves
    (``solves`` > 1 when an obstacle left out was hit), ``build_ms`` building the NLP (0 when cached);
    ``min_clearance_m``: the least distance - r over the Ts grid to every obstacle; ``max_speed`` m/s;
    ``obstacles``: how many obstacles the last NLP held; ``dt``: the coarse input step.
    """

    J: float
    X: np.ndarray
    U: np.ndarray
    final_state: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_ms: float
    build_ms: float
    solves: int
    min_clearance_m: float
    max_speed: float
    obstacles: int
    dt: float


class _OracleNlp:
    """The oracle NLP for one structure, its derivatives assembled from per-stage blocks.

    Variables w = [z_0, ..., z_{K-1}, x_K], z_k = (x_k, u_k) (u normalised); parameters
    [x_r (12), obstacle lo (3 n), obstacle hi (3 n)].  Constraints, stage by stage:
    g_k = [F_m(z_k) - x_{k+1}; path(substates 1..m-1 of stage k); path(x_{k+1})], with
    path(y) = [phi, theta, ||v||^2, dist^2 to each obstacle]; the speed and the bounds come per
    solve (:meth:`constraint_bounds`).  The Lagrangian is a sum of stage terms in z_k and node
    terms in x_{k+1}, so its Hessian is block diagonal (18 x 18 per stage plus 12 x 12 per node)
    and the constraint Jacobian block banded: these blocks come from small SX functions mapped over
    the stages, which is much cheaper than CasADi's automatic derivatives of the whole mapped graph.
    """

    def __init__(
        self,
        model: RigidBodyModel,
        ts: float,
        substeps: int,
        m: int,
        K: int,
        K_fine: int,
        q: tuple[float, ...],
        input_weight: float,
        radius: float,
        attitude_max: float,
        n_obs: int,
        tol: float,
        max_iter: int,
        compile: bool,
    ):
        t0 = time.perf_counter()
        self.m, self.K, self.n_obs = m, K, n_obs
        self.radius, self.attitude_max = radius, attitude_max
        NZ = NX + NU
        F = stage_function(model, ts, substeps)
        z, xn, xr = ca.SX.sym("z", NZ), ca.SX.sym("xn", NX), ca.SX.sym("xr", NX)
        wts, lo, hi = ca.SX.sym("w", m), ca.SX.sym("lo", 3, n_obs), ca.SX.sym("hi", 3, n_obs)
        x, u = z[:NX], z[NX:]
        Q = ca.DM(np.asarray(q, dtype=float))

        def path(y: ca.SX) -> ca.SX:
            p = y[0:3]
            dist2 = [ca.sumsqr(ca.fmax(0, lo[:, j] - p)) + ca.sumsqr(ca.fmax(0, p - hi[:, j])) for j in range(n_obs)]
            return ca.vertcat(y[3], y[4], ca.dot(y[6:9], y[6:9]), *dist2)

        # one coarse stage: m steps of the MPC's own Ts stage with the input held, the cost at each Ts sample
        y, subs, cost = x, [], 0
        for i in range(m):
            e = y - xr
            cost += wts[i] * ts * (ca.dot(Q * e, e) + input_weight * ca.dot(u, u))
            y = F(y, u)
            if i < m - 1:
                subs.append(path(y))
        sub = ca.vertcat(*subs) if subs else ca.SX(0, 1)
        node = path(xn)
        self.n_path, n_sub = 3 + n_obs, sub.numel()
        gk = ca.vertcat(y - xn, sub, node)
        ng = self.ng_stage = gk.numel()
        sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", ng)
        Lz = sigma * cost + ca.dot(lam[:NX], y) + ca.dot(lam[NX : NX + n_sub], sub)
        Lx = ca.dot(lam[NX + n_sub :], node)
        args = [z, xn, xr, wts, lo, hi]
        val = ca.Function("oracle_stage", args, [gk, cost])
        jac = ca.Function("oracle_stage_jac", args, [gk, ca.jacobian(gk, z), ca.jacobian(gk, xn)])
        grad = ca.Function("oracle_stage_grad", args, [cost, ca.gradient(cost, z)])
        hess = ca.Function(
            "oracle_stage_hess", [*args, sigma, lam], [ca.triu(ca.hessian(Lz, z)[0]), ca.triu(ca.hessian(Lx, xn)[0])]
        )
        if compile:
            # val stays SX: CasADi differentiates it for the multipliers of the solution
            jac, grad, hess = _compiled(jac), _compiled(grad), _compiled(hess)
        self.stage_functions = (val, jac, grad, hess)

        self.nw = NZ * K + NX
        w, P = ca.MX.sym("w", self.nw), ca.MX.sym("p", NX + 6 * n_obs)
        Z, xK = ca.reshape(w[: NZ * K], NZ, K), w[NZ * K :]
        Xn = ca.horzcat(Z[:NX, 1:], xK) if K > 1 else xK
        inside = np.zeros(K * m)  # 1 for the Ts samples inside the duration, 0 for the tail past it
        inside[:K_fine] = 1.0
        margs = [Z, Xn, P[:NX], ca.DM(inside.reshape(K, m).T)]
        margs += [ca.reshape(P[NX : NX + 3 * n_obs], 3, n_obs), ca.reshape(P[NX + 3 * n_obs :], 3, n_obs)]
        G, C = val.map(K, "serial")(*margs)
        g, f = ca.vec(G), ca.sum2(C)

        _, JZ, JX = jac.map(K, "serial")(*margs)
        Jz = ca.horzcat(ca.diagcat(*[JZ[:, NZ * k : NZ * (k + 1)] for k in range(K)]), ca.MX(ng * K, NX))
        pad = [ca.horzcat(JX[:, NX * k : NX * (k + 1)], ca.MX(ng, NU)) for k in range(K - 1)]
        Jx = ca.horzcat(ca.MX(ng * K, NZ), ca.diagcat(*pad, JX[:, NX * (K - 1) :]))
        jac_g = ca.Function("nlp_jac_g", [w, P], [g, Jz + Jx])

        C, DC = grad.map(K, "serial")(*margs)
        grad_f = ca.Function("nlp_grad_f", [w, P], [ca.sum2(C), ca.densify(ca.vertcat(ca.vec(DC), ca.MX(NX, 1)))])

        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng * K)
        HZ, HX = hess.map(K, "serial")(*margs, lam_f, ca.reshape(lam_g, ng, K))
        Hz = ca.diagcat(*[HZ[:, NZ * k : NZ * (k + 1)] for k in range(K)], ca.MX(NX, NX))
        padh = [ca.diagcat(HX[:, NX * k : NX * (k + 1)], ca.MX(NU, NU)) for k in range(K - 1)]
        Hx = ca.diagcat(ca.MX(NZ, NZ), *padh, HX[:, NX * (K - 1) :])
        hess_lag = ca.Function("nlp_hess_l", [w, P, lam_f, lam_g], [Hz + Hx])

        opts = {**ipopt_options(tol, max_iter), "grad_f": grad_f, "jac_g": jac_g, "hess_lag": hess_lag}
        self.nlp = ca.nlpsol("oracle", "ipopt", {"x": w, "p": P, "f": f, "g": g}, opts)
        self.lock = threading.Lock()  # one CasADi Function's work memory: one solve at a time
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self.fresh = True  # not solved yet: its build time belongs to the first solve's report

    def constraint_bounds(self, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg: gaps = 0, |phi|, |theta| <= attitude_max, ||v||^2 <= speed^2, dist^2 >= r^2 (stage-major)."""
        lbp, ubp = np.full(self.n_path, -np.inf), np.full(self.n_path, np.inf)
        lbp[0:2], ubp[0:2] = -self.attitude_max, self.attitude_max
        ubp[2] = speed**2
        lbp[3:] = self.radius**2
        per = (self.ng_stage - NX) // self.n_path  # path points per stage: m - 1 substates and the next node
        lb = np.concatenate([np.zeros(NX), np.tile(lbp, per)])
        ub = np.concatenate([np.zeros(NX), np.tile(ubp, per)])
        return np.tile(lb, self.K), np.tile(ub, self.K)

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """w from X (K+1, 12) and normalised U (K, 6)."""
        return np.concatenate([np.hstack([X[:-1], U]).ravel(), X[-1]])

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Z = w[: (NX + NU) * self.K].reshape(self.K, NX + NU)
        return np.vstack([Z[:, :NX], w[None, (NX + NU) * self.K :]]), Z[:, NX:]


@functools.lru_cache(maxsize=16)
def _nlp(
    platform: PlatformConfig,
    ts: float,
    substeps: int,
    m: int,
    K: int,
    K_fine: int,
    q: tuple[float, ...],
    input_weight: float,
    n_obs: int,
    tol: float,
    max_iter: int,
    compile: bool,
) -> _OracleNlp:
    model = hexarotor_model(platform)
    return _OracleNlp(
        model, ts, substeps, m, K, K_fine, q, input_weight, platform.safety_radius, platform.attitude_max, n_obs,
        tol, max_iter, compile,
    )  # fmt: skip


def _compiled(f: ca.Function) -> ca.Function:
    """``f`` as C compiled with :data:`_CC_FLAGS` (cached by source), or ``f`` itself with a warning when that fails."""
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    try:
        so, _ = compile_library(cg.dump(), f.name(), flags=_CC_FLAGS)
    except (OSError, subprocess.CalledProcessError) as exc:
        warnings.warn(f"could not compile {f.name()} ({exc}); using CasADi's VM (slower)", stacklevel=3)
        return f
    return ca.external(f.name(), str(so))


def _polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline's points at most ``spacing`` apart (vertices kept)."""
    out = [points[:1]]
    for a, b in itertools.pairwise(points):
        n = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(out)


def _distances(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Signed Euclidean distance (negative inside) from each point (n, 3) to each box (o, 3): (n, o)."""
    below, above = lo[None] - P[:, None], P[:, None] - hi[None]
    outside = np.linalg.norm(np.maximum(np.maximum(below, above), 0.0), axis=2)
    inside = np.minimum(-below, -above).min(axis=2)
    return np.where(inside > 0, -inside, outside)


def _guess_path(route: np.ndarray, speed: float, times: np.ndarray) -> np.ndarray:
    """Positions at ``times`` along ``route`` at up to ``speed`` (ramps of :data:`GUESS_ACCELERATION`), then held."""
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    L = arc[-1]
    a = GUESS_ACCELERATION
    t_ramp = speed / a
    if a * t_ramp**2 > L:  # a triangle: never reaches the speed
        t_ramp = math.sqrt(L / a)
    d_ramp = 0.5 * a * t_ramp**2
    v_top = a * t_ramp
    t_cruise = (L - 2 * d_ramp) / v_top if v_top > 0 else 0.0
    t = np.asarray(times, dtype=float)
    t_end = 2 * t_ramp + t_cruise
    s = np.where(
        t < t_ramp,
        0.5 * a * t**2,
        np.where(
            t < t_ramp + t_cruise,
            d_ramp + v_top * (t - t_ramp),
            L - 0.5 * a * np.clip(t_end - t, 0.0, None) ** 2,
        ),
    )
    s = np.clip(s, 0.0, L)
    out = np.empty((len(t), 3))
    for axis in range(3):
        out[:, axis] = np.interp(s, arc, route[:, axis])
    return out


def solve_oracle(
    obstacles: ObstacleSet,
    start: Sequence[float],
    goal: Sequence[float],
    radius: float,
    mpc_cfg: MpcConfig,
    platform: PlatformConfig,
    speed: float,
    duration: float,
    route_points: np.ndarray | None = None,
    dt: float = 0.1,
    *,
    obstacle_margin: float = 0.5,
    tol: float = 1e-6,
    max_iter: int = 1000,
) -> OracleResult:
    """The oracle flight from rest at ``start`` to ``goal`` in ``duration`` s at most ``speed`` m/s (module docstring).

    ``goal``: a position (3,) or a pose (6,); ``radius``: the safety radius r (the sphere kept clear of the
    obstacles); ``route_points`` (n, 3): a polyline from start to goal along which the r-sphere is free
    (None: the straight line, for an empty or clear world).  ``dt``: the coarse input step, rounded to a
    multiple of ``mpc_cfg.ts``.  IPOPT stops at ``tol`` or after ``max_iter`` iterations.
    """
    if speed <= 0 or duration <= 0:
        raise ValueError(f"speed and duration must be > 0, got {speed} and {duration}")
    ts = float(mpc_cfg.ts)
    m = max(1, round(dt / ts))
    dt = m * ts
    K_fine = round(duration / ts)
    K = math.ceil(K_fine / m)
    if K_fine < 1:
        raise ValueError(f"duration {duration} s is shorter than one step of {ts} s")
    start = np.asarray(start, dtype=float).reshape(3)
    goal = np.asarray(goal, dtype=float).ravel()
    if goal.shape not in ((3,), (6,)):
        raise ValueError(f"goal must be a position (3) or a pose (6), got shape {goal.shape}")
    x_ref = np.zeros(NX)
    x_ref[: goal.size] = goal
    route = np.vstack([start, goal[:3]]) if route_points is None else np.asarray(route_points, dtype=float)
    if route.ndim != 2 or route.shape[1] != 3 or len(route) < 1:
        raise ValueError(f"route_points must be (n, 3), got shape {route.shape}")
    route = np.vstack([start, route, goal[:3]])  # the flight starts at start and ends at goal in any case
    keep = np.concatenate([[True], np.linalg.norm(np.diff(route, axis=0), axis=1) > 1e-9])
    route = route[keep]

    model = hexarotor_model(platform)
    platform_r = platform.model_copy(update={"safety_radius": float(radius)})
    q = tuple(float(v) for v in mpc_cfg.q)

    # the initial guess: along the route at ``speed``, velocity by finite differences, level, the input that
    # makes the guess's acceleration at level attitude (the vehicle is fully actuated), clipped to [0, u_max]
    tk = np.arange(K + 1) * dt
    Pg = _guess_path(route, speed, tk)
    Vg = np.gradient(Pg, dt, axis=0) if K >= 1 else np.zeros_like(Pg)
    Vg[0] = 0.0
    Vg *= np.minimum(1.0, 0.95 * speed / np.maximum(np.linalg.norm(Vg, axis=1), 1e-12))[:, None]
    Ag = np.gradient(Vg, dt, axis=0) if K >= 1 else np.zeros_like(Vg)
    X0 = np.zeros((K + 1, NX))
    X0[:, 0:3], X0[:, 6:9] = Pg, Vg
    X0[0] = 0.0
    X0[0, 0:3] = start
    wrench = np.zeros((K, 6))
    wrench[:, 0:3] = model.mass * (Ag[:K] + np.array([0.0, 0.0, model.gravity]))
    U0 = np.clip(np.linalg.solve(model.wrench_map, wrench.T).T / model.u_max, 0.0, 1.0)

    # the obstacles near the route (the rest cannot touch a flight that stays near it); grown on a hit
    reach = float(radius) + obstacle_margin + speed * dt
    dense = _polyline(route, 0.05)
    all_lo, all_hi = np.asarray(obstacles.lo, dtype=float), np.asarray(obstacles.hi, dtype=float)
    near = np.zeros(len(all_lo), dtype=bool)
    if len(all_lo):
        near = _distances(dense, all_lo, all_hi).min(axis=0) <= reach + 0.05

    x_start = np.zeros(NX)
    x_start[0:3] = start
    roll = stage_function(model, ts, mpc_cfg.substeps).mapaccum("oracle_roll", K_fine)
    total_iter, total_ms, build_ms, solves = 0, 0.0, 0.0, 0
    while True:
        idx = np.flatnonzero(near)
        nlp = _nlp(
            platform_r, ts, mpc_cfg.substeps, m, K, K_fine, q,
            float(mpc_cfg.input_weight), len(idx), float(tol), int(max_iter), bool(mpc_cfg.solver.compile),
        )  # fmt: skip
        p = np.concatenate([x_ref, all_lo[idx].ravel(), all_hi[idx].ravel()])
        lbg, ubg = nlp.constraint_bounds(speed)
        w0 = nlp.pack(X0, U0)
        lbw = nlp.pack(np.full_like(X0, -np.inf), np.zeros_like(U0))
        ubw = nlp.pack(np.full_like(X0, np.inf), np.ones_like(U0))
        lbw[:NX], ubw[:NX] = x_start, x_start
        with nlp.lock:
            if nlp.fresh:
                build_ms += nlp.build_ms
                nlp.fresh = False
            t0 = time.perf_counter()
            sol = nlp.nlp(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
            total_ms += (time.perf_counter() - t0) * 1e3
            st = nlp.nlp.stats()
        solves += 1
        total_iter += int(st["iter_count"])
        status, ok = str(st["return_status"]), bool(st["success"])
        _, Uc = nlp.unpack(np.asarray(sol["x"]).ravel())
        Uc = np.clip(Uc, 0.0, 1.0)  # IPOPT relaxes bounds by ~1e-8: fly admissible inputs only

        # the flight on the Ts grid: the inputs held for m steps, the MPC's own stage
        Un = np.repeat(Uc, m, axis=0)[:K_fine]
        traj = np.asarray(roll(x_start, Un.T)).T
        Xf, final = np.vstack([x_start, traj[:-1]]), traj[-1]
        clear = _distances(traj[:, 0:3], all_lo, all_hi) - radius  # (K_fine, obstacles): x_1..x_K (x_0 is given)
        min_clear = float(clear.min()) if clear.size else math.inf
        hit = (clear < -_CLEARANCE_TOL).any(axis=0) & ~near
        if ok and hit.any() and solves < _MAX_ROUNDS:
            near |= hit  # an obstacle the filter left out was hit: solve again with it
            continue
        break

    success = ok and min_clear >= -_CLEARANCE_TOL  # a flight that hits an obstacle normalises nothing
    U_hz = Un * model.u_max
    J = closed_loop_cost(Xf, U_hz, x_ref, q, mpc_cfg.input_weight, model.u_max, ts) if success else math.nan
    speeds = np.linalg.norm(np.vstack([Xf, final[None]])[:, 6:9], axis=1)
    return OracleResult(
        J=J,
        X=Xf,
        U=U_hz,
        final_state=final,
        status=status,
        success=success,
        iterations=total_iter,
        solve_ms=total_ms,
        build_ms=build_ms,
        solves=solves,
        min_clearance_m=min_clear,
        max_speed=float(speeds.max()),
        obstacles=int(near.sum()),
        dt=dt,
    )
