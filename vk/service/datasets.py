"""VBOC datasets as Parquet shards with a manifest: schema, atomic writes, resume, loading.

Layout: ``<root>/<name>-<config hash>/shard-NNNNN.parquet`` + ``manifest.json``
(+ ``config.json``).  Shard k holds problems k*K .. (k+1)*K - 1; problem i is
sampled from ``numpy.random.default_rng([seed, i])``, so a shard's content does
not depend on which worker solved it or in what order.  Every problem is a row,
solved or not; only rows with ``success`` are labels.

A counterexample dataset (a config with a ``source``: ``vk generate --from-certify``) has the same
layout and schema; problem i is the i-th counterexample of the certify run, then perturbations of
them and near-wall problems (:func:`source_problem`), its rows' ``provenance`` says which
(``counterexample``, ``boundary``, ``near_wall``), and its manifest's ``source`` records the certify
run, its model and their checksums.  Near-wall sampling (``sampling.near_wall_share``) draws the
paper's problem from ``default_rng([seed, i])`` first, then moves it next to a wall with the same
generator (:func:`vk.viability.certify.near_wall_problem`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from vk.config import VbocDatasetConfig
from vk.files import atomic_path, sha256_file
from vk.service.predict import InputFileError
from vk.viability.vboc import INPUT_COLUMNS, VbocProblem, VbocSolver, roll_pitch_range, sample_problem

__all__ = [
    "COUNTEREXAMPLES",
    "INPUT_COLUMNS",
    "SCHEMA",
    "ManifestError",
    "SourceError",
    "config_hash",
    "dataset_dir",
    "load_dataset",
    "read_manifest",
    "read_table",
    "resolve_source",
    "shard_ranges",
    "solve_shard",
    "source_problem",
    "verify_shard",
]

CONTENT_COLUMNS = ["problem_id", "seed", *INPUT_COLUMNS, "gamma", "success", "status", "iterations", "attempts"]

UNITS = {
    "eta_0..eta_2": "rad (roll, pitch, yaw; ZYX Euler angles)",
    "d_0..d_5": "1 (unit twist direction: v_x, v_y, v_z world, m/s; omega_x..z body, rad/s)",
    "b_0..b_5": "m (face distances x_lo, x_hi, y_lo, y_hi, z_lo, z_hi from the state's position)",
    "gamma": "twist norm ||[v; omega]|| (m/s and rad/s mixed); NaN when not solved",
    "solve_time_s": "s (wall time of all attempts)",
    "dt": "s (OCP step)",
}

SCHEMA = pa.schema(
    [pa.field("problem_id", pa.int64()), pa.field("seed", pa.int64())]
    + [pa.field(c, pa.float64()) for c in INPUT_COLUMNS]
    + [
        pa.field("gamma", pa.float64()),
        pa.field("success", pa.bool_()),
        pa.field("status", pa.string()),
        pa.field("iterations", pa.int32()),
        pa.field("attempts", pa.int32()),
        pa.field("solve_time_s", pa.float64()),
        pa.field("horizon", pa.int32()),
        pa.field("dt", pa.float64()),
        pa.field("provenance", pa.string()),
    ],
    metadata={"units": json.dumps(UNITS), "format": "vk-vboc/1"},
)


def json_digest(data) -> str:
    """12 hex digits of the SHA-256 of ``data`` as canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:12]


def hashed_content(data: dict) -> dict:
    """What of a dataset config's JSON (``cfg.model_dump(mode="json")`` or a stored ``config.json``)
    determines its content: less ``root`` and ``workers``, less the near-wall sampling fields while
    ``near_wall_share`` is 0 and less an unset ``source`` (so datasets made before those fields keep their
    hash), and less the certify run's path and the model check (its ``counterexamples_sha256`` names its
    content)."""
    out = {k: v for k, v in data.items() if k not in ("root", "workers")}
    sampling = dict(out.get("sampling") or {})
    if not sampling.get("near_wall_share"):
        sampling.pop("near_wall_share", None)
        sampling.pop("near_wall_gap", None)
    out["sampling"] = sampling
    if out.get("source") is None:
        out.pop("source", None)
    else:
        out["source"] = {k: v for k, v in out["source"].items() if k not in ("certify", "model")}
    return out


