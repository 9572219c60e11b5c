"""The oracle normaliser of an evaluation: J* per (layout, requested speed), solved as Ray tasks and stored
in the evaluation folder (``oracle/<layout>@v<speed>.json``, reused by a re-run)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from vk.config import EvalConfig
from vk.files import atomic_write_text, json_default
from vk.geometry.layouts import Layout

__all__ = ["with_oracle"]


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


def with_oracle(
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
