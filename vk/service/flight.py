"""One closed-loop flight (paper Sec. V): build the controller, fly, write the results.

``run_flight`` writes into a fresh folder:

* ``trajectory.parquet``: one row per control step (state before it, applied input, the box,
  the supervisor's mode / counter / transition, solver status, reason and time);
* ``summary.json``: target reached (by the scenario's ``success`` criterion, stated as
  ``success_criterion``), final error, clearance, collisions, infeasible steps, abort,
  solve-time statistics (ms), the configs and the kernel's provenance;
* ``snapshots.png`` (Fig. 3), ``tracking.png`` (Fig. 4), ``solve_times.png``.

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
from vk.control.abort import SafeAbort
from vk.control.mpc import MpcController
from vk.files import atomic_path, atomic_write_text
from vk.geometry.boxes import ObstacleSet
from vk.simulation import Plant, StepRecord, fly, trajectory_frame
from vk.simulation.metrics import DEFAULT_SUCCESS, at_goal, describe_success

__all__ = [
    "FLIGHT_FILES",
    "build_controller",
    "run_flight",
    "summarize",
    "trajectory_frame",
]

FLIGHT_FILES = ("trajectory.parquet", "summary.json", "snapshots.png", "tracking.png", "solve_times.png")


def with_terminal(cfg: MpcConfig, terminal: str | None, model: str | None = None) -> MpcConfig:
    """``cfg`` with the terminal kind and/or kernel reference replaced (None: keep)."""
    update = {}
    if terminal is not None:
        update["kind"] = terminal
    if model is not None:
        update["model"] = model
    return cfg.model_copy(update={"terminal": cfg.terminal.model_copy(update=update)}) if update else cfg


def build_controller(
    scenario: ScenarioConfig,
    cfg: MpcConfig,
    tracking_uri: str | None = None,
    wrap_mpc: Callable[[MpcController], object] | None = None,
):
    """(supervisor, kernel or None): the MPC for the scenario's target inside the abort supervisor.

    ``wrap_mpc(mpc)``, when given, returns what the supervisor gets instead of the MPC (an object
    with the MPC's public interface, e.g. a fault-injecting test double).
    """
    kernel = None
    if cfg.terminal.kind == "kernel":
        from vk.service.models import load_kernel

        kernel = load_kernel(cfg.terminal.model, tracking_uri)
    mpc = MpcController(cfg, scenario.platform, np.array(scenario.target), scenario.box, kernel)
    return SafeAbort(mpc if wrap_mpc is None else wrap_mpc(mpc), cfg.abort), kernel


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
) -> dict:
    """Outcome of a flight: target reached (:func:`vk.simulation.metrics.at_goal` with ``success``, which is
    stated in the summary as ``success_criterion``), clearance, infeasibility, abort, solve times (ms)."""
    err = float(np.linalg.norm(final_state[:3] - target[:3]))
    speed = float(np.linalg.norm(final_state[6:12]))
    solved = df[df["mode"].isin(["nominal", "backup", "no_plan", "unsupervised"])]
    return {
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
    ``wrap_mpc``: see :func:`build_controller` (a seam for tests, e.g. forced infeasible steps).
    """
    out = Path(out_dir)
    if (out / "summary.json").exists() or (out / "trajectory.parquet").exists():
        raise FileExistsError(f"{out} already holds a flight (summary.json); choose another --out")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a folder; choose another --out")
    t_build = time.perf_counter()
    supervisor, kernel = build_controller(scenario, cfg, tracking_uri, wrap_mpc)
    build_s = time.perf_counter() - t_build
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x0 = np.zeros(12)
    x0[:3] = scenario.start
    plant = Plant(scenario.platform, plant_cfg, cfg.ts, x0)
    out.mkdir(parents=True, exist_ok=True)  # only now: nothing above left a folder behind when it failed
    steps = round(scenario.duration / cfg.ts)
    episode = fly(
        supervisor,
        plant,
        obstacles,
        steps,
        radius=scenario.platform.safety_radius,
        on_step=_progress(steps) if progress else None,
    )
    df = episode.to_frame()
    target = np.zeros(12)
    target[:6] = scenario.target
    summary = {
        "scenario": scenario.name,
        "terminal": cfg.terminal.kind,
        "alpha": cfg.terminal.alpha,
        "plant": plant_cfg.name,
        **summarize(df, episode.final_state, target, episode.prepare_ms, scenario.success),
        "wall_s": episode.wall_s,
        "build_s": build_s,
        "kernel": None if kernel is None else {"name": kernel.meta.get("name"), "metrics": kernel.meta.get("metrics")},
        "config": {"mpc": cfg.model_dump(), "plant": plant_cfg.model_dump(), "scenario": scenario.model_dump()},
    }
    with atomic_path(out / "trajectory.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    if figures:
        from vk.service.flight_plots import write_flight_figures

        write_flight_figures(df, obstacles, scenario.platform.safety_radius, scenario.target, out)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    summary["out_dir"] = str(out)
    return summary


def format_flight(summary: dict) -> str:
    """A few lines for the terminal."""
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
    if "out_dir" in summary:
        lines.append(f"wrote {summary['out_dir']}/trajectory.parquet, summary.json, snapshots.png, tracking.png")
    return "\n".join(lines)
