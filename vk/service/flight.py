"""One closed-loop flight (paper Sec. V): build the controller, fly, write the results.

``run_flight`` writes into a fresh folder:

* ``trajectory.parquet``: one row per control step (state before it, applied input, the box,
  the supervisor's mode / counter / transition, solver status, reason and time);
* ``summary.json``: target reached (by the scenario's ``success`` criterion, stated as
  ``success_criterion``), final error, clearance, collisions, infeasible steps, abort,
  solve-time statistics (ms), the configs and the kernel's provenance;
* ``snapshots.png`` (Fig. 3), ``tracking.png`` (Fig. 4), ``solve_times.png``.

With route guidance (``mpc.guidance.kind: route``, :mod:`vk.control.guidance`) also ``route.json``
(the planned route(s): points, length, planner, plan time, found, reason), the trajectory's
``ref_x/y/z`` (the reference position), ``guidance_ms`` and ``replanned`` columns, the summary's
``guidance`` block (planning count and total ms, guidance ms per step, the duration flown and the
``route_budget_s`` an evaluation episode would get) and the
route drawn in the figures.  When the planner concludes that no route exists, the flight is not
flown: the summary's ``outcome`` is ``no-route`` (no trajectory, no figures).

Everything that can fail on bad input (the kernel reference, the controller, the plant) is
built before the output folder is created: a flight that cannot start leaves no folder.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from vk.config import MpcConfig, PlantConfig, ScenarioConfig, SuccessConfig
from vk.config.mpc import GuidanceConfig
from vk.config.override import override
from vk.config.platform import PlatformConfig
from vk.control.guidance import RouteGuidance, no_route_proven, plan_guided_route, route_budget
from vk.control.mpc import MpcController
from vk.control.terminal import uses_kernel
from vk.files import atomic_path, atomic_write_text
from vk.geometry.boxes import ObstacleSet
from vk.geometry.route import Route
from vk.service.controller import Controller, build_controller
from vk.simulation import Plant, StepRecord, fly, trajectory_frame
from vk.simulation.metrics import DEFAULT_SUCCESS, at_goal, deadline_metrics, describe_success

__all__ = [
    "FLIGHT_FILES",
    "flight_controller",
    "guidance_columns",
    "guidance_summary",
    "plan_layout_route",
    "route_json",
    "run_flight",
    "summarize",
    "trajectory_frame",
    "with_guidance",
]

FLIGHT_FILES = ("trajectory.parquet", "summary.json", "snapshots.png", "tracking.png", "solve_times.png")


def with_terminal(cfg: MpcConfig, terminal: str | None, model: str | None = None) -> MpcConfig:
    """``cfg`` with the terminal kind (``kernel``, ``equilibrium``, ``none``, ``soft``, ``receding``) and/or
    kernel reference replaced (None: keep); validated, so an unknown kind is an error here."""
    changes = {f"terminal.{k}": v for k, v in (("kind", terminal), ("model", model)) if v is not None}
    return override(cfg, changes)


def with_guidance(cfg: MpcConfig, kind: str | None) -> MpcConfig:
    """``cfg`` with ``guidance.kind`` replaced (None: keep)."""
    if kind is None or kind == cfg.guidance.kind:
        return cfg
    return override(cfg, {"guidance.kind": kind})


def plan_layout_route(
    layout,
    platform: PlatformConfig,
    mpc: str | MpcConfig = "paper",
    guidance: GuidanceConfig | None = None,
    shape: str | None = None,
) -> Route:
    """The route that route guidance would fly for ``layout`` (a :class:`vk.geometry.layouts.Layout`):
    the platform's safety radius r, ``guidance`` (default: the MPC config's), the MPC's box margin,
    ``shape``: the box's (default: :class:`vk.config.scenario.BoxConfig`'s)."""
    from vk.config import load_mpc

    cfg = load_mpc(mpc) if isinstance(mpc, str) else mpc
    g = guidance or cfg.guidance
    if shape is None:
        from vk.config.scenario import BoxConfig

        shape = BoxConfig().shape
    r = platform.safety_radius
    return plan_guided_route(layout.obstacle_set(), layout.start, layout.goal, r, cfg.box_margin, g, shape=shape)


def route_json(guidance: RouteGuidance) -> dict:
    """The planned route(s) of a guided flight, for ``route.json`` (the route flown last, every plan)."""
    r = guidance.route
    return {
        "goal": [float(v) for v in guidance.goal[:3]],
        "route": None
        if r is None
        else {"points": r.points.tolist(), "length": r.length, "planner": r.planner, "found": r.found},
        "plans": [p.__dict__ | {"length": p.length if np.isfinite(p.length) else None} for p in guidance.plans],
    }


def guidance_columns(df: pd.DataFrame, guidance: RouteGuidance) -> pd.DataFrame:
    """The trajectory table with the guidance's per-step reference, time (ms) and replanning flag."""
    log = guidance.log[: len(df)]
    ref = np.array([e["ref"] for e in log]).reshape(-1, 3)
    pad = len(df) - len(log)
    df = df.copy()
    for a, ax in enumerate("xyz"):
        df[f"ref_{ax}"] = np.concatenate([ref[:, a], np.full(pad, np.nan)])
    df["guidance_ms"] = np.concatenate([[e["guidance_ms"] for e in log], np.full(pad, np.nan)])
    df["replanned"] = np.concatenate([[e["replanned"] for e in log], np.zeros(pad, bool)]).astype(bool)
    return df


