"""What a controller reports about one control step: the typed record the closed loop logs.

Defined in the control layer, beside the controllers that fill it in (:mod:`vk.control.mpc`,
:mod:`vk.control.abort`); the loop (:mod:`vk.simulation.loop`) carries it in its step records.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from vk.geometry.boxes import Box

__all__ = ["StepInfo"]

NAN = float("nan")


@dataclass(frozen=True, slots=True)
class StepInfo:
    """What a controller reports about one control step (the MPC, or the safe-abort supervisor around it).

    ``verdict``: ``feasible`` / ``infeasible`` (the MPC solve of this step), ``abort`` / ``hold``
    (the supervisor played its abort plan; no MPC solve).  ``reason``: ``feasible`` or the first
    reason the plan is not (empty without a solve).  ``mode``, ``counter``, ``transition``: the
    supervisor's state after the step (``nominal``/0/"" for the plain MPC).  ``box``: the box
    the applied plan keeps to; ``predicted``: the states that plan predicts from here on.
    ``abort_ms``: the abort plan's solve time, logged once, at the step it is ready;
    ``abort_status``: ``pending``, IPOPT's return status, or "" (no abort plan).
    ``inputs``: the applied plan's inputs from this step on (Hz^2), when the step has one;
    ``late``: the real-time mode (:mod:`vk.control.realtime`) applied the stored plan's next input
    because this step's controller time exceeded the sampling period.
    ``safe_index``: the index in ``predicted`` of the state the applied plan's safety rests on (its
    terminal state N, or the receding constraint's safe stage; in ``backup``, that stage minus the
    counter; -1 without such a plan: abort, hold, no plan).  ``row_stage``: the stage of the kernel row in
    this step's solve (N, or r for ``receding``; -1 without one).  ``rf_failure``: a recursive-feasibility
    failure: the previous step's plan was feasible and its safe state passed the kernel check (kernel-type
    terminal, mode nominal), and this step's problem is infeasible (:attr:`vk.control.abort.SafeAbort.rf_failures`).
    ``tracking_error``: m, in ``backup``, ``abort`` and ``hold``: the distance from the vehicle to the state of the
    plan it is flying at this step (the stored plan's, the abort plan's); NaN otherwise (a new plan starts
    at the vehicle).  The model error a tube (:class:`vk.config.TubeConfig`) must cover.
    """

    verdict: str
    reason: str = ""
    mode: str = "nominal"
    counter: int = 0
    transition: str = ""
    solve_ms: float = NAN
    iterations: int = 0
    terminal_margin: float = NAN
    box: Box | None = None
    predicted: np.ndarray | None = None
    timings: Mapping[str, float] = field(default_factory=dict)
    abort_ms: float = NAN
    abort_status: str = ""
    inputs: np.ndarray | None = None
    late: bool = False
    safe_index: int = -1
    row_stage: int = -1
    rf_failure: bool = False
    tracking_error: float = NAN

    @property
    def feasible(self) -> bool:
        return self.verdict == "feasible"
