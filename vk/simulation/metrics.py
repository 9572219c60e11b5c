"""Episode metrics of a closed-loop flight and their aggregates (with 95 % Wilson intervals).

An episode's outcome, first match wins:

* ``no-route``: route guidance's planner concluded that no route from start to goal exists
  (the episode is not flown; ``reason`` says why);
* ``error``: the episode raised (solver exception, NaN input); ``reason`` says what;
* ``collision``: the r-sphere overlapped an obstacle at some plant substep (clearance < 0);
* ``abort-failed``: the abort was triggered but did not end at rest (or its OCP failed), or an abort left the
  vehicle above ``REST_SPEED`` when its M steps ended (the strict abort: at rest within the abort horizon);
* ``abort-triggered``: the abort was triggered, every abort had the vehicle at rest (twist norm <=
  ``REST_SPEED``) when its horizon ended, and the vehicle ended at rest (a flight whose abort
  resumed the mission, ``abort.resume``, and that does not end in an abort is judged by the rules below:
  ``success`` at the goal, else ``infeasible-stop`` or ``timeout``);
* ``success``: the final state is at the goal by :func:`at_goal` (the one definition of success,
  :class:`vk.config.SuccessConfig`: within ``position`` m of it, twist norm at most ``speed``);
* ``infeasible-stop``: not at the goal and the last MPC solve was infeasible;
* ``timeout``: the flight ended elsewhere, the controller still feasible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from vk.config import SuccessConfig
from vk.simulation.plant import STATE_COLUMNS

__all__ = [
    "OUTCOMES",
    "REST_SPEED",
    "abort_speeds",
    "aggregate",
    "at_goal",
    "deadline_metrics",
    "describe_success",
    "episode_metrics",
    "outcome",
    "terminal_active_share",
    "wilson",
]

OUTCOMES = (
    "success",
    "collision",
    "infeasible-stop",
    "abort-triggered",
    "abort-failed",
    "timeout",
    "no-route",
    "error",
)
REST_SPEED = 0.05  # m/s (twist norm): "at rest" after an abort
DEFAULT_SUCCESS = SuccessConfig()
_SOLVED = ("nominal", "backup", "no_plan", "unsupervised")


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a rate k / n (95 % for the default z); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def at_goal(states, goal: Sequence[float], success: SuccessConfig = DEFAULT_SUCCESS):
    """Whether a state (12,) -- or each row of states (n, 12) -- counts as having reached ``goal``.

    The one definition of success for flights (``reached_target``) and evaluations (outcome
    ``success``, time to goal): position within ``success.position`` m of the goal position and
    twist norm ``||[v; omega]||`` at most ``success.speed``.  A bool for one state, else an array.
    """
    X = np.asarray(states, dtype=float)
    err = np.linalg.norm(X[..., :3] - np.asarray(goal, dtype=float)[:3], axis=-1)
    speed = np.linalg.norm(X[..., 6:12], axis=-1)
    ok = (err <= success.position) & (speed <= success.speed)
    return bool(ok) if X.ndim == 1 else ok


def describe_success(success: SuccessConfig) -> str:
    """The criterion in words, for printed summaries and reports."""
    return f"within {success.position:g} m of the goal with twist norm <= {success.speed:g} (m/s, rad/s)"


def deadline_metrics(df: pd.DataFrame, ts: float) -> dict:
    """Deadline misses and the longest overrun of a flight's per-step table.

    A step's controller time is its ``solve_ms`` plus its ``guidance_ms`` where that column is recorded
    (NaN counts as 0).  ``deadline_misses``: the steps whose controller time exceeded the sampling period
    ``ts`` (s); ``max_overrun_ms``: the largest ``max(time - ts * 1000, 0)``, ms (0 without steps);
    ``late_steps``: the steps the real-time mode (``mpc.realtime``) flew on the stored plan's input.
    """
    if not len(df):
        return {"deadline_misses": 0, "max_overrun_ms": 0.0, "late_steps": 0}
    late = int(df["late"].fillna(False).astype(bool).sum()) if "late" in df else 0
    ms = np.nan_to_num(pd.to_numeric(df["solve_ms"], errors="coerce").to_numpy(dtype=float), nan=0.0)
    if "guidance_ms" in df:
        ms = ms + np.nan_to_num(pd.to_numeric(df["guidance_ms"], errors="coerce").to_numpy(dtype=float), nan=0.0)
    over = ms - ts * 1e3
    return {"deadline_misses": int((over > 0).sum()), "max_overrun_ms": float(max(over.max(), 0.0)), "late_steps": late}


def abort_speeds(df: pd.DataFrame) -> np.ndarray:
    """The vehicle's twist norm at the end of each flown abort (the step its M abort steps ended: the first
    ``hold`` step after an ``abort`` step; the state before it is the state after the M steps)."""
    if not len(df) or "transition" not in df:
        return np.zeros(0)
    ended = df["transition"].astype(str) == "abort->hold"
    return np.linalg.norm(df.loc[ended, STATE_COLUMNS[6:12]].to_numpy(dtype=float), axis=1)


def outcome(
    df: pd.DataFrame,
    final_state: np.ndarray,
    goal: Sequence[float],
    success: SuccessConfig = DEFAULT_SUCCESS,
    error: str | None = None,
    no_route: str | None = None,
) -> str:
    """The episode's outcome (see the module docstring) from its per-step table and final state."""
    if no_route:
        return "no-route"
    if error:
        return "error"
    if len(df) and float(df["clearance"].min()) < 0:
        return "collision"
    final_speed = float(np.linalg.norm(final_state[6:12]))
    resumed = len(df) and "transition" in df and (df["transition"].astype(str) == "hold->nominal").any()
    # a flight whose abort resumed its mission and that does not end in an abort is judged as a flight
    ends_aborting = len(df) and df["mode"].iloc[-1] in ("abort", "hold")
    if len(df) and df["mode"].isin(["abort", "hold"]).any() and not (resumed and not ends_aborting):
        failed = "abort_status" in df and df["abort_status"].astype(str).str.startswith("error").any()
        late = abort_speeds(df) > REST_SPEED  # the strict abort: at rest within its horizon, every time
        return "abort-triggered" if final_speed <= REST_SPEED and not failed and not late.any() else "abort-failed"
    if at_goal(final_state, goal, success):
        return "success"
    if len(df) and df["status"].iloc[-1] == "infeasible":
        return "infeasible-stop"
    return "timeout"