def guidance_summary(guidance: RouteGuidance | None, budget_s: float) -> dict:
    """Planning count and total ms, guidance ms per step (median, p99, max), route length, time budget."""
    if guidance is None:
        return {"kind": "none", "budget_s": budget_s}
    ms = np.array([e["guidance_ms"] for e in guidance.log], dtype=float)
    r = guidance.route
    return {
        "kind": "route",
        "planner": guidance.cfg.route.planner,
        "route_found": bool(r is not None and r.found),
        "route_length_m": float(r.length) if r is not None and r.found else None,
        "plans": guidance.plan_count,
        "replans": max(0, guidance.plan_count - 1),
        "plan_ms_total": guidance.plan_ms_total,
        "guidance_ms": _stats(ms),
        "budget_s": budget_s,
    }


def flight_controller(
    scenario: ScenarioConfig,
    cfg: MpcConfig,
    tracking_uri: str | None = None,
    wrap_mpc: Callable[[MpcController], object] | None = None,
) -> tuple[Controller, object]:
    """(controller, kernel or None): :func:`vk.service.controller.build_controller` for the scenario's platform,
    box and target, with the kernel ``cfg.terminal.model`` names when the terminal set uses one.

    ``wrap_mpc``: see :func:`~vk.service.controller.build_controller` (a seam for tests).
    """
    kernel = None
    if uses_kernel(cfg.terminal.kind):
        from vk.service.models import load_kernel

        kernel = load_kernel(cfg.terminal.model, tracking_uri)
    controller = build_controller(cfg, scenario.platform, scenario.box, np.array(scenario.target), kernel,
                                  wrap_mpc=wrap_mpc)  # fmt: skip
    return controller, kernel


