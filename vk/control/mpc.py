"""The terminal-constraint MPC (paper Sec. IV): greedy box, real-time SQP, feasibility check.

At every control step, :meth:`MpcController.solve`:

1. computes the greedy obstacle-free box B* around the current position (:mod:`vk.geometry.shrinking`);
2. runs the SQP of :mod:`vk.control.sqp` (one real-time iteration, or ``init_iterations`` on the
   first call) warm-started by the previous plan shifted by one step;
3. rolls the planned inputs out on the prediction model and checks every constraint on that
   rollout: positions in the eroded box, attitude bounds, the terminal constraint.  A failed
   QP, or a rollout that violates a constraint by more than the configured tolerance, is
   *infeasible*: the plan is returned flagged, never presented as feasible.

The real-time iteration is split (:meth:`MpcController.prepare_next`): what does not need the measured state
(the shifted warm start, the horizon's linearisation, the QP's stages 1..N-1) is prepared between samples;
the feedback phase (:meth:`solve` at the new state: the box at the measured position, stage 0's
linearisation, the kernel row, the QP, the line search and the check) is what the vehicle waits for.  The
feedback's QP is the unsplit one to the bit; a plan's ``timings`` has ``feedback_ms`` and ``preparation_ms``,
and ``solve_ms`` is the whole step (the two together).

:meth:`MpcController.step` is the loop's interface ``step(state, obstacles) -> (u, StepInfo)``
(:class:`vk.simulation.loop.Controller`); the abort supervisor (:mod:`vk.control.abort`) uses
:meth:`solve` and decides what to apply.  The warm start is public: :meth:`MpcController.warm_start`
(the guess the next solve will start from), :meth:`MpcController.save_guess` /
:meth:`MpcController.restore_guess` (the solver's last iterate, kept across a trial solve).

Names: :attr:`Plan.feasible` is the verdict, :attr:`Plan.reason` is ``"feasible"`` or the first
reason the plan is not; a step's :class:`~vk.simulation.loop.StepInfo` has them as ``verdict``
and ``reason``.

Terminal kinds (:class:`vk.config.TerminalConfig`): ``kernel`` (the paper), ``equilibrium``, ``none``, and two
baselines of the safe-MPC lab.  ``soft`` penalises the kernel row (:class:`vk.control.terminal.SoftTerminal`):
the check never rejects a plan for it, the plan's ``terminal_margin`` reports its value (negative: violated)
and ``terminal_accepted`` whether it holds.  ``receding`` imposes the kernel row at the stage r of
:class:`vk.control.terminal.RecedingConstraint`, which the controller moves after every solve: a feasible
plan's ``safe_index`` s is the last stage of its rollout that passes the kernel check (at least r), and the
next solve imposes the row at s - 1; an infeasible one moves it to r - 1 (the stored plan's safe state is a
step nearer).  For the other kinds ``safe_index`` is N: the state the safe abort starts from
(:mod:`vk.control.abort`) is always ``plan.X[plan.safe_index]``.

Moving obstacles (docs/moving.md): in a world whose obstacles move, the greedy box is computed among the obstacles
swept over the window T_w = (N + M) Ts + ``moving.hold_s`` (:meth:`MpcController.box_world`,
:mod:`vk.control.moving`), so the one box of the solve, the kernel's b on it and the abort's stop in it are free
over the plan, the stop and the hold.  A static world is used as it is (the paper's path, to the bit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vk.config import BoxConfig, MpcConfig, PlatformConfig
from vk.control.info import StepInfo
from vk.control.moving import box_world, is_moving
from vk.control.ocp import OcpProblem
from vk.control.sqp import SqpSolver
from vk.control.terminal import KernelTerminal, RecedingConstraint, uses_kernel
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.shrinking import PositionInObstacleError, greedy_box
from vk.model.dynamics import NX

__all__ = ["MpcController", "Plan"]


@dataclass
class Plan:
    """One MPC solve: inputs (N, 6, Hz^2), the rollout X (N+1, 12), the box and the verdict.

    ``terminal_margin``: the kernel constraint's exact value at X[safe_index] (m/s; ``equilibrium``:
    -||nu_N||); ``safe_index``: the stage whose state the plan's safety rests on (N, or the receding
    constraint's safe stage; -1 reads as N); ``stage``: the stage of the kernel row in this solve (N, or r
    for ``receding``; -1 without a row); ``terminal_accepted``: the plan is feasible and X[safe_index]
    passes the kernel check (kernel-type terminals only; for ``soft`` it may fail on a feasible plan).
    """

    feasible: bool  # the verdict
    reason: str  # "feasible" or the first reason it is not
    U: np.ndarray
    X: np.ndarray
    box: Box | None
    terminal_margin: float
    iterations: int
    solve_ms: float
    timings: dict[str, float] = field(default_factory=dict)
    safe_index: int = -1
    stage: int = -1
    terminal_accepted: bool = False

    @property
    def verdict(self) -> str:
        return "feasible" if self.feasible else "infeasible"

    @property
    def safe_stage(self) -> int:
        """``safe_index`` with -1 read as the last stage N."""
        return len(self.X) - 1 if self.safe_index < 0 else self.safe_index

    def step_info(self) -> StepInfo:
        """What the loop logs of this solve (the plain MPC's step: mode ``nominal``, counter 0)."""
        return StepInfo(
            verdict=self.verdict,
            reason=self.reason,
            solve_ms=self.solve_ms,
            iterations=self.iterations,
            box=self.box,
            predicted=self.X,
            terminal_margin=self.terminal_margin,
            timings=dict(self.timings),
            inputs=self.U,
            safe_index=self.safe_stage if self.feasible else -1,
            row_stage=self.stage,
        )


class MpcController:
    """The MPC of one platform, config and target; built once (compiles its functions) and reused."""

    def __init__(
        self,
        cfg: MpcConfig,
        platform: PlatformConfig,
        target: np.ndarray,
        box: BoxConfig | None = None,
        kernel=None,
    ):
        self.cfg, self.platform, self.box_cfg = cfg, platform, box or BoxConfig()
        terminal = None
        if uses_kernel(cfg.terminal.kind):
            if kernel is None:
                raise ValueError(f"terminal.kind {cfg.terminal.kind!r} needs a kernel (vk.service.models.load_kernel)")
            terminal = KernelTerminal.from_kernel(kernel, cfg.terminal.alpha, cfg.terminal.norm_eps)
        self.problem = OcpProblem.build(cfg, platform, target, terminal)
        self.solver = SqpSolver(self.problem, cfg.solver, cfg.terminal.upper)
        self.receding = RecedingConstraint(cfg.horizon) if cfg.terminal.kind == "receding" else None
        self._w: np.ndarray | None = None
        self._prepared = False
        self.steps = 0  # solves since the last reset, retries of a step not counted
        self._box_cache: tuple[bytes, ObstacleSet, Box] | None = None
        self._next: tuple | None = None  # (Prepared, the iterate it was made from, _prepared, problem)
        self._predicted: np.ndarray | None = None  # the last plan's x_1: where the next solve is expected
        self._obstacles: ObstacleSet | None = None  # the last solve's (the predicted box is among them)
        self._sweep: tuple[ObstacleSet, ObstacleSet] | None = None  # (a moving world, its sweep over the window)
        self._reset_stage()

    def set_target(self, target: np.ndarray, keep_warm_start: bool = False) -> None:
        """A new reference pose (6) or state (12) for the same controller (no rebuild), e.g. per episode.

        ``keep_warm_start``: only the cost's reference changes, the warm start and the solver's
        merit penalty are kept (a reference moved within a flight, :mod:`vk.control.guidance`);
        by default the controller is reset (a new episode).
        """
        self.problem = self.problem.with_target(target)
        self.solver.set_problem(self.problem)
        if not keep_warm_start:
            self.reset()

    @property
    def target(self) -> np.ndarray:
        """The reference state x_r (12) of the cost."""
        return self.problem.x_ref

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    @property
    def u_max(self) -> float:
        return self.problem.model.u_max

    def reset(self) -> None:
        """Forget the warm start and the solver's merit penalty (the next solve is a cold start from hover)."""
        self._w = None
        self.solver.reset()
        self._prepared = False
        self._next = self._predicted = None
        self.steps = 0
        self._reset_stage()

    def _reset_stage(self) -> None:
        """The kernel row back at N, with no feasible plan to count down from (receding)."""
        N = self.cfg.horizon
        self._stage_next = self._stage_step = N
        self._has_plan = False

    @property
    def stage(self) -> int:
        """The stage of the kernel row the next solve imposes (N, or the receding constraint's r)."""
        return self._stage_next if self.receding is not None else self.horizon

    def prepare(self, state: np.ndarray, obstacles: ObstacleSet) -> Plan:
        """The cold start, before the loop: ``init_iterations`` SQP iterations at the initial state.

        The next :meth:`solve` (at the same state, the loop's first step) starts from this
        solution unshifted, so every step in the loop is a real-time iteration.
        """
        self.reset()
        plan = self.solve(state, obstacles, retry=True)
        self._prepared = True
        self._predicted = np.array(state, dtype=float)  # the loop's first step is at this state
        if self.receding is not None:  # the next solve is at this state, unshifted
            self._stage_next = (
                self.receding.next_stage(plan.safe_stage, shifted=False) if plan.feasible else self.horizon
            )
        return plan

    @property
    def window_s(self) -> float:
        """T_w (s): how long a plan's box must stay free of movers (:attr:`vk.config.mpc.MpcConfig.window_s`)."""
        return self.cfg.window_s

    def box_world(self, obstacles: ObstacleSet) -> ObstacleSet:
        """The obstacles the greedy box is computed among: ``obstacles`` itself when static (the paper), else each
        one swept over [0, T_w] after the set's origin (``moving.predict: swept``; ``current``: the snapshot).
        The last sweep is kept, so one world gives one (identical) sweep within a control step."""
        if not is_moving(obstacles) or self.cfg.moving.predict == "current":
            return obstacles
        c = self._sweep
        if c is not None and c[0] is obstacles:
            return c[1]
        m = self.cfg.moving
        swept = box_world(obstacles, self.window_s, m.predict, pieces=m.pieces)
        self._sweep = (obstacles, swept)
        return swept

    def box(self, position: np.ndarray, obstacles: ObstacleSet) -> Box:
        """The greedy box B* around ``position`` (not eroded), of the box config's ``shape``: ``cube``, an
        obstacle-free box; ``sphere``, the implied box of the centre box (its erosion by r keeps every
        centre's r-sphere free; the box itself may overlap an obstacle's edge or corner).  Among moving
        obstacles, the box among their sweep over the window (:meth:`box_world`).

        The last result is kept: a second call at the same position among the same obstacle set
        (the guidance layer's, then the solve's, in one control step) does not recompute it.
        """
        obstacles = self.box_world(obstacles)
        p = np.asarray(position, dtype=float)
        key = p.tobytes()
        c = self._box_cache
        if c is not None and c[1] is obstacles and c[0] == key:
            return c[2]
        box = self._greedy(p, obstacles)
        self._box_cache = (key, obstacles, box)
        return box

    def _greedy(self, p: np.ndarray, obstacles: ObstacleSet) -> Box:
        r, cfg = self.platform.safety_radius, self.box_cfg
        return greedy_box(p, obstacles, cfg.half_width, r, cfg.method, cfg.shape).box

    def use_box(self, position: np.ndarray, obstacles: ObstacleSet, box: Box) -> None:
        """Make ``box`` the box of the next solve at ``position`` among ``obstacles`` (instead of the greedy
        box), e.g. the route guidance's choice among free boxes.  It must be free for the box config's
        ``shape`` (:meth:`vk.geometry.boxes.ObstacleSet.admits`: ``cube``, obstacle-free; ``sphere``, its
        erosion by r at least r from every obstacle; among moving obstacles, free of their sweep,
        :meth:`box_world`); the solve checks the rollout against it like any box."""
        obstacles = self.box_world(obstacles)
        if not obstacles.admits(box, self.platform.safety_radius, self.box_cfg.shape):
            what = "overlaps an obstacle" if self.box_cfg.shape == "cube" else "lets an r-sphere meet an obstacle"
            raise ValueError(f"use_box: the box {box} {what}")
        self._box_cache = (np.asarray(position, dtype=float).tobytes(), obstacles, box)

    def warm_start(self, x0: np.ndarray) -> np.ndarray:
        """The w vector the next :meth:`solve` at ``x0`` (without ``guess``) starts from; changes nothing.

        Hover at ``x0`` before any solve; right after :meth:`prepare`, its solution unshifted;
        else the last solution shifted by one step.
        """
        pb = self.problem
        if self._w is None:
            return pb.hover_guess(x0)
        if self._prepared:  # the loop's first step, at the state prepare() solved for
            return self._w.copy()
        return pb.shifted(self._w)

    def prepare_next(self) -> float:
        """The preparation phase of the next real-time iteration, run between samples (after this step's input
        is applied, before the next state is measured); the ms it took (0.0: nothing to prepare).

        The warm start (the last iterate shifted) with x_0 the last plan's predicted x_1, and the horizon
        linearised there (:meth:`vk.control.sqp.SqpSolver.prepare`).  The next :meth:`solve` (its feedback
        phase) uses it when it starts from that same warm start; it recomputes at the measured state what
        depends on it: stage 0's linearisation (one stage), the box (the greedy box at the measured position,
        as in the paper: it is the QP's position bounds) and the kernel row in that box (with
        ``solver.prepare_kernel``, the row prepared in the box predicted here is kept when the measured box
        gives the kernel the same inputs).  The QP, the line search and the check are feedback: they need x0.
        So the feedback's QP is the QP of the unsplit iteration, to the bit.  A solve that finds no valid
        preparation (a retry, a guess, a restored iterate, the first step) prepares inline, timed apart.
        """
        if self._w is None or self._predicted is None:
            return 0.0
        t0 = time.perf_counter()
        w = self.warm_start(self._predicted)
        w[:NX] = self._predicted
        box = None
        if self.cfg.solver.prepare_kernel and self.solver.has_kernel_row and self._obstacles is not None:
            world = self._obstacles
            if is_moving(world) and self.cfg.moving.predict != "current":  # the next sample's window
                m = self.cfg.moving
                world = box_world(world, self.window_s, m.predict, t0=self.cfg.ts, pieces=m.pieces)
            try:
                box = self._greedy(self._predicted[:3], world)
            except PositionInObstacleError:
                box = None
        t_box = (time.perf_counter() - t0) * 1e3
        prep = self.solver.prepare(w, self._stage_next, box)
        prep.timings["box"] = t_box
        self._next = (prep, self._w, self._prepared, self.problem)
        self._predicted = None  # once per solve
        prep.ms = (time.perf_counter() - t0) * 1e3
        return prep.ms

    def _preparation(self, x0: np.ndarray, r: int):
        """(warm start, Prepared, inline): the stored preparation when it belongs to this solve, else one made now
        at x0 (``inline``: its time is part of this solve's feedback wait)."""
        nxt, self._next = self._next, None
        if nxt is not None and nxt[1] is self._w and nxt[2] == self._prepared and nxt[3] is self.problem:
            prep = nxt[0]
            if prep.stage == r:
                self._prepared = False
                return prep.w, prep, False
        t0 = time.perf_counter()
        w = self._take_warm_start(x0)
        w[:NX] = x0
        prep = self.solver.prepare(w, r)
        prep.ms = (time.perf_counter() - t0) * 1e3
        return prep.w, prep, True

    def _take_warm_start(self, x0: np.ndarray) -> np.ndarray:
        w = self.warm_start(x0)
        self._prepared = False
        return w

    def save_guess(self) -> np.ndarray | None:
        """The solver's last iterate (the next warm start's source), for :meth:`restore_guess`."""
        return self._w

    def restore_guess(self, saved: np.ndarray | None) -> None:
        """Make ``saved`` (from :meth:`save_guess`) the last iterate again, e.g. after a trial solve."""
        self._w = saved

    def guess_from(self, plan: Plan, j: int) -> np.ndarray:
        """A warm start from a stored plan, from its j-th state on (padded with its last state and input)."""
        pb, N = self.problem, self.problem.horizon
        U = plan.U / pb.model.u_max
        X = np.vstack([plan.X[j:], np.repeat(plan.X[-1:], j, axis=0)])
        U = np.vstack([U[j:], np.repeat(U[-1:], j, axis=0)])
        return pb.pack(X[: N + 1], U[:N])

    def solve(
        self, state: np.ndarray, obstacles: ObstacleSet, guess: np.ndarray | None = None, retry: bool = False
    ) -> Plan:
        """One MPC solve at ``state`` among ``obstacles`` (see the module docstring).

        ``guess`` (a w vector) replaces the shifted previous solution as the warm start (the
        supervisor retries an infeasible step from the rest of the plan it is playing);
        ``retry`` marks a second solve of the same control step.
        """
        t0 = time.perf_counter()
        x0 = np.asarray(state, dtype=float)
        pb = self.problem
        self._obstacles = obstacles
        r = self._stage_step if retry else self._stage_next  # a retry imposes the row where its step did
        self._stage_step = r
        try:
            box = self.box(x0[:3], obstacles)
        except PositionInObstacleError as exc:
            self._next = self._predicted = None
            return self.move_stage(self._failed(x0, None, f"no box: {exc}", t0))
        t_box = time.perf_counter()
        cold = self._w is None and guess is None
        iters = self.cfg.solver.init_iterations if cold else self.cfg.solver.iterations
        if guess is None:  # the split real-time iteration: prepared between samples, or now
            w, prep, inline = self._preparation(x0, r)
        else:
            self._next, prep, inline = None, None, False
            w = guess
        res = self.solver.solve(x0, box, w, iters, stage=r, prepared=prep)
        self._w = res.w
        self.steps += 0 if retry else 1
        timings, iterations = dict(res.timings), res.iterations
        t_check = time.perf_counter()
        U, X, reason, margin, safe = self._verdict(x0, res, box, r)
        check_ms = (time.perf_counter() - t_check) * 1e3
        for _ in range(0 if cold else self.cfg.solver.recover_iterations):
            # a real-time iteration's rollout can miss a nonlinear constraint (the kernel's) that the QP's
            # linearisation met: iterate on before calling the problem infeasible
            if reason == "feasible" or not res.success:
                break
            res = self.solver.solve(x0, box, res.w, 1, stage=r)
            self._w, iterations = res.w, iterations + res.iterations
            for k, v in res.timings.items():
                timings[k] = timings.get(k, 0.0) + v
            t_check = time.perf_counter()
            U, X, reason, margin, safe = self._verdict(x0, res, box, r)
            check_ms += (time.perf_counter() - t_check) * 1e3
        t_end = time.perf_counter()
        timings = {"box": (t_box - t0) * 1e3, **timings, "check": check_ms}
        prep_ms = 0.0 if prep is None else prep.ms
        feedback_ms = (t_end - t0) * 1e3 - (prep_ms if inline else 0.0)
        if prep is not None:  # the breakdown: the preparation's parts and the feedback's together
            for key, v in prep.timings.items():
                timings[key] = timings.get(key, 0.0) + v
        timings["feedback_ms"], timings["preparation_ms"] = feedback_ms, prep_ms
        self._predicted = X[1].copy() if len(X) > 1 and np.all(np.isfinite(X[1])) else None
        feasible = reason == "feasible"
        accepted = feasible and uses_kernel(pb.terminal) and margin >= -self.cfg.feasibility.terminal_tol
        plan = Plan(
            feasible=feasible,
            reason=reason,
            U=U * pb.model.u_max,
            X=X,
            box=box,
            terminal_margin=margin,
            iterations=iterations,
            solve_ms=feedback_ms + prep_ms,
            timings=timings,
            safe_index=safe,
            stage=r if self.solver.has_kernel_row else -1,
            terminal_accepted=bool(accepted),
        )
        return self.move_stage(plan)

    def _verdict(self, x0: np.ndarray, res, box: Box, stage: int):
        """(U normalised and clipped, its rollout X, reason, margin, safe stage) of the SQP result ``res``."""
        pb = self.problem
        if res.success and res.check is not None:  # the compiled pass rolled out and measured the plan
            U, X, over, att, margin = res.check
            return U, X, *self._reason(over, att, margin)
        _, U = pb.unpack(res.w)
        U = np.clip(U, 0.0, 1.0)
        X = self.solver.rollout(x0, U)
        if not res.success:
            return U, X, res.status, float("nan"), pb.horizon
        return (U, X, *self._check(X, box, stage))

    def _reason(self, over: float, att: float, margin: float) -> tuple[str, float, int]:
        """:meth:`_check`'s verdict from the compiled pass's numbers (terminal ``kernel``, ``equilibrium`` or
        ``none``, no tube): the position excess over the eroded box, the attitude excess, the terminal margin."""
        fc, N = self.cfg.feasibility, self.problem.horizon
        if over > fc.position_tol:
            return f"position leaves the box by {over:.3f} m", float("nan"), N
        if att > fc.attitude_tol:
            return f"attitude exceeds its bound by {att:.3f} rad", float("nan"), N
        if self.problem.terminal in ("kernel", "equilibrium") and margin < -fc.terminal_tol:
            return f"terminal constraint violated by {-margin:.3f} m/s", margin, N
        return "feasible", margin, N

    def move_stage(self, plan: Plan) -> Plan:
        """Move the receding constraint after this step's solve, by ``plan``'s verdict (see
        :class:`RecedingConstraint`; nothing for the other kinds).  :meth:`solve` calls it; a caller that
        overrides a verdict (a test double) calls it again with its plan."""
        if self.receding is not None:
            if plan.feasible:
                self._stage_next, self._has_plan = self.receding.next_stage(plan.safe_stage), True
            else:
                self._stage_next = self.receding.after_infeasible(self._stage_step) if self._has_plan else self.horizon
        return plan

    def _check(self, X: np.ndarray, box: Box, stage: int | None = None) -> tuple[str, float, int]:
        """First violated constraint of the rollout X (beyond tolerance), the terminal margin and the safe stage.

        ``kernel``: h(x_N) >= -tol; ``equilibrium``: ||nu_N|| <= tol; ``soft``: never a reason (its margin is
        reported, negative where violated); ``receding``: h(x_r) >= -tol at the solve's stage r, the safe
        stage the last stage from r on that passes the same check, and the margin there.
        """
        pb, fc = self.problem, self.cfg.feasibility
        N = pb.horizon
        P = X[1:, 0:3]  # against the box eroded by r (no Box built: the same arithmetic, fewer calls)
        if pb.tube is None:
            over = float(max(np.max((box.lo + pb.radius) - P), np.max(P - (box.hi - pb.radius))))
        else:  # and by the tube's e_k at stage k (relaxed, as the QP's bounds, where the vehicle already is)
            lo, hi = pb.position_limits(X[0], box, 0.0)
            over = float(max(np.max(lo - P), np.max(P - hi)))
        if over > fc.position_tol:
            what = "box" if pb.tube is None else "box less the tube"
            return f"position leaves the {what} by {over:.3f} m", float("nan"), N
        att = float(np.abs(X[1:, 3:5]).max()) - pb.attitude_max
        if att > fc.attitude_tol:
            return f"attitude exceeds its bound by {att:.3f} rad", float("nan"), N
        margin = float("inf")
        kernel = self.solver.terminal  # the kernel's compiled evaluator
        klo, khi = pb.kernel_box(box.lo, box.hi)  # with a tube, shrunk by its bound
        if pb.terminal == "kernel":
            margin = kernel.margin(X[-1], klo, khi)
        elif pb.terminal == "equilibrium":
            margin = -float(np.linalg.norm(X[-1, 6:12]))
        elif pb.terminal == "soft":
            return "feasible", kernel.margin(X[-1], klo, khi), N
        elif pb.terminal == "receding":
            r = N if stage is None else stage
            margin = kernel.margin(X[r], klo, khi)
            if margin < -fc.terminal_tol:
                return f"receding constraint at stage {r} violated by {-margin:.3f} m/s", margin, r
            found = {}

            def safe(i: int) -> bool:
                found[i] = kernel.margin(X[i], klo, khi)
                return found[i] >= -fc.terminal_tol

            s = self.receding.safe_stage(r, safe)
            return "feasible", found.get(s, margin), s
        if margin < -fc.terminal_tol:
            return f"terminal constraint violated by {-margin:.3f} m/s", margin, N
        return "feasible", margin, N

    def _failed(self, x0: np.ndarray, box: Box | None, reason: str, t0: float) -> Plan:
        N = self.problem.horizon
        return Plan(
            False, reason, np.full((N, 6), np.nan), np.tile(x0, (N + 1, 1)), box, float("nan"), 0,
            (time.perf_counter() - t0) * 1e3,
        )  # fmt: skip

    def step(self, state: np.ndarray, obstacles: ObstacleSet) -> tuple[np.ndarray, StepInfo]:
        """The plain MPC: apply the first planned input whatever the verdict (the info says which)."""
        plan = self.solve(state, obstacles)
        return plan.U[0], plan.step_info()