def config_hash(cfg: VbocDatasetConfig) -> str:
    """Hash of everything that determines the dataset's content (not where or how many workers)."""
    return json_digest(hashed_content(cfg.model_dump(mode="json")))


COUNTEREXAMPLES = "counterexamples.parquet"  # a certify run's file of problems where (1 - alpha) phi > gamma*


class SourceError(ValueError):
    """A counterexample dataset's ``source`` that cannot be used (``field``: which; the CLI's exit code 2)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


def resolve_source(cfg: VbocDatasetConfig) -> VbocDatasetConfig:
    """``cfg`` with its ``source`` resolved: the certify folder absolute, ``counterexamples_sha256`` its
    counterexamples' checksum and ``problems`` their count plus ``boundary`` plus ``near_walls``.  Refused
    (:class:`SourceError`) when the folder is not a certify run, was certified with another OCP or platform
    than ``cfg``'s (an unrelated dataset), names another model than ``source.model``, or its counterexamples
    changed since the config recorded their checksum.  A config without a source is returned as it is."""
    src = cfg.source
    if src is None:
        return cfg
    folder = Path(src.certify).resolve()
    info_file, ce_file = folder / "certify.json", folder / COUNTEREXAMPLES
    if not info_file.is_file() or not ce_file.is_file():
        raise SourceError(
            "source.certify",
            f"{folder} is not a certify run (no certify.json and {COUNTEREXAMPLES}; make one with vk kernel certify)",
        )
    try:
        info = json.loads(info_file.read_text())
        ocp, platform = info["ocp"], info["platform"]
    except (ValueError, KeyError, TypeError) as exc:
        raise SourceError("source.certify", f"{info_file}: not a certify run's record ({exc})") from None
    if ocp != cfg.ocp.model_dump(mode="json") or platform != cfg.platform.model_dump(mode="json"):
        raise SourceError(
            "source.certify",
            f"{folder} certified the kernel with another OCP or platform than this "
            "dataset's: its problems would mix labels of another problem",
        )
    if src.model is not None and src.model != info.get("model", {}).get("ref"):
        raise SourceError(
            "source.model", f"the certify run checked {info.get('model', {}).get('ref')!r}, not {src.model!r}"
        )
    sha = sha256_file(ce_file)
    if src.counterexamples_sha256 is not None and src.counterexamples_sha256 != sha:
        raise SourceError(
            "source.counterexamples_sha256",
            f"{ce_file} changed since this dataset was configured "
            f"(checksum {sha[:12]}, recorded "
            f"{src.counterexamples_sha256[:12]})",
        )
    n = pq.read_metadata(ce_file).num_rows
    total = n + src.boundary + src.near_walls
    if total < 1:
        raise SourceError(
            "source", f"{folder} has no counterexamples and source.boundary + near_walls is 0: no problems"
        )
    source = src.model_copy(update={"certify": str(folder), "counterexamples_sha256": sha})
    return cfg.model_copy(update={"source": source, "problems": total})


_SOURCE_INPUTS: dict[str, np.ndarray] = {}


def _source_inputs(cfg: VbocDatasetConfig) -> np.ndarray:
    """The counterexamples' 15 inputs (n, 15) of a resolved source (cached per process)."""
    key = f"{cfg.source.certify}:{cfg.source.counterexamples_sha256}"
    if key not in _SOURCE_INPUTS:
        file = Path(cfg.source.certify) / COUNTEREXAMPLES
        if sha256_file(file) != cfg.source.counterexamples_sha256:
            raise SourceError("source.counterexamples_sha256", f"{file} changed while the dataset was generated")
        _SOURCE_INPUTS[key] = pd.read_parquet(file, columns=INPUT_COLUMNS).to_numpy(dtype=float)
    return _SOURCE_INPUTS[key]


