"""Viability-Boundary Optimal Control (paper Sec. III, eq. 5-6).

For one problem (eta0, d, b) the OCP

    max   gamma
    s.t.  x_0 = [0, eta0, gamma d],  gamma >= 0
          x_{k+1} = F(x_k, u_k)                  k = 0..M-1   (RK4, inputs held over dt)
          x_M = x_{M-1}                           (at rest in an equilibrium)
          b_lo + r <= p_k <= b_hi - r             k = 1..M     (the box eroded by r, p_0 = 0)
          |phi_k|, |theta_k| <= attitude bound,  0 <= u_k <= u_max

gives the largest viable twist norm gamma along the unit twist direction d.
Writing nu_0 = gamma d with gamma >= 0 is the paper's (I - d d') nu_0 = 0,
d' nu_0 >= 0 with d' nu_0 maximised, written without the redundant equality.

The NLP is built once, with (eta0, d, b) as parameters, and reused.  Inputs are
scaled to u / u_max in [0, 1] inside the solver.  ``ocp.solver`` picks the NLP solver:
IPOPT (MUMPS), with the variables as w = [gamma, x_1..x_M, u_0..u_{M-1}], or fatrop
(shipped in the CasADi wheel), which needs the variables stage-wise,
[gamma, u_0, x_1, u_1, ..., x_{M-1}, u_{M-1}, x_M] (stage 0's state is gamma, the last
stage has no input), the constraints stage by stage (x_{k+1} - F(x_k, u_k) = 0, then the
stage's own), and x_M = x_{M-1} written as the stage M-1 constraint F(x_{M-1}, u_{M-1})
- x_{M-1} = 0 (the same set, given the dynamics).  Starts, bounds and solutions stay in
IPOPT's order for both (one permutation inside :meth:`VbocSolver.solve`).  fatrop's variables
are the stages' own inputs z_k = [x_k; u_k] (k = 1..M-1), with u_0 and x_M: the same vector, each
stage one call on a variable (:func:`stage_with_derivatives`, ``joined``).  The default,
fatrop, gives 1.5x IPOPT's labels per core-second compiled, with the same gammas
(README "VBOC datasets"), about 45 per core-second on the paper grid (docs/datasets.md, issue 24).
With ``ocp.jit`` the NLP's functions (the oracle and every derivative the solver calls) are
generated as C, compiled once (:data:`CC_FLAGS`: -O3, AVX2/FMA where the CPU has them) into the
user cache (``vk.files.cache_dir``, keyed by the source, compiler and flags) and loaded from
there: only the first build on a machine pays the compile.
"""

from __future__ import annotations

import functools
import subprocess
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from vk.compiled import compile_library, cpu_has_avx2
from vk.config import PlatformConfig, VbocOcpConfig, VbocSamplingConfig
from vk.ipopt import ipopt_options
from vk.model.dynamics import NX, discretize
from vk.model.equilibria import hover_input, max_hover_tilt
from vk.model.hexarotor import hexarotor_model

__all__ = [
    "VbocProblem",
    "VbocResult",
    "VbocSolver",
    "compile_library",
    "horizon_check",
    "nlp_source",
    "pad_solution",
    "replay",
    "roll_pitch_range",
    "sample_problem",
    "slice_problems",
    "stage_with_derivatives",
]

NU = 6
SUCCESS = ("Solve_Succeeded",)  # the status of a label, from either solver (fatrop's success is written so too)
SOLVERS = ("ipopt", "fatrop")  # the values of ``VbocOcpConfig.solver``

# The 15 kernel inputs, in the order of VbocProblem.vector: the public column names every tool reads.
INPUT_COLUMNS = [f"eta_{i}" for i in range(3)] + [f"d_{i}" for i in range(6)] + [f"b_{i}" for i in range(6)]


@dataclass(frozen=True)
class VbocProblem:
    """Initial attitude eta0 (rad), unit twist direction d (R^6), box b (m, order of vk.FACES)."""

    eta0: np.ndarray
    d: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        for name, n in (("eta0", 3), ("d", 6), ("b", 6)):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be {n} finite numbers, got {v.tolist()}")
            object.__setattr__(self, name, v)
        norm = np.linalg.norm(self.d)
        if not 0.999 < norm < 1.001:
            raise ValueError(f"d must be a unit vector, |d| = {norm:.6f}")
        object.__setattr__(self, "d", self.d / norm)
        if np.any(self.b[0::2] > 0) or np.any(self.b[1::2] < 0):
            raise ValueError(f"b must have lo faces <= 0 <= hi faces, got {self.b.tolist()}")

    @property
    def vector(self) -> np.ndarray:
        """The 15 kernel inputs [eta0, d, b]."""
        return np.concatenate([self.eta0, self.d, self.b])


