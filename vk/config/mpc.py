"""The safe MPC (``experiments/mpc/``): the terminal-constraint OCP (paper eq. 8-9), its
terminal set, the SQP/HPIPM solver, the feasibility tolerances and the safe-abort procedure
(paper Sec. IV-B).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import AliasChoices, Field

from vk.config.base import Fraction, Frozen, NonNegReal, PosInt, PosReal, Weights12
from vk.config.route import RouteConfig

#: The terminal sets an MPC (and an evaluation variant) may name (:class:`TerminalConfig`)
TerminalKind = Literal["kernel", "equilibrium", "none", "soft", "receding"]

#: s: how far ahead (in time at the cruise speed) the reference leads the vehicle when no route point is in the box
LEAD_TIME = 0.25

__all__ = [
    "AbortConfig",
    "FeasibilityConfig",
    "GuidanceConfig",
    "MovingConfig",
    "MpcConfig",
    "SolverConfig",
    "TerminalConfig",
    "TerminalKind",
    "TubeConfig",
]


class TerminalConfig(Frozen):
    """The terminal set X_N (paper eq. 9) and its variants (the safe-MPC lab's baselines).

    ``kernel``: (1 - alpha) phi(eta_N, d_N, b*(p_N)) >= ||nu_N|| with the learned kernel
    (``model``: a kernel reference, see ``vk kernel info``; None = the shipped kernel);
    ``equilibrium``: nu_N = 0; ``none``.  ``norm_eps`` smooths ||nu|| inside the solver;
    ``upper`` is the finite upper bound given to the QP for the one-sided kernel row.
    ``soft``: the kernel row as a penalty, h(x_N) >= -s, s >= 0, cost + ``soft_weight_l1`` s +
    ``soft_weight_l2`` s^2 (the terminal state is no longer guaranteed viable; the lab's weights, 1e4 per
    m/s and 1e2 per (m/s)^2; the quadratic one must be positive: HPIPM's interior point does not converge
    on a slack priced only linearly);
    ``receding``: the kernel row at one stage r of the horizon, moved after every solve (RC-MPC,
    :mod:`vk.control.mpc`).  Both use the same kernel as ``kernel``.
    """

    kind: TerminalKind = "kernel"
    alpha: Fraction = 0.05
    model: str | None = None
    norm_eps: PosReal = 1e-3
    upper: PosReal = 100.0
    soft_weight_l1: NonNegReal = 1e4
    soft_weight_l2: PosReal = 1e2


class SolverConfig(Frozen):
    """Sequential quadratic programming over compiled CasADi functions and HPIPM.

    ``iterations`` Gauss-Newton SQP steps per control step (1: a real-time iteration),
    warm-started by shifting the previous plan; ``init_iterations`` for the cold start (from
    hover, before the loop), stopping early once the largest step is below ``step_tol``.
    ``qp_max_iter`` caps HPIPM's interior-point iterations; a QP whose returned point violates
    the QP's own constraints by more than ``qp_feasibility_tol`` makes the step infeasible.
    Each step is shortened by backtracking (at most ``line_search_steps`` halvings) until an
    l1 merit function decreases.  ``compile``: generate and compile the stage functions with
    the system C compiler (falls back to CasADi's virtual machine, with a warning, when none
    works).  ``qp_solver``: ``hpipm-ocp`` calls HPIPM through its own OCP interface (Riccati
    recursion, persistent workspace, x_0 eliminated; :mod:`vk.control.hpipm_ocp`), optionally
    partially condensed into ``qp_condensing`` blocks (0: none); ``casadi-hpipm`` calls the same
    HPIPM through CasADi's ``hpipm`` conic plugin (the dense-matrix transfer).  ``hpipm-ocp``
    falls back to ``casadi-hpipm`` with a warning when its shim cannot be compiled.  ``hpipm_build``:
    which HPIPM/BLASFEO libraries ``hpipm-ocp`` calls: ``avx2`` (BLASFEO's Haswell kernels,
    unpacked by ``vk setup hpipm``), ``casadi`` (the CasADi wheel's generic build), ``auto``
    (``avx2`` when unpacked and the CPU has AVX2 + FMA, else ``casadi`` with a warning).
    ``recover_iterations``: when a real-time iteration's QP is solved but its rollout fails the feasibility
    check (a nonlinear constraint such as the kernel's missed by the linearisation), up to this many more
    SQP iterations from that iterate before the step is called infeasible (0: the verdict of the first, as
    in a plain real-time iteration).
    ``qp_warm_start``: HPIPM's ``warm_start`` on ``hpipm-ocp``: 0 starts every interior-point run cold (at the
    zero step), 1 from the previous QP's primal solution (multipliers and slacks re-initialised), 2 from its
    primal and dual solution.  Default 1: on the paper flight (N = 60) it halves the interior-point
    iterations (median 4 -> 2) with the same distance to the QP's exact solution (1.2e-3 in the step, HPIPM's
    ``speed_abs`` tolerance); 2 fails the QP's own feasibility check on some steps.  ``qp_ric_alg``: HPIPM's
    Riccati factorisation (0 classical, 1 square-root), None: the mode's default (no measurable difference).
    Partial condensing (``qp_condensing`` 2..30) was slower at every block count on this problem (the
    condensing costs more than the shorter recursion saves with 12 states and 6 inputs): 0 stays the default.
    ``compiled_pass``: the line search and the rollout check in one compiled C call (:mod:`vk.control.rti_pass`,
    the same arithmetic; with ``compile`` and where it applies), else in numpy.
    ``prepare_kernel``: the split real-time iteration's preparation also computes the box at the predicted
    state and the kernel row's value and gradient in it, which the feedback keeps when the measured box gives
    the kernel the same inputs (exact; else it evaluates the row again).  Off by default: on the paper flight
    the faces within the kernel's range move with the position, the row was kept on 22 of 250 steps, and the
    extra box and kernel cost more in the whole step than they save in the feedback.
    """

    iterations: PosInt = 1
    init_iterations: PosInt = 30
    step_tol: PosReal = 1e-6
    line_search_steps: Annotated[int, Field(strict=True, ge=0, le=30)] = 6
    qp_max_iter: PosInt = 30
    qp_feasibility_tol: PosReal = 1e-6
    hpipm_mode: Literal["speed_abs", "speed", "balance", "robust"] = "speed_abs"
    qp_solver: Literal["hpipm-ocp", "casadi-hpipm"] = "hpipm-ocp"
    qp_condensing: Annotated[int, Field(strict=True, ge=0, le=500)] = 0
    hpipm_build: Literal["auto", "avx2", "casadi"] = "auto"
    compile: bool = True
    recover_iterations: Annotated[int, Field(strict=True, ge=0, le=20)] = 3
    qp_warm_start: Annotated[int, Field(strict=True, ge=0, le=2)] = 1
    compiled_pass: bool = True
    prepare_kernel: bool = False
    qp_ric_alg: Literal[0, 1] | None = None


class FeasibilityConfig(Frozen):
    """How far the plan, rolled out on the prediction model, may violate a constraint and still count as feasible.

    Position in m (beyond the box eroded by r: 0 means the r-sphere may touch a face, never
    cross it), attitude in rad, terminal constraint in m/s (kernel margin, or ||nu_N|| for
    ``equilibrium``).
    """

    position_tol: NonNegReal = 0.0
    attitude_tol: PosReal = 0.01
    terminal_tol: PosReal = 0.02


class AbortConfig(Frozen):
    """The safe-abort procedure (paper Sec. IV-B): after N infeasible steps, stop within the last box.

    The abort OCP has ``horizon`` M steps of the MPC's sample time, starts at the last
    feasible plan's terminal state, stays in that plan's box eroded by r + box_margin (as the MPC)
    and ends at rest (x_M = x_{M-1});
    its cost tracks rest at the starting position, level attitude, same yaw.  Solved by IPOPT
    from the first infeasible step on (on a ``background`` thread, beside the control loop),
    so it is ready long before the N-th infeasible step needs it.  ``backup``: ``open_loop``
    replays the stored inputs (the paper); ``feedback`` adds time-varying LQR feedback
    (the MPC's Q and R, along the plan's linearisation) toward the stored states, for the
    backup plan, the abort plan and the hold (our extension, for model mismatch).
    ``rest_speed`` (m/s, twist norm): an abort plan succeeds when it ends below it, and a flown
    abort is counted at rest when the vehicle is below it after the M abort steps.
    ``resume`` (our extension; the paper ends the mission at the abort): once the vehicle holds
    at rest (twist norm <= ``resume_speed``) inside the abort's box, the MPC is cold-started
    from there and, if feasible, nominal flight resumes; an infeasible cold start is retried every
    ``resume_interval`` steps while holding.
    ``replan`` (the strict abort): when the abort begins, the vehicle is where the stored plan brought it, not
    exactly at the state the abort plan was solved from.  ``never`` (the paper): the plan is flown as solved;
    ``deviation``: it is solved again from the actual state when that differs from the plan's start by more
    than ``replan_tol`` (position, m; and ten times it in twist, m/s or rad/s); ``always``: solved again from
    the actual state every time.  A re-plan that fails keeps the first plan (counted).
    """

    enabled: bool = True
    background: bool = True
    backup: Literal["open_loop", "feedback"] = "open_loop"
    horizon: Annotated[int, Field(strict=True, ge=2, le=1000)] = 50
    tol: Annotated[float, Field(strict=True, gt=0, lt=1)] = 1e-6
    max_iter: PosInt = 500
    rest_speed: PosReal = 0.05
    resume: bool = False
    resume_speed: PosReal = 0.05
    resume_interval: PosInt = 10
    replan: Literal["never", "deviation", "always"] = "never"
    replan_tol: PosReal = 0.005


class GuidanceConfig(Frozen):
    """Where the MPC's reference comes from (:mod:`vk.control.guidance`; not in the paper).

    ``kind``: ``none`` (the paper: the reference is the goal pose) or ``route``: a route from
    start to goal is planned (``route``: :class:`RouteConfig`) and at every step the reference
    position is the farthest route point inside the current eroded box (the goal's attitude,
    zero twist).  The safety layer (box constraint, terminal constraint, safe abort) is the same.
    ``box``: ``route`` chooses, among the obstacle-free boxes of the greedy shrinking, the cuts that
    keep the route ahead inside (largest volume first among them); ``greedy``: the MPC's own greedy
    box (the paper's max-volume rule).
    Replanning, from the current position: when the obstacles change and block the route, or
    when the vehicle is more than ``replan_distance`` m from the route (at most once every
    ``replan_interval`` steps).  ``lookahead``: m along the route past the vehicle's projection, the
    reference when no route point is in the box.  ``reference_speed``: m/s, the most the reference
    moves per second (a far jump in one real-time iteration leaves the iterate off its constraints).
    Time budget of a flight or episode with a route:
    ``max(duration, route length / speed + settle)`` s (``scale_duration: false``: the duration).
    ``velocity_feedforward``: the reference state's velocity is the reference point's own velocity (its
    motion over the last step) instead of zero, so that the vehicle cruises with it (:meth:`at_speed`).
    ``budget_growth``: a replanned, longer route extends the budget (the path flown plus the new route, at
    ``speed``, plus ``settle``), to at most this many times the first route's budget.
    ``moving`` (moving obstacles, docs/moving.md; nothing changes in a static world): ``static`` plans the route
    among the obstacles that do not move (the MPC's swept box handles the movers) and replans when that static
    part changes and blocks it; ``predicted`` plans among the whole world swept over the MPC's window
    (:attr:`MpcConfig.window_s`) and re-checks the route against the newest sweep every ``replan_interval`` steps.
    """

    kind: Literal["none", "route"] = "none"
    route: RouteConfig = RouteConfig()
    box: Literal["route", "greedy"] = "route"
    replan_distance: PosReal = 0.5
    replan_interval: PosInt = 25
    lookahead: PosReal = 0.5
    reference_speed: PosReal = 2.0
    speed: PosReal = 1.0
    settle: NonNegReal = 2.0
    scale_duration: bool = True
    velocity_feedforward: bool = False
    budget_growth: Annotated[float, Field(strict=True, ge=1.0, le=100.0, allow_inf_nan=False)] = 2.0
    moving: Literal["static", "predicted"] = "static"

    def at_speed(self, v: float) -> GuidanceConfig:
        """This guidance asked to cruise at ``v`` m/s: the reference moves along the route at v
        (``reference_speed``), leads the vehicle by at least the distance it covers in ``lead_time`` at v
        (``lookahead``), and the budget is sized for v (``speed``: route length / v + settle)."""
        return self.model_copy(
            update={
                "reference_speed": float(v),
                "speed": float(v),
                "lookahead": max(self.lookahead, v * LEAD_TIME),
                "velocity_feedforward": True,
            }
        )


class TubeConfig(Frozen):
    """Constraint tightening for a vehicle that is not the model (tube MPC; off by default: the paper).

    The plan of a solve is tracked with an error that starts at 0 (the state is measured) and grows toward a
    bound: at stage k (k Ts after the solve) the position error is taken as at most
    e_k = ``position_error`` (1 - exp(-k Ts / ``time_constant``)), and the input the tracking feedback adds as
    at most rho_k = ``input_reserve`` (1 - exp(-k Ts / ``time_constant``)) of u_max.  The solver keeps stage k's
    positions in the box eroded by r + box_margin + e_k and its inputs in [rho_k, 1 - rho_k]; the feasibility
    check asks the rollout to keep r + e_k; the kernel (and ``equilibrium``'s rest) is certified in the box
    shrunk by ``position_error`` (the whole bound: the abort that may follow flies after the horizon); and the
    abort OCP keeps r + ``position_error`` (hard) and the full ``input_reserve``.
    The bound is an assumption about the vehicle and its tracking (``abort.backup: feedback``): declare it
    from a measurement (``vk evaluate`` on the mismatch set reports ``tracking_error_max``, the largest
    distance between the vehicle and the stored or abort plan it was flying).
    """

    position_error: NonNegReal = 0.0
    input_reserve: Annotated[float, Field(strict=True, ge=0, lt=0.5, allow_inf_nan=False)] = 0.0
    time_constant: PosReal = 0.2

    @property
    def enabled(self) -> bool:
        return self.position_error > 0 or self.input_reserve > 0

    def profile(self, horizon: int, ts: float) -> tuple[list[float], list[float]]:
        """(e_k for k = 0..N, rho_k for k = 0..N-1): the tube's position margin and input reserve per stage."""
        grow = [1.0 - math.exp(-k * ts / self.time_constant) for k in range(horizon + 1)]
        return [self.position_error * g for g in grow], [self.input_reserve * g for g in grow[:horizon]]


class MovingConfig(Frozen):
    """The MPC among moving obstacles (issue 26; the safety argument: docs/moving.md).  A static world is not touched.

    ``predict``: ``swept`` (default): the greedy box B* (paper eq. 7), hence the MPC's position bounds (eq. 8), the
    kernel's b (eq. 9) and the abort's box (eq. 10), is computed among the obstacles swept over the window
    T_w = (N + M) Ts + ``hold_s`` (:attr:`MpcConfig.window_s`; M = ``abort.horizon``): a feasible plan, its abort's
    stop and a hold of ``hold_s`` after it meet no obstacle that moves as predicted.  ``current``: among the
    obstacles where they are now, as if they were static (the naive controller: no guarantee; a baseline).
    ``hold_s`` (s, in [0, 60]): T_hold, how long after the abort's stop the box must stay free; within it a
    re-plan must succeed (``abort.resume``) for the guarantee to go on.
    ``pieces`` (1..64): the window is cut into this many equal parts and each moving obstacle is swept over each
    part (one box per part, each the exact bounding box of its motion then): the union is much tighter than one
    bounding box of a motion that is not along an axis, and as safe (it covers every position over the window).
    """

    predict: Literal["swept", "current"] = "swept"
    hold_s: Annotated[float, Field(strict=True, ge=0, le=60.0, allow_inf_nan=False)] = 1.0
    pieces: Annotated[int, Field(strict=True, ge=1, le=64)] = 8


class MpcConfig(Frozen):
    """The terminal-constraint MPC (paper eq. 8-9) and its solver.

    Stage cost ||x_k - x_r||_Q^2 + ||u_k - u_r||_R^2 on the input normalised by u_max (u_r = 0
    as in the paper, or ``input_reference: hover``); terminal cost with P (None: P = Q).
    ``input_weight``: R = input_weight * I (YAML key ``r``, as in the paper, or ``input_weight``;
    named so as not to be confused with the safety radius r).
    ``horizon`` N steps of ``ts`` seconds, each integrated by ``substeps`` RK4 steps.
    The solver keeps positions in the greedy box eroded by r + ``box_margin`` (m), so that the
    rollout of a real-time iteration, which differs slightly from the QP's linear prediction,
    stays within the box eroded by r, where it is checked.
    ``guidance``: the reference (:class:`GuidanceConfig`; ``none``, the default, is the paper).
    ``realtime``: a step whose controller time exceeds ``ts`` applies the stored plan's next input
    instead of its own, as a vehicle would, and is counted (:mod:`vk.control.realtime`); off by
    default (the simulation waits for every solve).
    ``tube``: constraint tightening against model error (:class:`TubeConfig`; off by default).
    ``input_delay``: samples by which the vehicle's actuators apply each command late, compensated: the controller
    plans from the state predicted that far ahead with its model and the inputs already sent
    (:mod:`vk.control.delay`); 0 (default, the paper): none.
    ``moving``: the box among moving obstacles (:class:`MovingConfig`, docs/moving.md; a static world is not
    touched).
    """

    name: str = "paper"
    horizon: Annotated[int, Field(strict=True, ge=2, le=500)] = 60
    ts: Annotated[float, Field(strict=True, gt=0, le=1.0)] = 0.02
    substeps: Annotated[int, Field(strict=True, ge=1, le=100)] = 1
    q: Weights12 = (100.0,) * 6 + (10.0,) * 3 + (50.0,) * 3
    input_weight: PosReal = Field(1.0, validation_alias=AliasChoices("input_weight", "r"))
    p: Weights12 | None = None
    input_reference: Literal["zero", "hover"] = "zero"
    box_margin: NonNegReal = 0.01
    terminal: TerminalConfig = TerminalConfig()
    solver: SolverConfig = SolverConfig()
    feasibility: FeasibilityConfig = FeasibilityConfig()
    abort: AbortConfig = AbortConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    realtime: bool = False
    tube: TubeConfig = TubeConfig()
    input_delay: Annotated[int, Field(strict=True, ge=0, le=10)] = 0
    moving: MovingConfig = MovingConfig()

    @property
    def window_s(self) -> float:
        """T_w = (N + M) Ts + ``moving.hold_s`` (s): the time a plan's box must stay free of moving obstacles (the
        plan's N steps, the abort's M = ``abort.horizon`` steps to stop, the hold after it; docs/moving.md)."""
        return (self.horizon + self.abort.horizon) * self.ts + self.moving.hold_s
