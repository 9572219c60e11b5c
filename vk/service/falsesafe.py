"""The kernel checked on an evaluation's visited states: the false-safe rate, re-solved by VBOC on Ray.

For every cell of an evaluation (a variant and the plant its episodes flew) a seeded sample of the
visited states where the kernel said viable (h(x_k, box_k) >= 0 with the step's own box, mode
``nominal``: :func:`vk.viability.certify.sample_visited`) is re-solved by VBOC
(:func:`vk.viability.certify.viability_gap`) with each model: ``nominal`` (the platform the controller
and the kernel know) and any plant preset or file (the true vehicle: the platform scaled by the plant's
mass, inertia and thrust factors, :func:`vk.simulation.plant.replace_platform`; its input noise, delay and
wind are not part of VBOC).  Every model re-solves the same states.  A state is *false-safe* when VBOC
finds it not viable; the rate is over the states VBOC decided (solver failures and states outside
their box are counted beside it, never as either), with a 95 % Wilson interval.

The kernel is the evaluation's own (its config's ``model``, resolved as :func:`vk.service.evaluate.evaluate`
does; None: the shipped kernel), checked against the one its summary records; alpha is each variant's
MPC ``terminal.alpha``; the VBOC problem is that of ``experiments/vboc/paper.yaml`` (the shipped kernel's
labels: M = 25, dt = 0.04 s) unless told otherwise.

The work is split into deterministic shards (per cell and model, ``shard_size`` states each), solved by
plain Ray tasks (a worker process keeps its solvers between tasks) and written atomically by the driver
to ``<out>/shards/<cell>-<model>-<i>.parquet``; a re-run of the same check skips the shards that are
complete, so an interrupted check resumes.  ``<out>/manifest.json`` holds the check's config and its
hash: an output folder that holds anything else is refused.  At the end: ``falsesafe.parquet`` (one
row per checked state and model), ``falsesafe.json`` and ``falsesafe.md`` (the table).
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import ray

from vk.config import ConfigError, EvalConfig, PlatformConfig, VbocOcpConfig, load_plant, load_vboc
from vk.files import atomic_path, atomic_write_text, json_default, sha256_file
from vk.service.datasets import json_digest, read_table
from vk.service.generate import _fmt_eta
from vk.simulation.metrics import wilson
from vk.simulation.plant import replace_platform
from vk.viability.certify import BOX_COLUMNS, STATE_NAMES, kernel_b_max, sample_visited, viability_gap
from vk.viability.vboc import INPUT_COLUMNS, VbocSolver

__all__ = ["FORMAT", "CheckInputError", "check_evaluation", "falsesafe_table", "summarize"]

FORMAT = "vk-falsesafe/1"
NOMINAL = "nominal"  # the model name of the controller's own platform
_RESULT_COLUMNS = ["gamma", "verdict", "status", "witness", "solves", "solve_time_s", "iterations", "attempts"]


class CheckInputError(ValueError):
    """Bad input to a check (``argument``: which one, e.g. ``eval_dir``, ``models``); the CLI exits 2."""

    def __init__(self, argument: str, message: str):
        super().__init__(message)
        self.argument = argument


@dataclass(frozen=True)
class _Model:
    name: str
    platform: PlatformConfig
    plant: dict | None  # the plant config it came from (None: nominal)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.@+=-]", "_", text)


# --- the Ray side: one task per shard; a worker process keeps its solvers --------------------------------

_SOLVERS: dict[str, VbocSolver] = {}


def _solver(platform_json: str, ocp_json: str) -> VbocSolver:
    key = platform_json + ocp_json
    if key not in _SOLVERS:
        _SOLVERS[key] = VbocSolver(
            PlatformConfig.model_validate_json(platform_json), VbocOcpConfig.model_validate_json(ocp_json)
        )
    return _SOLVERS[key]


def solve_states(
    platform_json: str, ocp_json: str, b_max: float, confirm: bool, states: np.ndarray, keys: list[tuple[int, ...]]
) -> dict:
    """Certify each row of ``states`` (n, 18: the 12 state values, box lo, box hi); the columns of a shard."""
    solver = _solver(platform_json, ocp_json)
    cols: dict[str, list] = {c: [] for c in [*_RESULT_COLUMNS, *INPUT_COLUMNS]}
    for row, key in zip(np.asarray(states, dtype=float), keys, strict=True):
        try:
            c = viability_gap(solver, row[:12], row[12:15], row[15:18], b_max, confirm=confirm, key=key)
        except Exception as exc:  # one state's failure is a recorded failure, not the end of the shard
            vals = [float("nan"), "failed", f"error: {type(exc).__name__}: {exc}"[:200], None, 0, 0.0, 0, 0]
            vec = [float("nan")] * len(INPUT_COLUMNS)
        else:
            vals = [c.gamma, c.verdict, c.status, c.witness, c.solves, c.solve_time, c.iterations, c.attempts]
            vec = c.problem.vector.tolist() if c.problem is not None else [float("nan")] * len(INPUT_COLUMNS)
        for name, v in zip([*_RESULT_COLUMNS, *INPUT_COLUMNS], [*vals, *vec], strict=True):
            cols[name].append(v)
    return {"columns": cols, "build_seconds": solver.build_time, "compile_error": solver.compile_error}


_solve_task = ray.remote(num_cpus=1)(solve_states)


# --- reading the evaluation -------------------------------------------------------------------------------


def _read_evaluation(eval_dir: Path) -> tuple[EvalConfig, pd.DataFrame, dict]:
    if not eval_dir.exists():
        raise CheckInputError("eval_dir", f"{eval_dir}: no such folder")
    if not eval_dir.is_dir():
        raise CheckInputError("eval_dir", f"{eval_dir}: not a folder")
    missing = [n for n in ("config.json", "episodes.parquet", "steps") if not (eval_dir / n).exists()]
    if missing:
        raise CheckInputError(
            "eval_dir", f"{eval_dir}: not an evaluation folder (no {', '.join(missing)}; see `vk evaluate`)"
        )
    try:
        cfg = EvalConfig.model_validate(json.loads((eval_dir / "config.json").read_text()))
        episodes = pd.read_parquet(eval_dir / "episodes.parquet")
    except (ValueError, OSError, pa.ArrowException) as exc:
        raise CheckInputError("eval_dir", f"{eval_dir}: unreadable evaluation ({str(exc).splitlines()[0]})") from None
    if not {"episode_id", "variant", "plant"} <= set(episodes.columns):
        raise CheckInputError("eval_dir", f"{eval_dir}/episodes.parquet lacks episode_id, variant or plant")
    summary_file = eval_dir / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else {}
    return cfg, episodes, summary


def _models(names: Sequence[str], cfg: EvalConfig) -> list[_Model]:
    if not names:
        raise CheckInputError("models", "no model to re-solve with (e.g. nominal,mismatch)")
    out = []
    for name in names:
        if name == NOMINAL:
            out.append(_Model(NOMINAL, cfg.platform, None))
            continue
        try:
            plant = load_plant(name)
        except ConfigError as exc:
            raise CheckInputError("models", f"{name!r}: not a plant preset or file ({exc})") from None
        out.append(_Model(name, replace_platform(cfg.platform, plant), plant.model_dump(mode="json")))
    slugs = [_slug(m.name) for m in out]
    if len(set(slugs)) != len(slugs):
        raise CheckInputError("models", f"models named twice: {', '.join(names)}")
    return out


def _kernel(cfg: EvalConfig, summary: dict, model: str | None):
    """The evaluation's kernel (as :func:`vk.service.evaluate.evaluate` resolves it), or ``model``; refused when
    the reference now resolves to another kernel than the one the summary records (a moved alias)."""
    from vk.service.models import load_kernel

    ref = model if model is not None else cfg.model
    kernel = load_kernel(ref, cfg.mlflow.tracking_uri)
    flown = summary.get("model_info") or {}
    if model is None and flown:
        ran = ((flown.get("mlflow") or {}).get("run_id"), flown.get("name"))
        now = ((kernel.meta.get("mlflow") or {}).get("run_id"), kernel.meta.get("name"))
        if ran != now:
            raise CheckInputError(
                "model",
                f"the evaluation flew kernel {flown.get('label')} (run {ran[0]}); {ref or 'shipped'} now resolves to "
                f"{now[1]} (run {now[0]}): name the flown kernel with --model",
            )
    return kernel, ref or "shipped"


def _kernel_digest(kernel) -> str:
    h = hashlib.sha256()
    for W, c in kernel.layers:
        h.update(np.ascontiguousarray(W).tobytes())
        h.update(np.ascontiguousarray(c).tobytes())
    for a in (kernel.in_mean, kernel.in_std, np.array([kernel.out_shift, kernel.out_scale])):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(json.dumps([kernel.arch.model_dump(mode="json"), kernel.features], sort_keys=True).encode())
    return h.hexdigest()[:16]


def _cells(episodes: pd.DataFrame, variants: Sequence[str] | None) -> list[tuple[str, str, list[str]]]:
    """(variant, plant, episode ids sorted) per cell, in the order the episodes table first names them."""
    known = list(dict.fromkeys(episodes["variant"]))
    if variants is not None:
        unknown = [v for v in variants if v not in known]
        if unknown:
            raise CheckInputError("variants", f"no variant {', '.join(unknown)} in the evaluation ({', '.join(known)})")
    cells = []
    for (variant, plant), rows in episodes.groupby(["variant", "plant"], sort=False):
        if variants is None or variant in variants:
            cells.append((str(variant), str(plant), sorted(rows["episode_id"].astype(str))))
    return cells


def _alpha(cfg: EvalConfig, variant: str) -> float:
    from vk.config import load_mpc
    from vk.service.episodes import EpisodeRunner

    runner = EpisodeRunner(cfg)
    try:
        return float(runner.mpc_config(runner.cell(variant)).terminal.alpha)
    except KeyError:  # a variant the config no longer names: the evaluation's MPC preset
        return float(load_mpc(cfg.mpc).terminal.alpha)


# --- shards -----------------------------------------------------------------------------------------------


def _shard_ok(path: Path, config_hash: str, ids: list[int]) -> pd.DataFrame | None:
    table = read_table(path)
    if table is None:
        return None
    meta = table.schema.metadata or {}
    if meta.get(b"config_hash") != config_hash.encode() or table.column("sample_id").to_pylist() != ids:
        return None
    return table.to_pandas()


def _write_shard(path: Path, df: pd.DataFrame, config_hash: str, cell: str, model: str, index: int) -> None:
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta.update({b"format": FORMAT.encode(), b"config_hash": config_hash.encode(), b"cell": cell.encode(),
                 b"model": model.encode(), b"shard": str(index).encode()})  # fmt: skip
    with atomic_path(path) as tmp:
        pq.write_table(table.replace_schema_metadata(meta), tmp)


# --- results ----------------------------------------------------------------------------------------------


_SUMMARY_COLUMNS = [
    "variant", "plant", "model", "alpha", "visited", "eligible", "checked", "viable", "false_safe", "failed",
    "outside", "rate", "ci_lo", "ci_hi", "worst_rate", "worst_ci_hi", "witnesses", "median_gap",
    "false_safe_median_excess",
]  # fmt: skip


def summarize(rows: pd.DataFrame) -> pd.DataFrame:
    """Per (variant, plant, model): checked states, viable, false-safe (not viable), failed, outside, the rate
    false-safe / decided with its 95 % Wilson interval, and the worst case (every undecided state false-safe)."""
    out = []
    if not len(rows):
        return pd.DataFrame(columns=_SUMMARY_COLUMNS)
    for (variant, plant, model), g in rows.groupby(["variant", "plant", "model"], sort=False):
        counts = g["verdict"].value_counts()
        viable, fs = int(counts.get("viable", 0)), int(counts.get("not_viable", 0))
        failed, outside = int(counts.get("failed", 0)), int(counts.get("outside", 0))
        decided = viable + fs
        lo, hi = wilson(fs, decided)
        worst = fs + failed + outside
        bad = g[g["verdict"] == "not_viable"]
        out.append(
            {
                "variant": variant,
                "plant": plant,
                "model": model,
                "alpha": float(g["alpha"].iloc[0]),
                "visited": int(g["visited"].iloc[0]),
                "eligible": int(g["eligible"].iloc[0]),
                "checked": len(g),
                "viable": viable,
                "false_safe": fs,
                "failed": failed,
                "outside": outside,
                "rate": fs / decided if decided else float("nan"),
                "ci_lo": lo,
                "ci_hi": hi,
                "worst_rate": worst / len(g) if len(g) else float("nan"),
                "worst_ci_hi": wilson(worst, len(g))[1],
                "witnesses": int((g["witness"] == True).sum()),  # noqa: E712 (a nullable column)
                "median_gap": float((g["gamma"] - g["speed"]).median()) if g["gamma"].notna().any() else float("nan"),
                "false_safe_median_excess": float((bad["speed"] - bad["gamma"]).median()) if len(bad) else float("nan"),
            }
        )
    return pd.DataFrame(out, columns=_SUMMARY_COLUMNS)


def _with_empty_cells(table: pd.DataFrame, samples: list[pd.DataFrame], models: list[_Model]) -> pd.DataFrame:
    """The summary with a row (nothing checked) for each cell and model without a sampled state, in cell order."""
    have = {(r.variant, r.plant, r.model): r._asdict() for r in table.itertuples(index=False)}
    out = []
    for sample in samples:
        variant, plant = sample.attrs["cell"]
        for m in models:
            row = have.get((variant, plant, m.name))
            if row is None:
                zero = dict.fromkeys(["checked", "viable", "false_safe", "failed", "outside", "witnesses"], 0)
                nan = dict.fromkeys(["rate", "worst_rate", "median_gap", "false_safe_median_excess"], float("nan"))
                row = {"variant": variant, "plant": plant, "model": m.name, "alpha": sample.attrs["alpha"],
                       "visited": sample.attrs["visited"], "eligible": sample.attrs["eligible"], **zero, **nan,
                       "ci_lo": 0.0, "ci_hi": 1.0, "worst_ci_hi": 1.0}  # fmt: skip
            out.append(row)
    return pd.DataFrame(out, columns=_SUMMARY_COLUMNS)


def falsesafe_table(table: pd.DataFrame) -> str:
    """The summary table as Markdown (the table ``vk kernel falsesafe`` prints)."""
    head = ("| variant | plant | model | alpha | eligible / visited | checked | false-safe | rate [95 % CI] "
            "| failed | outside | worst case (CI hi) |")  # fmt: skip
    lines = [head, "|" + "---|" * 11]
    for r in table.itertuples():
        rate = "n/a" if np.isnan(r.rate) else f"{100 * r.rate:.1f} % [{100 * r.ci_lo:.1f}, {100 * r.ci_hi:.1f}]"
        worst = "n/a" if np.isnan(r.worst_rate) else f"{100 * r.worst_rate:.1f} % ({100 * r.worst_ci_hi:.1f})"
        lines.append(
            f"| {r.variant} | {r.plant} | {r.model} | {r.alpha:g} | {r.eligible} / {r.visited} | {r.checked} "
            f"| {r.false_safe} | {rate} | {r.failed} | {r.outside} | {worst} |"
        )
    return "\n".join(lines) + "\n"


def _report(result: dict, table: pd.DataFrame) -> str:
    k, o = result["kernel"], result["ocp"]
    return (
        f"# Kernel false-safe check: {result['eval_dir']}\n\n"
        f"Kernel {k['name']} ({k['ref']}), b_max {k['b_max']} m. For each cell (variant, plant) up to "
        f"{result['samples_per_cell']} visited states with h(x, box) >= 0 (modes {', '.join(result['modes'])}; "
        f"{result.get('sample', 'uniform')} sample, seed {result['seed']}) re-solved by VBOC (M = {o['horizon']}, "
        f"dt = {o['dt']} s, {o['solver']}) with each model "
        f"({', '.join(result['models'])}). False-safe: VBOC finds the state not viable (gamma* < ||nu|| and no "
        f"trajectory from it comes to rest in the eroded box). Rate over the states VBOC decided, 95 % Wilson "
        f"interval; failed (solver) and outside (position outside its box) are not counted in the rate; the worst "
        f"case counts them as false-safe.\n\n" + falsesafe_table(table) + "\n"
        + "".join(f"- note: {n}\n" for n in result["notes"])
    )  # fmt: skip


# --- the check --------------------------------------------------------------------------------------------


def check_evaluation(
    eval_dir: str | Path,
    samples_per_cell: int = 200,
    models: Sequence[str] = (NOMINAL, "mismatch"),
    seed: int = 0,
    out: str | Path | None = None,
    *,
    variants: Sequence[str] | None = None,
    modes: Sequence[str] = ("nominal",),
    sample: str = "uniform",
    vboc: str | VbocOcpConfig = "paper",
    model: str | None = None,
    confirm: bool = True,
    shard_size: int = 25,
    address: str | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] = print,
) -> dict:
    """Check (or resume checking) the kernel on the visited states of the evaluation ``eval_dir``; the result
    (also ``<out>/falsesafe.json``).  See the module docstring.

    ``models``: ``nominal`` and plant presets or files; ``variants``: the cells to check (default: all);
    ``modes``: the supervisor modes whose steps count (default ``nominal``); ``sample``: ``uniform`` or
    ``boundary`` (the states nearest the kernel's boundary, :func:`vk.viability.certify.sample_visited`);
    ``vboc``: a VBOC preset or file
    (its ``ocp``) or an OCP config; ``model``: the kernel, when not the evaluation's; ``confirm``: look for a
    witness before calling a state not viable (:func:`vk.viability.certify.viability_gap`).
    """
    from vk.service.pool import ensure_ray, vk_env_options
    from vk.service.provenance import code_version

    eval_dir = Path(eval_dir)
    if samples_per_cell < 1:
        raise CheckInputError("samples", f"samples per cell must be >= 1, got {samples_per_cell}")
    if shard_size < 1:
        raise CheckInputError("shard_size", f"shard size must be >= 1, got {shard_size}")
    if sample not in ("uniform", "boundary"):
        raise CheckInputError("sample", f"must be uniform or boundary, got {sample!r}")
    cfg, episodes, summary = _read_evaluation(eval_dir)
    model_list = _models(list(models), cfg)
    kernel, kernel_ref = _kernel(cfg, summary, model)
    b_max = kernel_b_max(kernel)
    if isinstance(vboc, VbocOcpConfig):
        ocp = vboc
    else:
        try:
            ocp = load_vboc(vboc).ocp
        except ConfigError as exc:
            raise CheckInputError("vboc", f"{vboc!r}: not a VBOC preset or file ({exc})") from None
    cells = _cells(episodes, variants)
    notes = []
    if (kernel.horizon, kernel.dt) != (None, None) and (kernel.horizon, kernel.dt) != (ocp.horizon, ocp.dt):
        notes.append(f"the kernel's labels have M = {kernel.horizon}, dt = {kernel.dt} s; this check solves "
                     f"M = {ocp.horizon}, dt = {ocp.dt} s")  # fmt: skip
    unmodelled = ("input_noise", "input_delay", "wind_x", "wind_y", "wind_z")
    if any(m.plant and any(m.plant.get(f) for f in unmodelled) for m in model_list):
        notes.append("VBOC re-solves with a plant's mass, inertia and thrust; its input noise, delay and wind are "
                     "not modelled")  # fmt: skip

    # the sample: per cell, seeded by the cell's name (adding a cell leaves the others' samples alone)
    samples, steps_sha = [], {}
    for variant, plant, eids in cells:
        frames = []
        for eid in eids:
            path = eval_dir / "steps" / f"{eid}.parquet"
            if not path.is_file():
                raise CheckInputError("eval_dir", f"{path}: missing (an incomplete evaluation; re-run `vk evaluate`)")
            steps_sha[eid] = sha256_file(path)
            frames.append(pd.read_parquet(path).assign(episode_id=eid))
        alpha = _alpha(cfg, variant)
        cell_seed = [seed, zlib.crc32(f"{variant}\0{plant}".encode())]
        s = sample_visited(frames, kernel, alpha, samples_per_cell, cell_seed, modes=modes, b_max=b_max,
                           strategy=sample)  # fmt: skip
        keep = ["episode_id", "step", *STATE_NAMES, *BOX_COLUMNS, "mode", "margin", "phi", "speed"]
        s2 = s[[c for c in keep if c in s.columns]].copy()
        s2.insert(0, "sample_id", np.arange(len(s2)))
        s2 = s2.assign(
            variant=variant, plant=plant, alpha=alpha, eligible=s.attrs["eligible"], visited=s.attrs["steps"]
        )
        s2.attrs = {
            "cell": (variant, plant),
            "alpha": alpha,
            "eligible": s.attrs["eligible"],
            "visited": s.attrs["steps"],
        }
        samples.append(s2)
    slugs = [_slug(v) for v, _, _ in cells]
    if len(set(slugs)) != len(slugs):
        slugs = [_slug(f"{v}@{p}") for v, p, _ in cells]

    content = {
        "format": FORMAT,
        "evaluation": {"config": json.loads((eval_dir / "config.json").read_text()), "steps": steps_sha},
        "samples_per_cell": samples_per_cell,
        "seed": seed,
        "modes": list(modes),
        "variants": [v for v, _, _ in cells],
        "models": {m.name: m.platform.model_dump(mode="json") for m in model_list},
        "ocp": ocp.model_dump(mode="json"),
        "kernel": _kernel_digest(kernel),
        "b_max": b_max,
        "confirm": confirm,
        "shard_size": shard_size,
        **({"sample": sample} if sample != "uniform" else {}),
    }
    config_hash = json_digest(content)
    out = Path(out) if out is not None else eval_dir / "falsesafe"
    manifest_file = out / "manifest.json"
    if out.exists():
        if not out.is_dir():
            raise FileExistsError(f"{out} is a file, not a check folder (never overwritten); choose another --out")
        if any(out.iterdir()):
            stored = json.loads(manifest_file.read_text()) if manifest_file.is_file() else {}
            if stored.get("config_hash") != config_hash:
                what = "another check" if stored else "something else (no manifest.json of a check)"
                raise FileExistsError(f"{out} holds {what}; not overwriting: choose another --out")

    # the checks passed: from here on the check writes
    shard_dir = out / "shards"
    shard_dir.mkdir(parents=True, exist_ok=True)
    for stale in shard_dir.glob(".*.tmp"):  # left by a run killed while writing
        stale.unlink()
    atomic_write_text(
        manifest_file,
        json.dumps({"format": FORMAT, "config_hash": config_hash, "code_version": code_version(), "config": content},
                   indent=2, default=json_default) + "\n",
    )  # fmt: skip
    shards = []  # (path, cell slug, model, index, the shard's sample rows)
    for slug, cell_sample in zip(slugs, samples, strict=True):
        for m in model_list:
            for i, start in enumerate(range(0, len(cell_sample), shard_size)):
                rows = cell_sample.iloc[start : start + shard_size]
                path = shard_dir / f"{slug}-{_slug(m.name)}-{i:03d}.parquet"
                shards.append((path, slug, m, i, rows))
    done = {}
    for path, *_, rows in shards:
        df = _shard_ok(path, config_hash, rows["sample_id"].tolist())
        if df is not None:
            done[path] = df
    todo = [s for s in shards if s[0] not in done]
    n_states = sum(len(s[4]) for s in shards)
    progress(
        f"[falsesafe] {eval_dir}: {len(cells)} cells x {len(model_list)} models, {n_states} states in "
        f"{len(shards)} shards, {len(done)} complete, {len(todo)} to solve (kernel {kernel.meta.get('name')}, "
        f"M = {ocp.horizon}, dt = {ocp.dt} s) -> {out}"
    )
    t0 = time.perf_counter()
    solved = 0
    if todo:
        ensure_ray(address, workers)
        task = _solve_task.options(**vk_env_options())
        ocp_json = ocp.model_dump_json()
        refs = {}
        for s in todo:
            path, slug, m, i, rows = s
            states = rows[[*STATE_NAMES, *BOX_COLUMNS]].to_numpy(dtype=float)
            keys = [(seed, zlib.crc32(slug.encode()), int(k)) for k in rows["sample_id"]]
            refs[task.remote(m.platform.model_dump_json(), ocp_json, b_max, confirm, states, keys)] = s
        left, warned = len(todo), False
        try:
            while refs:
                [ref], _ = ray.wait(list(refs), num_returns=1)
                path, slug, m, i, rows = refs.pop(ref)
                res = ray.get(ref)
                if res["compile_error"] and not warned:
                    warned = True
                    progress(f"warning: a worker could not compile the VBOC NLP, solves uncompiled (slower): "
                             f"{res['compile_error']}")  # fmt: skip
                df = rows.reset_index(drop=True).assign(model=m.name, **res["columns"])
                _write_shard(path, df, config_hash, slug, m.name, i)
                done[path] = df
                solved += len(df)
                left -= 1
                elapsed = time.perf_counter() - t0
                rate = solved / elapsed if elapsed > 0 else float("nan")
                remaining = sum(len(s[4]) for s in todo if s[0] not in done)
                progress(
                    f"[falsesafe] shards {len(done)}/{len(shards)}  {rate:.2f} states/s  "
                    f"ETA {_fmt_eta(remaining / max(rate, 1e-9))}"
                )
        finally:
            for ref in refs:
                ray.cancel(ref)
    wall = time.perf_counter() - t0

    frames = [done[s[0]] for s in shards]
    rows = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if len(rows):
        rows["witness"] = rows["witness"].astype("boolean")
        rows["false_safe"] = rows["verdict"] == "not_viable"
    table = _with_empty_cells(summarize(rows), samples, model_list)
    if not len(rows):
        notes.append("no visited state where the kernel said viable: nothing to check")
    with atomic_path(out / "falsesafe.parquet") as tmp:
        rows.to_parquet(tmp, index=False)
    result = {
        "format": FORMAT,
        "config_hash": config_hash,
        "eval_dir": str(eval_dir),
        "out_dir": str(out),
        "kernel": {"ref": kernel_ref, "name": kernel.meta.get("name"), "digest": content["kernel"], "b_max": b_max},
        "models": {
            m.name: {
                "plant": m.plant,
                "mass": m.platform.mass,
                "inertia": list(m.platform.inertia),
                "thrust_coefficient": m.platform.thrust_coefficient,
            }
            for m in model_list
        },
        "ocp": content["ocp"],
        "samples_per_cell": samples_per_cell,
        "seed": seed,
        "modes": list(modes),
        "sample": sample,
        "cells": table.astype(object).where(table.notna(), None).to_dict(orient="records"),  # NaN: null
        "states": len(rows),
        "run": {
            "states_solved": solved,
            "shards_solved": len(todo),
            "shards_total": len(shards),
            "wall_s": wall,
            "states_per_s": solved / wall if solved and wall > 0 else None,
            "solver_calls_total": int(rows["solves"].sum()) if len(rows) else 0,
        },
        "notes": notes,
        "code_version": code_version(),
    }
    atomic_write_text(out / "falsesafe.json", json.dumps(result, indent=2, default=json_default) + "\n")
    atomic_write_text(out / "falsesafe.md", _report(result, table))
    result["table"] = falsesafe_table(table)
    return result