def source_problem(cfg: VbocDatasetConfig, i: int) -> tuple[VbocProblem, str]:
    """Problem ``i`` of the dataset and its provenance: ``ocp`` (the paper's random problem, moved next to a wall
    with probability ``sampling.near_wall_share``: ``near_wall``), or for a resolved ``source`` the i-th
    counterexample, a perturbation of counterexample (i - n) mod n (``boundary``; a random problem turned into
    a near wall when there are none), or a near-wall problem; each from ``default_rng([seed, i])``."""
    from vk.viability.certify import near_wall_problem, perturb_problem

    r = cfg.platform.safety_radius
    rp = roll_pitch_range(cfg.platform, cfg.sampling)
    rng = np.random.default_rng([cfg.seed, i])
    gap = cfg.sampling.near_wall_gap
    if cfg.source is None:
        problem = sample_problem(rng, cfg.sampling, r, rp)
        if cfg.sampling.near_wall_share > 0 and rng.uniform() < cfg.sampling.near_wall_share:
            return near_wall_problem(rng, problem, r, gap), "near_wall"
        return problem, "ocp"
    z = _source_inputs(cfg)
    n = len(z)
    if i < n:
        return VbocProblem(z[i, 0:3], z[i, 3:9], z[i, 9:15]), "counterexample"
    if i < n + cfg.source.boundary:
        if n:
            return perturb_problem(rng, z[(i - n) % n], cfg.source.perturbation, r, rp, cfg.sampling.b_max), "boundary"
        return near_wall_problem(rng, sample_problem(rng, cfg.sampling, r, rp), r, gap), "boundary"
    return near_wall_problem(rng, sample_problem(rng, cfg.sampling, r, rp), r, gap), "near_wall"


def dataset_dir(cfg: VbocDatasetConfig) -> Path:
    return Path(cfg.root) / f"{cfg.name}-{config_hash(cfg)}"


def shard_ranges(cfg: VbocDatasetConfig) -> list[range]:
    K = cfg.shard_size
    return [range(s, min(s + K, cfg.problems)) for s in range(0, cfg.problems, K)]


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.parquet"


def content_hash(table: pa.Table) -> str:
    """Hash of the deterministic columns (everything but measured solve times)."""
    df = table.select(CONTENT_COLUMNS).to_pandas()
    return hashlib.sha256(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes()).hexdigest()


def solve_shard(solver: VbocSolver, cfg: VbocDatasetConfig, index: int, out_dir: Path) -> dict:
    """Solve shard ``index`` and write it atomically; returns its manifest entry."""
    ids = shard_ranges(cfg)[index]
    rows, kinds = [], []
    t0 = time.perf_counter()
    for i in ids:
        problem, kind = source_problem(cfg, i)
        kinds.append(kind)
        res = solver.solve(problem, key=(cfg.seed, i))
        rows.append(
            [
                i,
                cfg.seed,
                *problem.vector,
                res.gamma,
                res.success,
                res.status,
                res.iterations,
                res.attempts,
                res.solve_time,
            ]
        )
    seconds = time.perf_counter() - t0
    df = pd.DataFrame(rows, columns=[*CONTENT_COLUMNS, "solve_time_s"])
    df["horizon"] = cfg.ocp.horizon
    df["dt"] = cfg.ocp.dt
    df["provenance"] = kinds
    meta = dict(SCHEMA.metadata)
    meta[b"config_hash"] = config_hash(cfg).encode()
    meta[b"shard"] = str(index).encode()
    table = pa.Table.from_pandas(df, schema=SCHEMA.with_metadata(meta), preserve_index=False)
    path = out_dir / shard_name(index)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return _shard_entry(index, path, table, seconds)


def read_table(path: Path) -> pa.Table | None:
    """The Parquet table at ``path``, or None when it is missing or unreadable (a shard to solve again)."""
    if not path.is_file():
        return None
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException):
        return None


