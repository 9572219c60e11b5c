"""Flying evaluation episodes: :class:`EpisodeRunner` (one process's controllers, plants and episodes) and
:func:`fly_layout` (one episode from Python, no Ray, nothing written).

An episode plans first when its variant has route guidance (its time budget grows with the route; an
unreachable goal is outcome ``no-route``, not flown), flies with a :class:`vk.simulation.sensing.Sensor` when
its variant has ``sensing``, and is one row of the episodes table plus its per-step table.  Moving obstacles
(issue 26): a cell of the ``obstacle_speeds`` axis flies its layout with the obstacles at its speed
(:func:`flown_layout`); the row has ``obstacle_speed`` (NaN without the axis), ``moving_obstacles`` and
``max_obstacle_speed``, and the per-step table's ``t`` with the layout places every obstacle at every step.
An episode that raises is outcome ``error`` with its reason, never the end of the batch.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Collection

import numpy as np
import pandas as pd

from vk.config import EvalConfig, load_mpc, load_plant
from vk.control.abort import SafeAbort
from vk.control.terminal import uses_kernel
from vk.files import json_default
from vk.geometry.layouts import Layout, at_obstacle_speed
from vk.service.cells import cell_mpc_config, episode_id, eval_cells
from vk.service.controller import Controller, build_controller
from vk.simulation.metrics import episode_metrics

__all__ = ["COVERED_TERMINALS", "EpisodeRunner", "InjectedFault", "flown_layout", "fly_layout", "guarantee_covers"]

_EMPTY_STEPS = ["step", "t", "clearance", "mode", "status", "solve_ms"]  # an episode that failed before its first step


class InjectedFault(FloatingPointError):
    """The failure :class:`EpisodeRunner` raises in the episodes it is told to fail (``faults``)."""


class EpisodeRunner:
    """Flies episodes of one evaluation config; controllers built once per variant and reused.

    ``faults``: episode ids that fail with :class:`InjectedFault` before their first step
    (a seam for tests of the error path: recorded as outcome ``error``, the batch goes on).
    """

    def __init__(self, cfg: EvalConfig, kernel=None, faults: Collection[str] = ()):
        self.cfg, self.kernel = cfg, kernel
        self.faults = frozenset(faults)
        self._mpc_cfgs: dict[str, object] = {}
        self._controllers: dict[str, Controller] = {}
        self._plants: dict[tuple[str, float], object] = {}
        self._cells = {v.name: (v, n) for v, n in eval_cells(cfg)}
        # J is measured with the evaluation's MPC cost for every variant (not a variant's scaled weights)
        self.cost_cfg = load_mpc(cfg.mpc)

    def cell(self, name: str):
        """The variant of the cell ``name`` (a variant's name, or ``<variant>@N<N>`` with ``horizons``)."""
        return self._cells[name][0]

    def mpc_config(self, variant):
        """The variant's MPC config (:func:`vk.service.cells.cell_mpc_config` at its cell's horizon N)."""
        if variant.name not in self._mpc_cfgs:
            n = self._cells.get(variant.name, (None, None))[1]
            self._mpc_cfgs[variant.name] = cell_mpc_config(self.cfg, variant, n)
        return self._mpc_cfgs[variant.name]

    def _controller(self, variant) -> Controller:
        # cells that differ only in their sensing range share one controller (re-targeted per episode)
        mpc_cfg = self.mpc_config(variant)
        key = mpc_cfg.model_dump_json()
        if key not in self._controllers:
            kernel = self.kernel if uses_kernel(variant.terminal) else None
            self._controllers[key] = build_controller(mpc_cfg, self.cfg.platform, self.cfg.box, np.zeros(6), kernel)
        return self._controllers[key]

    def _plant(self, name: str, ts: float):
        from vk.simulation.plant import Plant

        if (name, ts) not in self._plants:
            self._plants[name, ts] = Plant(self.cfg.platform, load_plant(name), ts, np.zeros(12))
        return self._plants[name, ts]

    def row(
        self,
        layout: Layout,
        variant,
        seed: int,
        records: list,
        final,
        error: str | None,
        t0: float,
        guidance=None,
        budget_s: float | None = None,
        cost_s: float | None = None,
    ):
        """(episodes-table row, per-step table) of a flown (or failed) episode (``records``: its StepRecords;
        ``guidance``: its :class:`~vk.control.guidance.RouteGuidance`, for the route columns)."""
        from vk.simulation.loop import trajectory_frame

        mpc_cfg, s = self.mpc_config(variant), self.cfg.success
        df = trajectory_frame(records) if records else pd.DataFrame(columns=_EMPTY_STEPS)
        no_route = None
        if guidance is not None and guidance.plans and guidance.plans[0].no_route and not records and not error:
            no_route = guidance.plans[0].reason
        if guidance is not None and records:
            from vk.service.flight import guidance_columns

            df = guidance_columns(df, guidance)
        row = {
            "episode_id": episode_id(layout, variant.name),
            "layout": layout.name,
            "family": layout.family or "custom",
            "variant": variant.name,
            "terminal": variant.terminal,
            "abort": variant.abort,
            "plant": variant.plant,
            "horizon": mpc_cfg.horizon,
            "sensing_range": float(variant.sensing.range) if variant.sensing is not None else float("nan"),
            "position_weight": float(variant.position_weight),
            "obstacles": len(layout.obstacles),
            "obstacle_speed": _obstacle_speed(variant),
            "moving_obstacles": sum(ob.moving for ob in layout.obstacles),
            "max_obstacle_speed": layout.obstacle_set(walls=False).max_speed if layout.moving else 0.0,
            "sensed_obstacles": len(layout.obstacles) if variant.sensing is None else 0,
            "reachable": layout.reachable,
            "seed": seed,
            "speed": _requested_speed(variant, mpc_cfg),
            **episode_metrics(
                df,
                final,
                layout.goal,
                mpc_cfg.q,
                mpc_cfg.ts,
                s,
                error,
                no_route,
                terminal=variant.terminal,
                terminal_tol=mpc_cfg.feasibility.terminal_tol,
                input_weight=self.cost_cfg.input_weight,
                u_max=self.cfg.platform.u_max,
                cost_q=self.cost_cfg.q,
                cost_steps=round((cost_s if cost_s is not None else self.cfg.duration) / mpc_cfg.ts),
                hold_cost=self.cfg.stop_settled is not None,
            ),
            "guidance": mpc_cfg.guidance.kind,
            "budget_s": float(budget_s if budget_s is not None else self.cfg.duration),
            **_route_fields(guidance),
            "wall_s": time.perf_counter() - t0,
        }
        row["resume"] = bool(mpc_cfg.abort.resume)
        row["predict"] = mpc_cfg.moving.predict
        row["covered"] = guarantee_covers(row, variant, mpc_cfg)
        df.insert(0, "episode_id", row["episode_id"])
        return row, df

    def run(self, layout: Layout, variant, seed: int) -> tuple[dict, pd.DataFrame]:
        """One episode: (episodes-table row, per-step table)."""
        from vk.simulation.loop import StepRecord
        from vk.simulation.sensing import Sensor

        t0 = time.perf_counter()
        goal = np.array(layout.goal, dtype=float)
        records: list[StepRecord] = []
        error, final, trace, guidance, budget = None, np.zeros(12), None, None, self.cfg.duration
        cost_budget = budget
        sensor: Sensor | None = None
        controller: Controller | None = None
        try:
            eid = episode_id(layout, variant.name)
            if eid in self.faults:
                raise InjectedFault(f"injected failure (episode {eid} is in the runner's faults)")
            layout = flown_layout(layout, variant)  # a cell of the obstacle_speeds axis: its obstacles at its speed
            controller = self._controller(variant)
            obstacles = layout.obstacle_set()
            x0 = np.zeros(12)
            x0[:3] = layout.start
            if variant.sensing is not None:  # the controller gets the obstacles sensed so far (a map)
                sensor = Sensor(obstacles, variant.sensing.range, self.cfg.box.half_width)
            known = obstacles if sensor is None else sensor.sense(x0[:3])
            guidance = controller.guidance
            budget = cost_budget = self._aim(controller, goal, x0, known)
            if guidance is None or not guidance.plans[0].no_route:
                final = self._fly(controller, variant, seed, x0, goal, obstacles, sensor, budget, records)
                if guidance is not None:
                    budget = max(budget, guidance.budget_s(self.cfg.duration))
            else:
                final = x0
        except Exception as exc:  # an episode that fails is an outcome, never the end of the batch
            error = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
            trace = traceback.format_exc()[-2000:]
            final = records[-1].x if records else np.zeros(12)
        # the cost's window is the first route's budget: the same for every variant of a layout and speed
        row, df = self.row(layout, variant, seed, records, final, error, t0, guidance, budget, cost_budget)
        if sensor is not None:
            row["sensed_obstacles"] = int(sensor.known.sum())
        row.update(_supervisor_fields(controller.abort if records else None))
        if trace:
            row["traceback"] = trace
        return row, df

    def _aim(self, controller: Controller, goal: np.ndarray, x0: np.ndarray, known) -> float:
        """Point the controller at ``goal`` (with route guidance: plan from ``x0`` among ``known``); the episode's
        time budget (s): the evaluation's duration, grown with the route."""
        from vk.control.guidance import route_budget

        pose = np.concatenate([goal, np.zeros(3)])
        if controller.guidance is None:
            controller.mpc.set_target(pose)
            return self.cfg.duration
        controller.guidance.set_goal(pose)
        route = controller.guidance.plan(x0, known)
        return route_budget(self.cfg.duration, route, controller.guidance.cfg)

    def _fly(self, controller: Controller, variant, seed: int, x0, goal, obstacles, sensor, budget: float,
             records: list) -> np.ndarray:  # fmt: skip
        """Fly the episode from ``x0`` for ``budget`` s (longer when a replanned route grows it); the records go
        to ``records`` step by step, so an episode that raises keeps the steps it flew.  The final state."""
        from vk.simulation.loop import fly

        ts = controller.mpc.cfg.ts
        plant = self._plant(variant.plant, ts)
        plant.reset(x0, [self.cfg.seed, seed])
        on_step = lambda k, rec: records.append(rec)  # noqa: E731
        grown = None
        if controller.guidance is not None:  # a longer replanned route extends the episode ("slower", not "stuck")
            g = controller.guidance
            grown = lambda: round(g.budget_s(self.cfg.duration) / ts)  # noqa: E731
        until = _settled(self.cfg, goal, records, ts) if self.cfg.stop_settled else None
        episode = fly(controller.outer, plant, obstacles, round(budget / ts), radius=self.cfg.platform.safety_radius,
                      on_step=on_step, sensor=sensor, budget=grown, until=until)  # fmt: skip
        return episode.final_state


def fly_layout(
    layout: Layout,
    *,
    terminal: str = "kernel",
    guidance: str = "route",
    mpc: str = "paper",
    plant: str = "nominal",
    duration: float = 5.0,
    model: str | None = None,
    seed: int = 0,
    horizon: int | None = None,
    sensing_range: float | None = None,
    box: dict | None = None,
) -> tuple[dict, pd.DataFrame]:
    """One episode of ``layout`` (no Ray, nothing written): (episodes-table row, per-step table).

    The same episode as an evaluation's variant ``{terminal, guidance, mpc, plant}`` with ``duration``
    (the route budget applies): outcome, time to goal, route (``route_points``), planning counts.
    ``horizon``: the MPC's N (default: the MPC config's); ``sensing_range``: range-limited sensing
    (:mod:`vk.simulation.sensing`; refused when below the box's half-width); ``box``: the box config's fields.
    """
    from vk.config import VariantSpec

    sensing = None if sensing_range is None else {"range": sensing_range}
    variant = VariantSpec(name="flight", terminal=terminal, guidance=guidance, mpc=mpc, plant=plant, sensing=sensing)
    cfg = EvalConfig(
        name="fly-layout",
        families=({"family": "clutter", "count": 0},),
        variants=(variant,),
        mpc=mpc,
        model=model,
        duration=duration,
        horizons=None if horizon is None else (horizon,),
        **({"box": box} if box is not None else {}),
    )
    variant = eval_cells(cfg)[0][0]
    kernel = None
    if uses_kernel(terminal):
        from vk.service.models import load_kernel

        kernel = load_kernel(model)
    return EpisodeRunner(cfg, kernel).run(layout, variant, seed)


def flown_layout(layout: Layout, variant) -> Layout:
    """The layout a cell flies: with ``obstacle_speed`` (the ``obstacle_speeds`` axis) its constant-velocity
    obstacles at that speed, crossing where and when they did (:func:`vk.geometry.layouts.at_obstacle_speed`);
    otherwise the layout itself.  ``vk report`` redraws an episode's obstacles with it."""
    return at_obstacle_speed(layout, getattr(variant, "obstacle_speed", None))


def _obstacle_speed(variant) -> float:
    """The cell's obstacle speed (m/s; the ``obstacle_speed`` column), NaN without the axis."""
    o = getattr(variant, "obstacle_speed", None)
    return float("nan") if o is None else float(o)


def _settled(cfg: EvalConfig, goal: np.ndarray, records: list, ts: float):
    """``fly``'s ``until``: True once the last ``cfg.stop_settled`` s of steps all met the success criterion
    in nominal mode (the vehicle holds the goal)."""
    from vk.simulation.metrics import at_goal

    need = max(1, round(cfg.stop_settled / ts))
    streak = [0]

    def until(k: int, x: np.ndarray) -> bool:
        ok = records and records[-1].info.mode == "nominal" and at_goal(x, goal, cfg.success)
        streak[0] = streak[0] + 1 if ok else 0
        return streak[0] >= need

    return until


#: the terminal sets the moving-obstacle guarantee covers: hard constraints whose states are viable in the box
COVERED_TERMINALS = ("kernel", "receding", "equilibrium")


def guarantee_covers(row: dict, variant, mpc_cfg) -> bool:
    """Whether an episode's cell is inside the moving-obstacle guarantee's assumptions (docs/moving.md, A1-A5):
    obstacles that move (as the layout says: A1), a hard terminal set of viable states (:data:`COVERED_TERMINALS`:
    the kernel, its receding form, or rest) with the safe abort on and the mission resuming from rest (A3, A4),
    the nominal plant (A5), every obstacle known (no sensing limit: A2) and the box among the obstacles' sweep
    (``mpc.moving.predict: swept``).  False for a static layout (the paper's own guarantee covers it) and for
    every other cell."""
    return bool(
        row["moving_obstacles"] > 0
        and variant.terminal in COVERED_TERMINALS
        and variant.abort
        and mpc_cfg.abort.resume
        and variant.plant == "nominal"
        and variant.sensing is None
        and mpc_cfg.moving.predict == "swept"
    )


def _supervisor_fields(abort: SafeAbort | None) -> dict:
    """The episode row's abort columns from its safe-abort supervisor (None: an episode that flew no step): aborts,
    aborts that ended at rest, resumes, recursive-feasibility failures and their states (``rf_states``, JSON
    rows of :data:`vk.control.abort.RF_COLUMNS`, moved to ``rf_failures.parquet`` by the evaluation)."""
    if abort is None:
        return {"aborts": 0, "aborts_at_rest": 0, "abort_replans": 0, "abort_replan_failures": 0,
                "abort_deviation_max_m": float("nan"), "resumes": 0, "rf_failures": 0, "rf_states": "",
                "lapses": 0, "lapse_step": -1}  # fmt: skip
    rf = list(abort.rf_failures)
    return {
        "aborts": int(abort.aborts),
        "aborts_at_rest": int(abort.aborts_at_rest),
        "abort_replans": int(abort.abort_replans),
        "abort_replan_failures": int(abort.abort_replan_failures),
        "abort_deviation_max_m": max(
            (a.deviation for a in abort.abort_log if np.isfinite(a.deviation)), default=float("nan")
        ),
        "resumes": int(abort.resumes),
        "rf_failures": len(rf),
        "rf_states": json.dumps([f.as_row() for f in rf], default=json_default) if rf else "",
        # moving obstacles: steps flown outside the guarantee (a stored plan past its window, or no plan), the first
        "lapses": int(abort.lapses),
        "lapse_step": -1 if abort.lapse_step is None else int(abort.lapse_step),
    }


def _requested_speed(variant, mpc_cfg) -> float:
    """The cruise speed an episode was asked for (m/s): the cell's ``speed``, else the route guidance's reference
    speed; NaN without route guidance (the paper's reference is the goal itself)."""
    if variant.speed is not None:
        return float(variant.speed)
    return float(mpc_cfg.guidance.reference_speed) if mpc_cfg.guidance.kind == "route" else float("nan")


def _route_fields(guidance) -> dict:
    """The episode row's route columns (NaN / empty without route guidance)."""
    if guidance is None:
        return {
            "route_found": None,
            "route_status": "",
            "route_length_m": float("nan"),
            "route_points": "",
            "plans": 0,
            "plan_ms_total": 0.0,
            "guidance_ms_p50": float("nan"),
            "guidance_ms_max": float("nan"),
        }
    r = guidance.route
    ms = np.array([e["guidance_ms"] for e in guidance.log], dtype=float)
    return {
        "route_found": bool(r is not None and r.found),
        "route_status": str(guidance.plans[0].status) if guidance.plans and guidance.plans[0].status else "",
        "route_length_m": float(r.length) if r is not None and r.found else float("nan"),
        "route_points": json.dumps(np.round(r.points, 4).tolist()) if r is not None and r.found else "",
        "plans": guidance.plan_count,
        "plan_ms_total": guidance.plan_ms_total,
        "guidance_ms_p50": float(np.median(ms)) if ms.size else float("nan"),
        "guidance_ms_max": float(ms.max()) if ms.size else float("nan"),
    }