def sample_problem(rng: np.random.Generator, sampling: VbocSamplingConfig, r: float, roll_pitch_max: float):
    """One random problem per paper Sec. III (``roll_pitch_max`` in rad)."""
    eta = np.array(
        [
            rng.uniform(-roll_pitch_max, roll_pitch_max),
            rng.uniform(-roll_pitch_max, roll_pitch_max),
            rng.uniform(-np.pi, np.pi),
        ]
    )
    d = rng.normal(size=6)
    d /= np.linalg.norm(d)
    b = np.empty(6)
    b[0::2] = rng.uniform(-sampling.b_max, -r, 3)
    b[1::2] = rng.uniform(r, sampling.b_max, 3)
    return VbocProblem(eta, d, b)


@dataclass
class VbocResult:
    """Outcome of one VBOC solve; ``X`` (M+1, 12) and ``U`` (M, 6, Hz^2) are the last attempt's."""

    gamma: float
    success: bool
    status: str
    iterations: int
    solve_time: float
    attempts: int
    X: np.ndarray = field(repr=False)
    U: np.ndarray = field(repr=False)


# The compiler flags of the VBOC NLP: -O3, with AVX2/FMA code where the CPU has them (vk.compiled.cpu_has_avx2;
# the flags are part of the cache key, so a library built for one CPU is never loaded on one without them).
# Against -O1 (vk.compiled.DEFAULT_FLAGS, the flags before issue 24): about 20 % less time in the NLP's functions.
CC_FLAGS = ["-O3", "-fPIC", "-shared", *(["-mavx2", "-mfma"] if cpu_has_avx2() else [])]


def nlp_source(nlp: ca.Function) -> str:
    """C source of an nlpsol's oracle and every function it calls (what ``generate_dependencies`` writes)."""
    cg = ca.CodeGenerator("vboc_nlp.c")
    cg.add(nlp.oracle())
    for name in nlp.get_function():
        cg.add(nlp.get_function(name))
    return cg.dump()


