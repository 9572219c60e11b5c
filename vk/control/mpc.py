"""The terminal-constraint MPC (paper Sec. IV): greedy box, real-time SQP, feasibility check.

At every control step, :meth:`MpcController.solve`:

1. computes the greedy obstacle-free box B* around the current position (:mod:`vk.geometry.shrinking`);
2. runs the SQP of :mod:`vk.control.sqp` (one real-time iteration, or ``init_iterations`` on the
   first call) warm-started by the previous plan shifted by one step;
3. rolls the planned inputs out on the prediction model and checks every constraint on that
   rollout: positions in the eroded box, attitude bounds, the terminal constraint.  A failed
   QP, or a rollout that violates a constraint by more than the configured tolerance, is
   *infeasible*: the plan is returned flagged, never presented as feasible.

:meth:`MpcController.step` is the loop's interface ``step(state, obstacles) -> (u, StepInfo)``
(:class:`vk.simulation.loop.Controller`); the abort supervisor (:mod:`vk.control.abort`) uses
:meth:`solve` and decides what to apply.  The warm start is public: :meth:`MpcController.warm_start`
(the guess the next solve will start from), :meth:`MpcController.save_guess` /
:meth:`MpcController.restore_guess` (the solver's last iterate, kept across a trial solve).

Names: :attr:`Plan.feasible` is the verdict, :attr:`Plan.reason` is ``"feasible"`` or the first
reason the plan is not; a step's :class:`~vk.simulation.loop.StepInfo` has them as ``verdict``
and ``reason``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vk.config import BoxConfig, MpcConfig, PlatformConfig
from vk.control.info import StepInfo
from vk.control.ocp import OcpProblem
from vk.control.sqp import SqpSolver
from vk.control.terminal import KernelTerminal
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.shrinking import PositionInObstacleError, greedy_box

__all__ = ["MpcController", "Plan"]


@dataclass
class Plan:
    """One MPC solve: inputs (N, 6, Hz^2), the rollout X (N+1, 12), the box and the verdict."""

    feasible: bool  # the verdict
    reason: str  # "feasible" or the first reason it is not
    U: np.ndarray
    X: np.ndarray
    box: Box | None
    terminal_margin: float
    iterations: int
    solve_ms: float
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        return "feasible" if self.feasible else "infeasible"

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
        if cfg.terminal.kind == "kernel":
            if kernel is None:
                raise ValueError("terminal.kind 'kernel' needs a kernel (vk.service.models.load_kernel)")
            terminal = KernelTerminal.from_kernel(kernel, cfg.terminal.alpha, cfg.terminal.norm_eps)
        self.problem = OcpProblem.build(cfg, platform, target, terminal)
        self.solver = SqpSolver(self.problem, cfg.solver, cfg.terminal.upper)
        self._w: np.ndarray | None = None
        self._prepared = False
        self.steps = 0  # solves since the last reset, retries of a step not counted
        self._box_cache: tuple[bytes, ObstacleSet, Box] | None = None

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
        self.steps = 0

    def prepare(self, state: np.ndarray, obstacles: ObstacleSet) -> Plan:
        """The cold start, before the loop: ``init_iterations`` SQP iterations at the initial state.

        The next :meth:`solve` (at the same state, the loop's first step) starts from this
        solution unshifted, so every step in the loop is a real-time iteration.
        """
        self.reset()
        plan = self.solve(state, obstacles, retry=True)
        self._prepared = True
        return plan

    def box(self, position: np.ndarray, obstacles: ObstacleSet) -> Box:
        """The greedy obstacle-free box B* around ``position`` (not eroded).

        The last result is kept: a second call at the same position among the same obstacle set
        (the guidance layer's, then the solve's, in one control step) does not recompute it.
        """
        p = np.asarray(position, dtype=float)
        key = p.tobytes()
        c = self._box_cache
        if c is not None and c[1] is obstacles and c[0] == key:
            return c[2]
        r = self.platform.safety_radius
        box = greedy_box(p, obstacles, self.box_cfg.half_width, r, self.box_cfg.method).box
        self._box_cache = (key, obstacles, box)
        return box

    def use_box(self, position: np.ndarray, obstacles: ObstacleSet, box: Box) -> None:
        """Make ``box`` the box of the next solve at ``position`` among ``obstacles`` (instead of the greedy
        box), e.g. the route guidance's choice among obstacle-free boxes.  It must be obstacle-free; the
        solve checks the rollout against it like any box."""
        if obstacles.overlapping(box).any():
            raise ValueError(f"use_box: the box {box} overlaps an obstacle")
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
        try:
            box = self.box(x0[:3], obstacles)
        except PositionInObstacleError as exc:
            return self._failed(x0, None, f"no box: {exc}", t0)
        t_box = time.perf_counter()
        cold = self._w is None and guess is None
        iters = self.cfg.solver.init_iterations if cold else self.cfg.solver.iterations
        res = self.solver.solve(x0, box, self._take_warm_start(x0) if guess is None else guess, iters)
        self._w = res.w
        self.steps += 0 if retry else 1
        t_sol = time.perf_counter()
        _, U = pb.unpack(res.w)
        U = np.clip(U, 0.0, 1.0)
        X = self.solver.rollout(x0, U)
        reason, margin = res.status if not res.success else "feasible", float("nan")
        if res.success:
            reason, margin = self._check(X, box)
        t_end = time.perf_counter()
        timings = {"box": (t_box - t0) * 1e3, **res.timings, "check": (t_end - t_sol) * 1e3}
        return Plan(
            feasible=reason == "feasible",
            reason=reason,
            U=U * pb.model.u_max,
            X=X,
            box=box,
            terminal_margin=margin,
            iterations=res.iterations,
            solve_ms=(t_end - t0) * 1e3,
            timings=timings,
        )

    def _check(self, X: np.ndarray, box: Box) -> tuple[str, float]:
        """First violated constraint of the rollout X (beyond tolerance), and the terminal margin."""
        pb, fc = self.problem, self.cfg.feasibility
        P = X[1:, 0:3]  # against the box eroded by r (no Box built: the same arithmetic, fewer calls)
        over = float(max(np.max((box.lo + pb.radius) - P), np.max(P - (box.hi - pb.radius))))
        if over > fc.position_tol:
            return f"position leaves the box by {over:.3f} m", float("nan")
        att = float(np.abs(X[1:, 3:5]).max()) - pb.attitude_max
        if att > fc.attitude_tol:
            return f"attitude exceeds its bound by {att:.3f} rad", float("nan")
        margin = float("inf")
        if pb.terminal == "kernel":
            margin = self.solver.terminal.margin(X[-1], box.lo, box.hi)  # the kernel's compiled evaluator
        elif pb.terminal == "equilibrium":
            margin = -float(np.linalg.norm(X[-1, 6:12]))
        if margin < -fc.terminal_tol:
            return f"terminal constraint violated by {-margin:.3f} m/s", margin
        return "feasible", margin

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