def verify_shard(cfg: VbocDatasetConfig, index: int, out_dir: Path) -> dict | None:
    """The manifest entry of an existing complete shard, or None if missing or corrupt."""
    path = out_dir / shard_name(index)
    table = read_table(path)
    if table is None:
        return None
    ids = shard_ranges(cfg)[index]
    meta = table.schema.metadata or {}
    if (
        meta.get(b"config_hash") != config_hash(cfg).encode()
        or table.num_rows != len(ids)
        or table.column("problem_id").to_pylist() != list(ids)
        or not table.schema.remove_metadata().equals(SCHEMA.remove_metadata())
    ):
        return None
    return _shard_entry(index, path, table, None)


def _shard_entry(index: int, path: Path, table: pa.Table, seconds: float | None) -> dict:
    """A shard's manifest entry; ``seconds`` is the wall time when solved in this run, else None."""
    return {
        "index": index,
        "file": path.name,
        "rows": table.num_rows,
        "labelled": int(pa.compute.sum(table.column("success")).as_py() or 0),
        "sha256": sha256_file(path),
        "content_sha256": content_hash(table),
        "seconds": seconds,
        "solve_seconds": float(pa.compute.sum(table.column("solve_time_s")).as_py() or 0.0),
    }


class ManifestError(InputFileError):
    """A dataset's ``manifest.json`` that cannot be used as it is (not JSON, cut short, a field missing or of
    the wrong type, a shard it names missing or changed); the message names the file, the field and what to
    do.  The CLI's exit code 2, like every bad input file."""

    def __init__(self, path: Path, field: str, reason: str):
        self.path, self.field = path, field
        where = f"{path}: {field}" if field else str(path)
        super().__init__(f"dataset manifest {where}: {reason}")


#: the manifest's fields a reader relies on: name -> (JSON types, what it is)
_MANIFEST_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "name": ((str,), "a text"),
    "config_hash": ((str,), "a text"),
    "complete": ((bool,), "true or false"),
    "horizon": ((int,), "an integer"),
    "dt": ((int, float), "a number"),
    "config": ((dict,), "an object"),
    "shards": ((list,), "a list"),
}
_SHARD_FIELDS: dict[str, tuple[tuple[type, ...], str]] = {
    "index": ((int,), "an integer"),
    "file": ((str,), "a file name"),
    "rows": ((int,), "an integer"),
    "sha256": ((str,), "a text"),
}
_REDO = "re-run vk generate for this dataset (it resumes), or give another dataset"


def _check_fields(path: Path, data: dict, spec: dict, prefix: str = "") -> None:
    for key, (types, what) in spec.items():
        if key not in data:
            raise ManifestError(path, f"{prefix}{key}", f"missing (a complete manifest has it); {_REDO}")
        value = data[key]
        if not isinstance(value, types) or (bool not in types and isinstance(value, bool)):
            raise ManifestError(path, f"{prefix}{key}", f"must be {what}, got {value!r:.60}; {_REDO}")


def validate_manifest(path: Path, data) -> dict:
    """``data`` (the parsed ``manifest.json`` at ``path``) when it has every field a reader relies on, each of
    its type, every shard a plain file name in the folder; else :class:`ManifestError` naming the field."""
    if not isinstance(data, dict):
        raise ManifestError(path, "", f"must be a JSON object, got {type(data).__name__}; {_REDO}")
    _check_fields(path, data, _MANIFEST_FIELDS)
    _check_fields(path, data["config"], {"platform": ((dict,), "an object"), "sampling": ((dict,), "an object")},
                  "config.")  # fmt: skip
    for i, entry in enumerate(data["shards"]):
        if not isinstance(entry, dict):
            raise ManifestError(path, f"shards.{i}", f"must be an object, got {entry!r:.60}; {_REDO}")
        _check_fields(path, entry, _SHARD_FIELDS, f"shards.{i}.")
        name = entry["file"]
        if not name or Path(name).name != name or name in (".", ".."):
            raise ManifestError(path, f"shards.{i}.file", f"must be a file name in the dataset folder, got {name!r}")
    return data


