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

The parts: :mod:`vk.service.cells` (the cells of the study axes, each cell's MPC config, the config's hash),
:mod:`vk.service.episodes` (flying one episode), :mod:`vk.service.eval_worker` (the Ray actor),
:mod:`vk.service.results_store` (the resumable folder), :mod:`vk.service.eval_oracle` (the oracle
normaliser), :mod:`vk.service.eval_tracking` (MLflow); this module checks the inputs and runs them in order.

Every check that can fail on bad input runs before anything is written: the layouts, the
tracking server, the variants' MPC presets and plants, the model reference (resolved and
loaded) and, for an existing output folder, that it holds this config.  A refused
evaluation leaves no output folder, so the corrected re-run is not refused as "another config".
Success is :func:`vk.simulation.metrics.at_goal` with the config's ``success`` (stated in the summary as
``success_criterion`` and in the report).
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from vk.config import ConfigError, EvalConfig, load_mpc, load_plant
from vk.control.terminal import uses_kernel
from vk.files import atomic_path, atomic_write_text, json_default
from vk.geometry.layouts import Layout, load_layouts
from vk.service.cells import config_content, episode_id, eval_cells, eval_dir, eval_hash
from vk.service.episodes import EpisodeRunner, fly_layout
from vk.service.results_store import (
    check_folder,
    finished_row,
    open_folder,
    parquet_bytes,
    save_episode,
    write_rf_failures,
)
from vk.simulation.metrics import aggregate

__all__ = [
    "EpisodeRunner",
    "build_layouts",
    "check_plants",
    "config_content",
    "episode_id",
    "eval_cells",
    "eval_dir",
    "eval_hash",
    "evaluate",
    "fly_layout",
]

MAX_RETRIES = 2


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


@dataclass(frozen=True)
class _Checked:
    """What the checks of :func:`evaluate` resolved, before anything is written."""

    layouts: list[Layout]
    cells: list
    runner: EpisodeRunner  # builds no controller; also the bookkeeper of episodes lost with their worker
    kernel_files: dict[str, bytes] | None
    kernel_info: dict | None
    out: Path
    version: str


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
    checked = _check(cfg, tracking, out_dir, address, progress)
    out, layouts = checked.out, checked.layouts
    open_folder(out, cfg, layouts, checked.version, bench)  # the checks passed: from here on the evaluation writes
    episodes = [(lay, v, i) for i, lay in enumerate(layouts) for v in checked.cells]
    rows = {episode_id(lay, v.name): finished_row(out, episode_id(lay, v.name)) for lay, v, _ in episodes}
    todo = [(lay, v, i) for lay, v, i in episodes if rows[episode_id(lay, v.name)] is None]
    progress(
        f"[eval {cfg.name}] {out}: {len(layouts)} layouts x {len(checked.cells)} variants"
        f"{f' (x {len(cfg.horizons)} horizons)' if cfg.horizons else ''}"
        f"{f' (x {len(cfg.sensing_ranges)} sensing ranges)' if cfg.sensing_ranges else ''}"
        f"{f' (x {len(cfg.plants)} plants)' if cfg.plants else ''} = {len(episodes)} episodes, "
        f"{len(episodes) - len(todo)} finished, {len(todo)} to run"
    )
    t0 = time.perf_counter()
    n_workers, run_nodes, worker_deaths = _run_episodes(cfg, checked, todo, rows, faults, address, progress)
    wall = time.perf_counter() - t0
    table = _episodes_table(cfg, checked, [rows[episode_id(lay, v.name)] for lay, v, _ in episodes], address,
                            progress)  # fmt: skip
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
        model=(checked.kernel_info or {}).get("label") or "none (no kernel variant)",
        model_info=checked.kernel_info,
        code_version=checked.version,
        config=json.loads(cfg.model_dump_json()),
    )
    _write_report(cfg, out, table, summary, layouts)
    if tracking:
        from vk.service.eval_tracking import log_evaluation

        summary["mlflow_run_id"] = log_evaluation(cfg, out, summary)
        summary["mlflow_tracking_uri"] = cfg.mlflow.tracking_uri or "(embedded) mlflow.db"
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    return summary


