"""Distributed VBOC dataset generation on Ray.

One Ray actor per worker builds the VBOC solver once and solves whole shards;
the driver keeps one shard in flight per actor, records each finished shard in
``manifest.json`` (atomically) and prints progress.  Re-running skips complete
shards and rebuilds missing or corrupt ones.  A worker that dies (its process or its
node) is replaced and its shard goes to the workers that are left (``vk.service.pool``);
each shard's entry names the Ray node that solved it.

A counterexample dataset (``vk generate --from-certify CERT_DIR``: a config with a ``source``) is
generated the same way, its problems from the certify run (:func:`vk.service.datasets.source_problem`);
its manifest's ``source`` records the certify run (folder, config hash, kernel, model reference and
MLflow version) and the counterexamples' checksum.  A certify run of another OCP or platform is refused.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import ray

from vk.config import VbocDatasetConfig
from vk.files import atomic_write_text
from vk.service.datasets import (
    config_hash,
    dataset_dir,
    hashed_content,
    plot_dataset,
    resolve_source,
    shard_ranges,
    solve_shard,
    verify_shard,
)
from vk.service.outputs import check_ray
from vk.service.pool import ActorPool, ensure_ray, pool_size, vk_env_options
from vk.service.provenance import code_version

__all__ = ["generate"]

MAX_SHARD_RETRIES = 3


@ray.remote(num_cpus=1)
class ShardWorker:
    """Holds one VBOC solver (built once, its NLP compiled or loaded from the cache) and solves shards with it."""

    def __init__(self, config_json: str, before_shard: Callable[[int, Path], None] | None = None):
        from vk.viability.vboc import VbocSolver

        self.before_shard = before_shard
        self.cfg = VbocDatasetConfig.model_validate_json(config_json)
        self.solver = VbocSolver(self.cfg.platform, self.cfg.ocp)

    def describe(self) -> dict:
        return {
            "node": ray.get_runtime_context().get_node_id(),
            "build_seconds": self.solver.build_time,
            "compile_error": self.solver.compile_error,  # set when ocp.jit fell back to the uncompiled NLP
        }

    def solve(self, index: int, out_dir: str) -> dict:
        if self.before_shard is not None:
            self.before_shard(index, Path(out_dir))
        return solve_shard(self.solver, self.cfg, index, Path(out_dir))


def _earlier_nodes(path: Path) -> dict[str, str | None]:
    """sha256 -> Ray node of the shards an earlier run recorded (a resumed run keeps where they were solved)."""
    try:
        return {s["sha256"]: s.get("node") for s in json.loads(path.read_text())["shards"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _write_json_atomic(path: Path, data: dict) -> None:
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def _fmt_eta(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def generate(
    cfg: VbocDatasetConfig,
    address: str | None = None,
    progress: Callable[[str], None] = print,
    *,
    before_shard: Callable[[int, Path], None] | None = None,
) -> dict:
    """Generate (or resume) the dataset of ``cfg``; returns the manifest.

    ``before_shard(k, folder)`` (a test seam) runs in each worker before it solves shard k: a test
    kills the worker there."""
    cfg = resolve_source(cfg)
    out = dataset_dir(cfg)
    if not ray.is_initialized():  # a malformed or dead cluster address fails now, before anything is written
        check_ray(address)
    out.mkdir(parents=True, exist_ok=True)
    cfg_json = cfg.model_dump_json()
    cfg_file = out / "config.json"
    stored = json.loads(cfg_file.read_text()) if cfg_file.exists() else None
    content = hashed_content(cfg.model_dump(mode="json"))
    if stored is not None and hashed_content(stored) != content:
        raise FileExistsError(f"{out} holds a dataset of another config ({cfg_file}); not overwriting")
    if stored is None:
        _write_json_atomic(cfg_file, json.loads(cfg_json))

    for stale in out.glob(".shard-*.tmp"):  # left by a run killed while writing
        stale.unlink()
    ranges = shard_ranges(cfg)
    done: dict[int, dict] = {}
    earlier = _earlier_nodes(out / "manifest.json")
    for k in range(len(ranges)):
        entry = verify_shard(cfg, k, out)
        if entry is not None:
            done[k] = entry | {"node": earlier.get(entry["sha256"])}
        elif (out / f"shard-{k:05d}.parquet").exists():
            progress(f"shard {k}: corrupt or incomplete, rebuilding")
    todo = [k for k in range(len(ranges)) if k not in done]
    progress(
        f"[{cfg.name}] {out}: {len(ranges)} shards of {cfg.shard_size} ({cfg.problems} problems), "
        f"{len(done)} complete, {len(todo)} to solve (M = {cfg.ocp.horizon}, dt = {cfg.ocp.dt} s)"
    )
    manifest = {
        "name": cfg.name,
        "config_hash": config_hash(cfg),
        "seed": cfg.seed,
        "code_version": code_version(),
        "config": json.loads(cfg_json),
        "horizon": cfg.ocp.horizon,
        "dt": cfg.ocp.dt,
        **({"source": _source_record(cfg)} if cfg.source is not None else {}),
    }
    t_start = time.perf_counter()
    if todo:
        ensure_ray(address, cfg.workers)
        n_workers = pool_size(cfg.workers, len(todo))
        worker = ShardWorker.options(**vk_env_options())
        pool = ActorPool(
            lambda: worker.remote(cfg_json, before_shard),
            lambda actor, k: actor.solve.remote(k, str(out)),
            n_workers,
            max_retries=MAX_SHARD_RETRIES,
            progress=progress,
        )
        solved_now = labelled_now = seen = 0
        try:
            for o in pool.run(todo):
                for d in pool.described[seen:]:  # the workers' own warnings do not reach the driver
                    if d.get("compile_error"):
                        progress(
                            f"warning: a worker could not compile the VBOC NLP, solves uncompiled (slower): "
                            f"{d['compile_error']}"
                        )
                seen = len(pool.described)
                if o.lost is not None:
                    raise RuntimeError(f"shard {o.item}: its worker died {MAX_SHARD_RETRIES + 1} times; last: {o.lost}")
                entry = done[o.item] = o.result | {"node": o.node}
                solved_now += entry["rows"]
                labelled_now += entry["labelled"]
                elapsed = time.perf_counter() - t_start
                rate = solved_now / elapsed
                left = sum(len(ranges[j]) for j in range(len(ranges)) if j not in done)
                progress(
                    f"[{cfg.name}] shards {len(done)}/{len(ranges)}  {rate:.1f} OCP/s  "
                    f"success {100 * labelled_now / max(solved_now, 1):.1f} %  "
                    f"ETA {_fmt_eta(left / max(rate, 1e-9))}"
                )
                _write_json_atomic(
                    out / "manifest.json", _manifest(manifest, done, ranges, elapsed, solved_now, n_workers)
                )
        finally:
            pool.close()
        manifest["workers"] = n_workers
        manifest["worker_deaths"] = pool.deaths
        manifest["run_nodes"] = pool.nodes
        manifest["solver_build_seconds"] = [d["build_seconds"] for d in pool.described]
    elapsed = time.perf_counter() - t_start
    solved_now = sum(len(ranges[k]) for k in todo)
    final = _manifest(manifest, done, ranges, elapsed, solved_now, manifest.get("workers", 0))
    _write_json_atomic(out / "manifest.json", final)
    if final["complete"]:
        plot_dataset(out)
    t = final["totals"]
    progress(
        f"[{cfg.name}] complete: {t['labelled']} labelled of {t['problems']} problems "
        f"(success {100 * t['success_rate']:.2f} %), this run {elapsed:.1f} s -> {out} (report.png)"
    )
    final["path"] = str(out)
    return final


def _source_record(cfg: VbocDatasetConfig) -> dict:
    """A counterexample dataset's provenance: the certify run and the model it checked."""
    folder = Path(cfg.source.certify)
    info = json.loads((folder / "certify.json").read_text())
    return {
        "certify": folder.name,
        "certify_config_hash": info.get("config_hash"),
        "certify_dataset": info.get("dataset"),
        "model": info.get("model"),
        "alpha": info.get("counterexample_alpha"),
        "counterexamples": cfg.problems - cfg.source.boundary - cfg.source.near_walls,
        "counterexamples_sha256": cfg.source.counterexamples_sha256,
        "boundary": cfg.source.boundary,
        "near_walls": cfg.source.near_walls,
        "perturbation": cfg.source.perturbation,
    }


def _manifest(
    base: dict, done: dict[int, dict], ranges: list[range], elapsed: float, solved: int, workers: int
) -> dict:
    shards = [done[k] for k in sorted(done)]
    problems = sum(s["rows"] for s in shards)
    labelled = sum(s["labelled"] for s in shards)
    solve_seconds = sum(s["solve_seconds"] for s in shards)
    labelled_rate_run = None
    if solved and elapsed > 0:
        run_labelled = sum(s["labelled"] for s in shards if s["seconds"] is not None)
        labelled_rate_run = run_labelled / elapsed
    return base | {
        "complete": len(done) == len(ranges),
        "shards_total": len(ranges),
        "shards": shards,
        "totals": {
            "problems": problems,
            "labelled": labelled,
            "failed": problems - labelled,
            "success_rate": labelled / problems if problems else 0.0,
            "solve_seconds": solve_seconds,
            "labelled_per_solve_second": labelled / solve_seconds if solve_seconds else None,
        },
        "throughput": {
            "run_wall_seconds": elapsed,
            "run_problems": solved,
            "workers": workers,
            "labelled_per_second": labelled_rate_run,
            "labelled_per_second_per_worker": labelled_rate_run / workers if labelled_rate_run and workers else None,
        },
    }