def read_manifest(path: str | os.PathLike) -> dict:
    """The manifest of a dataset folder (or of the manifest file itself), validated (:func:`validate_manifest`):
    a folder without one is :class:`FileNotFoundError`, a manifest that is not JSON or lacks a field
    :class:`ManifestError`."""
    path = Path(path)
    if path.is_dir():
        path = path / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"no manifest.json at {path.parent}: not a vk dataset folder")
    try:
        data = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise ManifestError(path, "", f"not a text file; {_REDO}") from None
    except json.JSONDecodeError as exc:
        raise ManifestError(
            path,
            "",
            f"not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg}): damaged or cut short; {_REDO}",
        ) from None
    return validate_manifest(path, data)


def load_dataset(path: str | os.PathLike, labelled_only: bool = True, verify: bool = True) -> pd.DataFrame:
    """All rows of a dataset folder as a DataFrame (only labels by default).

    With ``verify`` each shard's checksum is checked against the manifest; a shard the manifest names that is
    missing, changed or unreadable is a :class:`ManifestError` naming the shard's field.
    The same files read as a Ray Dataset with ``ray.data.read_parquet(folder)``.
    """
    folder = Path(path)
    manifest = read_manifest(folder)
    where = folder / "manifest.json" if folder.is_dir() else folder
    folder = where.parent
    frames = []
    for i, entry in enumerate(manifest["shards"]):
        file = folder / entry["file"]
        if not file.is_file():
            raise ManifestError(where, f"shards.{i}.file", f"names {file}, which does not exist; {_REDO}")
        if verify and sha256_file(file) != entry["sha256"]:
            raise ManifestError(
                where,
                f"shards.{i}.sha256",
                f"{file}: checksum differs from the manifest (corrupt or replaced); {_REDO}",
            )
        table = read_table(file)
        if table is None:
            raise ManifestError(where, f"shards.{i}.file", f"{file} is not a readable Parquet file; {_REDO}")
        frames.append(table.to_pandas())
    df = pd.concat(frames, ignore_index=True) if frames else SCHEMA.empty_table().to_pandas()
    return df[df["success"]].reset_index(drop=True) if labelled_only else df


def plot_dataset(folder: str | os.PathLike) -> Path:
    """``report.png`` in a dataset folder: gamma, solve time and iterations histograms, success by status."""
    import matplotlib.pyplot as plt

    from vk.service import plotting  # noqa: F401  (selects the Agg backend)

    folder = Path(folder)
    manifest = read_manifest(folder)
    df = load_dataset(folder, labelled_only=False, verify=False)
    ok = df[df["success"]]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    axes[0, 0].hist(ok["gamma"], bins=80, color="tab:blue")
    axes[0, 0].set_xlabel("gamma = max viable twist norm")
    axes[0, 0].set_ylabel("labelled samples")
    axes[0, 1].hist(df["solve_time_s"] * 1e3, bins=80, color="tab:orange")
    axes[0, 1].set_xlabel("solve time per problem [ms] (all attempts)")
    axes[0, 1].set_yscale("log")
    axes[1, 0].hist(df["iterations"], bins=60, color="tab:green")
    axes[1, 0].set_xlabel("IPOPT iterations (last attempt)")
    counts = df["status"].value_counts()
    axes[1, 1].barh(counts.index.astype(str), counts.to_numpy(), color="0.5")
    axes[1, 1].set_xscale("log")
    axes[1, 1].set_xlabel("problems by solver status")
    t = manifest["totals"]
    fig.suptitle(
        f"{manifest['name']} ({manifest['config_hash']}): {t['labelled']} labelled of {t['problems']} "
        f"({100 * t['success_rate']:.2f} %), M = {manifest['horizon']}, dt = {manifest['dt']} s"
    )
    fig.tight_layout()
    path = folder / "report.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