def _check(cfg: EvalConfig, tracking: bool, out_dir: str | Path | None, address: str | None, progress) -> _Checked:
    """Every check that can fail on bad input, before anything is written (see the module docstring)."""
    import ray

    from vk.service.outputs import check_ray, check_tracking
    from vk.service.provenance import code_version

    if not ray.is_initialized():  # a malformed or dead cluster address fails now, before the folder is made
        check_ray(address)
    layouts = build_layouts(cfg)  # bad layouts fail here, before any episode
    if tracking:  # an unreachable tracking server fails now, not after the episodes
        check_tracking(cfg.mlflow.tracking_uri, "mlflow.tracking_uri")
    load_mpc(cfg.mpc)
    runner = EpisodeRunner(cfg)
    check_plants(cfg)
    cells = [v for v, _ in eval_cells(cfg)]
    for v in cells:
        runner.mpc_config(v)  # the variant's MPC preset with its terminal and abort settings
    kernel_files, kernel_info = _kernel_files(cfg)  # the model reference resolves and loads
    out = Path(out_dir) if out_dir else eval_dir(cfg, layouts)
    version = code_version()
    check_folder(out, cfg, version, progress)
    return _Checked(layouts, cells, runner, kernel_files, kernel_info, out, version)


def _run_episodes(cfg: EvalConfig, checked: _Checked, todo: list, rows: dict, faults, address, progress):
    """Fly the episodes ``todo`` on a pool of Ray actors, storing each as it finishes (and in ``rows``);
    (workers, their nodes, worker deaths)."""
    if not todo:
        return 0, [], 0
    import ray

    from vk.service.eval_worker import episode_worker
    from vk.service.pool import ActorPool, ensure_ray, pool_size, vk_env_options

    ensure_ray(address, cfg.workers)
    n_workers = pool_size(cfg.workers, len(todo))
    Worker = episode_worker().options(**vk_env_options())
    cfg_json, kernel_ref = cfg.model_dump_json(), ray.put(checked.kernel_files)
    pool = ActorPool(
        lambda: Worker.remote(cfg_json, kernel_ref, tuple(sorted(faults))),
        lambda actor, e: actor.run.remote(e[0].model_dump_json(), e[1].name, e[2]),
        n_workers,
        per_actor=cfg.inflight_per_worker,
        max_retries=MAX_RETRIES,
        key=lambda e: episode_id(e[0], e[1].name),
        progress=progress,
    )
    t0, finished, last = time.perf_counter(), 0, 0.0
    try:
        for o in pool.run(todo):
            lay, v, i = o.item
            if o.lost is not None:
                reason = f"worker died {MAX_RETRIES + 1} times: {o.lost}"
                row, df = checked.runner.row(lay, v, i, [], np.zeros(12), reason, time.perf_counter())
                steps = parquet_bytes(df)
            else:
                row, steps = o.result
            row["node"] = o.node
            save_episode(checked.out, row, steps)
            rows[episode_id(lay, v.name)] = row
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
    return n_workers, pool.nodes, pool.deaths


def _episodes_table(cfg: EvalConfig, checked: _Checked, rows: list[dict], address, progress) -> pd.DataFrame:
    """``episodes.parquet`` (written): one row per episode, the oracle's columns with ``oracle``; the
    recursive-feasibility failures go to ``rf_failures.parquet``."""
    from vk.service.eval_oracle import with_oracle

    table = pd.DataFrame(rows).drop(columns=["traceback"], errors="ignore")
    write_rf_failures(checked.out, table)
    table = table.drop(columns=["rf_states"], errors="ignore")
    layouts = {lay.name: lay for lay in checked.layouts}
    table = with_oracle(cfg, checked.out, table, checked.runner, layouts, address, progress)
    with atomic_path(checked.out / "episodes.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    return table


def _write_report(cfg: EvalConfig, out: Path, table: pd.DataFrame, summary: dict, layouts: list[Layout]) -> None:
    """The report (with the folder's ``bench.json`` when it has one) and ``summary.json``."""
    from vk.service.eval_report import write_report

    bench_file = out / "bench.json"
    stored_bench = json.loads(bench_file.read_text()) if bench_file.is_file() else None
    write_report(out, table, summary, {lay.name: lay for lay in layouts}, out / "steps", cfg.platform.safety_radius,
                 bench=stored_bench)  # fmt: skip
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
