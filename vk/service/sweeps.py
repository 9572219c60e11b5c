"""Training sweeps: trials as Ray tasks, each tracked as an MLflow child run; the best registered.

A sweep (``vk train --config quick``) is one MLflow *parent* run tagged with the
sweep's hash; every trial is a *child* run (tag ``mlflow.parentRunId``) that logs
its full configuration as params, the dataset (name, path, config hash, manifest
checksum, horizon, dt), the code version, per-epoch losses, validation and test
metrics, plots and the kernel folder (``kernel/``: JSON + safetensors).

What a kernel records (``kernel.json``) names no path of the machine that trained it, so
a kernel can ship: the dataset by name, config hash and manifest checksum, its ``path``
being the dataset folder's name under the dataset root (``<name>-<config hash>``, e.g.
``paper-1fd572141ada`` under ``data/vboc``); the MLflow run by id, with the tracking URI
of a local store reduced to its file name (``sqlite:///mlflow.db``) and a server's
without credentials (:func:`vk.service.models.recorded_tracking_uri`); the code as
``code_version`` (``<version>+g<commit>``, ``-dirty`` with uncommitted changes to tracked
files) and ``code`` (the full commit, whether the tree was dirty, and which tracked files
had local changes, relative to the repository).  The driver
creates each child run before submitting its task, so a trial whose worker dies is
still marked FAILED; a trial that raises is logged FAILED with its error and the
sweep goes on.  Re-running the same sweep resumes its parent run and skips trials
that already FINISHED.

A sweep trains on one dataset or a union (``dataset: [base, counterexamples, ...]``,
:func:`load_training_data`): the first is split by problem id as alone; a counterexample dataset
(one with a ``source``) goes to the training split whole, so the held-out splits stay the base's
and a round's test metrics compare with the last; every part is recorded by name and config hash.

With a ``gate`` in the config the champion is registered without the alias, then checked
(:func:`apply_gate`: held-out over-estimation, median relative error, and the false-safe rate of a
certify run on the gate's fresh test set); it becomes ``@alias`` only if every threshold passes.  The
version is tagged ``gate.passed``, ``gate.reason`` and each threshold and value.

Trials are plain Ray tasks (``num_cpus = threads_per_trial``): a sweep is a fixed
list of configurations, each trial logs to its own MLflow run, and Ray's scheduler
bounds the parallelism — Ray Tune's searchers, schedulers and result folders would
add a second bookkeeping layer beside MLflow without being used.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vk.config import ConfigError, TrainConfig, TrialConfig, load_vboc
from vk.files import atomic_path, sha256_file
from vk.service.datasets import dataset_dir, json_digest, load_dataset, read_manifest
from vk.service.models import ARTIFACT, experiment_id, recorded_tracking_uri
from vk.service.outputs import check_tracking
from vk.viability.vboc import INPUT_COLUMNS

__all__ = [
    "DatasetInfo",
    "SweepResult",
    "apply_gate",
    "gate_checks",
    "load_training_data",
    "resolve_dataset",
    "run_sweep",
    "sweep_table",
]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class DatasetInfo:
    """A dataset's provenance as recorded (:meth:`record`), and where it is on this machine (``folder``).

    ``path`` is relative: the dataset folder's name under the dataset root (``<name>-<config hash>``).
    """

    path: str
    name: str
    config_hash: str
    manifest_sha256: str
    labelled: int
    horizon: int
    dt: float
    platform: str
    safety_radius: float
    attitude_max_deg: float
    b_max: float
    folder: str = field(default="", repr=False)  # the absolute folder here: used, never recorded
    parts: tuple[dict[str, Any], ...] = ()  # a union's datasets (name, config_hash, manifest_sha256, ...); () alone

    @property
    def data_hash(self) -> str:
        """The data's hash: the dataset's config hash, or for a union a digest of its parts' hashes."""
        return json_digest([p["config_hash"] for p in self.parts]) if self.parts else self.config_hash

    def record(self) -> dict[str, Any]:
        """What a kernel's metadata and the MLflow params hold: no absolute path."""
        out = {k: v for k, v in self.__dict__.items() if k not in ("folder", "parts")}
        return out | ({"parts": list(self.parts), "union_hash": self.data_hash} if self.parts else {})

    def params(self) -> dict[str, Any]:
        return {f"dataset.{k}": v for k, v in self.record().items()}


