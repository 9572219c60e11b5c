"""Gauss-Newton SQP over compiled CasADi functions and HPIPM: the MPC's real-time solver.

Each iteration linearises the OCP of :mod:`vk.control.ocp` at the current guess (x_bar, u_bar):

    x_{k+1} = A_k x_k + B_k u_k + c_k,     c_k = F(x_bar_k, u_bar_k) - A_k x_bar_k - B_k u_bar_k
    G x_N >= G x_bar_N - h(x_bar_N)        (kernel terminal constraint, h and G from numpy)

(``soft``: the same row with a slack, G x_N >= G x_bar_N - h(x_bar_N) - s, s >= 0, priced w1 s + w2 s^2,
and in the merit function as that penalty instead of a violation; ``receding``: the row at the stage
r of the solve, x_r instead of x_N.)

and solves the resulting QP (cost exact: it is quadratic) for the step w - w_bar with HPIPM
through CasADi's ``hpipm`` conic plugin (in the step, HPIPM's start at zero is near the
solution: ~12 interior-point iterations instead of ~18 for the same QP in w); the step is
shortened by a backtracking line search on an l1 merit function.  With one iteration per
control step, warm-started by shifting the previous plan, this is a real-time iteration.

What makes it fast (each choice measured in ``vk bench mpc``): one stage's RK4 step and its
Jacobians generated as C and compiled once, mapped over the horizon; the QP on HPIPM's own OCP
interface (:mod:`vk.control.hpipm_ocp`: Riccati recursion, persistent workspace, one ctypes call,
the AVX2 BLASFEO build where unpacked); the terminal constraint's value and gradient in one C
call (:class:`vk.viability.compiled_network.CompiledNetwork`: float32 hidden layers, phi within
~1e-6 relative of float64); every CasADi call through ``Function.buffer()`` on preallocated
arrays (no numpy <-> DM conversions).  ``qp_solver: casadi-hpipm`` keeps the previous path (the
QP matrices assembled in numpy by a fixed permutation for CasADi's ``hpipm`` plugin).
The real-time iteration is split: :meth:`SqpSolver.prepare` linearises the horizon at the warm start and
sets HPIPM's stages 1..N-1 before the state is measured; :meth:`SqpSolver.solve` with that preparation
linearises stage 0 again at the measured x0, sets the bounds and the kernel row, and solves (the same QP).
The line search and the rollout check run in one compiled C call (:mod:`vk.control.rti_pass`) where it
applies, and HPIPM starts from the previous QP's primal solution (``qp_warm_start``).
A QP whose returned point is not finite or violates the QP's own constraints (an infeasible
QP, or an interior-point run stopped at its iteration cap far from feasibility) is reported
as failed, never returned as a solution.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from vk.config import SolverConfig
from vk.control import hpipm_ocp, rti_pass
from vk.control.hpipm_ocp import HpipmOcpQp
from vk.control.ocp import NU, OcpProblem
from vk.control.stages import compile_function, linearised_stage
from vk.geometry.boxes import Box
from vk.model.dynamics import NX

__all__ = ["SqpResult", "SqpSolver", "compile_function"]


def _fast_terminal(terminal):
    """``terminal`` (a :class:`vk.control.terminal.KernelTerminal` or None) on the kernel's compiled evaluator."""
    if not (dataclasses.is_dataclass(terminal) and hasattr(getattr(terminal, "kernel", None), "compiled")):
        return terminal
    return dataclasses.replace(terminal, kernel=terminal.kernel.compiled())


class _Buffered:
    """A CasADi Function called through ``buffer()`` on fixed numpy arrays."""

    def __init__(self, f: ca.Function):
        self.f = f
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buf, self._trigger = f.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self) -> None:
        self._trigger()


@dataclass
class SqpResult:
    """Outcome of :meth:`SqpSolver.solve`: the last QP's solution as w, and where time went (ms)."""

    w: np.ndarray
    success: bool
    status: str
    iterations: int
    step: float  # max |w_new - w_old| of the last iteration
    timings: dict[str, float] = field(default_factory=dict)
    # the compiled pass's rollout check of w (vk.control.rti_pass): (U clipped (N, 6), its rollout X (N+1, 12),
    # position excess over the eroded box, attitude excess, terminal margin); None: not computed
    check: tuple | None = None


