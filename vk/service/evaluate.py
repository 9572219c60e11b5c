"""Closed-loop evaluation on Ray: every (layout, variant) episode, resumable, with a report.

One Ray actor per worker builds the controllers of every variant once (compiled functions,
the kernel, the abort OCP) and flies episodes; the driver keeps ``inflight_per_worker``
episodes queued per actor, writes each finished episode as ``episodes/<id>.json`` and
``steps/<id>.parquet`` (atomically) and prints progress.  Re-running the same config skips
finished episodes.  An episode that raises (solver exception, NaN) is recorded as outcome
``error`` with its reason (``evaluate(..., faults=...)`` injects such a failure, for tests); a
worker that dies (its process or its node) is replaced and its episodes go to the workers that
are left (``vk.service.pool``; twice, then recorded as errors).
Each episode row names the Ray node that flew it.
With route guidance (a variant's ``guidance: route``, the default) an episode plans first (timed and
counted: ``plans``, ``plan_ms_total``), its time budget grows with the route (``budget_s``), an
unreachable goal is outcome ``no-route`` (not flown), the row has the route (``route_points``, JSON)
and the per-step table the reference (``ref_x/y/z``).  :func:`fly_layout`: one episode from Python.
A variant with ``sensing`` (or a ``sensing_ranges`` cell) flies with a :class:`vk.simulation.sensing.Sensor`:
the controller and its planner know only what was sensed (a map), the plant and the collision check the truth.
At the end: ``episodes.parquet``, ``summary.json``, ``report.md``,
``report.html`` and figures, and one MLflow run with the config, the model and the report.

Every check that can fail on bad input runs before anything is written: the layouts, the
tracking server, the variants' MPC presets and plants, the model reference (resolved and
loaded) and, for an existing output folder, that it holds this config.  A refused
evaluation leaves no output folder, so the corrected re-run is not refused as "another config".
Success is :func:`vk.simulation.metrics.at_goal` with the config's ``success`` (stated in the summary as
``success_criterion`` and in the report).
"""

from __future__ import annotations

import io
import json
import tempfile
import time
import traceback
from collections.abc import Callable, Collection
from pathlib import Path

import numpy as np
import pandas as pd

from vk.config import ConfigError, EvalConfig, VariantSpec, load_mpc, load_plant
from vk.config.eval import SensingConfig, plant_label
from vk.control.terminal import uses_kernel
from vk.files import atomic_path, atomic_write_text, json_default
from vk.geometry.layouts import Layout, load_layouts, write_layouts
from vk.simulation.metrics import aggregate, episode_metrics

__all__ = [
    "EpisodeRunner",
    "build_layouts",
    "check_plants",
    "episode_id",
    "eval_cells",
    "eval_dir",
    "evaluate",
    "fly_layout",
]

MAX_RETRIES = 2
_EMPTY_STEPS = ["step", "t", "clearance", "mode", "status", "solve_ms"]  # an episode that failed before its first step


def episode_id(layout: Layout, variant_name: str) -> str:
    return f"{layout.name}__{variant_name}"


def eval_cells(cfg: EvalConfig) -> list[tuple[VariantSpec, int | None]]:
    """The evaluation's cells: (variant, horizon N or None), horizon-major, then sensing range, speed, plant,
    variant.

    Without ``horizons`` and ``sensing_ranges``: the variants as given, N None (each at its MPC config's N).
    With ``horizons``: every variant at every N, as a copy of the variant named ``<variant>@N<N>``; with
    ``sensing_ranges``: every variant (at every N) at every range R, as a copy with ``sensing: {range: R}``
    named ``...@R<R>``; with ``speeds``: at every cruise speed v, as a copy with ``speed: v`` named ``...@v<v>``;
    with ``plants``: at every plant P, as a copy with ``plant: P`` named ``...@P<P>`` (the last suffix;
    :func:`vk.config.eval.plant_label`: a YAML path's ``/`` as ``_``)
    (e.g. ``kernel@N25@R1.5@v4@Pmismatch``: the name of its episodes' ``variant`` column, episode ids and
    summary entries).
    """
    cells = []
    for n in cfg.horizons or (None,):
        for r in cfg.sensing_ranges or (None,):
            for s in cfg.speeds or (None,):
                for plant in cfg.plants or (None,):
                    for v in cfg.variants:
                        name = v.name + (f"@N{n}" if n is not None else "") + (f"@R{r:g}" if r else "")
                        name += (f"@v{s:g}" if s is not None else "") + (f"@P{plant_label(plant)}" if plant else "")
                        update: dict = {"name": name}
                        if r is not None:
                            update["sensing"] = SensingConfig(range=r)
                        if s is not None:
                            update["speed"] = float(s)
                        if plant is not None:
                            update["plant"] = plant
                        changed = n is not None or r is not None or s is not None or plant is not None
                        cells.append((v.model_copy(update=update) if changed else v, n))
    return cells