def resolve_dataset(ref: str) -> Path:
    """A dataset folder from a folder path, or from a VBOC preset / YAML file via its config hash."""
    path = Path(ref)
    if (path / "manifest.json").is_file():
        return path
    if path.is_dir():
        raise ConfigError(str(path), [("dataset", "folder has no manifest.json (not a vk dataset)")])
    from vk.service.datasets import resolve_source

    cfg = resolve_source(load_vboc(ref))
    folder = dataset_dir(cfg)
    if not (folder / "manifest.json").is_file():
        raise FileNotFoundError(
            f"dataset {ref!r} has not been generated here (expected {folder}); run: vk generate --config {ref}"
        )
    manifest = read_manifest(folder)
    if not manifest.get("complete"):
        raise FileNotFoundError(f"dataset {ref!r} at {folder} is incomplete; resume it: vk generate --config {ref}")
    return folder


def _union_part(ref: str, base: dict | None) -> tuple[Path, dict, Any]:
    """(folder, manifest, labelled rows) of one dataset of a union, refused when its platform or OCP differ from
    the base's (an unrelated dataset)."""
    folder = resolve_dataset(ref)
    manifest = read_manifest(folder)
    if base is not None:
        for key in ("platform", "ocp"):
            if manifest["config"].get(key) != base["config"].get(key):
                raise ConfigError(
                    str(ref),
                    [
                        (
                            "dataset",
                            f"its {key} differs from the first dataset's "
                            f"({base['name']}): not one problem, not a union",
                        )
                    ],
                )
    df = load_dataset(folder)
    if len(df) == 0:
        raise ValueError(f"dataset {folder} has no labelled samples")
    return folder, manifest, df


def load_training_data(
    ref: str | tuple[str, ...] | list[str], split
) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], DatasetInfo]:
    """(inputs, gamma) per split and the dataset's provenance; verifies the shards' checksums.

    ``ref``: a dataset, or a list of them (the union: see the module docstring)."""
    refs = [ref] if isinstance(ref, str) else list(ref)
    from vk.viability.training import TRAIN, split_ids

    folder, manifest, df = _union_part(refs[0], None)
    which = split_ids(df["problem_id"].to_numpy(), split.seed, split.val, split.test)
    parts, frames, whiches = [], [df], [which]
    if len(refs) > 1:
        parts.append(_part_record(folder, manifest, len(df)))
        for r in refs[1:]:
            f, m, d = _union_part(r, manifest)
            if "source" in m:  # a counterexample dataset: training data only
                w = np.full(len(d), TRAIN, dtype=np.int8)
            else:
                salt = int(m["config_hash"][:7], 16)  # another random dataset: its own split, by problem id
                w = split_ids(d["problem_id"].to_numpy(), split.seed + salt, split.val, split.test)
            parts.append(_part_record(f, m, len(d)))
            frames.append(d)
            whiches.append(w)
    import pandas as pd

    df = pd.concat(frames, ignore_index=True)
    which = np.concatenate(whiches)
    X, g = df[INPUT_COLUMNS].to_numpy(), df["gamma"].to_numpy()
    data = {name: (X[which == k], g[which == k]) for k, name in enumerate(SPLITS)}
    for name, (_, gs) in data.items():
        if len(gs) == 0:
            raise ValueError(f"dataset {folder}: the {name} split is empty ({len(df)} labelled samples)")
    cfg = manifest["config"]
    info = DatasetInfo(
        path=folder.resolve().name,
        name=manifest["name"],
        config_hash=manifest["config_hash"],
        manifest_sha256=sha256_file(folder / "manifest.json"),
        labelled=len(df),
        horizon=int(manifest["horizon"]),
        dt=float(manifest["dt"]),
        platform=cfg["platform"]["name"],
        safety_radius=float(cfg["platform"]["safety_radius"]),
        attitude_max_deg=float(cfg["platform"]["attitude_max_deg"]),
        b_max=float(cfg["sampling"]["b_max"]),
        folder=str(folder.resolve()),
        parts=tuple(parts),
    )
    return data, info


def _part_record(folder: Path, manifest: dict, labelled: int) -> dict[str, Any]:
    src = manifest.get("source")
    return {"name": manifest["name"], "config_hash": manifest["config_hash"], "path": folder.resolve().name,
            "manifest_sha256": sha256_file(folder / "manifest.json"), "labelled": labelled,
            **({"source_certify": src.get("certify"), "source_model": (src.get("model") or {}).get("ref")}
               if src else {})}  # fmt: skip