def stage_with_derivatives(step: ca.Function, joined: bool = False) -> ca.Function:
    """``step`` (SX, (x, u) -> x_next) with its Jacobian and the Jacobian of its adjoint given as SX.

    CasADi differentiates an MX graph of calls to ``step`` by directional derivatives, one per
    colour of the NLP's Jacobian (about 19 here) and per colour of its Hessian, each through a whole
    RK4 sweep.  Given ``custom_jacobian`` (with ``jac_penalty`` low enough that the Jacobian is taken
    for those many directions, high enough that the gradient's one reverse direction stays the SX
    adjoint), each stage's Jacobian [dF/dx, dF/du] is one SX evaluation, and so is the Jacobian of
    its adjoint, whose blocks are the stage's Lagrangian Hessian d2(lam'F)/d(x, u)2 and dF/d(x, u)';
    both common subexpressions eliminated.  The same derivatives to rounding (gammas within 1e-13 of
    the mapped NLP's on 200 problems), in about 20 % less CPU time per label (hess_l and jac_g were
    two thirds of a solve).  The Hessian is taken as one symmetric Hessian in z = (x, u) (its (u, x)
    block the same expressions as the transpose of its (x, u) block) and dF/dz' as the stage's
    Jacobian: 36,000 SX operations against 46,000 for the four blocks taken one by one.

    ``joined``: the stage takes one input z = [x; u] (n_x + n_u) instead of two, with the Jacobian
    dF/dz and the adjoint's blocks [H, 0, dF/dz'] each one output: the NLP's variables can then be the
    stages' z themselves (:class:`VbocSolver`'s fatrop layout), so that CasADi assembles jac_g and
    hess_l from the blocks without a sparse product per block and stage.
    """
    nx, nu = step.size1_in(0), step.size1_in(1)
    x, u, lam = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("lam", nx)
    z = ca.vertcat(x, u)
    xn = step(x, u)
    out = ca.SX.sym("out", nx)  # the nominal output, an input of every derivative function (unused)
    # one symmetric Hessian of lam'F in z, and d(grad lam'F)/d lam = dF/dz' from the stage's Jacobian
    hess = ca.hessian(ca.dot(lam, xn), z)[0]
    jz = ca.jacobian(xn, z)
    opts = {"jac_penalty": 0.5}
    if joined:
        adj_z = ca.SX.sym("adj_z", nx + nu)  # the adjoint's nominal output (unused)
        jac = ca.Function("jac_stage", [z, out], ca.cse([jz]))
        jac_adj = ca.Function("jac_adj1_stage", [z, out, lam, adj_z], ca.cse([hess, ca.SX(nx + nu, nx), jz.T]))
        opts |= {"custom_jacobian": jac, "reverse_options": {"custom_jacobian": jac_adj, "jac_penalty": 0}}
        return ca.Function("stage", [z], [xn], opts)
    jac = ca.Function("jac_stage", [x, u, out], ca.cse([jz[:, :nx], jz[:, nx:]]))
    adj_x, adj_u = ca.SX.sym("adj_x", nx), ca.SX.sym("adj_u", nu)  # the adjoint's nominal outputs (unused)
    jzt = jz.T
    blocks = [
        *(hess[:nx, :nx], hess[:nx, nx:], ca.SX(nx, nx), jzt[:nx, :]),
        *(hess[nx:, :nx], hess[nx:, nx:], ca.SX(nu, nx), jzt[nx:, :]),
    ]
    jac_adj = ca.Function("jac_adj1_stage", [x, u, out, lam, adj_x, adj_u], ca.cse(blocks))
    opts |= {"custom_jacobian": jac, "reverse_options": {"custom_jacobian": jac_adj, "jac_penalty": 0}}
    return ca.Function("stage", [x, u], [xn], opts)