def _hash_exclude(cfg: EvalConfig) -> set[str]:
    """Fields that do not determine the results; ``horizons`` / ``sensing_ranges`` / ``plants`` ... when unset (the
    hash they had before the fields)."""
    exclude = {"root", "workers", "inflight_per_worker", "mlflow"}
    exclude |= {"horizons"} if cfg.horizons is None else set()
    exclude |= {"plants"} if cfg.plants is None else set()
    exclude |= {"speeds"} if cfg.speeds is None else set()
    exclude |= set() if cfg.oracle else {"oracle"}
    exclude |= {"stop_settled"} if cfg.stop_settled is None else set()
    return exclude | ({"sensing_ranges"} if cfg.sensing_ranges is None else set())


#: Variant fields added after evaluations were first stored, at their defaults: left out of the config's content
#: (hash, stored-config check) so that an evaluation without them keeps its folder.
_NEW_VARIANT_DEFAULTS = {"sensing": None, "position_weight": 1.0, "speed": None, "resume": None, "input_delay": None}


def _without_new_defaults(content: dict) -> dict:
    """The dumped config with each variant's new fields at their defaults (``sensing: null``,
    ``position_weight: 1``) left out: the content it had before the fields."""
    if isinstance(content.get("variants"), list):
        content["variants"] = [
            {k: x for k, x in v.items() if not (k in _NEW_VARIANT_DEFAULTS and x == _NEW_VARIANT_DEFAULTS[k])}
            if isinstance(v, dict)
            else v
            for v in content["variants"]
        ]
    return content


def config_content(cfg: EvalConfig, exclude: set[str] = frozenset()) -> dict:
    """What of ``cfg`` determines the results (see :func:`_hash_exclude`), as JSON data."""
    return _without_new_defaults(cfg.model_dump(mode="json", exclude=_hash_exclude(cfg) | set(exclude)))


def build_layouts(cfg: EvalConfig) -> list[Layout]:
    """The config's layouts (generated families, then the layout file), validated; names unique."""
    from vk.geometry.generators import generate_family_set

    r = cfg.platform.safety_radius
    layouts: list[Layout] = []
    if cfg.families:
        specs = [{"family": f.family, "count": f.count, **f.params} for f in cfg.families]
        try:
            layouts += generate_family_set(specs, cfg.seed, r, cfg.margin)
        except (TypeError, ValueError) as exc:
            raise ConfigError(cfg.name, [("families", str(exc))]) from None
    if cfg.layout_file:
        layouts += load_layouts(cfg.layout_file, safety_radius=r)
    seen: set[str] = set()
    for lay in layouts:
        if lay.name in seen:
            raise ConfigError(cfg.name, [("layouts", f"duplicate layout name {lay.name!r}")])
        seen.add(lay.name)
    if not layouts:
        raise ConfigError(cfg.name, [("families", "no layouts (every count is 0)")])
    return layouts


def eval_hash(cfg: EvalConfig, layouts: list[Layout]) -> str:
    """Hash of what determines the results (config content and the layouts, not where or how fast)."""
    from vk.service.datasets import json_digest

    content = config_content(cfg, {"layout_file"})
    return json_digest({"config": content, "layouts": [lay.model_dump(mode="json") for lay in layouts]})