def episode_metrics(
    df: pd.DataFrame,
    final_state: np.ndarray,
    goal: Sequence[float],
    q: Sequence[float],
    ts: float,
    success: SuccessConfig = DEFAULT_SUCCESS,
    error: str | None = None,
    no_route: str | None = None,
    *,
    terminal: str = "none",
    terminal_tol: float = 0.02,
    input_weight: float = 1.0,
    u_max: float = 1.0,
    cost_steps: int | None = None,
    cost_q: Sequence[float] | None = None,
    hold_cost: bool = False,
) -> dict:
    """One row of the episodes table from the per-step table ``df`` and the final state.

    ``no_route``: the planner's reason when it concluded that no route exists (outcome ``no-route``).
    Optimality columns: ``speed_mean_ms`` (mean ||v|| until the goal is reached, or over the flight),
    ``speed_max_ms``, ``terminal_active_share`` (:func:`terminal_active_share` for the ``terminal`` kind), and
    ``cost_J``: the closed-loop cost (:func:`vk.control.oracle.closed_loop_cost`, the MPC's stage cost
    with Q = diag(``cost_q``, default q), R = input_weight I on u / u_max, reference the goal at rest) over the first
    ``cost_steps`` steps (the same window for every variant of a layout; NaN when fewer were flown).
    """
    goal = np.asarray(goal, dtype=float)
    x_ref = np.zeros(12)
    x_ref[:3] = goal
    X = df[STATE_COLUMNS].to_numpy() if len(df) else np.zeros((0, 12))
    Xall = np.vstack([X, final_state[None]])
    err = np.linalg.norm(Xall[:, :3] - goal, axis=1)
    spd = np.linalg.norm(Xall[:, 6:12], axis=1)
    near = np.flatnonzero(at_goal(Xall, goal, success))
    solve = df.loc[df["mode"].isin(_SOLVED), "solve_ms"].to_numpy() if len(df) else np.zeros(0)
    solve = solve[np.isfinite(solve)]
    streak = best = 0
    for s in df["status"] if len(df) else []:
        streak = streak + 1 if s == "infeasible" else 0
        best = max(best, streak)
    aborted = bool(len(df) and df["mode"].isin(["abort", "hold"]).any())
    result = outcome(df, final_state, goal, success, error, no_route)

    def stat(f, default=float("nan")):
        return float(f(solve)) if solve.size else default

    speed = np.linalg.norm(X[:, 6:9], axis=1) if len(X) else np.zeros(0)
    moving = speed[: near[0]] if near.size and near[0] > 0 else speed

    return {
        "outcome": result,
        "reason": error or no_route or "",
        "success": result == "success",
        "collision": result == "collision",
        "min_clearance_m": float(df["clearance"].min()) if len(df) else float("nan"),
        "time_to_goal_s": float(near[0] * ts) if near.size else float("nan"),
        "path_length_m": float(np.linalg.norm(np.diff(Xall[:, :3], axis=0), axis=1).sum()),
        "tracking_cost": float(np.sum(((X - x_ref) ** 2) @ np.asarray(q, dtype=float)) * ts),
        "infeasible_steps": int((df["status"] == "infeasible").sum()) if len(df) else 0,
        "max_consecutive_infeasible": int(best),
        "abort_triggered": aborted,
        "abort_completed_at_rest": bool(aborted and result == "abort-triggered"),
        "final_position_error_m": float(err[-1]),
        "final_speed": float(spd[-1]),
        "steps": len(df),
        "tracking_error_max_m": _nanmax(df, "tracking_error"),
        "speed_mean_ms": float(moving.mean()) if moving.size else float("nan"),
        "speed_max_ms": float(speed.max()) if speed.size else float("nan"),
        "terminal_active_share": terminal_active_share(df, terminal, terminal_tol, success),
        **_cost(
            df,
            x_ref,
            q if cost_q is None else cost_q,
            input_weight,
            u_max,
            ts,
            cost_steps,
            hold_cost and result == "success",
        ),
        "solve_ms_mean": stat(np.mean),
        "solve_ms_p50": stat(np.median),
        "solve_ms_p99": stat(lambda a: np.percentile(a, 99)),
        "solve_ms_max": stat(np.max),
        **deadline_metrics(df, ts),
    }


