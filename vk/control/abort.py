"""The safe-abort procedure (paper Sec. IV-B): a supervisor around the MPC.

Modes and transitions, one control step at a time (N = MPC horizon):

* ``nominal``: the MPC solve was feasible; its plan is stored, the counter c = 0, u = plan.U[0].
* ``backup``: the solve was infeasible.  c <- c + 1 and, while c < N, the stored plan is
  played on: u = plan.U[c].  An infeasible solve in this mode is retried once from the rest
  of the stored plan, which the vehicle is following (the MPC's own last iterate may have
  drifted from it); the step's solve time counts both.  A feasible solve before c reaches N resets c to 0 (``nominal``).
  At the first infeasible step (c = 1) the abort plan is requested, N - 1 steps before it can
  be needed, from the stored plan's terminal state x*_N, which the kernel constraint made
  viable; it is solved on a background thread (IPOPT releases the GIL), so no control
  period carries its ~100 ms, and logged (``abort_ms``) at the step it is ready.
* ``abort``: c reached N, so the vehicle is at (about) x*_N: the abort plan is played, input by
  input, for M steps.  It solves the abort OCP: from x*_N, stay in the stored plan's box
  (eroded by r + ``box_margin``, as the MPC keeps it, wherever possible: the margin is a soft
  constraint inside the hard box eroded by r + margin / 2), end at rest (x_M = x_{M-1}).
  The MPC is not solved again.
* ``hold``: the abort plan has ended; its last input (an equilibrium input, since
  x_M = x_{M-1}) is held.
* ``no_plan``: infeasible before any feasible solve: there is nothing safe to play, and the
  MPC's own first input is applied (reported, never hidden).

With ``abort.enabled: false`` the supervisor is bypassed (the plain MPC of the baselines).
With ``abort.backup: feedback`` (our extension; the paper replays open loop) the stored and
abort plans are tracked: u = U_k + u_max K_k (X_k - x), with time-varying LQR gains along
the plan's linearisation (the MPC's Q and R), computed once when the plan is first played.

The safe state is the stored plan's ``X[s]``, s = :attr:`~vk.control.mpc.Plan.safe_index`: N for the
paper's terminal constraint (and ``equilibrium``, ``none``, ``soft``), the receding constraint's safe stage
for ``receding`` (RC-MPC): the backup counts down to c = s instead of N, and the abort plan starts at X[s].
With ``soft`` the terminal state is not guaranteed viable (the kernel row is only penalised): the abort
still starts from x*_N, and may fail to stop in the box; that is the baseline's weakness, counted.

Counted per flight (since :meth:`SafeAbort.reset`): :attr:`SafeAbort.aborts` (``abort_log``, one
:class:`AbortRecord` per abort: whether its plan ends at rest and whether the vehicle was below
``rest_speed`` after the M abort steps, ``aborts_at_rest``); :attr:`SafeAbort.resumes`; and the
recursive-feasibility failures, :attr:`SafeAbort.rf_failures` (:class:`RfFailure`): steps whose problem
was infeasible right after a feasible plan whose safe state the kernel accepted (kernel-type terminals),
kept with that state, its box and the kernel's inputs, as training data for the kernel (states the
kernel called viable from which the next problem had no solution).

``abort.resume`` (our extension; the paper ends the mission): in ``hold``, once the vehicle is at rest
(twist norm <= ``resume_speed``) inside the abort's box eroded by r, the MPC is cold-started there
(``prepare``, then the first real-time iteration at the same state, as before a flight) and, if that is
feasible, the supervisor returns to ``nominal`` (transition ``hold->nominal``); otherwise it keeps holding
and tries again every ``resume_interval`` steps.  A state at rest is viable (it can hold there), so every
stored plan is still one whose safe state is viable: the guarantee is the paper's, per mission leg.

Moving obstacles (docs/moving.md): the stored plan's box was computed among the obstacles swept over the window
T_w = (N + M) Ts + ``moving.hold_s`` from the plan's step (:meth:`vk.control.mpc.MpcController.box_world`), so the
backup, the abort's stop and a hold of ``hold_s`` inside it are free of them while they move as predicted.  When an
abort begins, the box is checked again against the obstacles swept over what is left of that window
(:attr:`AbortRecord.box_clear`: False only when they did not move as predicted).  A step flown on a stored plan,
abort or hold after its window has run out, or with no plan at all, is a *lapse* (:attr:`SafeAbort.lapses`,
:attr:`SafeAbort.lapse_step`): the guarantee's precondition (a feasible plan at least every T_w) has failed
there.  A static world counts none: its box is free for ever.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from enum import StrEnum

import casadi as ca
import numpy as np

from vk.config import AbortConfig
from vk.control.info import StepInfo
from vk.control.moving import box_free_over, is_moving, window_knots
from vk.control.mpc import MpcController, Plan
from vk.control.ocp import NU, OcpProblem, stage_function
from vk.control.terminal import kernel_inputs
from vk.geometry.boxes import Box, ObstacleSet
from vk.ipopt import ipopt_options
from vk.model.dynamics import NX
from vk.model.equilibria import hover_input

__all__ = ["RF_COLUMNS", "AbortOcp", "AbortPlan", "AbortRecord", "Mode", "RfFailure", "SafeAbort"]


class Mode(StrEnum):
    NOMINAL = "nominal"
    BACKUP = "backup"
    ABORT = "abort"
    HOLD = "hold"
    NO_PLAN = "no_plan"


@dataclass
class AbortPlan:
    """A solve of the abort OCP: states (M+1, 12), inputs (M, 6, Hz^2), the box it keeps to.

    ``success``: IPOPT solved it and its last state is at rest (twist norm <= ``abort.rest_speed``);
    ``status``: IPOPT's return status.
    """

    X: np.ndarray
    U: np.ndarray
    box: Box
    success: bool
    status: str
    solve_ms: float


class AbortOcp:
    """min sum ||x_k - x_s||_Q^2 + ||u_k - u_h||_R^2  s.t. dynamics, box, attitude, inputs, x_M = x_{M-1}.

    x_s is rest at the start position with level attitude and the start yaw, u_h the level
    hover input.  Positions keep to the greedy box eroded by r + ``box_margin`` (the MPC's margin;
    a face whose margin band holds the start position relaxes to it, see :meth:`position_bounds`)
    as a soft constraint with an exact (l1 + quadratic) penalty on slacks, inside the hard box
    eroded by r + margin / 2.  The margin is kept whenever that is possible; where the stored plan's
    terminal state sits on the margin face moving outward (the kernel's box is the one eroded by r, so
    the MPC may plan to there), the stop uses the band instead of making the OCP infeasible.
    With a tube (:class:`vk.config.TubeConfig`) the soft bound keeps its whole position bound more (kept
    wherever possible, as the margin; the hard box stays r + margin / 2, so that an abort re-planned from a
    vehicle already inside the tube's band still has a solution), and the inputs keep its whole reserve.
    IPOPT (exact), built once.
    """

    SOFT_L1, SOFT_L2 = 1e4, 1e6  # the margin's penalty per metre (exact: above the bounds' multipliers)

    def __init__(self, problem: OcpProblem, cfg: AbortConfig):
        self.problem, self.cfg = problem, cfg
        M = self.M = cfg.horizon
        F = stage_function(problem.model, problem.ts, problem.substeps)
        X, U = ca.SX.sym("X", NX, M + 1), ca.SX.sym("U", NU, M)
        S = ca.SX.sym("S", 6, M)  # slacks of the soft margin faces at x_1..x_M: lo x, y, z then hi x, y, z
        ref, soft_lo, soft_hi = ca.SX.sym("ref", NX), ca.SX.sym("soft_lo", 3), ca.SX.sym("soft_hi", 3)
        self._uh = hover_input(problem.model) / problem.model.u_max
        Q, R = ca.DM(problem.q), ca.DM(problem.input_weight)
        f = 0
        for k in range(M + 1):
            e = X[:, k] - ref
            f += ca.dot(Q * e, e)
            if k < M:
                du = U[:, k] - self._uh
                f += ca.dot(R * du, du)
        f += self.SOFT_L1 * ca.sum1(ca.vec(S)) + self.SOFT_L2 * ca.sumsqr(S)
        gaps = F.map(M, "serial")(X[:, :M], U) - X[:, 1:]
        P = X[0:3, 1:]
        soft = ca.vertcat(soft_lo - P - S[0:3, :], P - soft_hi - S[3:6, :])  # <= 0
        g = ca.vertcat(ca.vec(gaps), X[:, M] - X[:, M - 1], ca.vec(soft))
        w = ca.veccat(X, U, S)
        opts = ipopt_options(cfg.tol, cfg.max_iter)
        p = ca.vertcat(ref, soft_lo, soft_hi)
        self._nlp = ca.nlpsol("abort", "ipopt", {"x": w, "p": p, "f": f, "g": g}, opts)
        self._ng_eq = gaps.numel() + NX
        self._ng = g.numel()

    def position_bounds(self, x0: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray]:
        """Position bounds (lo, hi) on x_1..x_M: the box eroded by r + margin, as the MPC's QP keeps.

        Where the start position is already inside the margin band of a face (the stored plan's
        terminal state relaxed there, or pushed there by a disturbance), that face relaxes to the
        start position, never beyond the box eroded by r: the same rule as
        :meth:`vk.control.ocp.OcpProblem.bounds`, so the abort OCP stays feasible from any start
        the MPC could plan to.
        """
        pb = self.problem
        inner, outer = box.eroded(pb.radius + pb.margin + pb.tube_bound), box.eroded(pb.radius)
        p0 = np.asarray(x0, dtype=float)[:3]
        return np.minimum(inner.lo, np.maximum(p0, outer.lo)), np.maximum(inner.hi, np.minimum(p0, outer.hi))

    def hard_position_bounds(self, x0: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray]:
        """The hard position bounds on x_1..x_M: the box eroded by r + margin / 2 (widened to the start if it is
        outside): the stop may use half of the margin band, the other half stays a reserve for the plant's
        drift from the plan while it is flown."""
        pb = self.problem
        outer = box.eroded(pb.radius + 0.5 * pb.margin)
        p0 = np.asarray(x0, dtype=float)[:3]
        return np.minimum(outer.lo, p0), np.maximum(outer.hi, p0)

    def solve(self, x0: np.ndarray, box: Box) -> AbortPlan:
        pb, M = self.problem, self.M
        nX, nU = NX * (M + 1), NU * M
        lb, ub = np.full(nX + nU + 6 * M, -np.inf), np.full(nX + nU + 6 * M, np.inf)
        Xi = np.arange(nX).reshape(M + 1, NX)
        lo, hi = self.position_bounds(x0, box)  # soft: the margin
        hard_lo, hard_hi = self.hard_position_bounds(x0, box)
        lb[Xi[1:, 0:3]], ub[Xi[1:, 0:3]] = hard_lo, hard_hi
        lb[Xi[1:, 3:5]], ub[Xi[1:, 3:5]] = -pb.attitude_max, pb.attitude_max
        lb[Xi[0]], ub[Xi[0]] = x0, x0
        lb[nX : nX + nU], ub[nX : nX + nU] = pb.reserve_bound, 1.0 - pb.reserve_bound  # the tube's reserve
        lb[nX + nU :] = 0.0  # slacks
        ref = np.zeros(NX)
        ref[0:3], ref[5] = x0[0:3], x0[5]
        guess = np.concatenate(
            [np.tile(np.concatenate([x0[:6], np.zeros(6)]), M + 1), np.tile(self._uh, M), np.zeros(6 * M)]
        )
        guess[:NX] = x0
        lbg, ubg = np.zeros(self._ng), np.zeros(self._ng)
        lbg[self._ng_eq :] = -np.inf
        t0 = time.perf_counter()
        sol = self._nlp(x0=guess, p=np.concatenate([ref, lo, hi]), lbx=lb, ubx=ub, lbg=lbg, ubg=ubg)
        ms = (time.perf_counter() - t0) * 1e3
        st = self._nlp.stats()
        w = np.asarray(sol["x"]).ravel()
        X = w[:nX].reshape(M + 1, NX)
        U = np.clip(w[nX : nX + nU].reshape(M, NU), 0.0, 1.0) * pb.model.u_max
        at_rest = float(np.linalg.norm(X[-1, 6:12])) <= self.cfg.rest_speed
        return AbortPlan(X, U, box, bool(st["success"]) and at_rest, str(st["return_status"]), ms)


@dataclass
class AbortRecord:
    """One abort of a flight: the step it began, the stored plan's safe stage it started from, its plan's
    success and status, and, once its M steps are flown, the vehicle's twist norm then and whether it was
    at rest (<= ``rest_speed``; None while the abort is still flying).  ``deviation`` and ``replan``: how far the
    vehicle was from the plan's start state and what the strict abort (``abort.replan``) did about it."""

    step: int
    stage: int
    plan_success: bool
    status: str
    at_rest: bool | None = None
    final_speed: float = float("nan")
    resumed_step: int | None = None  # the step nominal flight resumed (``abort.resume``), if it did
    deviation: float = float("nan")  # m: the vehicle's distance from the abort plan's start when the abort began
    replan: str = ""  # ``abort.replan``: "" (not asked), "kept" (within tolerance), "replanned", "failed"
    box_clear: bool | None = None  # moving obstacles: the box free of their sweep over the rest of the window


#: the columns of :meth:`RfFailure.as_row`: step, stage, margin, x_0..x_11, box lo/hi, kernel inputs z_0..z_14,
#: the state at the failed step s_0..s_11
RF_COLUMNS = (
    "step",
    "stage",
    "margin",
    *(f"x_{i}" for i in range(12)),
    *(f"box_{e}_{a}" for e in ("lo", "hi") for a in "xyz"),
    *(f"z_{i}" for i in range(15)),
    *(f"s_{i}" for i in range(12)),
)


@dataclass(frozen=True, eq=False)
class RfFailure:
    """A recursive-feasibility failure: the problem at ``step`` was infeasible, the step before gave a feasible
    plan whose safe state ``x`` = X[``stage``] (12) the kernel accepted (``margin`` >= -terminal_tol) in the box
    [``lo``, ``hi``] (3 + 3).  ``z`` (15): the kernel's inputs [eta, d, b] at x in that box (exact norm, b
    clipped to the kernel's b_max); ``state`` (12): the state at ``step``; ``reason``: why its plan failed."""

    step: int
    stage: int
    x: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    z: np.ndarray
    margin: float
    state: np.ndarray
    reason: str

    def as_row(self) -> dict:
        """One flat row with the names of :data:`RF_COLUMNS` (and ``reason``)."""
        values = [self.step, self.stage, self.margin, *self.x, *self.lo, *self.hi, *self.z, *self.state]
        row = {c: (int(v) if c in ("step", "stage") else float(v)) for c, v in zip(RF_COLUMNS, values, strict=True)}
        row["reason"] = self.reason
        return row


class SafeAbort:
    """The supervisor: ``step(state, obstacles) -> (u, StepInfo)`` with the MPC inside (see module docstring).

    It uses the MPC's public interface only (``solve``, ``prepare``, ``reset``,
    ``guess_from``, ``save_guess`` / ``restore_guess``, ``problem``, ``solver``, ``horizon``,
    ``u_max``, ``cfg``), so any object with that interface (e.g. a test double around an
    :class:`MpcController`) can stand in for it.

    Per flight (reset by :meth:`reset` / :meth:`prepare`): ``abort_log`` (:class:`AbortRecord` per abort),
    ``aborts``, ``aborts_at_rest``, ``resumes`` and ``rf_failures`` (:class:`RfFailure` per failure).
    """

    def __init__(self, controller: MpcController, cfg: AbortConfig):
        self.mpc, self.cfg = controller, cfg
        self.N = controller.horizon
        self.abort_ocp = AbortOcp(controller.problem, cfg) if cfg.enabled else None
        # IPOPT releases the GIL: the abort OCP is solved beside the loop, not inside a control period
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="vk-abort") if cfg.enabled and cfg.background else None
        self.reset()

    def reset(self) -> None:
        self.mode = Mode.NOMINAL
        self.counter = 0
        self.plan: Plan | None = None
        self._plan_step: int | None = None  # the step whose solve gave ``plan`` (None: a cold start)
        self._previous: tuple[int, Plan] | None = None  # the supervisor off: the last step's feasible plan
        self._k = 0  # steps since the reset
        self.abort_log: list[AbortRecord] = []
        self.resumes = 0
        self.rf_failures: list[RfFailure] = []
        self.lapses = 0  # steps flown outside the moving-obstacle guarantee (see the module docstring)
        self.lapse_step: int | None = None  # the first of them
        self._forget_abort()
        self.mpc.reset()

    @property
    def aborts(self) -> int:
        """Aborts triggered since the reset."""
        return len(self.abort_log)

    @property
    def abort_replans(self) -> int:
        """Aborts whose plan was solved again from the vehicle's actual state (``abort.replan``)."""
        return sum(1 for a in self.abort_log if a.replan == "replanned")

    @property
    def abort_replan_failures(self) -> int:
        """Aborts whose re-plan from the actual state failed (the first plan was flown)."""
        return sum(1 for a in self.abort_log if a.replan == "failed")

    @property
    def aborts_at_rest(self) -> int:
        """Aborts after whose M steps the vehicle was at rest (twist norm <= ``rest_speed``)."""
        return sum(1 for a in self.abort_log if a.at_rest)

    def _forget_abort(self) -> None:
        """Drop the abort plan (a solve still running on the thread is discarded) and the tracking gains."""
        self.abort_plan: AbortPlan | None = None
        self._abort_future: Future | None = None
        self._abort_logged = False
        self._abort_index = 0
        self._plan_gains: np.ndarray | None = None
        self._abort_gains: np.ndarray | None = None
        self._hold_steps = 0  # hold inputs applied
        self._resume_at = 1  # the hold step of the next resume try

    def close(self) -> None:
        """Stop the background solver thread (an abort OCP being solved is left to finish)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False)

    def _request_abort_plan(self) -> None:
        """Start solving the abort OCP from the stored plan's safe state (its terminal state, or the receding
        constraint's safe stage), within its box."""
        x, box = self.plan.X[self.plan.safe_stage].copy(), self.plan.box
        if self._pool is None:
            done: Future = Future()
            done.set_result(self.abort_ocp.solve(x, box))
            self._abort_future = done
        else:
            self._abort_future = self._pool.submit(self.abort_ocp.solve, x, box)

    def _abort_plan_record(self, wait: bool) -> float:
        """Collect the abort plan when it is ready (or, with ``wait``, now); its solve time the first time, else NaN."""
        if self.abort_plan is None and self._abort_future is not None and (wait or self._abort_future.done()):
            try:
                self.abort_plan = self._abort_future.result()
            except Exception as exc:  # a failed abort solve is an outcome to log, not a crash of the loop
                x, M = self.plan.X[self.plan.safe_stage], self.cfg.horizon
                uh = hover_input(self.mpc.problem.model)
                self.abort_plan = AbortPlan(
                    np.tile(x, (M + 1, 1)), np.tile(uh, (M, 1)), self.plan.box, False, f"error: {exc}", float("nan")
                )
        if self.abort_plan is not None and not self._abort_logged:
            self._abort_logged = True
            return self.abort_plan.solve_ms
        return float("nan")

    def prepare(self, state: np.ndarray, obstacles: ObstacleSet) -> Plan:
        """The MPC's cold start before the loop; a feasible result is the first stored plan."""
        self.reset()
        plan = self.mpc.prepare(state, obstacles)
        if plan.feasible:
            self.plan = plan
        return plan

    def _rf_failure(self, prev: Plan | None, prev_step: int | None, plan: Plan, state: np.ndarray, k: int) -> bool:
        """Record a recursive-feasibility failure at step k (see :class:`RfFailure`) if it is one."""
        if prev is None or prev_step != k - 1 or plan.feasible or not getattr(prev, "terminal_accepted", False):
            return False
        s = prev.safe_stage
        x, box = prev.X[s].copy(), prev.box
        kernel = self.mpc.problem.kernel
        klo, khi = self.mpc.problem.kernel_box(box.lo, box.hi)
        z = kernel_inputs(x, klo, khi, kernel.b_max) if kernel is not None else np.full(15, np.nan)
        self.rf_failures.append(
            RfFailure(k, s, x, box.lo.copy(), box.hi.copy(), z, float(prev.terminal_margin), state.copy(), plan.reason)
        )
        return True

    def _at_rest_in(self, state: np.ndarray, box: Box) -> bool:
        """Twist norm <= ``resume_speed`` and the position in the box eroded by r (to the position tolerance)."""
        if float(np.linalg.norm(state[6:12])) > self.cfg.resume_speed:
            return False
        r, tol = self.mpc.problem.radius, self.mpc.cfg.feasibility.position_tol
        p = state[0:3]
        return bool(np.all(p >= box.lo + r - tol) and np.all(p <= box.hi - r + tol))

    def _resume(self, state: np.ndarray, obstacles: ObstacleSet, k: int) -> tuple[np.ndarray | None, StepInfo | None]:
        """In hold, at rest in the box: the MPC's cold start here (and its first real-time iteration at the same
        state); (u, info) of the resumed nominal step, or (None, info of the failed try), or (None, None) when
        no try is due."""
        if self._hold_steps < self._resume_at or not self._at_rest_in(state, self.abort_plan.box):
            return None, None
        t0 = time.perf_counter()
        cold = plan = self.mpc.prepare(state, obstacles)
        if cold.feasible:
            w = self.mpc.save_guess()
            plan = self.mpc.solve(state, obstacles)
            if not plan.feasible:  # the cold start's own plan, at this very state, is as good
                self.mpc.restore_guess(w)
                plan = cold
        ms = (time.perf_counter() - t0) * 1e3
        if not plan.feasible:
            self._resume_at = self._hold_steps + self.cfg.resume_interval
            return None, StepInfo(verdict="hold", reason=f"resume: {plan.reason}", solve_ms=ms, timings={"resume": ms})
        self.abort_log[-1].resumed_step = k
        self.resumes += 1
        self.plan, self.counter, self.mode, self._plan_step = plan, 0, Mode.NOMINAL, k
        self._forget_abort()
        return plan.U[0], replace(plan.step_info(), solve_ms=ms, timings={**plan.timings, "resume": ms})

    def _covered_s(self, k: int) -> float:
        """Moving obstacles: s of the stored plan's window left after step k's sample (< 0: run out)."""
        j = 0 if self._plan_step is None else self._plan_step  # None: the cold start's plan, at step 0's state
        return self.mpc.cfg.window_s - (k + 1 - j) * self.mpc.cfg.ts

    def _box_clear(self, world: ObstacleSet, k: int) -> bool | None:
        """Moving obstacles, as the abort begins at step k: whether the stored plan's box is free of the obstacles
        swept over what is left of its window (None in a static world, where it is free for ever)."""
        if not is_moving(world) or self.plan is None or self.plan.box is None:
            return None
        shape = getattr(getattr(self.mpc, "box_cfg", None), "shape", "sphere")
        cfg = self.mpc.cfg
        since = cfg.window_s - self._covered_s(k) - cfg.ts  # s since the stored plan's step
        knots = window_knots(cfg.window_s, cfg.moving.pieces, since)  # the parts of its sweep still ahead
        return box_free_over(self.plan.box, world, knots, self.mpc.problem.radius, shape)

    def _count_lapse(self, k: int) -> None:
        """Moving obstacles: step k is a lapse when it flies no plan, or a stored plan (backup, abort, hold) whose
        window has run out before the end of its sample."""
        if self.mode is Mode.NOMINAL:
            return
        if self.mode is Mode.NO_PLAN or self.plan is None or self._covered_s(k) < -1e-9:
            self.lapses += 1
            if self.lapse_step is None:
                self.lapse_step = k

    def _tracking_gains(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Time-varying LQR gains K_k (k, 6, 12) along (X, U [Hz^2]): u = U_k + u_max K_k (X_k - x)."""
        pb = self.mpc.problem
        A, B = self.mpc.solver.linearize(X, U / pb.model.u_max)
        Q, R = np.diag(pb.q), np.diag(pb.input_weight)
        P = np.diag(pb.p)
        K = np.empty((len(U), B.shape[2], A.shape[1]))
        for k in range(len(U) - 1, -1, -1):
            BtP = B[k].T @ P
            K[k] = np.linalg.solve(R + BtP @ B[k], BtP @ A[k])
            P = Q + A[k].T @ P @ (A[k] - B[k] @ K[k])
            P = 0.5 * (P + P.T)
        return K

    def _tracked(self, U: np.ndarray, X: np.ndarray, K: np.ndarray | None, j: int, state: np.ndarray) -> np.ndarray:
        """Input j of a plan: U_j, plus u_max K_j (X_j - x) with feedback gains K."""
        u = U[j] if K is None else U[j] + self.mpc.u_max * (K[j] @ (X[j] - state))
        return np.clip(u, 0.0, self.mpc.u_max)

    def _replan_abort(self, state: np.ndarray) -> tuple[float, str, float]:
        """The strict abort (``abort.replan``), as the abort begins: (deviation of the vehicle from the abort plan's
        start, m; what was done; the re-plan's solve time, ms, NaN without one)."""
        X0 = self.abort_plan.X[0]
        dp = float(np.linalg.norm(state[0:3] - X0[0:3]))
        dv = float(np.linalg.norm(state[6:12] - X0[6:12]))
        mode, tol = self.cfg.replan, self.cfg.replan_tol
        if mode == "never":
            return dp, "", float("nan")
        if mode == "deviation" and dp <= tol and dv <= 10 * tol:
            return dp, "kept", float("nan")
        try:
            new = self.abort_ocp.solve(np.asarray(state, dtype=float).copy(), self.abort_plan.box)
        except Exception:  # a failed re-plan keeps the first plan (counted), never crashes the loop
            return dp, "failed", float("nan")
        if not new.success:
            return dp, "failed", new.solve_ms
        self.abort_plan, self._abort_gains = new, None
        return dp, "replanned", new.solve_ms

    def _abort_input(self, state: np.ndarray) -> np.ndarray:
        j = self._abort_index
        self._abort_index += 1
        X = self.abort_plan.X
        self._tracking_error = float(np.linalg.norm(state[0:3] - X[min(j, len(X) - 1), 0:3]))
        feedback = self.cfg.backup == "feedback"
        if feedback and self._abort_gains is None:
            self._abort_gains = self._tracking_gains(self.abort_plan.X, self.abort_plan.U)
        K = self._abort_gains if feedback else None
        if j < len(self.abort_plan.U):
            return self._tracked(self.abort_plan.U, self.abort_plan.X, K, j, state)
        if self.mode is not Mode.HOLD and self.abort_log:  # the M abort steps are flown: where is the vehicle?
            speed = float(np.linalg.norm(state[6:12]))
            self.abort_log[-1].final_speed, self.abort_log[-1].at_rest = speed, speed <= self.cfg.rest_speed
        self.mode = Mode.HOLD
        self._hold_steps += 1
        # hold: the last input toward the final (rest) state, with the last stage's gain
        U, X = self.abort_plan.U, self.abort_plan.X
        return self._tracked(U[-1:], X[-1:], None if K is None else K[-1:], 0, state)

    def step(self, state: np.ndarray, obstacles: ObstacleSet) -> tuple[np.ndarray, StepInfo]:
        before = self.mode
        abort_ms = float("nan")
        self._tracking_error = float("nan")
        k = self._k
        self._k += 1
        if self.abort_ocp is None:  # supervisor off: the plain MPC
            plan = self.mpc.solve(state, obstacles)
            prev_step, prev = self._previous or (None, None)
            rf = self._rf_failure(prev, prev_step, plan, np.asarray(state, dtype=float), k)
            self._previous = (k, plan) if plan.feasible else None
            u, info = plan.U[0], plan.step_info()
            mode = "nominal" if info.feasible else "unsupervised"
            info = replace(info, mode=mode, counter=0, transition="", abort_ms=float("nan"), abort_status="")
            return u, replace(info, rf_failure=rf) if rf else info
        rf = False
        u = info = None
        if self.mode is Mode.HOLD and self.cfg.resume:
            u, info = self._resume(state, obstacles, k)
        if u is not None:
            pass  # resumed: the cold start's plan is this step's
        elif self.mode in (Mode.ABORT, Mode.HOLD):
            t0 = time.perf_counter()
            tried = info
            u = self._abort_input(state)
            info = StepInfo(
                verdict="abort" if self.mode is Mode.ABORT else "hold",
                reason="" if tried is None else tried.reason,
                solve_ms=(time.perf_counter() - t0) * 1e3 + (0.0 if tried is None else tried.solve_ms),
                iterations=0,
                box=self.abort_plan.box,
                predicted=self.abort_plan.X,
                terminal_margin=float("nan"),
                timings={} if tried is None else dict(tried.timings),
            )
        else:
            plan = self.mpc.solve(state, obstacles)
            if before is Mode.NOMINAL:
                rf = self._rf_failure(self.plan, self._plan_step, plan, np.asarray(state, dtype=float), k)
            if not plan.feasible and self.mode is Mode.BACKUP:
                # the vehicle follows the stored plan, not the MPC's last iterate: retry from the plan's rest
                w_own = self.mpc.save_guess()
                alt = self.mpc.solve(state, obstacles, self.mpc.guess_from(self.plan, self.counter + 1), retry=True)
                alt.solve_ms += plan.solve_ms
                if alt.feasible:
                    plan = alt
                else:
                    self.mpc.restore_guess(w_own)
                    plan.solve_ms = alt.solve_ms
            info = plan.step_info()
            if plan.feasible:
                self.plan, self.counter, self.mode, self._plan_step = plan, 0, Mode.NOMINAL, k
                self._forget_abort()
                u = plan.U[0]
            elif self.plan is None:
                self.mode = Mode.NO_PLAN
                u = plan.U[0] if np.all(np.isfinite(plan.U[0])) else hover_input(self.mpc.problem.model)
            else:
                self.counter += 1
                safe = self.plan.safe_stage  # the backup counts down to the stored plan's safe state
                if self._abort_future is None:
                    self._request_abort_plan()
                abort_ms = self._abort_plan_record(wait=self.counter >= safe)
                if self.counter < safe:
                    self.mode = Mode.BACKUP
                    if self.cfg.backup == "feedback" and self._plan_gains is None:
                        self._plan_gains = self._tracking_gains(self.plan.X, self.plan.U)
                    u = self._tracked(self.plan.U, self.plan.X, self._plan_gains, self.counter, state)
                    self._tracking_error = float(np.linalg.norm(state[0:3] - self.plan.X[self.counter, 0:3]))
                    info = replace(
                        info,
                        box=self.plan.box,
                        predicted=self.plan.X[self.counter :],
                        inputs=self.plan.U[self.counter :],
                        safe_index=safe - self.counter,
                    )
                else:
                    self.mode, self._abort_index = Mode.ABORT, 0
                    deviation, replan, replan_ms = self._replan_abort(np.asarray(state, dtype=float))
                    if np.isfinite(replan_ms):
                        abort_ms = replan_ms if not np.isfinite(abort_ms) else abort_ms + replan_ms
                    self.abort_log.append(
                        AbortRecord(k, safe, self.abort_plan.success, self.abort_plan.status,
                                    deviation=deviation, replan=replan, box_clear=self._box_clear(obstacles, k))
                    )  # fmt: skip
                    u = self._abort_input(state)
                    info = replace(info, box=self.abort_plan.box, predicted=self.abort_plan.X, safe_index=-1)
        if is_moving(obstacles):
            self._count_lapse(k)
        pending = self._abort_future is not None and self.abort_plan is None
        info = replace(
            info,
            mode=str(self.mode),
            counter=self.counter,
            transition=f"{before}->{self.mode}" if self.mode is not before else "",
            abort_ms=abort_ms,
            abort_status="pending" if pending else ("" if self.abort_plan is None else self.abort_plan.status),
            rf_failure=rf,
            tracking_error=self._tracking_error,
        )
        return np.asarray(u, dtype=float), info