def code_record() -> dict[str, Any]:
    """The code a kernel was trained with: ``commit`` (40 hex digits, None outside a git checkout), ``dirty``
    (uncommitted changes to tracked files, as ``code_version``'s ``-dirty``) and ``changed`` (those files,
    relative to the repository; at most 50)."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.SubprocessError):
            return None
        return res.stdout if res.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    if commit is None or status is None:
        return {"commit": None, "dirty": None, "changed": []}
    changed = [line[3:].split(" -> ")[-1] for line in status.splitlines() if line.strip()]
    return {"commit": commit.strip(), "dirty": bool(changed), "changed": changed[:50]}


def _flatten(prefix: str, data: Any) -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flatten(f"{prefix}.{k}" if prefix else str(k), v))
        return out
    return {prefix: data}


def trial_hash(trial: TrialConfig, info: DatasetInfo, cfg: TrainConfig) -> str:
    doc = {"trial": trial.model_dump(mode="json"), "data": info.data_hash, "split": cfg.split.model_dump()}
    return json_digest(doc)


def sweep_hash(cfg: TrainConfig, info: DatasetInfo) -> str:
    doc = {"cfg": cfg.model_dump(mode="json", exclude={"mlflow", "gate", "loop"}), "data": info.data_hash}
    return json_digest(doc)


# --- one trial (runs inside a Ray task, or inline) ---------------------------------------------


def _ray_node() -> str | None:
    import ray

    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None


def run_trial(
    trial_json: str,
    cfg_json: str,
    data: dict[str, tuple[np.ndarray, np.ndarray]],
    info: DatasetInfo,
    run_id: str,
    tracking_uri: str,
    slice_df=None,
) -> dict[str, Any]:
    """Train one trial and log everything into the existing MLflow run ``run_id``.

    Returns ``{"status": "FINISHED", "val": {...}, "test": {...}}`` or
    ``{"status": "FAILED", "error": ...}``; never raises for a training failure.
    """
    from mlflow.tracking import MlflowClient

    from vk.service.provenance import code_version
    from vk.viability.kernel import feature_params
    from vk.viability.training import fit, kernel_metrics, use_threads

    trial = TrialConfig.model_validate_json(trial_json)
    cfg = TrainConfig.model_validate_json(cfg_json)
    client = MlflowClient(tracking_uri=tracking_uri)
    torch_version = use_threads(cfg.threads_per_trial)
    t0 = time.perf_counter()
    node = _ray_node()
    if node:
        client.set_tag(run_id, "vk.ray_node", node)  # where the trial ran (one Ray node id)
    try:
        epochs = trial.optim.epochs

        def on_epoch(row: dict[str, float]) -> None:
            e = int(row["epoch"])
            client.log_batch(run_id, metrics=_metric_list({k: v for k, v in row.items() if k != "epoch"}, step=e))
            if e == 1 or e % 10 == 0 or e == epochs:
                spent = time.perf_counter() - t0
                print(
                    f"[{trial.name}] epoch {e}/{epochs}  train {row['train_loss']:.4g}  val {row['val_loss']:.4g}  "
                    f"val rel err {100 * row['val_rel_err_mean']:.2f} %  {row['seconds']:.1f} s/epoch  "
                    f"ETA {spent / e * (epochs - e):.0f} s",
                    flush=True,
                )

        features = feature_params(
            trial.model.features, info.safety_radius, info.dt, info.horizon, math.radians(info.attitude_max_deg)
        )
        result = fit(trial, *data["train"], *data["val"], on_epoch=on_epoch, features=features)
        # metrics from the exported kernel (float32 weights, numpy): what any loader reproduces exactly
        exported = result.net.to_kernel()
        scores = {}
        for name in ("val", "test"):
            X, g = data[name]
            scores[name] = kernel_metrics(exported(X), g)
        client.log_batch(
            run_id,
            metrics=_metric_list({f"{s}_{k}": v for s, m in scores.items() for k, v in m.items()})
            + _metric_list(
                {
                    "best_epoch": result.best_epoch,
                    "train_seconds": result.seconds,
                    "calibration_shift": result.calibration_shift,
                }
            ),
        )
        meta = {
            "name": trial.name,
            "trial": trial.model_dump(mode="json"),
            "dataset": info.record(),
            "split": cfg.split.model_dump(mode="json"),
            "metrics": scores,
            "training": {
                "epochs_run": len(result.history),
                "best_epoch": result.best_epoch,
                "calibration_shift": result.calibration_shift,
                "seconds": round(result.seconds, 1),
                "threads": cfg.threads_per_trial,
                "torch": torch_version,
            },
            "code_version": code_version(),
            "code": code_record(),
            "mlflow": {"run_id": run_id, "tracking_uri": recorded_tracking_uri(tracking_uri)},
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        kernel = dataclasses.replace(exported, meta=meta)
        with tempfile.TemporaryDirectory(prefix="vk-trial-") as tmp:
            kernel.save(Path(tmp) / ARTIFACT)
            client.log_artifacts(run_id, str(Path(tmp) / ARTIFACT), ARTIFACT)
            plots = Path(tmp) / "plots"
            plots.mkdir()
            from vk.service.kernel_plots import write_plots

            X, g = data["test"]
            write_plots(plots, kernel, X, g, result.history, slice_df, info)
            client.log_artifacts(run_id, str(plots), "plots")
            (Path(tmp) / "metrics.json").write_text(json.dumps(scores, indent=2))
            client.log_artifact(run_id, str(Path(tmp) / "metrics.json"))
        client.set_terminated(run_id, "FINISHED")
        return {"status": "FINISHED", "val": scores["val"], "test": scores["test"], "seconds": result.seconds}
    except Exception as exc:  # a failed trial is logged and reported, never fatal for the sweep
        mark_failed(client, run_id, f"{type(exc).__name__}: {exc}", traceback.format_exc())
        return {"status": "FAILED", "error": f"{type(exc).__name__}: {exc}"}


def _metric_list(values: dict[str, float], step: int = 0):
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    return [Metric(k, float(v), now, step) for k, v in values.items() if math.isfinite(float(v))]


def mark_failed(client, run_id: str, error: str, trace: str | None = None) -> None:
    client.set_tag(run_id, "vk.error", error[:4000])
    if trace:
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "error.txt").write_text(trace)
            client.log_artifact(run_id, str(Path(tmp) / "error.txt"))
    client.set_terminated(run_id, "FAILED")


# --- the sweep --------------------------------------------------------------------------------


@dataclass
class SweepResult:
    parent_run_id: str
    experiment_id: str
    tracking_uri: str
    trials: list[dict[str, Any]]  # name, run_id, status, val/test metrics or error, reused
    champion: dict[str, Any] | None  # name, run_id, version, alias, metrics
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _find_runs(client, exp_id: str, filt: str):
    return client.search_runs([exp_id], filter_string=filt, order_by=["attributes.start_time DESC"], max_results=100)


def run_sweep(
    cfg: TrainConfig,
    address: str | None = None,
    tracking_uri: str | None = None,
    log: Callable[[str], None] | None = None,
    slice_df=None,
    progress_every: float = 30.0,
    promote: bool = True,
    certify_root: str | Path | None = None,
) -> SweepResult:
    """Run (or resume) the sweep ``cfg`` on Ray, then register the champion (see module docstring).

    ``promote``: alias the champion (through the gate when the config has one); False registers it only (a
    round of ``vk pipeline``).  ``certify_root``: where the gate's certify run writes (default: ``certify``
    beside the dataset root)."""
    import ray
    from mlflow.tracking import MlflowClient

    from vk.service.pool import ensure_ray
    from vk.service.provenance import code_version

    t0 = time.perf_counter()
    log = log or _print
    source = "--tracking-uri" if tracking_uri else "mlflow.tracking_uri"
    uri = check_tracking(tracking_uri or cfg.mlflow.tracking_uri, source)  # well formed and answering, before any work
    data, info = load_training_data(cfg.datasets if len(cfg.datasets) > 1 else cfg.dataset, cfg.split)
    sizes = {k: len(v[1]) for k, v in data.items()}
    log(
        f"dataset {info.name} ({info.folder}): {info.labelled} labels, split {sizes}, "
        f"M = {info.horizon}, dt = {info.dt}"
    )
    client = MlflowClient(tracking_uri=uri)
    exp_id = experiment_id(client, cfg.mlflow.experiment, uri)
    shash = sweep_hash(cfg, info)
    parents = _find_runs(client, exp_id, f"tags.`vk.sweep_hash` = '{shash}' and tags.`vk.role` = 'sweep'")
    if parents:
        parent = parents[0]
        log(f"resuming sweep {cfg.name} (parent run {parent.info.run_id})")
        client.update_run(parent.info.run_id, status="RUNNING")
    else:
        tags = {
            "vk.role": "sweep",
            "vk.sweep_hash": shash,
            "vk.code_version": code_version(),
            "mlflow.runName": cfg.name,
        }
        parent = client.create_run(exp_id, tags=tags, run_name=cfg.name)
        params = _flatten("", {"sweep": cfg.model_dump(mode="json", exclude={"trials"})}) | info.params()
        params["sweep.trials"] = ",".join(t.name for t in cfg.trial_configs())
        client.log_batch(parent.info.run_id, params=_params(params))
    pid = parent.info.run_id
    if slice_df is None and cfg.slice_points:
        log(f"Fig. 2 slice: {cfg.slice_points} positions x 2 directions (cached in the dataset folder)")
        slice_df = _slice_for(info, cfg.slice_points)

    trials = cfg.trial_configs()
    results: dict[str, dict[str, Any]] = {}
    pending = {}
    ensure_ray(address)
    data_ref = ray.put(data)
    task = ray.remote(num_cpus=cfg.threads_per_trial, max_retries=0)(run_trial)
    for trial in trials:
        th = trial_hash(trial, info, cfg)
        earlier = _find_runs(client, exp_id, f"tags.`mlflow.parentRunId` = '{pid}' and tags.`vk.trial_hash` = '{th}'")
        done = [r for r in earlier if r.info.status == "FINISHED"]
        if done:
            run = done[0]
            m = run.data.metrics
            results[trial.name] = {
                "name": trial.name,
                "run_id": run.info.run_id,
                "status": "FINISHED",
                "reused": True,
                "val": {k[4:]: v for k, v in m.items() if k.startswith("val_")},
                "test": {k[5:]: v for k, v in m.items() if k.startswith("test_")},
            }
            log(f"[{trial.name}] already finished in run {run.info.run_id}: skipped")
            continue
        for run in (
            r for r in earlier if r.info.status == "RUNNING"
        ):  # left RUNNING by a sweep that died: closed, then the trial runs again
            client.set_tag(run.info.run_id, "vk.error", "interrupted (closed by a resumed sweep)")
            client.set_terminated(run.info.run_id, "KILLED")
        tags = {
            "mlflow.parentRunId": pid,
            "mlflow.runName": trial.name,
            "vk.role": "trial",
            "vk.trial": trial.name,
            "vk.trial_hash": th,
            "vk.code_version": code_version(),
            "vk.dataset.path": info.path,
            "vk.dataset.manifest_sha256": info.manifest_sha256,
            **(
                {"vk.dataset.union": ",".join(f"{p['name']}-{p['config_hash']}" for p in info.parts)}
                if info.parts
                else {}
            ),
        }
        run = client.create_run(exp_id, tags=tags, run_name=trial.name)
        params = _flatten("", trial.model_dump(mode="json")) | info.params()
        params |= {f"split.{k}": v for k, v in cfg.split.model_dump().items()}
        params |= {"threads": cfg.threads_per_trial, "code_version": code_version()}
        client.log_batch(run.info.run_id, params=_params(params))
        ref = task.remote(
            trial.model_dump_json(), cfg.model_dump_json(), data_ref, info, run.info.run_id, uri, slice_df
        )
        pending[ref] = (trial, run.info.run_id)
    log(
        f"sweep {cfg.name}: {len(trials)} trials, {len(pending)} to run, "
        f"{cfg.threads_per_trial} thread(s) each; MLflow {uri}"
    )
    started = time.perf_counter()
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=progress_every)
            if not ready:
                _log_progress(client, pending.values(), started, log)
                continue
            trial, run_id = pending.pop(ready[0])
            try:
                out = ray.get(ready[0])
            except Exception as exc:  # the worker died: the task never reached its own error handling
                out = {"status": "FAILED", "error": f"worker lost: {type(exc).__name__}: {exc}"}
                mark_failed(client, run_id, out["error"])
            results[trial.name] = {"name": trial.name, "run_id": run_id, "reused": False, **out}
            if out["status"] == "FINISHED":
                v, t = out["val"], out["test"]
                log(
                    f"[{trial.name}] finished: val rel err mean {100 * v['rel_err_mean']:.2f} %, "
                    f"test median rel err {100 * t['rel_err_median']:.2f} %, "
                    f"overest@5% (val) {100 * v['overest_5']:.2f} %"
                )
            else:
                log(f"[{trial.name}] FAILED: {out['error']}")
    except BaseException:  # Ctrl-C or a driver error: close what is open, so the UI shows it; a re-run resumes
        for ref, (_, run_id) in pending.items():
            ray.cancel(ref, force=True)
            client.set_tag(run_id, "vk.error", "interrupted (the sweep's driver stopped)")
            client.set_terminated(run_id, "KILLED")
        client.set_terminated(pid, "KILLED")
        raise
    ordered = [results[t.name] for t in trials]
    champion = select_champion(ordered, cfg)
    if champion is not None:
        champion = register(client, cfg, champion, info, alias=promote and cfg.gate is None)
        if promote and cfg.gate is not None:
            root = Path(certify_root) if certify_root else Path(info.folder).parent.parent / "certify"
            champion = apply_gate(client, cfg, champion, uri, root, address=address, log=log)
        if champion.get("alias"):
            log(
                f"champion: {champion['name']} (run {champion['run_id']}) registered as "
                f"models:/{champion['model']}@{champion['alias']} (version {champion['version']})"
            )
        else:
            log(
                f"champion candidate: {champion['name']} (run {champion['run_id']}) registered as "
                f"models:/{champion['model']}/{champion['version']}, not aliased"
                + (f" (gate: {champion['gate']['reason']})" if champion.get("gate") else "")
            )
    else:
        log(
            f"no trial qualified as champion (needs FINISHED and val over-estimation at alpha = "
            f"{cfg.selection.alpha} <= {cfg.selection.max_overestimation}); nothing registered"
        )
    _log_sweep_summary(client, pid, ordered, champion)
    client.set_terminated(pid, "FINISHED")
    return SweepResult(pid, exp_id, uri, ordered, champion, time.perf_counter() - t0)


def _print(message: str) -> None:
    print(message, file=sys.stderr, flush=True)  # progress on stderr: stdout stays for results (--json)


def _log_progress(client, running, started: float, log: Callable[[str], None]) -> None:
    """One line per running trial, from its MLflow metrics (works wherever the workers run)."""
    for trial, run_id in running:
        history = client.get_metric_history(run_id, "val_loss")
        if not history:
            log(f"[{trial.name}] queued or starting ({time.perf_counter() - started:.0f} s)")
            continue
        done, total = len(history), trial.optim.epochs
        rel = client.get_metric_history(run_id, "val_rel_err_mean")
        spent = (history[-1].timestamp - history[0].timestamp) / 1000.0
        eta = spent / max(done - 1, 1) * (total - done)
        log(
            f"[{trial.name}] epoch {done}/{total}: val loss {history[-1].value:.4g}, "
            f"val rel err {100 * rel[-1].value:.2f} %, ETA {eta / 60:.1f} min"
        )


def _params(params: dict[str, Any]):
    from mlflow.entities import Param

    return [Param(k, json.dumps(v) if isinstance(v, list | dict) else str(v)) for k, v in params.items()]


def select_champion(trials: list[dict[str, Any]], cfg: TrainConfig) -> dict[str, Any] | None:
    """Lowest validation mean relative error among FINISHED trials with val over-estimation within bounds."""
    key = f"overest_{round(cfg.selection.alpha * 100)}"
    ok = [t for t in trials if t["status"] == "FINISHED" and t["val"].get(key, 1.0) <= cfg.selection.max_overestimation]
    return min(ok, key=lambda t: t["val"]["rel_err_mean"]) if ok else None


def register(
    client, cfg: TrainConfig, champion: dict[str, Any], info: DatasetInfo, alias: bool = True
) -> dict[str, Any]:
    """Register the champion's kernel folder as a new version of the model, alias ``cfg.mlflow.alias`` (when
    ``alias``; else ``alias`` is None in the result)."""
    from mlflow.exceptions import MlflowException

    name = cfg.mlflow.registered_model
    try:
        client.get_registered_model(name)
    except MlflowException:
        client.create_registered_model(
            name, description="vk viability kernel phi(eta, d, b): kernel.json + weights.safetensors (no pickle)"
        )
    run = client.get_run(champion["run_id"])
    existing = [v for v in client.search_model_versions(f"name = '{name}' and run_id = '{champion['run_id']}'")]
    test = champion["test"]
    tags = {f"test_{k}": f"{v:.6g}" for k, v in test.items()}
    tags |= {"dataset": info.name, "dataset_hash": info.config_hash, "horizon": str(info.horizon), "dt": str(info.dt)}
    if info.parts:
        tags["dataset_union"] = ",".join(f"{p['name']}-{p['config_hash']}" for p in info.parts)
    description = (
        f"trial {champion['name']} of sweep {cfg.name} on dataset {info.name} ({info.config_hash}, "
        f"{info.labelled} labels, M = {info.horizon}, dt = {info.dt} s). Test: median rel err "
        f"{100 * test['rel_err_median']:.2f} %, p99 {100 * test['rel_err_p99']:.1f} %, RMSE {test['rmse']:.3f}, "
        f"R2 {test['r2']:.4f}, over-estimation at alpha 0/2/5/10 %: "
        + " / ".join(f"{100 * test[f'overest_{a}']:.2f} %" for a in (0, 2, 5, 10))
    )
    if existing:
        version = existing[0]
    else:
        source = f"{run.info.artifact_uri.rstrip('/')}/{ARTIFACT}"
        version = client.create_model_version(
            name, source, run_id=champion["run_id"], tags=tags, description=description
        )
    if not alias:
        return {**champion, "model": name, "alias": None, "version": str(version.version)}
    client.set_registered_model_alias(name, cfg.mlflow.alias, version.version)
    return {**champion, "model": name, "alias": cfg.mlflow.alias, "version": str(version.version)}


def gate_checks(cfg: TrainConfig, test: dict[str, float], certified: dict | None) -> list[dict[str, Any]]:
    """The gate's checks: per threshold set in ``cfg.gate``, ``{name, threshold, value, passed}``.

    Held-out over-estimation: the test split's rate at ``gate.alpha``; median relative error: the certify
    run's (all problems) when there is one, else the test split's; false-safe: the certify run's rate at
    ``gate.alpha`` (a failed check when the gate names a certify dataset and there is no result)."""
    from vk.service.certification import _akey

    g = cfg.gate
    checks = []
    if g.max_heldout_overestimation is not None:
        value = test.get(f"overest_{round(g.alpha * 100)}")
        if value is None:  # a margin the training metrics do not hold: from the test split's table
            value = float("nan")
        checks.append({"name": "heldout_overestimation", "threshold": g.max_heldout_overestimation, "value": value})
    if g.max_median_rel_error is not None:
        value = certified["all"]["rel_err_median"] if certified else test.get("rel_err_median", float("nan"))
        checks.append({"name": "median_rel_error", "threshold": g.max_median_rel_error, "value": value})
    if g.max_falsesafe is not None:
        value = certified["all"].get(f"falsesafe_{_akey(g.alpha)}") if certified else None
        checks.append({"name": "falsesafe", "threshold": g.max_falsesafe,
                       "value": float("nan") if value is None else value})  # fmt: skip
    for c in checks:
        c["passed"] = bool(math.isfinite(c["value"]) and c["value"] <= c["threshold"])
    return checks


def apply_gate(
    client,
    cfg: TrainConfig,
    champion: dict[str, Any],
    uri: str,
    certify_root: Path,
    *,
    certified: dict | None = None,
    address: str | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Gate the registered version of ``champion``: certify it on ``gate.certify`` (unless ``certified``, a
    certify run's metrics, is given), tag the version (``gate.*``) and alias it only if every check passes.
    Returns the champion with ``gate`` ({passed, reason, checks}) and ``alias`` (None when it failed)."""
    name, version = champion["model"], champion["version"]
    if certified is None and cfg.gate.certify is not None and cfg.gate.max_falsesafe is not None:
        from vk.service.certification import certify

        out = Path(certify_root) / f"gate-{name}-v{version}-{json_digest([uri, name, version, cfg.gate.certify])}"
        res = certify(f"models:/{name}/{version}", out, dataset=cfg.gate.certify, alphas=(0.0, cfg.gate.alpha),
                      tracking_uri=uri, address=address, progress=log, label="gate")  # fmt: skip
        certified = res["metrics"]
    checks = gate_checks(cfg, champion["test"], certified)
    failed = [c for c in checks if not c["passed"]]
    reason = (
        "; ".join(
            f"{c['name']} {c['value']:.4g} > {c['threshold']:.4g}"
            if math.isfinite(c["value"])
            else f"{c['name']}: no value (no certify run)"
            for c in failed
        )
        or "all checks passed"
    )
    tags = {"gate.passed": str(not failed).lower(), "gate.reason": reason, "gate.alpha": f"{cfg.gate.alpha:g}"}
    for c in checks:
        tags[f"gate.{c['name']}.threshold"] = f"{c['threshold']:.6g}"
        tags[f"gate.{c['name']}.value"] = f"{c['value']:.6g}"
        tags[f"gate.{c['name']}.passed"] = str(c["passed"]).lower()
    if cfg.gate.certify is not None:
        tags["gate.certify_dataset"] = cfg.gate.certify
    for k, v in tags.items():
        client.set_model_version_tag(name, version, k, v)
    gate = {"passed": not failed, "reason": reason, "checks": checks}
    if failed:
        log(f"gate: version {version} of {name} NOT promoted: {reason}")
        return {**champion, "alias": None, "gate": gate}
    client.set_registered_model_alias(name, cfg.mlflow.alias, version)
    log(f"gate: version {version} of {name} passed ({len(checks)} checks): models:/{name}@{cfg.mlflow.alias}")
    return {**champion, "alias": cfg.mlflow.alias, "gate": gate}