def eval_dir(cfg: EvalConfig, layouts: list[Layout]) -> Path:
    return Path(cfg.root) / f"{cfg.name}-{eval_hash(cfg, layouts)}"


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
        self._controllers: dict[str, object] = {}
        self._plants: dict[tuple[str, float], object] = {}
        self._cells = {v.name: (v, n) for v, n in eval_cells(cfg)}
        # J is measured with the evaluation's MPC cost for every variant (not a variant's scaled weights)
        self.cost_cfg = load_mpc(cfg.mpc)

    def cell(self, name: str):
        """The variant of the cell ``name`` (a variant's name, or ``<variant>@N<N>`` with ``horizons``)."""
        return self._cells[name][0]

    def mpc_config(self, variant):
        """The variant's MPC config (its own preset or the evaluation's; its terminal kind, abort on/off, guidance;
        its cell's horizon N with ``horizons``)."""
        from vk.service.flight import with_guidance, with_terminal

        if variant.name not in self._mpc_cfgs:
            cfg = with_terminal(load_mpc(variant.mpc or self.cfg.mpc), variant.terminal)
            cfg = with_guidance(cfg, variant.guidance)
            n = self._cells.get(variant.name, (None, None))[1]
            if n is not None:
                cfg = cfg.model_copy(update={"horizon": n})
            if variant.speed is not None:
                cfg = cfg.model_copy(update={"guidance": cfg.guidance.at_speed(variant.speed)})
            if variant.position_weight != 1.0:  # aggressiveness: the position weights of the cost scaled
                q = tuple(w * variant.position_weight if i < 3 else w for i, w in enumerate(cfg.q))
                cfg = cfg.model_copy(update={"q": q})
            abort = {"enabled": variant.abort} | ({"resume": variant.resume} if variant.resume is not None else {})
            if variant.input_delay is not None:
                cfg = cfg.model_copy(update={"input_delay": variant.input_delay})
            self._mpc_cfgs[variant.name] = cfg.model_copy(update={"abort": cfg.abort.model_copy(update=abort)})
        return self._mpc_cfgs[variant.name]

    def _controller(self, variant):
        from vk.control.abort import SafeAbort
        from vk.control.mpc import MpcController

        # cells that differ only in their sensing range share one controller (reset per episode)
        mpc_cfg = self.mpc_config(variant)
        key = mpc_cfg.model_dump_json()
        if key not in self._controllers:
            kernel = self.kernel if uses_kernel(variant.terminal) else None
            mpc = MpcController(mpc_cfg, self.cfg.platform, np.zeros(6), self.cfg.box, kernel)
            ctrl = SafeAbort(mpc, mpc_cfg.abort)
            if mpc_cfg.guidance.kind == "route":
                from vk.control.guidance import RouteGuidance

                ctrl = RouteGuidance(ctrl, mpc_cfg.guidance, np.zeros(6), self.cfg.platform.safety_radius)
            self._controllers[key] = ctrl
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
        df.insert(0, "episode_id", row["episode_id"])
        return row, df

    def run(self, layout: Layout, variant, seed: int) -> tuple[dict, pd.DataFrame]:
        """One episode: (episodes-table row, per-step table)."""
        from vk.control.guidance import RouteGuidance, route_budget
        from vk.control.realtime import Realtime
        from vk.service.flight import compensated
        from vk.simulation.loop import StepRecord, fly
        from vk.simulation.sensing import Sensor

        t0 = time.perf_counter()
        goal = np.array(layout.goal, dtype=float)
        records: list[StepRecord] = []
        error, final, trace, guidance, budget = None, np.zeros(12), None, None, self.cfg.duration
        cost_budget = budget
        sensor: Sensor | None = None
        sup = None
        try:
            eid = episode_id(layout, variant.name)
            if eid in self.faults:
                raise InjectedFault(f"injected failure (episode {eid} is in the runner's faults)")
            sup = self._controller(variant)
            obstacles = layout.obstacle_set()
            x0 = np.zeros(12)
            x0[:3] = layout.start
            if variant.sensing is not None:  # the controller gets the obstacles sensed so far (a map)
                sensor = Sensor(obstacles, variant.sensing.range, self.cfg.box.half_width)
            known = obstacles if sensor is None else sensor.sense(x0[:3])
            if isinstance(sup, RouteGuidance):
                guidance = sup
                sup.set_goal(np.concatenate([goal, np.zeros(3)]))
                route = sup.plan(x0, known)
                budget = route_budget(self.cfg.duration, route, sup.cfg)
            else:
                sup.mpc.set_target(np.concatenate([goal, np.zeros(3)]))
            cost_budget = budget
            if guidance is None or not guidance.plans[0].no_route:
                plant = self._plant(variant.plant, sup.mpc.cfg.ts)
                plant.reset(x0, [self.cfg.seed, seed])
                steps = round(budget / sup.mpc.cfg.ts)
                r = self.cfg.platform.safety_radius
                # the records go out step by step: an episode that raises keeps the steps it flew
                on_step = lambda k, rec: records.append(rec)  # noqa: E731
                ctrl = compensated(sup, sup.mpc)  # a declared input delay (mpc.input_delay)
                ctrl = Realtime(ctrl, sup.mpc.cfg.ts) if sup.mpc.cfg.realtime else ctrl  # late steps: the stored plan
                grown = None
                if guidance is not None:  # a longer replanned route extends the episode ("slower", not "stuck")
                    ts, g = sup.mpc.cfg.ts, guidance
                    grown = lambda: round(g.budget_s(self.cfg.duration) / ts)  # noqa: E731
                until = _settled(self.cfg, goal, records, sup.mpc.cfg.ts) if self.cfg.stop_settled else None
                episode = fly(ctrl, plant, obstacles, steps, radius=r, on_step=on_step, sensor=sensor, budget=grown,
                              until=until)  # fmt: skip
                final = episode.final_state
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
        row.update(_supervisor_fields(sup if records else None))
        if trace:
            row["traceback"] = trace
        return row, df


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
    from vk.config import EvalConfig, VariantSpec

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


