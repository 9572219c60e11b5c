"""An evaluation's MLflow run: the config, the model, the outcome rates, the report and figures; with study
axes, one child run per cell."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vk.config import EvalConfig
from vk.files import atomic_write_text
from vk.service.cells import eval_cells

__all__ = ["log_evaluation"]


def log_evaluation(cfg: EvalConfig, out: Path, summary: dict) -> str:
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
        **({"obstacle_speeds": ",".join(f"{o:g}" for o in cfg.obstacle_speeds)} if cfg.obstacle_speeds else {}),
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
    if cfg.horizons or cfg.sensing_ranges or cfg.speeds or cfg.plants or cfg.obstacle_speeds:  # ``@v4``: no metric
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
        if v.obstacle_speed is not None:
            params["obstacle_speed"] = v.obstacle_speed
        for k, val in params.items():
            if k not in existing:
                client.log_param(child, k, val)
        _log_rates(client, child, s)
        client.set_terminated(child, "FINISHED")