class VbocSolver:
    """The parametric VBOC NLP of one platform and OCP config, built once and reused."""

    def __init__(self, platform: PlatformConfig, ocp: VbocOcpConfig):
        self.platform, self.ocp = platform, ocp
        self.model = hexarotor_model(platform)
        M = ocp.horizon

        if ocp.solver not in SOLVERS:
            raise ValueError(f"ocp.solver must be one of {', '.join(SOLVERS)}, got {ocp.solver!r}")
        step = discretize(self.model, ocp.dt, ocp.substeps, normalised=True, unrolled=True, name="step", io_names=False)
        gamma = ca.MX.sym("gamma")
        P = ca.MX.sym("P", 15)  # eta0, d, b
        x0 = ca.vertcat(ca.MX.zeros(3), P[0:3], gamma * P[3:9])
        self._order: np.ndarray | None = None  # fatrop's variables, as indices into IPOPT's w
        if ocp.solver == "fatrop":
            # the variables are the stages' own inputs z_k = [x_k; u_k] (k = 1..M-1), with u_0 and x_M: one call
            # node per stage on a variable (stage 0's on [x_0(gamma); u_0]), with the stage's first and second
            # derivatives given as SX (see stage_with_derivatives): the NLP's jac_g and hess_l take them
            # instead of AD through a map, and place them without a sparse product per block
            stage = stage_with_derivatives(step, joined=True)
            u0, xM = ca.MX.sym("u_0", NU), ca.MX.sym(f"x_{M}", NX)
            Zs = [ca.MX.sym(f"z_{k}", NX + NU) for k in range(1, M)]
            Xs = [z[:NX] for z in Zs] + [xM]  # x_1 .. x_M
            Xnext = [stage(z) for z in [ca.vertcat(x0, u0), *Zs]]  # F(x_k, u_k), k = 0..M-1
        else:
            X = ca.MX.sym("X", NX, M)  # x_1 .. x_M
            U = ca.MX.sym("U", NU, M)  # u_0 .. u_{M-1}, scaled by u_max
            Xin = ca.horzcat(x0, X[:, : M - 1])
            Xnext = step.map(M, "serial")(Xin, U)
        t0 = time.perf_counter()
        if ocp.solver == "fatrop":
            # stage-wise: [gamma, u_0, x_1, u_1, ..., u_{M-1}, x_M]; the rows x_{k+1} - F(x_k, u_k) in order,
            # then stage M-1's own, F(x_{M-1}, u_{M-1}) - x_{M-1} (= x_M - x_{M-1} given the dynamics).
            w = ca.vertcat(gamma, u0, *Zs, xM)
            g = ca.vertcat(*[Xs[k] - Xnext[k] for k in range(M)], Xnext[M - 1] - Xs[M - 2])
            opts = self._fatrop_options(g.numel())
            xi = 1 + np.arange(NX * M).reshape(M, NX)
            ui = 1 + NX * M + np.arange(NU * M).reshape(M, NU)
            self._order = np.concatenate([[0], *[np.concatenate([ui[k], xi[k]]) for k in range(M)]])
        else:
            g = ca.vertcat(ca.vec(X - Xnext), X[:, M - 1] - X[:, M - 2])  # dynamics; x_M = x_{M-1}
            w = ca.veccat(gamma, X, U)
            opts = ipopt_options(ocp.tol, ocp.max_iter, mu_strategy=ocp.mu_strategy)
        self._nlp = ca.nlpsol("vboc", ocp.solver, {"x": w, "p": P, "f": -gamma, "g": g}, opts)
        self.library: Path | None = None  # the compiled NLP in use (None: CasADi's VM)
        self.cache_hit = False  # the library came from the cache (no compile in this build)
        self.compile_error: str | None = None  # why ``ocp.jit`` fell back to the VM
        if ocp.jit:
            self._load_compiled(opts)
        self.build_time = time.perf_counter() - t0
        self._nw = 1 + NX * M + NU * M

        lbw = np.full(self._nw, -np.inf)
        ubw = np.full(self._nw, np.inf)
        lbw[0], ubw[0] = 0.0, ocp.gamma_max
        xi = self._x_index()
        att = platform.attitude_max
        lbw[xi[:, 3:5]], ubw[xi[:, 3:5]] = -att, att
        ui = 1 + NX * M + np.arange(NU * M)
        lbw[ui], ubw[ui] = 0.0, 1.0
        self._lbw, self._ubw = lbw, ubw

    def _fatrop_options(self, ng: int) -> dict:
        """fatrop with the stage structure given (manual): N = M stages; stage 0's state is gamma."""
        M, ocp = self.ocp.horizon, self.ocp
        return {
            "structure_detection": "manual",
            "N": M,
            "nx": [1] + [NX] * M,
            "nu": [NU] * M + [0],
            "ng": [0] * (M - 1) + [NX, 0],  # x_M = x_{M-1}, as a constraint of stage M-1
            "equality": [True] * ng,
            "print_time": False,
            "fatrop": {"print_level": 0, "tol": ocp.tol, "max_iter": ocp.max_iter},
        }

    def _load_compiled(self, opts: dict) -> None:
        """Swap in the NLP compiled from its generated C (from the cache, else compiled now).

        A cached library that does not load is compiled again once; when compiling or loading
        fails, the uncompiled solver stays, with a warning (same NLP, slower solves).
        """
        src = nlp_source(self._nlp)
        for force in (False, True):
            try:
                name = "vboc_nlp" if self.ocp.solver == "ipopt" else "vboc_fatrop"
                so, hit = compile_library(src, name, force=force, flags=CC_FLAGS)
            except (OSError, subprocess.CalledProcessError) as exc:
                stderr = getattr(exc, "stderr", None)
                self.compile_error = stderr.decode(errors="replace").strip()[:300] if stderr else str(exc)
                break
            try:
                self._nlp = ca.nlpsol("vboc", self.ocp.solver, str(so), opts)
            except RuntimeError as exc:
                self.compile_error = f"{so}: {str(exc).strip().splitlines()[-1]}"
                if hit:
                    continue
                break
            self.library, self.cache_hit, self.compile_error = so, hit, None
            return
        warnings.warn(
            f"could not compile the VBOC NLP ({self.compile_error}); using the uncompiled solver "
            "(CasADi's VM: same solutions, several times slower per solve)",
            stacklevel=3,
        )

    def _x_index(self) -> np.ndarray:
        """Indices of x_1..x_M in w, shape (M, 12)."""
        return 1 + np.arange(NX * self.ocp.horizon).reshape(self.ocp.horizon, NX)

    def _bounds(self, problem: VbocProblem, fixed_gamma: float | None):
        r = self.platform.safety_radius
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        xi = self._x_index()
        lbw[xi[:, 0:3]] = problem.b[0::2] + r
        ubw[xi[:, 0:3]] = problem.b[1::2] - r
        if fixed_gamma is not None:
            lbw[0] = ubw[0] = fixed_gamma
        return lbw, ubw

    def initial_guess(
        self, problem: VbocProblem, perturb: float = 0.0, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """At rest at (0, eta0), hovering, gamma = 0.1; ``perturb`` adds noise from ``rng`` (retries)."""
        M = self.ocp.horizon
        try:
            uh = hover_input(self.model, problem.eta0) / self.platform.u_max
        except ValueError:
            uh = hover_input(self.model) / self.platform.u_max
        X = np.tile(np.concatenate([np.zeros(3), problem.eta0, np.zeros(6)]), (M, 1))
        U = np.tile(uh, (M, 1))
        gamma = 0.1
        if perturb:
            rng = rng or np.random.default_rng()
            X[:, 6:] += perturb * rng.normal(size=(M, 6))
            U = np.clip(U + 0.2 * perturb * rng.normal(size=U.shape), 0, 1)
            gamma = float(rng.uniform(0.05, 1.0))
        return np.concatenate([[gamma], X.ravel(), U.ravel()])

    def _call(self, w0: np.ndarray, p: np.ndarray, lbw: np.ndarray, ubw: np.ndarray) -> np.ndarray:
        """One solver call, with w0, bounds and the solution in IPOPT's order (fatrop's permuted in and out)."""
        order = self._order
        if order is None:
            return np.asarray(self._nlp(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)["x"]).ravel()
        sol = self._nlp(x0=w0[order], p=p, lbx=lbw[order], ubx=ubw[order], lbg=0.0, ubg=0.0)
        w = np.empty(self._nw)
        w[order] = np.asarray(sol["x"]).ravel()
        return w

    def _status(self, stats: dict) -> str:
        """IPOPT's return status; fatrop's success as IPOPT's ``Solve_Succeeded``, else ``fatrop_<unified status>``."""
        if self._order is None:
            return stats["return_status"]
        if stats.get("success"):
            return SUCCESS[0]
        return f"fatrop_{stats.get('unified_return_status', stats.get('return_status'))}"

    def solve(
        self,
        problem: VbocProblem,
        w0: np.ndarray | None = None,
        fixed_gamma: float | None = None,
        key: tuple[int, ...] = (0,),
    ) -> VbocResult:
        """Solve; on failure retry ``ocp.retries`` times from perturbed starts.

        The perturbations are drawn from ``default_rng([*key, attempt])``, so a
        problem's result does not depend on what the solver solved before.
        A solution with gamma at its upper bound ``ocp.gamma_max`` is not a label
        (status ``gamma_at_bound``).
        """
        lbw, ubw = self._bounds(problem, fixed_gamma)
        p = problem.vector
        total, attempts = 0.0, 0
        start = w0 if w0 is not None else self.initial_guess(problem)
        while True:
            attempts += 1
            t0 = time.perf_counter()
            w = self._call(np.clip(start, lbw, ubw), p, lbw, ubw)
            total += time.perf_counter() - t0
            stats = self._nlp.stats()
            status = self._status(stats)
            ok = status in SUCCESS
            if ok and fixed_gamma is None and w[0] >= self.ocp.gamma_max * (1 - 1e-6):
                ok, status = False, "gamma_at_bound"
                break
            if ok or attempts > self.ocp.retries:
                break
            start = self.initial_guess(problem, 0.5 * attempts, np.random.default_rng([*key, attempts]))
        M = self.ocp.horizon
        X = np.vstack([np.concatenate([np.zeros(3), problem.eta0, w[0] * problem.d]), w[1 : 1 + NX * M].reshape(M, NX)])
        U = np.clip(w[1 + NX * M :].reshape(M, NU), 0.0, 1.0) * self.platform.u_max  # the solver may overshoot ~1e-9
        return VbocResult(
            gamma=float(w[0]) if ok else float("nan"),
            success=ok,
            status=status,
            iterations=int(stats["iter_count"]),
            solve_time=total,
            attempts=attempts,
            X=X,
            U=U,
        )


@functools.lru_cache(maxsize=32)
def _hover_square(platform: PlatformConfig) -> float:
    """The hover-feasible square of a platform (a frozen config: cached by value)."""
    return max_hover_tilt(hexarotor_model(platform)).square


def roll_pitch_range(platform: PlatformConfig, sampling: VbocSamplingConfig) -> float:
    """Sampling range for roll and pitch, rad: configured, or the hover-feasible square.

    The square is a grid search over roll and pitch (~40 ms): it is computed once per platform and
    process (:func:`vk.service.datasets.source_problem` asks for it on every problem; uncached it took
    longer than the problem's solve)."""
    if sampling.roll_pitch_max_deg is not None:
        return float(np.radians(sampling.roll_pitch_max_deg))
    return _hover_square(platform)


def replay(platform: PlatformConfig, ocp: VbocOcpConfig, x0: np.ndarray, U: np.ndarray, plant_dt: float = 1e-4):
    """Apply U (Hz^2, held over each dt) to the plant (RK4 at ``plant_dt``); states at each dt, (M+1, 12)."""
    model = hexarotor_model(platform)
    n = max(1, round(ocp.dt / plant_dt))
    F = discretize(model, ocp.dt, n)
    xs = [np.asarray(x0, dtype=float)]
    for u in U:
        xs.append(np.asarray(F(xs[-1], u)).ravel())
    return np.array(xs)


def pad_solution(result: VbocResult, solver: VbocSolver) -> np.ndarray:
    """A start for ``solver`` (a longer horizon) from a shorter solution, held at its final equilibrium."""
    M_new, u_max = solver.ocp.horizon, solver.platform.u_max
    X, U = result.X[1:], result.U / u_max
    extra = M_new - len(U)
    if extra < 0:
        raise ValueError(f"cannot pad a horizon-{len(U)} solution to {M_new}")
    X = np.vstack([X, np.repeat(X[-1:], extra, axis=0)])
    U = np.vstack([U, np.repeat(U[-1:], extra, axis=0)])
    return np.concatenate([[result.gamma], X.ravel(), U.ravel()])


def horizon_check(short: VbocSolver, long: VbocSolver, problems: list[VbocProblem], threshold: float = 0.02) -> dict:
    """Re-solve problems with a longer horizon (warm-started from the padded short solution).

    Reports how often gamma still grows by more than ``threshold``: a horizon too
    short to come to rest makes the kernel conservative.
    """
    ratios = []
    for pr in problems:
        a = short.solve(pr)
        if not a.success:
            continue
        b = long.solve(pr, w0=pad_solution(a, long))
        if b.success and a.gamma > 1e-6:
            ratios.append(b.gamma / a.gamma)
    ratios = np.array(ratios)
    return {
        "short_horizon": short.ocp.horizon,
        "long_horizon": long.ocp.horizon,
        "dt": short.ocp.dt,
        "problems": len(problems),
        "compared": len(ratios),
        "grows_rate": float(np.mean(ratios > 1 + threshold)) if len(ratios) else float("nan"),
        "threshold": threshold,
        "median_ratio": float(np.median(ratios)) if len(ratios) else float("nan"),
        "p90_ratio": float(np.percentile(ratios, 90)) if len(ratios) else float("nan"),
        "max_ratio": float(ratios.max()) if len(ratios) else float("nan"),
    }


def slice_problems(b_max: float, r: float, points: int) -> tuple[np.ndarray, list[VbocProblem]]:
    """The paper's Fig. 2 problems: motion along y only.

    eta0 = 0, d = +e_y and -e_y, x and z faces at +-b_max, and the vehicle at
    each of ``points`` positions y0 across the box y in [-b_max, b_max] eroded by
    r, so that b_y = [-b_max - y0, b_max - y0].  Returns y0 and the problems
    (for each y0: +e_y, then -e_y).
    """
    y0 = np.linspace(-b_max + r, b_max - r, points)
    problems = []
    for y in y0:
        b = np.array([-b_max, b_max, -b_max - y, b_max - y, -b_max, b_max])
        for sign in (1.0, -1.0):
            problems.append(VbocProblem(np.zeros(3), np.array([0, sign, 0, 0, 0, 0]), b))
    return y0, problems