@dataclass
class Prepared:
    """The preparation phase of a real-time iteration (:meth:`SqpSolver.prepare`): the horizon linearised at
    the warm start ``w`` (its x_0 the predicted state), done before the new state is measured.

    Valid for the one :meth:`SqpSolver.solve` that follows it with the same ``w`` (x_1..) and kernel-row
    stage, as long as nothing else linearised the horizon in between (``gen``); ``ms``: what it took.
    """

    w: np.ndarray
    stage: int | None
    gen: int
    ms: float
    timings: dict[str, float] = field(default_factory=dict)
    kernel: tuple | None = None  # (h, G, the kernel's inputs from the box: face distances and clip flags)
    qp: bool = False  # HPIPM's QP holds this preparation's stages (HpipmOcpQp.prepare)


class SqpSolver:
    """Real-time iteration / capped SQP for one :class:`OcpProblem`, built once and reused."""

    def __init__(self, problem: OcpProblem, cfg: SolverConfig | None = None, terminal_upper: float = 100.0):
        self.problem = pb = problem
        self.cfg = cfg = cfg or SolverConfig()
        self.terminal_upper = terminal_upper
        N = pb.horizon
        t0 = time.perf_counter()
        lin, step = linearised_stage(pb.model, pb.ts, pb.substeps, compile=cfg.compile)
        self._lin_stage = lin
        self._lin = _Buffered(lin.map(N, "serial"))
        self._lin0 = _Buffered(lin)  # stage 0 alone: the feedback's correction of a prepared linearisation
        self._lin_gen = 0  # counts the horizon linearisations (a Prepared is valid only for its own)
        self.kernel_reused = 0  # feedback phases that kept the prepared kernel row (statistics)
        self._roll = _Buffered(step.mapaccum("vk_rollout", N))
        self._shoot = _Buffered(step.map(N, "serial"))
        # the kernel row: hard at N (kernel), soft at N (soft), hard at a stage moved per solve (receding)
        self.row = {"kernel": "hard", "soft": "soft", "receding": "receding"}.get(pb.terminal, "none")
        self.has_kernel_row = self.row != "none"
        self.soft = pb.soft if self.row == "soft" else None
        self.terminal = _fast_terminal(pb.kernel)
        self._build_qp()
        self._ocp = self._build_ocp_qp() if cfg.qp_solver == "hpipm-ocp" else None
        self._pass = self._build_pass()
        self.qp_solver = "hpipm-ocp" if self._ocp is not None else "casadi-hpipm"
        if self._ocp is None:
            self.hpipm_build = "casadi"
            if self.soft is not None:  # CasADi's conic interface has no slacks
                raise ValueError("terminal.kind 'soft' needs solver.qp_solver 'hpipm-ocp' (HPIPM's soft constraints)")
        self.build_seconds = time.perf_counter() - t0

    def _build_pass(self) -> rti_pass.RtiPass | None:
        """The line search and rollout check in one compiled call (None: numpy; SolverConfig.compiled_pass)."""
        if not (self.cfg.compiled_pass and self.cfg.compile):
            return None
        p = rti_pass.build(self.problem, self.terminal, self.row)
        if p is not None:
            p.H[:], p.g[:] = self._H, self._g
            p.par[4] = self.cfg.line_search_steps
            p.par[8], p.par[9] = self.problem.radius, self.problem.attitude_max
        return p

    def _build_ocp_qp(self) -> HpipmOcpQp | None:
        """The QP on HPIPM's own OCP interface (None, after its warning, when the shim cannot be built)."""
        loaded = hpipm_ocp.load(self.cfg.hpipm_build)
        if loaded is None:
            return None
        dll, self.hpipm_build = loaded
        pb, N = self.problem, self.problem.horizon
        probe = Box(np.full(3, -1.0), np.full(3, 1.0))  # which components are bounded is structural
        lb, ub = pb.bounds(np.zeros(NX), probe)
        finite = np.isfinite(lb) | np.isfinite(ub)
        fx = finite[self._xi]
        if N > 1 and not (fx[1:N] == fx[1]).all():
            raise ValueError("the OCP's bounded states must be the same at stages 1..N-1")
        qp = HpipmOcpQp(
            dll, N, np.flatnonzero(fx[1]), np.flatnonzero(fx[N]), self.row,
            self.cfg.hpipm_mode, self.cfg.qp_max_iter, self.cfg.qp_condensing,
            arrays={"A": self._lin.res[1], "B": self._lin.res[2]},
        )  # fmt: skip
        qp.H[:] = self._H
        qp.g[:] = self._g
        qp.scal[1] = self.terminal_upper
        if self.cfg.qp_warm_start:  # from the previous QP's solution (SolverConfig.qp_warm_start)
            qp.set_option("warm_start", self.cfg.qp_warm_start)
        if self.cfg.qp_ric_alg is not None:
            qp.set_option("ric_alg", self.cfg.qp_ric_alg)
        if self.soft is not None:  # the QP's cost is half the OCP's: 1/2 (w1 s + w2 s^2) = 1/2 Z s^2 + z s
            qp.scal[3], qp.scal[4] = self.soft.l2, 0.5 * self.soft.l1
        qp.set_hessian()
        return qp

    # --- the QP's structure -------------------------------------------------------------------

    def _build_qp(self) -> None:
        pb, N = self.problem, self.problem.horizon
        nw, ns = pb.nw, NX + NU
        rows, cols, src = [], [], []
        nA, nB = NX * NX * N, NX * NU * N
        for k in range(N):
            i, j = np.meshgrid(np.arange(NX), np.arange(NX), indexing="ij")
            rows.append((NX * k + i).ravel())
            cols.append((ns * k + j).ravel())
            src.append((i + NX * (NX * k + j)).ravel())
            i, j = np.meshgrid(np.arange(NX), np.arange(NU), indexing="ij")
            rows.append((NX * k + i).ravel())
            cols.append((ns * k + NX + j).ravel())
            src.append((nA + i + NX * (NU * k + j)).ravel())
            rows.append(NX * k + np.arange(NX))
            cols.append(ns * (k + 1) + np.arange(NX))
            src.append(nA + nB + NX * k + np.arange(NX))
        # the kernel rows' stages: N (hard, soft), or every stage 1..N (receding: only stage r's is not zero)
        self._row_stages = list(range(1, N + 1)) if self.row == "receding" else [N] if self.has_kernel_row else []
        ng = [0] * (N + 1)
        for k in self._row_stages:
            ng[k] = 1
        # CasADi's hpipm plugin orders A's rows stage by stage: dynamics of stage k, then stage k's rows
        first = np.cumsum([0] + [NX + ng[k] for k in range(N)])  # first row of stage k
        dyn_rows = (first[:N, None] + np.arange(NX)).ravel()
        self._g_rows = np.array([first[k] + (NX if k < N else 0) for k in self._row_stages], dtype=int)
        self._dyn_contiguous = not any(ng[:N])  # dynamics rows 0..NX*N-1: slices, not index arrays
        self._dyn_rows = dyn_rows
        rows = [dyn_rows[r] for r in rows]
        for j, k in enumerate(self._row_stages):
            rows.append(np.full(NX, self._g_rows[j]))
            cols.append(ns * k + np.arange(NX))
            src.append(nA + nB + NX * N + NX * j + np.arange(NX))
        n_rows = NX * N + len(self._row_stages)
        rows, cols, src = np.concatenate(rows), np.concatenate(cols), np.concatenate(src)
        order = np.lexsort((rows, cols))  # CCS: by column, then row
        rows, cols = rows[order], cols[order]
        self._perm = src[order]
        colptr = np.searchsorted(cols, np.arange(nw + 1))
        self._a_sp = a_sp = ca.Sparsity(n_rows, nw, colptr.tolist(), rows.tolist())
        h_sp = ca.Sparsity.diag(nw)
        self._source = np.zeros(nA + nB + NX * N + NX * len(self._row_stages))
        self._source[nA + nB : nA + nB + NX * N] = -1.0
        self._n_rows = n_rows
        opts = {
            "N": N,
            "nx": [NX] * (N + 1),
            "nu": [NU] * N + [0],
            "ng": ng,
            "hpipm": {"mode": self.cfg.hpipm_mode, "iter_max": self.cfg.qp_max_iter},
            "error_on_fail": False,
        }
        qp = ca.conic("vk_qp", "hpipm", {"h": h_sp, "a": a_sp}, opts)
        # HPIPM is called inside a small MX function (calling buffer() on the conic itself does not
        # refresh its outputs); every input is a symbol and every output is used: a constant input
        # or an unused output (a null pointer) makes the plugin crash.
        syms = [ca.MX.sym(qp.name_in(i), qp.sparsity_in(i).nnz()) for i in range(10)]
        args = [ca.MX(qp.sparsity_in(i), syms[i]) if i in (0, 2) else syms[i] for i in range(10)]
        out = qp.call([*args, ca.MX(0, 1), ca.MX(0, 1)])
        self._qp = _Buffered(ca.Function("vk_qp_call", syms, out))
        H, g = pb.cost_diagonal()
        self._qp.args[0][:] = H
        self._qp.args[1][:] = g
        self._H, self._g = H, g  # the QP's gradient is g + H w_bar (it is solved for the step)
        self._xi, self._ui = pb.x_index(), pb.u_index()
        self.reset()
        # HPIPM's plugin returns multipliers for the terminal row only, not for the dynamics: their
        # penalty is a fixed multiple (the cost-to-go gradients are O(1e3) with the paper's weights)
        self.gap_weight = 1e2

    def reset(self) -> None:
        """Start a new problem sequence: the l1 merit penalty (only ever increased while solving) back to 1, and
        the next QP cold (``qp_warm_start`` never carries a solution from one sequence into the next)."""
        self.mu = 1.0
        self._qp_cold = True

    def linearize(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A_k, B_k (k, 12, 12), (k, 12, 6) of the stage along states X (k+1 or k, 12), normalised inputs U (k, 6)."""
        A, B = [], []
        for x, u in zip(X[: len(U)], U, strict=True):
            _, a, b = self._lin_stage(x, u)
            A.append(np.asarray(a))
            B.append(np.asarray(b))
        return np.array(A), np.array(B)

    def set_problem(self, problem: OcpProblem) -> None:
        """Adopt a problem that differs only in its reference (same structure, new cost gradient)."""
        if problem.nw != self.problem.nw or problem.terminal != self.problem.terminal:
            raise ValueError("set_problem: the new problem must have the same horizon and terminal kind")
        new_kernel = problem.kernel is not self.problem.kernel
        self._lin_gen += 1  # a preparation made for the old cost is stale
        if new_kernel:
            self.terminal = _fast_terminal(problem.kernel)
        self.problem = problem
        if new_kernel and self._pass is not None:
            self._pass = self._build_pass()
        if self.soft is not None:
            self.soft = problem.soft
        self._H, self._g = problem.cost_diagonal()
        self._qp.args[0][:] = self._H
        if self._pass is not None:
            self._pass.H[:], self._pass.g[:] = self._H, self._g
        if self._ocp is not None:
            self._ocp.H[:] = self._H
            self._ocp.g[:] = self._g
            self._ocp.set_hessian()

    def _violation_of(self, w: np.ndarray, gap: np.ndarray, h: float, lbw: np.ndarray, ubw: np.ndarray) -> float:
        """Weighted l1 violation of w from its dynamics gaps, kernel row value h and the bounds (a soft row's
        violation is no violation: it is priced in the cost, :meth:`_penalty`)."""
        v = self.gap_weight * np.abs(gap).sum() + (0.0 if self.soft is not None else max(0.0, -h))
        return float(v + np.maximum(lbw - w, 0).sum() + np.maximum(w - ubw, 0).sum())

    def _penalty(self, h: float) -> float:
        """The soft row's price at the value h, in the QP's units (half the OCP's cost); 0 without a soft row."""
        return 0.5 * self.soft.penalty(h) if self.soft is not None else 0.0

    def _terms(self, w: np.ndarray, lbw: np.ndarray, ubw: np.ndarray, box: Box, stage: int) -> tuple[float, float]:
        """(:meth:`_violation_of` w, :meth:`_penalty`) from one shooting pass and h at the row's stage."""
        N = self.problem.horizon
        X, U = w[self._xi], w[self._ui]
        sh = self._shoot
        sh.args[0][:] = X[:N].ravel()
        sh.args[1][:] = U.ravel()
        sh()
        h = self.terminal.value(X[stage], *self.problem.kernel_box(box.lo, box.hi)) if self.has_kernel_row else 0.0
        return self._violation_of(w, sh.res[0] - X[1:].ravel(), h, lbw, ubw), self._penalty(h)

    def _violation(self, w: np.ndarray, lbw: np.ndarray, ubw: np.ndarray, box: Box, stage: int | None = None) -> float:
        """:meth:`_violation_of` w, its gaps from one shooting pass and h from the kernel."""
        return self._terms(w, lbw, ubw, box, self.problem.horizon if stage is None else stage)[0]

    def _cost(self, w: np.ndarray) -> float:
        return float(0.5 * w @ (self._H * w) + self._g @ w)

    # --- solving ------------------------------------------------------------------------------

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States x_0..x_N (N+1, 12) of the prediction model from x0 under normalised inputs U (N, 6)."""
        r = self._roll
        r.args[0][:] = x0
        r.args[1][:] = U.ravel()  # (N, 6) row-major == 6 x N column-major
        r()
        return np.vstack([x0, r.res[0].reshape(-1, NX)])

    def _linearize_horizon(self, w: np.ndarray) -> None:
        """F, A_k, B_k of every stage at w's states and inputs, into the mapped function's (and HPIPM's) arrays."""
        N, lin = self.problem.horizon, self._lin
        lin.args[0][:] = w[self._xi[:N]].ravel()
        lin.args[1][:] = w[self._ui].ravel()
        lin()
        self._lin_gen += 1

    def prepare(self, w: np.ndarray, stage: int | None = None, box: Box | None = None) -> Prepared:
        """The preparation of a real-time iteration from the warm start ``w`` (x_0 the state predicted for the
        next sample): the horizon's linearisation, everything of the QP that does not need the measured state;
        with ``box`` (the box predicted for the next sample), the kernel row's value and gradient in it.

        :meth:`solve` with ``prepared`` then only corrects stage 0 (linearised again at the measured x_0, one
        stage), and the kernel row when the measured box gives the kernel other inputs (a face within the
        kernel's range b_max of x_r that moved); its QP is the same as without the split.
        """
        t0 = time.perf_counter()
        w = np.array(w, dtype=float)
        self._linearize_horizon(w)
        ocp = self._ocp
        t_lin = time.perf_counter()
        times = {"linearize": (t_lin - t0) * 1e3}
        if ocp is not None:  # the QP's data of stages 1..N-1 (stage 0's gap is the feedback's)
            ocp.gap[:] = w[self._xi[1:]].ravel() - self._lin.res[0]
            ocp.w[:] = w
            ocp.prepare()
        t1 = time.perf_counter()
        if ocp is not None:
            times["qp_assembly"] = (t1 - t_lin) * 1e3
        kernel = None
        if box is not None and self.has_kernel_row and hasattr(self.terminal, "b_max"):
            N = self.problem.horizon
            r = N if stage is None or self.row != "receding" else int(stage)
            x = w[self._xi[r]]
            lo, hi = self.problem.kernel_box(box.lo, box.hi)
            h, G = self.terminal.value_and_grad(x, lo, hi)
            kernel = (h, G, self._box_inputs(x, lo, hi))
            times["kernel"] = (time.perf_counter() - t1) * 1e3
        return Prepared(w, stage, self._lin_gen, (time.perf_counter() - t0) * 1e3, times, kernel, ocp is not None)

    def _box_inputs(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """What the kernel sees of the box [lo, hi] from x: the face distances clipped at b_max, and the clip flags
        (vk_terminal's arithmetic): equal inputs, equal h and dh/dx."""
        b = self.terminal.b_max
        bl, bh = lo - x[:3], hi - x[:3]
        cl, ch = ~(bl > -b), ~(bh < b)
        return np.concatenate([np.where(cl, -b, bl), np.where(ch, b, bh), cl, ch])

    def solve(
        self,
        x0: np.ndarray,
        box: Box,
        w: np.ndarray,
        iterations: int | None = None,
        stage: int | None = None,
        prepared: Prepared | None = None,
    ) -> SqpResult:
        """Up to ``iterations`` SQP steps from the guess ``w`` (its x_0 is replaced by ``x0``).

        ``stage``: the stage of the kernel row for ``receding`` (1..N, default N); ignored otherwise.
        ``prepared``: the preparation (:meth:`prepare`) made from this ``w`` and stage; the first iteration
        then linearises stage 0 only (at x0): the feedback phase of a split real-time iteration.
        """
        pb, N, cfg = self.problem, self.problem.horizon, self.cfg
        iterations = cfg.iterations if iterations is None else iterations
        r = N if stage is None or self.row != "receding" else int(stage)
        if not 1 <= r <= N:
            raise ValueError(f"the kernel row's stage must be in 1..{N}, got {stage}")
        w = w.copy()
        w[self._xi[0]] = x0
        lbw, ubw = pb.bounds(x0, box)
        qa, ocp = self._qp.args, self._ocp
        if ocp is not None:
            ocp.lbw[:] = lbw
            ocp.ubw[:] = ubw
            ocp.scal[2] = r
        lo, hi = pb.kernel_box(box.lo, box.hi)  # with a tube, the kernel's box is shrunk by its bound
        fused = self._pass if self.soft is None else None
        if fused is not None:
            fused.lbw[:], fused.ubw[:], fused.x0[:] = lbw, ubw, x0
            fused.klo[:], fused.khi[:], fused.blo[:], fused.bhi[:] = lo, hi, box.lo, box.hi
            fused.par[3] = r
        check = None
        times = {"linearize": 0.0, "kernel": 0.0, "qp": 0.0}
        step, status, done = np.inf, "ok", 0
        nA, nB = NX * NX * N, NX * NU * N
        src, lin = self._source, self._lin
        j = self._row_stages.index(r) if self.has_kernel_row else 0  # the active kernel row
        if self.row == "receding":  # the other stages' rows: 0 in [-upper, upper] (always satisfied)
            src[nA + nB + NX * N :] = 0.0
            qa[3][self._g_rows], qa[4][self._g_rows] = -self.terminal_upper, self.terminal_upper
        g_src = slice(nA + nB + NX * N + NX * j, nA + nB + NX * N + NX * (j + 1))
        g_row = self._g_rows[j] if self.has_kernel_row else -1
        use = prepared is not None and prepared.gen == self._lin_gen and prepared.stage == stage
        use = use and np.array_equal(prepared.w[NX:], w[NX:])
        prep_kernel = prepared.kernel if use else None
        qp_ready = use and prepared.qp
        for _ in range(iterations):
            t0 = time.perf_counter()
            X, U = w[self._xi], w[self._ui]
            if use:  # the horizon is linearised at w already, but for x_0: stage 0 again at the measured state
                use = False
                if not np.array_equal(prepared.w[:NX], x0):
                    l0 = self._lin0
                    l0.args[0][:] = x0
                    l0.args[1][:] = U[0]
                    l0()
                    lin.res[0][:NX], lin.res[1][: NX * NX], lin.res[2][: NX * NU] = l0.res[0], l0.res[1], l0.res[2]
            else:
                self._linearize_horizon(w)
            # QP in the step dw = w - w_bar: A_k dx_k + B_k du_k - dx_{k+1} = x_bar_{k+1} - F(x_bar_k, u_bar_k)
            gap = X[1:].ravel() - lin.res[0]
            if ocp is None:  # the conic plugin's dense data (HPIPM's OCP interface reads lin's arrays itself)
                src[:nA], src[nA : nA + nB] = lin.res[1], lin.res[2]
                if self._dyn_contiguous:
                    qa[3][: NX * N] = gap
                    qa[4][: NX * N] = gap
                else:
                    qa[3][self._dyn_rows] = gap
                    qa[4][self._dyn_rows] = gap
            t1 = time.perf_counter()
            h = 0.0
            if self.has_kernel_row:
                pk, prep_kernel = prep_kernel, None
                if pk is not None and np.array_equal(pk[2], self._box_inputs(X[r], lo, hi)):
                    h, G = pk[0], pk[1]  # the box moved, but not where the kernel sees it: the prepared row
                    self.kernel_reused += 1
                else:
                    h, G = self.terminal.value_and_grad(X[r], lo, hi)
                if ocp is None:
                    src[g_src] = G
                    qa[3][g_row] = -h
                    qa[4][g_row] = self.terminal_upper - h
            t2 = time.perf_counter()
            if ocp is not None:
                ocp.gap[:] = gap
                ocp.w[:] = w
                if self.has_kernel_row:
                    ocp.G[:] = G
                    ocp.scal[0] = h
                # the QP's stages 1..N-1 set in the preparation: the feedback sets stage 0, the bounds, the row
                solve, qp_ready = (ocp.feedback if qp_ready else ocp.solve), False
                if self._qp_cold and self.cfg.qp_warm_start:
                    ocp.set_option("warm_start", 0)
                    solve()
                    ocp.set_option("warm_start", self.cfg.qp_warm_start)
                else:
                    solve()
                self._qp_cold = False
                status = self._ocp_status()
                dw, lam = ocp.dw, abs(ocp.out[3])
            else:
                qa[1][:] = self._g + self._H * w
                qa[2][:] = src[self._perm]
                qa[5][:] = lbw - w
                qa[6][:] = ubw - w
                self._qp()
                status = self._qp_status(lin.res[1].reshape(N, NX, NX), lin.res[2].reshape(N, NU, NX), gap, qa, r)
                dw, lam = self._qp.res[0], float(np.abs(self._qp.res[2]).max(initial=0.0))
            t3 = time.perf_counter()
            times["linearize"] += (t1 - t0) * 1e3
            times["kernel"] += (t2 - t1) * 1e3
            times["qp"] += (t3 - t2) * 1e3
            done += 1
            if status != "ok":
                break
            if fused is not None:  # the violation at w too
                w, step, check = self._fused_line_search(fused, w, dw, lam, gap, h, final=done == iterations)
            elif self.soft is not None:
                v0 = self._violation_of(w, gap, h, lbw, ubw)
                slope = 0.5 * self.soft.penalty_slope(h) * float(G @ dw[self._xi[N]])
                w, step = self._line_search(w, dw.copy(), lam, v0, lbw, ubw, box, r, (self._penalty(h), slope))
            else:
                v0 = self._violation_of(w, gap, h, lbw, ubw)
                w, step = self._line_search(w, dw.copy(), lam, v0, lbw, ubw, box, r)
            times["line_search"] = times.get("line_search", 0.0) + (time.perf_counter() - t3) * 1e3
            if step < cfg.step_tol:
                break
        return SqpResult(w, status == "ok", status, done, step, times, check if status == "ok" else None)

    def _fused_line_search(self, p: rti_pass.RtiPass, w, dw, lam, gap, h, final: bool):
        """:meth:`_line_search` from w's gaps and row value h (:meth:`_violation_of`) in the compiled pass, and
        (``final``: the solve's last iteration) the rollout check of its result; (w, step, check or None)."""
        self.mu = max(self.mu, 2.0 * lam)
        p.w[:], p.dw[:], p.gap[:] = w, dw, gap
        p.par[0], p.par[1], p.par[13] = self.mu, self.gap_weight, h
        do_check = final and p.par[12] >= 0
        p.par[11] = 1.0 if do_check else 0.0
        p.run()
        N = self.problem.horizon
        check = None
        if do_check:
            check = (p.U.reshape(N, NU).copy(), p.X.reshape(N + 1, NX).copy(), *map(float, p.out[2:5]))
        return p.trial.copy(), float(p.out[1]), check

    def _qp_status(
        self, A: np.ndarray, B: np.ndarray, gap: np.ndarray, qa: list[np.ndarray], stage: int | None = None
    ) -> str:
        """ "ok", or why HPIPM's point is not a solution of the QP: non-finite, or off its constraints.

        The plugin's own status is only reachable through an exception that first prints the
        whole QP (milliseconds); an infeasible QP has no feasible point, so checking the
        returned point against the QP's constraints (dynamics, kernel row, bounds; 1e-6)
        detects it, as it detects an interior-point run stopped far from feasibility.
        """
        N = self.problem.horizon
        r = N if stage is None else stage
        dw = self._qp.res[0]
        if not np.all(np.isfinite(dw)):
            return "qp_failed: HPIPM returned a non-finite point"
        dX, dU = dw[self._xi], dw[self._ui]
        res = np.einsum("kji,kj->ki", A, dX[:N]) + np.einsum("kji,kj->ki", B, dU) - dX[1:] - gap.reshape(N, NX)
        worst = float(np.abs(res).max())
        worst = max(worst, float(np.max(qa[5] - dw)), float(np.max(dw - qa[6])))
        if self.has_kernel_row:
            j = self._row_stages.index(r)
            off = len(self._source) - NX * (len(self._row_stages) - j)
            row = float(self._source[off : off + NX] @ dX[r])
            g = self._g_rows[j]
            worst = max(worst, qa[3][g] - row, row - qa[4][g])
        if worst > self.cfg.qp_feasibility_tol:
            return f"qp_failed: HPIPM's point violates the QP's constraints by {worst:.2e} (infeasible or capped)"
        return "ok"

    def _ocp_status(self) -> str:
        """ "ok", or why the OCP interface's point is not a solution of the QP (see :meth:`_qp_status`)."""
        worst = float(self._ocp.out[2])
        if not np.isfinite(worst):
            return "qp_failed: HPIPM returned a non-finite point"
        if worst > self.cfg.qp_feasibility_tol:
            return f"qp_failed: HPIPM's point violates the QP's constraints by {worst:.2e} (infeasible or capped)"
        return "ok"

    def _line_search(self, w, dw, lam, v0, lbw, ubw, box, stage=None, soft=None) -> tuple[np.ndarray, float]:
        """Backtracking on the l1 merit f + mu * violation (full step when it decreases enough).

        Without it, full Gauss-Newton steps can cycle where the kernel bends sharply (a wall
        ahead of the terminal velocity switches phi between two regimes).  ``stage``: the kernel
        row's stage; ``soft``: (the soft row's penalty at w, its directional derivative along dw),
        which the merit adds to f.
        """
        r = self.problem.horizon if stage is None else stage
        self.mu = max(self.mu, 2.0 * lam)  # lam: the largest |multiplier| of the QP's constraint rows
        pen0, pen_slope = (0.0, 0.0) if soft is None else soft
        m0 = self._cost(w) + pen0 + self.mu * v0
        slope = float((self._H * w + self._g) @ dw) + pen_slope - self.mu * v0
        a = 1.0
        for _ in range(self.cfg.line_search_steps):
            trial = w + a * dw
            v, pen = self._terms(trial, lbw, ubw, box, r)
            if self._cost(trial) + pen + self.mu * v <= m0 + 1e-4 * a * min(slope, 0.0):
                break
            a *= 0.5
        else:
            trial = w + a * dw  # smallest step tried: still progress, and the QP decides feasibility
        return trial, float(a * np.abs(dw).max())