def sweep_table(trials: list[dict[str, Any]]) -> str:
    """The sweep's trials as a Markdown table (printed by ``vk train``, logged as ``sweep.md``)."""
    rows = [
        "| trial | status | val rel err mean | val overest@5% | test median rel err | test p99 | test overest@5% |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in trials:
        if t["status"] == "FINISHED":
            v, s = t["val"], t["test"]
            rows.append(
                f"| {t['name']} | FINISHED | {100 * v['rel_err_mean']:.2f} % | {100 * v['overest_5']:.2f} % | "
                f"{100 * s['rel_err_median']:.2f} % | {100 * s['rel_err_p99']:.1f} % | {100 * s['overest_5']:.2f} % |"
            )
        else:
            rows.append(f"| {t['name']} | FAILED: {t.get('error', '')[:80]} | | | | | |")
    return "\n".join(rows) + "\n"


def _log_sweep_summary(client, parent_id: str, trials: list[dict[str, Any]], champion) -> None:
    text = sweep_table(trials)
    if champion:
        text += f"\nchampion: {champion['name']} (run {champion['run_id']}), " + (
            f"models:/{champion['model']}@{champion['alias']} version {champion['version']}\n"
            if champion.get("alias")
            else f"models:/{champion['model']}/{champion['version']} (not aliased"
            + (f"; gate: {champion['gate']['reason']})\n" if champion.get("gate") else ")\n")
        )
        client.set_tag(parent_id, "vk.champion_run_id", champion["run_id"])
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "sweep.md").write_text(text)
        (Path(tmp) / "sweep.json").write_text(json.dumps(trials, indent=2, default=str))
        client.log_artifact(parent_id, str(Path(tmp) / "sweep.md"))
        client.log_artifact(parent_id, str(Path(tmp) / "sweep.json"))
    done = [t for t in trials if t["status"] == "FINISHED"]
    client.log_batch(
        parent_id,
        metrics=_metric_list(
            {"trials_finished": len(done), "trials_failed": len(trials) - len(done)}
            | ({"champion_val_rel_err_mean": champion["val"]["rel_err_mean"]} if champion else {})
        ),
    )


def _slice_for(info: DatasetInfo, points: int):
    """The paper's Fig. 2 OCP points for the dataset's OCP, cached in the dataset folder."""
    import pandas as pd

    cache = Path(info.folder) / f"slice-{points}.parquet"
    if cache.is_file():
        return pd.read_parquet(cache)
    from vk.config import VbocDatasetConfig
    from vk.service.slice import slice_frame

    cfg = VbocDatasetConfig.model_validate(read_manifest(info.folder)["config"])
    df = slice_frame(cfg, points, jit=False)
    with atomic_path(cache) as tmp:
        df.to_parquet(tmp, index=False)
    return df