def _nanmax(df: pd.DataFrame, column: str) -> float:
    """The largest finite value of a per-step column (NaN when it has none, or the table lacks it)."""
    if not len(df) or column not in df:
        return float("nan")
    v = pd.to_numeric(df[column], errors="coerce").to_numpy(dtype=float)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else float("nan")


def terminal_active_share(df: pd.DataFrame, terminal: str, tol: float, success: SuccessConfig) -> float:
    """The share of the steps with an MPC solve of their own (mode ``nominal``) at which the terminal
    constraint binds: for a kernel-type terminal (``kernel``, ``soft``, ``receding``) the plan's kernel
    margin (1 - alpha) phi - ||nu|| is at most ``tol`` m/s; for ``equilibrium`` (nu_N = 0) the vehicle is
    moving (twist norm above the success speed), so the rest at N is what the constraint asks; NaN for
    ``none`` or without such steps."""
    if terminal == "none" or not len(df) or "terminal_margin" not in df:
        return float("nan")
    rows = df[df["mode"] == "nominal"] if "mode" in df else df
    if not len(rows):
        return float("nan")
    if terminal == "equilibrium":
        twist = np.linalg.norm(rows[STATE_COLUMNS[6:12]].to_numpy(dtype=float), axis=1)
        return float((twist > success.speed).mean())
    margin = rows["terminal_margin"].to_numpy(dtype=float)
    return float((np.isfinite(margin) & (margin <= tol)).mean())