def _supervisor_fields(ctrl) -> dict:
    """The episode row's abort columns from its safe-abort supervisor (inside route guidance, if any): aborts,
    aborts that ended at rest, resumes, recursive-feasibility failures and their states (``rf_states``, JSON
    rows of :data:`vk.control.abort.RF_COLUMNS`, moved to ``rf_failures.parquet`` by :func:`evaluate`)."""
    sup = getattr(ctrl, "supervisor", ctrl)
    rf = list(getattr(sup, "rf_failures", []) or [])
    return {
        "aborts": int(getattr(sup, "aborts", 0) or 0),
        "aborts_at_rest": int(getattr(sup, "aborts_at_rest", 0) or 0),
        "abort_replans": int(getattr(sup, "abort_replans", 0) or 0),
        "abort_replan_failures": int(getattr(sup, "abort_replan_failures", 0) or 0),
        "abort_deviation_max_m": max(
            (a.deviation for a in getattr(sup, "abort_log", []) if np.isfinite(a.deviation)), default=float("nan")
        ),
        "resumes": int(getattr(sup, "resumes", 0) or 0),
        "rf_failures": len(rf),
        "rf_states": json.dumps([f.as_row() for f in rf], default=json_default) if rf else "",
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


def _ray_worker():
    import ray

    @ray.remote(num_cpus=1)
    class EpisodeWorker:
        def __init__(self, cfg_json: str, kernel_files: dict[str, bytes] | None, faults: tuple[str, ...] = ()):
            from vk.viability.kernel import Kernel

            cfg = EvalConfig.model_validate_json(cfg_json)
            kernel = None
            if kernel_files:
                folder = Path(tempfile.mkdtemp(prefix="vk-kernel-"))
                for name, data in kernel_files.items():
                    (folder / name).write_bytes(data)
                kernel = Kernel.load(folder)
            self.runner = EpisodeRunner(cfg, kernel, faults)

        def describe(self) -> dict:
            return {"node": ray.get_runtime_context().get_node_id()}

        def run(self, layout_json: str, variant_name: str, seed: int) -> tuple[dict, bytes]:
            layout = Layout.model_validate_json(layout_json)
            variant = self.runner.cell(variant_name)
            row, df = self.runner.run(layout, variant, seed)
            return row, _parquet_bytes(df)

    return EpisodeWorker


def check_plants(cfg: EvalConfig) -> None:
    """Every plant the evaluation names loads (a preset, a YAML file or an inline spec): ``plants`` and each
    variant's ``plant`` (unless ``plants`` replaces it), else a :class:`ConfigError` naming the field
    (``plants.<i>``, ``variants.<i>.plant``) and the reason."""
    named = [(f"plants.{i}", p) for i, p in enumerate(cfg.plants or ())]
    if cfg.plants is None:
        named = [(f"variants.{i}.plant", v.plant) for i, v in enumerate(cfg.variants)]
    errors = []
    for field, name in named:
        try:
            load_plant(name)
        except ConfigError as exc:
            reasons = "; ".join(f"{path}: {why}" if path else why for path, why in exc.errors)
            errors.append((field, f"plant {name!r}: {reasons}"))
    if errors:
        raise ConfigError(cfg.name, errors)


def _kernel_files(cfg: EvalConfig) -> tuple[dict[str, bytes] | None, dict | None]:
    if not any(uses_kernel(v.terminal) for v in cfg.variants):
        return None, None
    from vk.service.models import load_kernel

    kernel = load_kernel(cfg.model, cfg.mlflow.tracking_uri)
    with tempfile.TemporaryDirectory() as tmp:
        kernel.save(Path(tmp) / "k")
        files = {p.name: p.read_bytes() for p in (Path(tmp) / "k").iterdir() if p.is_file()}
    ref = cfg.model or "shipped"
    info = {"ref": ref, "name": kernel.meta.get("name"), "mlflow": kernel.meta.get("mlflow"), "label": ""}
    info["label"] = f"{info['name']} ({ref})"
    return files, info


def _done(out: Path, eid: str) -> dict | None:
    path, steps = out / "episodes" / f"{eid}.json", out / "steps" / f"{eid}.parquet"
    if not (path.is_file() and steps.is_file()):
        return None
    try:
        row = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return row if row.get("episode_id") == eid and "outcome" in row else None


def _save(out: Path, row: dict, steps: bytes) -> None:
    eid = row["episode_id"]
    with atomic_path(out / "steps" / f"{eid}.parquet") as tmp:
        tmp.write_bytes(steps)
    atomic_write_text(out / "episodes" / f"{eid}.json", json.dumps(row, default=json_default) + "\n")


def _parquet_bytes(df: pd.DataFrame) -> bytes:
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return buf.getvalue()


def evaluate(
    cfg: EvalConfig,
    address: str | None = None,
    progress: Callable[[str], None] = print,
    out_dir: str | Path | None = None,
    tracking: bool = True,
    faults: Collection[str] = (),
    bench: dict | None = None,
) -> dict:
    """Run (or resume) the evaluation ``cfg``; returns the summary (see the module docstring).

    ``faults``: episode ids that fail with an injected error (see :class:`EpisodeRunner`).
    ``bench``: an MPC step-time record (``vk evaluate --bench``: rows of terminal, horizon, median_ms,
    p99_ms, ...) written as ``bench.json`` into the evaluation folder once the checks passed (replacing
    one there); the report draws the step time against N from the folder's ``bench.json`` when it has one.
    """
    import ray

    from vk.service.pool import ensure_ray

    # every check that can fail runs here, before anything is written (see the module docstring)
    layouts = build_layouts(cfg)  # bad layouts fail here, before any episode
    if tracking:  # an unreachable tracking server fails now, not after the episodes
        from vk.service.models import checked_tracking_uri

        checked_tracking_uri(cfg.mlflow.tracking_uri)
    load_mpc(cfg.mpc)
    checker = EpisodeRunner(cfg)  # builds no controller; also the bookkeeper of episodes lost with their worker
    check_plants(cfg)
    cells = [v for v, _ in eval_cells(cfg)]
    for v in cells:
        checker.mpc_config(v)  # the variant's MPC preset with its terminal and abort settings
    kernel_files, kernel_info = _kernel_files(cfg)  # the model reference resolves and loads
    out = Path(out_dir) if out_dir else eval_dir(cfg, layouts)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not an evaluation folder (never overwritten); choose another --out")
    cfg_json = cfg.model_dump_json()
    stored = out / "config.json"
    content = config_content(cfg)
    from vk.service.provenance import code_version

    version = code_version()
    marker = out / "code_version.txt"
    if stored.exists():
        old = {k: v for k, v in _without_new_defaults(json.loads(stored.read_text())).items() if k in content}
        if old != content:
            raise FileExistsError(f"{out} holds an evaluation of another config ({stored}); not overwriting")
        before = marker.read_text().strip() if marker.exists() else "unknown"
        if before != version:
            progress(f"[eval {cfg.name}] note: finished episodes were run by vk {before}, this is {version}; "
                     "use another --out to re-run them with this code")  # fmt: skip
    # the checks passed: from here on the evaluation writes
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    (out / "steps").mkdir(exist_ok=True)
    if not stored.exists():
        atomic_write_text(stored, cfg.model_dump_json(indent=2) + "\n")
        atomic_write_text(marker, version + "\n")
    write_layouts(out / "layouts.json", layouts, overwrite=True)
    if bench is not None:
        atomic_write_text(out / "bench.json", json.dumps(bench, indent=2, default=json_default) + "\n")
    for stale in (out / "steps").glob(".*.tmp"):
        stale.unlink()

    episodes = [(lay, v, i) for i, lay in enumerate(layouts) for v in cells]
    rows = {episode_id(lay, v.name): _done(out, episode_id(lay, v.name)) for lay, v, _ in episodes}
    todo = [(lay, v, i) for lay, v, i in episodes if rows[episode_id(lay, v.name)] is None]
    progress(
        f"[eval {cfg.name}] {out}: {len(layouts)} layouts x {len(cells)} variants"
        f"{f' (x {len(cfg.horizons)} horizons)' if cfg.horizons else ''}"
        f"{f' (x {len(cfg.sensing_ranges)} sensing ranges)' if cfg.sensing_ranges else ''}"
        f"{f' (x {len(cfg.plants)} plants)' if cfg.plants else ''} = {len(episodes)} episodes, "
        f"{len(episodes) - len(todo)} finished, {len(todo)} to run"
    )
    t0 = time.perf_counter()
    n_workers, run_nodes, worker_deaths = 0, [], 0
    if todo:
        ensure_ray(address, cfg.workers)
        from vk.service.pool import ActorPool, pool_size, vk_env_options

        n_workers = pool_size(cfg.workers, len(todo))
        Worker = _ray_worker().options(**vk_env_options())
        kernel_ref = ray.put(kernel_files)

        pool = ActorPool(
            lambda: Worker.remote(cfg_json, kernel_ref, tuple(sorted(faults))),
            lambda actor, e: actor.run.remote(e[0].model_dump_json(), e[1].name, e[2]),
            n_workers,
            per_actor=cfg.inflight_per_worker,
            max_retries=MAX_RETRIES,
            key=lambda e: episode_id(e[0], e[1].name),
            progress=progress,
        )
        finished, last = 0, 0.0
        try:
            for o in pool.run(todo):
                lay, v, i = o.item
                eid = episode_id(lay, v.name)
                if o.lost is not None:
                    reason = f"worker died {MAX_RETRIES + 1} times: {o.lost}"
                    row, df = checker.row(lay, v, i, [], np.zeros(12), reason, time.perf_counter())
                    steps = _parquet_bytes(df)
                else:
                    row, steps = o.result
                row["node"] = o.node
                _save(out, row, steps)
                rows[eid] = row
                finished += 1
                now = time.perf_counter() - t0
                if now - last > 5 or finished == len(todo):
                    last = now
                    rate = finished / now
                    counts = pd.Series([r["outcome"] for r in rows.values() if r]).value_counts().to_dict()
                    progress(
                        f"[eval {cfg.name}] {finished}/{len(todo)} episodes  {rate:.2f} episodes/s  "
                        f"ETA {(len(todo) - finished) / max(rate, 1e-9):.0f} s  outcomes {counts}"
                    )
        finally:
            pool.close()
        run_nodes, worker_deaths = pool.nodes, pool.deaths
    wall = time.perf_counter() - t0
    table = pd.DataFrame([rows[episode_id(lay, v.name)] for lay, v, _ in episodes])
    table = table.drop(columns=["traceback"], errors="ignore")
    _write_rf_failures(out, table)
    table = table.drop(columns=["rf_states"], errors="ignore")
    table = _with_oracle(cfg, out, table, checker, {lay.name: lay for lay in layouts}, address, progress)
    with atomic_path(out / "episodes.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    summary = aggregate(table)
    summary.update(
        name=cfg.name,
        out_dir=str(out),
        episodes=len(table),
        layouts=len(layouts),
        layouts_per_family=table.groupby("family")["layout"].nunique().to_dict(),
        run_episodes=len(todo),
        workers=n_workers,
        run_nodes=run_nodes,
        worker_deaths=worker_deaths,
        wall_s=wall,
        episodes_per_core_minute=(len(todo) / (wall * n_workers / 60)) if todo and wall > 0 else None,
        success_criterion=cfg.success.model_dump(mode="json"),
        model=(kernel_info or {}).get("label") or "none (no kernel variant)",
        model_info=kernel_info,
        code_version=version,
        config=json.loads(cfg_json),
    )
    from vk.service.eval_report import write_report

    bench_file = out / "bench.json"
    stored_bench = json.loads(bench_file.read_text()) if bench_file.is_file() else None
    write_report(out, table, summary, {lay.name: lay for lay in layouts}, out / "steps", cfg.platform.safety_radius,
                 bench=stored_bench)  # fmt: skip
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    if tracking:
        summary["mlflow_run_id"] = _log_mlflow(cfg, out, summary)
        summary["mlflow_tracking_uri"] = cfg.mlflow.tracking_uri or "(embedded) mlflow.db"
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    return summary


def _write_rf_failures(out: Path, table: pd.DataFrame) -> None:
    """``rf_failures.parquet``: every recursive-feasibility failure of the evaluation, one row per failure
    (its episode, variant, layout and the accepted terminal state, box and kernel inputs,
    :data:`vk.control.abort.RF_COLUMNS`): data for the kernel's next training round."""
    rows = []
    if "rf_states" in table:
        for _, r in table[table["rf_states"].fillna("").astype(str) != ""].iterrows():
            for f in json.loads(r["rf_states"]):
                rows.append({"episode_id": r["episode_id"], "variant": r["variant"], "layout": r["layout"], **f})
    if rows:
        with atomic_path(out / "rf_failures.parquet") as tmp:
            pd.DataFrame(rows).to_parquet(tmp, index=False)


def _oracle_key(layout: str, speed: float) -> str:
    return f"{layout}@v{speed:g}"


def _oracle_jobs(table: pd.DataFrame) -> dict[str, dict]:
    """One oracle problem per (layout, requested speed) that some episode with a route flew: its route, the
    cost's window (``cost_steps``) and speed (the same for every variant of that layout and speed)."""
    jobs: dict[str, dict] = {}
    if "route_points" not in table or "speed" not in table:
        return jobs
    rows = table[(table["route_points"].fillna("") != "") & np.isfinite(table["speed"].astype(float))]
    for _, r in rows.iterrows():
        key = _oracle_key(r["layout"], float(r["speed"]))
        if key not in jobs:
            jobs[key] = {"layout": r["layout"], "speed": float(r["speed"]), "cost_steps": int(r["cost_steps"]),
                         "route": json.loads(r["route_points"])}  # fmt: skip
    return jobs


def _with_oracle(
    cfg: EvalConfig, out: Path, table: pd.DataFrame, runner, layouts: dict[str, Layout], address, progress
) -> pd.DataFrame:
    """The table with ``oracle_J`` and ``cost_ratio`` = cost_J / oracle_J: the oracle OCP
    (:func:`vk.control.oracle.solve_oracle`) solved once per (layout, speed) as Ray tasks, each stored as
    ``oracle/<layout>@v<speed>.json`` (a re-run reuses them)."""
    jobs = _oracle_jobs(table) if cfg.oracle else {}
    if not jobs:
        return table
    folder = out / "oracle"
    folder.mkdir(exist_ok=True)
    done = {}
    for key in jobs:
        path = folder / f"{key}.json"
        if path.is_file():
            try:
                done[key] = json.loads(path.read_text())
            except json.JSONDecodeError:
                pass
    todo = [k for k in jobs if k not in done]
    if todo:
        import ray

        from vk.service.pool import ensure_ray, vk_env_options

        ensure_ray(address, cfg.workers)
        mpc_cfg = runner.cost_cfg  # the cost every episode's J is measured with
        task = ray.remote(num_cpus=1)(_oracle_task).options(**vk_env_options())
        refs = {task.remote(layouts[jobs[k]["layout"]].model_dump_json(), jobs[k], mpc_cfg.model_dump_json(),
                            cfg.platform.model_dump_json()): k for k in todo}  # fmt: skip
        t0, pending = time.perf_counter(), list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            key = refs[ready[0]]
            done[key] = ray.get(ready[0])
            atomic_write_text(folder / f"{key}.json", json.dumps(done[key], default=json_default) + "\n")
            n = len(todo) - len(pending)
            if n % 10 == 0 or not pending:
                rate = n / max(time.perf_counter() - t0, 1e-9)
                progress(f"[eval {cfg.name}] oracle {n}/{len(todo)}  {rate:.2f} solves/s  "
                         f"ETA {len(pending) / max(rate, 1e-9):.0f} s")  # fmt: skip
    keys = [_oracle_key(a, float(b)) for a, b in zip(table["layout"], table["speed"], strict=True)]
    j = np.array([float((done.get(k) or {}).get("J", np.nan)) for k in keys])
    table = table.assign(oracle_J=j)
    return table.assign(cost_ratio=table["cost_J"].to_numpy(dtype=float) / np.where(j > 0, j, np.nan))


def _oracle_task(layout_json: str, job: dict, mpc_json: str, platform_json: str) -> dict:
    """One oracle solve (a Ray task): J* and how it was found."""
    from vk.config import MpcConfig, PlatformConfig
    from vk.control.oracle import solve_oracle

    layout = Layout.model_validate_json(layout_json)
    mpc_cfg, platform = MpcConfig.model_validate_json(mpc_json), PlatformConfig.model_validate_json(platform_json)
    try:
        res = solve_oracle(
            layout.obstacle_set(), np.asarray(layout.start, float), np.asarray(layout.goal, float),
            platform.safety_radius, mpc_cfg, platform, job["speed"], job["cost_steps"] * mpc_cfg.ts,
            np.asarray(job["route"], float),
        )  # fmt: skip
    except Exception as exc:  # a failed normaliser is a NaN ratio, never a failed evaluation
        return {"J": float("nan"), "status": f"error: {type(exc).__name__}: {exc}"[:300], **job, "route": None}
    found = {"J": float(res.J) if res.success else float("nan"), "status": res.status, "success": bool(res.success)}
    return found | {"iterations": int(res.iterations), "solve_ms": float(res.solve_ms),
                    "min_clearance_m": float(res.min_clearance_m), "max_speed": float(res.max_speed),
                    **job, "route": None}  # fmt: skip


def _log_mlflow(cfg: EvalConfig, out: Path, summary: dict) -> str:
    """One MLflow run per evaluation folder (reused on a re-run): config, model, rates, report.

    With ``horizons`` (or ``sensing_ranges``) it is the parent run of the study (config, model, report, no
    rates) and each (variant, N, R) cell has a child run (tag ``mlflow.parentRunId``; params ``variant``,
    ``horizon``, ``sensing_range``;
    its rates and clearance as metrics), also reused on a re-run (``mlflow_child_runs.json``).
    """
    from mlflow.tracking import MlflowClient

    from vk.service.models import experiment_id, resolve_tracking_uri
    from vk.service.provenance import code_version

    uri = resolve_tracking_uri(cfg.mlflow.tracking_uri)
    client = MlflowClient(uri)
    exp_id = experiment_id(client, cfg.mlflow.experiment, uri)
    marker = out / "mlflow_run_id.txt"
    run_id = marker.read_text().strip() if marker.exists() else None
    if run_id is None:
        tags = {"vk.role": "evaluation", "vk.eval_dir": str(out.resolve()), "mlflow.runName": cfg.name}
        run_id = client.create_run(exp_id, tags=tags).info.run_id
        atomic_write_text(marker, run_id + "\n")
    model = summary.get("model_info") or {}
    params = {
        "mpc": cfg.mpc,
        "model": (model or {}).get("ref", "none"),
        "model_name": str((model or {}).get("name")),
        "variants": ",".join(v.name for v in cfg.variants),
        **({"horizons": ",".join(map(str, cfg.horizons))} if cfg.horizons else {}),
        **({"sensing_ranges": ",".join(f"{r:g}" for r in cfg.sensing_ranges)} if cfg.sensing_ranges else {}),
        **({"plants": ",".join(cfg.plants)[:6000]} if cfg.plants else {}),
        "layouts": summary["layouts"],
        "episodes": summary["episodes"],
        "duration": cfg.duration,
        "seed": cfg.seed,
        "code_version": code_version(),
    }
    existing = client.get_run(run_id).data.params
    for k, v in params.items():
        if k not in existing:
            client.log_param(run_id, k, v)
    if cfg.horizons or cfg.sensing_ranges or cfg.speeds or cfg.plants:  # cell names (``@v4``) are no metric names
        _log_cells(client, exp_id, run_id, cfg, out, summary)
    else:
        for variant, s in summary["variants"].items():
            _log_rates(client, run_id, s, f"{variant}.")
    for name in ("report.md", "report.html", "episodes.parquet", "layouts.json", "summary.json", "bench.json"):
        if (out / name).is_file():
            client.log_artifact(run_id, str(out / name))
    for png in sorted(out.glob("*.png")):
        client.log_artifact(run_id, str(png), "figures")
    client.set_terminated(run_id, "FINISHED")
    return run_id


def _log_rates(client, run_id: str, s: dict, prefix: str = "") -> None:
    """A summary entry's outcome rates and minimum clearance as metrics of ``run_id``."""
    for name, o in s["outcomes"].items():
        client.log_metric(run_id, f"{prefix}{name}_rate", o["rate"])
    clr = s["min_clearance_m"]["min"]
    if np.isfinite(clr):
        client.log_metric(run_id, f"{prefix}min_clearance_m", clr)


def _log_cells(client, exp_id: str, parent: str, cfg: EvalConfig, out: Path, summary: dict) -> None:
    """One child run of ``parent`` per (variant, N) cell (reused on a re-run): its params and rates."""
    marker = out / "mlflow_child_runs.json"
    children = json.loads(marker.read_text()) if marker.exists() else {}
    for v, n in eval_cells(cfg):
        s = summary["variants"].get(v.name)
        if s is None:
            continue
        if v.name not in children:
            tags = {
                "mlflow.parentRunId": parent,
                "mlflow.runName": f"{cfg.name} {v.name}",
                "vk.role": "evaluation-cell",
            }
            children[v.name] = client.create_run(exp_id, tags=tags).info.run_id
            atomic_write_text(marker, json.dumps(children, indent=2) + "\n")
        child = children[v.name]
        existing = client.get_run(child).data.params
        params = {"variant": v.name.split("@", 1)[0], "horizon": n, "terminal": v.terminal, "n": s["n"]}
        if v.sensing is not None:
            params["sensing_range"] = v.sensing.range
        if cfg.plants:
            params["plant"] = v.plant
        if v.speed is not None:
            params["speed"] = v.speed
        for k, val in params.items():
            if k not in existing:
                client.log_param(child, k, val)
        _log_rates(client, child, s)
        client.set_terminated(child, "FINISHED")