def _stats(ms: np.ndarray) -> dict:
    ms = ms[np.isfinite(ms)]
    if not ms.size:
        return {}
    return {
        "n": int(ms.size),
        "mean": float(ms.mean()),
        "median": float(np.median(ms)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
        "min": float(ms.min()),
    }


def summarize(
    df: pd.DataFrame,
    final_state: np.ndarray,
    target: np.ndarray,
    prepare_ms: float = float("nan"),
    success: SuccessConfig = DEFAULT_SUCCESS,
    ts: float | None = None,
) -> dict:
    """Outcome of a flight: target reached (:func:`vk.simulation.metrics.at_goal` with ``success``, which is
    stated in the summary as ``success_criterion``), clearance, infeasibility, abort, solve times (ms);
    with the sampling period ``ts`` (s), also ``deadline_misses`` and ``max_overrun_ms``
    (:func:`vk.simulation.metrics.deadline_metrics`)."""
    err = float(np.linalg.norm(final_state[:3] - target[:3]))
    speed = float(np.linalg.norm(final_state[6:12]))
    solved = df[df["mode"].isin(["nominal", "backup", "no_plan", "unsupervised"])]
    out = {
        "reached_target": at_goal(final_state, target, success),
        "success_criterion": success.model_dump(mode="json"),
        "final_position_error_m": err,
        "final_speed": speed,
        "final_state": [float(v) for v in final_state],
        "min_clearance_m": float(df["clearance"].min()),
        "collisions": int((df["clearance"] < 0).sum()),
        "infeasible_steps": int((df["status"] == "infeasible").sum()),
        "max_counter": int(df["counter"].max()),
        "abort_triggered": bool((df["mode"] == "abort").any()),
        "steps": len(df),
        # the cold start (init_iterations from hover) runs before the loop, as before take-off
        "prepare_ms": float(prepare_ms),
        "solve_time_ms": _stats(solved["solve_ms"].to_numpy()),
    }
    if ts is not None:
        out.update(deadline_metrics(df, ts))
    return out


def _progress(total: int, every: int = 25) -> Callable[[int, StepRecord], None]:
    t0 = time.perf_counter()

    def show(k: int, rec: StepRecord) -> None:
        if (k + 1) % every and k + 1 != total:
            return
        el = time.perf_counter() - t0
        rate = (k + 1) / el
        print(
            f"  t = {rec.t:5.2f} s  step {k + 1}/{total}  {rate:6.1f} steps/s"
            f"  ETA {(total - k - 1) / rate:5.1f} s"
            f"  mode {rec.info.mode}  clearance {rec.clearance:.3f} m",
            file=sys.stderr,
            flush=True,
        )

    return show


def run_flight(
    scenario: ScenarioConfig,
    cfg: MpcConfig,
    plant_cfg: PlantConfig,
    out_dir: str | Path,
    *,
    figures: bool = True,
    progress: bool = True,
    tracking_uri: str | None = None,
    wrap_mpc: Callable[[MpcController], object] | None = None,
) -> dict:
    """Fly the scenario with the MPC + safe abort; write trajectory, summary and figures to ``out_dir``.

    The kernel, the controller and the plant are built (and can fail) before ``out_dir`` is created.
    ``wrap_mpc``: see :func:`vk.service.controller.build_controller` (a seam for tests, e.g. forced infeasible
    steps).
    """
    if scenario.duration < cfg.ts:
        raise ValueError(f"scenario.duration: {scenario.duration:g} s is shorter than one control step (mpc.ts = "
                         f"{cfg.ts:g} s): nothing would be flown")  # fmt: skip
    out = Path(out_dir)
    if (out / "summary.json").exists() or (out / "trajectory.parquet").exists():
        raise FileExistsError(f"{out} already holds a flight (summary.json); choose another --out")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a folder; choose another --out")
    t_build = time.perf_counter()
    controller, kernel = flight_controller(scenario, cfg, tracking_uri, wrap_mpc)
    build_s = time.perf_counter() - t_build
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x0 = np.zeros(12)
    x0[:3] = scenario.start
    plant = Plant(scenario.platform, plant_cfg, cfg.ts, x0)
    guidance = controller.guidance
    duration = scenario.duration  # a flight flies its scenario's duration (an episode's budget scales)
    if guidance is not None:
        route = guidance.plan(x0, obstacles)
        if no_route_proven(route):
            return _no_route_flight(scenario, cfg, plant_cfg, out, guidance, build_s)
    out.mkdir(parents=True, exist_ok=True)  # only now: nothing above left a folder behind when it failed
    steps = round(duration / cfg.ts)
    episode = fly(
        controller.outer,
        plant,
        obstacles,
        steps,
        radius=scenario.platform.safety_radius,
        on_step=_progress(steps) if progress else None,
    )
    df = episode.to_frame()
    if guidance is not None:
        df = guidance_columns(df, guidance)
    target = np.zeros(12)
    target[:6] = scenario.target
    summary = {
        "scenario": scenario.name,
        "terminal": cfg.terminal.kind,
        "alpha": cfg.terminal.alpha,
        "plant": plant_cfg.name,
        **summarize(df, episode.final_state, target, episode.prepare_ms, scenario.success, cfg.ts),
        "wall_s": episode.wall_s,
        "build_s": build_s,
        "kernel": None if kernel is None else {"name": kernel.meta.get("name"), "metrics": kernel.meta.get("metrics")},
        "config": {"mpc": cfg.model_dump(), "plant": plant_cfg.model_dump(), "scenario": scenario.model_dump()},
    }
    route_points = None
    if guidance is not None:
        summary["outcome"] = "success" if summary["reached_target"] else "not-reached"
        summary["guidance"] = guidance_summary(guidance, duration)
        summary["guidance"]["route_budget_s"] = route_budget(duration, guidance.route, cfg.guidance)
        atomic_write_text(out / "route.json", json.dumps(route_json(guidance), indent=2, default=str) + "\n")
        route_points = None if guidance.route is None else guidance.route.points
    with atomic_path(out / "trajectory.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    if figures:
        from vk.service.flight_plots import write_flight_figures

        write_flight_figures(
            df,
            obstacles,
            scenario.platform.safety_radius,
            scenario.target,
            out,
            route=route_points,
        )
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    summary["out_dir"] = str(out)
    return summary


def _no_route_flight(scenario, cfg, plant_cfg, out: Path, guidance: RouteGuidance, build_s: float) -> dict:
    """The summary of a flight that is not flown: the planner concluded that no route exists."""
    out.mkdir(parents=True, exist_ok=True)
    reason = guidance.plans[-1].reason
    summary = {
        "scenario": scenario.name,
        "terminal": cfg.terminal.kind,
        "alpha": cfg.terminal.alpha,
        "plant": plant_cfg.name,
        "outcome": "no-route",
        "reached_target": False,
        "no_route_reason": reason,
        "success_criterion": scenario.success.model_dump(mode="json"),
        "steps": 0,
        "solve_time_ms": {},
        "deadline_misses": 0,
        "late_steps": 0,
        "max_overrun_ms": 0.0,
        "guidance": guidance_summary(guidance, scenario.duration),
        "build_s": build_s,
        "config": {"mpc": cfg.model_dump(), "plant": plant_cfg.model_dump(), "scenario": scenario.model_dump()},
    }
    atomic_write_text(out / "route.json", json.dumps(route_json(guidance), indent=2, default=str) + "\n")
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    summary["out_dir"] = str(out)
    return summary


def format_flight(summary: dict) -> str:
    """A few lines for the terminal."""
    if summary.get("outcome") == "no-route":
        return f"flight '{summary['scenario']}': no-route ({summary['no_route_reason']}); not flown"
    st = summary["solve_time_ms"]
    criterion = describe_success(SuccessConfig.model_validate(summary["success_criterion"]))
    lines = [
        f"flight '{summary['scenario']}' (terminal {summary['terminal']}, plant {summary['plant']}): "
        f"{'reached the target' if summary['reached_target'] else 'did NOT reach the target'} "
        f"(success: {criterion}), final error "
        f"{summary['final_position_error_m']:.4f} m, final speed {summary['final_speed']:.4f}",
        f"min clearance of the r-sphere {summary['min_clearance_m']:.4f} m, collisions {summary['collisions']}, "
        f"infeasible steps {summary['infeasible_steps']}, abort triggered {summary['abort_triggered']}",
    ]
    if st:
        lines.append(
            f"MPC step ({st['n']} steps): mean {st['mean']:.2f} ms, median {st['median']:.2f}, "
            f"p99 {st['p99']:.2f}, max {st['max']:.2f}, min {st['min']:.2f}; "
            f"cold start before the loop {summary['prepare_ms']:.0f} ms"
        )
    g = summary.get("guidance")
    if g and g.get("kind") == "route":
        gm = g["guidance_ms"] or {"median": float("nan"), "max": float("nan")}
        lines.append(
            f"route guidance ({g['planner']}): route {g['route_length_m'] or float('nan'):.2f} m, "
            f"{g['plans']} plan(s) in {g['plan_ms_total']:.0f} ms, guidance per step median {gm['median']:.3f} ms "
            f"(max {gm['max']:.3f}), time budget {g['budget_s']:.1f} s"
        )
    if "out_dir" in summary:
        lines.append(f"wrote {summary['out_dir']}/trajectory.parquet, summary.json, snapshots.png, tracking.png")
    return "\n".join(lines)