def _cost(df: pd.DataFrame, x_ref: np.ndarray, q, input_weight: float, u_max: float, ts: float, steps,
          hold: bool = False) -> dict:  # fmt: skip
    """``cost_J`` over the first ``steps`` steps (all without a window), NaN when fewer were flown, unless
    ``hold``: a flight that stopped once settled at its goal has its last step's cost for each step left."""
    from vk.control.oracle import closed_loop_cost

    k = len(df) if steps is None else int(steps)
    inputs = [f"u_{j}" for j in range(6)]
    if not len(df) or k <= 0 or not set(inputs) <= set(df.columns) or (len(df) < k and not hold):
        return {"cost_J": float("nan"), "cost_steps": k}
    X = df[STATE_COLUMNS].to_numpy(dtype=float)[:k]
    U = df[inputs].to_numpy(dtype=float)[:k]
    J = float(closed_loop_cost(X, U, x_ref, q, input_weight, u_max, ts))
    if len(X) < k:
        J += (k - len(X)) * float(closed_loop_cost(X[-1:], U[-1:], x_ref, q, input_weight, u_max, ts))
    return {"cost_J": J, "cost_steps": k}


def _rates(rows: pd.DataFrame) -> dict:
    n = len(rows)
    out = {}
    for name in OUTCOMES:
        k = int((rows["outcome"] == name).sum())
        lo, hi = wilson(k, n)
        out[name] = {"count": k, "rate": k / n if n else 0.0, "ci95": [lo, hi]}
    return out


def aggregate(episodes: pd.DataFrame) -> dict:
    """Outcome counts, rates and Wilson intervals per variant and per (variant, family); clearance, solve time."""
    variants, by_family = {}, {}
    for variant, rows in episodes.groupby("variant", sort=False):
        clr = rows["min_clearance_m"].to_numpy(dtype=float)
        clr = clr[np.isfinite(clr)]
        ttg = rows["time_to_goal_s"].to_numpy(dtype=float)
        ttg = ttg[np.isfinite(ttg)]
        routed = rows[rows["outcome"] != "no-route"]
        k_ok = int((routed["outcome"] == "success").sum())
        variants[variant] = {
            "n": len(rows),
            "outcomes": _rates(rows),
            # success among the episodes that have a route (all of them without route guidance)
            "with_route": {
                "n": len(routed),
                "success": k_ok,
                "success_rate": k_ok / len(routed) if len(routed) else 0.0,
            },
            "min_clearance_m": {
                "min": float(clr.min()) if clr.size else float("nan"),
                "p5": float(np.percentile(clr, 5)) if clr.size else float("nan"),
                "median": float(np.median(clr)) if clr.size else float("nan"),
            },
            "solve_ms": {
                "median": float(np.nanmedian(rows["solve_ms_p50"]))
                if rows["solve_ms_p50"].notna().any()
                else float("nan"),
                "p99": float(np.nanmax(rows["solve_ms_p99"])) if rows["solve_ms_p99"].notna().any() else float("nan"),
                "max": float(np.nanmax(rows["solve_ms_max"])) if rows["solve_ms_max"].notna().any() else float("nan"),
            },
            "time_to_goal_s_median": float(np.median(ttg)) if ttg.size else float("nan"),
        }
        if "deadline_misses" in rows:  # a table without the deadline columns reports no deadline entry
            misses = int(rows["deadline_misses"].fillna(0).sum())
            steps = int(rows["steps"].fillna(0).sum()) if "steps" in rows else 0
            over = rows["max_overrun_ms"].to_numpy(dtype=float)
            over = over[np.isfinite(over)]
            variants[variant]["deadline"] = {
                "misses": misses,
                "steps": steps,
                "share": misses / steps if steps else 0.0,
                "max_overrun_ms": float(over.max()) if over.size else 0.0,
                "late_steps": int(rows["late_steps"].fillna(0).sum()) if "late_steps" in rows else 0,
            }
        by_family[variant] = {
            family: {"n": len(fam), "outcomes": _rates(fam)} for family, fam in rows.groupby("family", sort=True)
        }
    return {"variants": variants, "by_family": by_family}
