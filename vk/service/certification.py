"""``vk kernel certify``: the kernel against certified VBOC labels, its false-safe rate and relative error.

Two sources of VBOC problems (eq. (5)), each re-solved on Ray by machinery that already exists:

* a **dataset** (``--dataset``): a VBOC preset or YAML file, generated when missing by
  :func:`vk.service.generate.generate` (Ray actors, deterministic shards, resumable), or an existing
  dataset folder.  ``problems``, ``seed`` and ``near_wall_share`` override the preset: a fresh test set
  the kernel never saw is the training preset with a new seed (``--seed``) and near-wall sampling
  (``--near-walls``), one command.  Its labels gamma* are the certified maxima.
* an **evaluation's episodes** (``--episodes``): visited states where the kernel said viable (d from
  the actual velocity, b the box in use) drawn and re-solved by :func:`vk.service.falsesafe.check_evaluation`
  (plain Ray tasks, deterministic shard names, resumable; its folder is ``<out>/falsesafe``), nominal
  model; gamma* is its VBOC label of each state.

A problem is *false-safe at margin alpha* when (1 - alpha) phi(eta, d, b) > gamma* (the kernel, after
the margin, above the certified maximum: the MPC's terminal set (9) would accept a twist VBOC cannot
stop); the rate is over the solved problems (failed solves counted beside it), with a 95 % Wilson
interval.  The relative error is |phi - gamma*| / gamma*.  *Near a wall*: the smallest clearance
min_j |b_j| - r (:func:`vk.viability.certify.clearance`) below ``near_wall_gap`` (default 0.1 m): the
same metrics on that subset.

Outputs in ``--out``: ``manifest.json`` (the run's config and hash: a folder holding anything else is
refused; the same run again rewrites its own outputs), ``certify.json``, ``certify.md`` (the table) and
``counterexamples.parquet`` (the problems false-safe at ``counterexample_alpha``, default 0: the 15
inputs, gamma*, phi, clearance, near_wall; the input of ``vk generate --from-certify``).  When the model
is an MLflow model version (``models:/name/version`` or ``models:/name@alias``), the metrics are logged
on its run (``certify_<label>_<subset>_<metric>``), the files as its artifacts under ``certify/<label>`` and
the headline numbers as tags on the version (``certify.<label>.*``; ``certify.last`` names the latest label).
Every key holds the label (the dataset folder's name, ``gate``, or ``episodes-<evaluation>``): a version
certified on several sets keeps each set's numbers apart.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from vk.config import ConfigError, load_vboc
from vk.files import atomic_path, atomic_write_text, json_default, sha256_file
from vk.service.datasets import COUNTEREXAMPLES, json_digest, load_dataset, read_manifest
from vk.simulation.metrics import wilson
from vk.viability.certify import clearance
from vk.viability.vboc import INPUT_COLUMNS

__all__ = [
    "FORMAT",
    "CertifyInputError",
    "certify",
    "certify_metrics",
    "certify_table",
    "metric_label",
    "model_version",
    "read_certify",
]

FORMAT = "vk-certify/1"
SUBSETS = ("all", "near_wall")


class CertifyInputError(ValueError):
    """Bad input to a certify run (``argument``: which one, e.g. ``dataset``, ``alphas``); the CLI exits 2."""

    def __init__(self, argument: str, message: str):
        super().__init__(message)
        self.argument = argument


def certify_metrics(phi, gamma, near, alphas: Sequence[float]) -> dict[str, dict]:
    """Per subset (``all``, ``near_wall``): problems, solved, failed (gamma* NaN), and per alpha the false-safe
    count, rate and 95 % Wilson interval of (1 - alpha) phi > gamma*, the relative error |phi - gamma*| / gamma*
    (median, p90, p99) and the median signed relative error (phi - gamma*) / gamma* (> 0: over-estimates)."""
    phi, gamma, near = np.asarray(phi, float), np.asarray(gamma, float), np.asarray(near, bool)
    out = {}
    for subset, mask in (("all", np.ones(len(phi), bool)), ("near_wall", near)):
        p, g = phi[mask], gamma[mask]
        ok = np.isfinite(g) & (g > 0)
        p, g = p[ok], g[ok]
        n = len(g)
        rel, signed = np.abs(p - g) / g, (p - g) / g
        q = (lambda x, a: float(np.quantile(x, a))) if n else (lambda x, a: float("nan"))
        m = {
            "problems": int(mask.sum()),
            "solved": n,
            "failed": int(mask.sum()) - n,
            "rel_err_median": q(rel, 0.5),
            "rel_err_p90": q(rel, 0.9),
            "rel_err_p99": q(rel, 0.99),
            "signed_rel_err_median": q(signed, 0.5),
        }
        for a in alphas:
            k = int(np.sum((1.0 - a) * p > g))
            lo, hi = wilson(k, n)
            key = _akey(a)
            m |= {
                f"falsesafe_{key}": k / n if n else float("nan"),
                f"falsesafe_{key}_count": k,
                f"falsesafe_{key}_ci_lo": lo,
                f"falsesafe_{key}_ci_hi": hi,
            }
        out[subset] = m
    return out


def _akey(alpha: float) -> str:
    """The metric suffix of a margin: 0.05 -> ``5`` (percent, as the training's ``overest_5``)."""
    pct = 100 * alpha
    return f"{pct:g}".replace(".", "p")


def certify_table(result: dict) -> str:
    """The certify run's table (Markdown): per subset, the false-safe rate at each alpha with its 95 % interval
    and the relative error."""
    alphas = result["alphas"]
    head = (
        "| subset | problems | solved | failed | "
        + " | ".join(f"false-safe @ alpha = {a:g} [95 % CI]" for a in alphas)
        + " | rel. err. median | p90 | p99 | signed median |"
    )
    lines = [head, "|" + "---|" * (8 + len(alphas))]

    def pct(x: float) -> str:
        return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f} %"

    for subset in SUBSETS:
        m = result["metrics"][subset]
        cells = []
        for a in alphas:
            k = _akey(a)
            rate = m[f"falsesafe_{k}"]
            cells.append(
                "n/a"
                if rate is None or (isinstance(rate, float) and math.isnan(rate))
                else f"{pct(rate)} ({m[f'falsesafe_{k}_count']}) [{100 * m[f'falsesafe_{k}_ci_lo']:.2f}, "
                f"{100 * m[f'falsesafe_{k}_ci_hi']:.2f}]"
            )
        lines.append(
            f"| {subset} | {m['problems']} | {m['solved']} | {m['failed']} | "
            + " | ".join(cells)
            + f" | {pct(m['rel_err_median'])} | {pct(m['rel_err_p90'])} | {pct(m['rel_err_p99'])} "
            f"| {pct(m['signed_rel_err_median'])} |"
        )
    return "\n".join(lines) + "\n"


def read_certify(folder: str | Path) -> dict:
    """The record (``certify.json``) of a finished certify run; :class:`CertifyInputError` (``certify``) when
    ``folder`` is not one."""
    folder = Path(folder)
    file = folder / "certify.json"
    if not file.is_file() or not (folder / COUNTEREXAMPLES).is_file():
        raise CertifyInputError(
            "certify",
            f"{folder} is not a certify run (no certify.json and {COUNTEREXAMPLES}; make one with vk kernel certify)",
        )
    try:
        data = json.loads(file.read_text())
    except ValueError as exc:
        raise CertifyInputError("certify", f"{file}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CertifyInputError("certify", f"{file}: not a certify record (format {FORMAT!r})")
    return data


def model_version(ref: str, tracking_uri: str):
    """The MLflow model version a ``models:/name/version`` or ``models:/name@alias`` reference names (None for any
    other reference)."""
    if not str(ref).startswith("models:/"):
        return None
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    body = str(ref)[len("models:/") :]
    if "@" in body:
        name, alias = body.split("@", 1)
        return client.get_model_version_by_alias(name, alias)
    name, _, number = body.partition("/")
    return client.get_model_version(name, number)


# --- the problems -------------------------------------------------------------------------------------------


def _dataset_problems(ref: str, problems, seed, near_wall_share, address, workers, progress):
    """(rows with the 15 inputs, gamma (NaN unsolved); ocp, platform, dataset record) of a dataset ref."""
    from vk.service.generate import generate

    path = Path(ref)
    if (path / "manifest.json").is_file():
        if problems is not None or seed is not None or near_wall_share is not None:
            raise CertifyInputError(
                "dataset",
                f"{ref} is a dataset folder: --problems, --seed and --near-walls "
                "apply to a preset or YAML file (a dataset to generate)",
            )
        folder = path
    elif path.is_dir():
        raise CertifyInputError("dataset", f"{ref}: the folder has no manifest.json (not a vk dataset)")
    else:
        try:
            cfg = load_vboc(ref)
        except ConfigError as exc:
            raise CertifyInputError("dataset", f"{ref!r}: not a VBOC preset, file or dataset folder ({exc})") from None
        update = {k: v for k, v in (("problems", problems), ("seed", seed)) if v is not None}
        data = cfg.model_dump(mode="json") | update
        if near_wall_share is not None:
            data["sampling"] = data["sampling"] | {"near_wall_share": near_wall_share}
        if address is None and workers is not None:
            data["workers"] = workers
        try:
            cfg = type(cfg).model_validate(data)
        except Exception as exc:  # pydantic's ValidationError: the override is out of range
            raise CertifyInputError("dataset", f"{ref!r} with the overrides {update}: {exc}") from None
        progress(f"[certify] dataset {cfg.name} (seed {cfg.seed}, {cfg.problems} problems): generate or resume")
        folder = Path(generate(cfg, address=address, progress=progress)["path"])
    manifest = read_manifest(folder)
    if not manifest.get("complete"):
        raise CertifyInputError("dataset", f"{folder} is incomplete; resume it with vk generate")
    df = load_dataset(folder, labelled_only=False)
    gamma = np.where(df["success"].to_numpy(bool), df["gamma"].to_numpy(float), np.nan)
    rows = df[["problem_id", *INPUT_COLUMNS]].assign(gamma=gamma, source="dataset")
    cfg = manifest["config"]
    record = {
        "name": manifest["name"],
        "config_hash": manifest["config_hash"],
        "path": folder.resolve().name,
        "manifest_sha256": sha256_file(folder / "manifest.json"),
        "seed": manifest.get("seed"),
    }
    return rows, cfg["ocp"], cfg["platform"], record


def _episode_problems(eval_dir, model, samples, seed, vboc, out, address, workers, progress):
    """The same from an evaluation: its kernel-viable visited states re-solved by the false-safe check."""
    from vk.service.falsesafe import CheckInputError, check_evaluation

    try:
        res = check_evaluation(
            eval_dir,
            samples,
            ("nominal",),
            seed,
            Path(out) / "falsesafe",
            vboc=vboc,
            model=model,
            confirm=False,
            address=address,
            workers=workers,
            progress=progress,
        )
    except CheckInputError as exc:
        raise CertifyInputError("episodes" if exc.argument == "eval_dir" else exc.argument, str(exc)) from None
    df = pd.read_parquet(Path(out) / "falsesafe" / "falsesafe.parquet")
    if not len(df):
        df = pd.DataFrame(columns=[*INPUT_COLUMNS, "gamma", "variant", "episode_id", "step", "sample_id"])
    gamma = pd.to_numeric(df["gamma"], errors="coerce").to_numpy(float)
    gamma = np.where(df["verdict"].to_numpy() == "failed", np.nan, gamma) if "verdict" in df.columns else gamma
    rows = df[[c for c in ("variant", "episode_id", "step", *INPUT_COLUMNS) if c in df.columns]].copy()
    rows.insert(0, "problem_id", np.arange(len(rows)))
    rows = rows.assign(gamma=gamma, source="episodes")
    manifest = json.loads((Path(out) / "falsesafe" / "manifest.json").read_text())
    record = {"eval_dir": str(eval_dir), "falsesafe_config_hash": res["config_hash"], "states": res["states"]}
    return rows, res["ocp"], manifest["config"]["models"]["nominal"], record


# --- the run ------------------------------------------------------------------------------------------------


def certify(
    model: str | None,
    out: str | Path,
    *,
    dataset: str | None = None,
    episodes: str | Path | None = None,
    problems: int | None = None,
    seed: int | None = None,
    near_wall_share: float | None = None,
    near_wall_gap: float = 0.1,
    alphas: Sequence[float] = (0.0, 0.05),
    counterexample_alpha: float = 0.0,
    vboc: str = "paper",
    tracking_uri: str | None = None,
    label: str | None = None,
    address: str | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] = print,
) -> dict:
    """Certify the kernel ``model`` (any reference of :func:`vk.service.models.load_kernel`) on a dataset or an
    evaluation's episodes (exactly one); the result (also ``<out>/certify.json``).  See the module docstring.

    ``problems`` / ``seed``: with ``dataset`` a preset, its overrides; with ``episodes``, the states per cell
    (default 200) and the sample's seed (default 0).  ``vboc``: the OCP the episodes' states are re-solved with.
    """
    from vk.service.falsesafe import _kernel_digest
    from vk.service.models import load_kernel, resolve_tracking_uri
    from vk.service.provenance import code_version

    if (dataset is None) == (episodes is None):
        raise CertifyInputError("dataset", "give exactly one of --dataset and --episodes")
    alphas = sorted({float(a) for a in alphas})
    if not alphas or any(not 0 <= a < 1 for a in alphas):
        raise CertifyInputError("alphas", f"margins must be in [0, 1), got {alphas}")
    if not 0 <= counterexample_alpha < 1:
        raise CertifyInputError("counterexample_alpha", f"must be in [0, 1), got {counterexample_alpha}")
    if not 0 < near_wall_gap <= 1:
        raise CertifyInputError("near_wall_gap", f"must be in (0, 1] m, got {near_wall_gap}")
    if near_wall_share is not None and not 0 <= near_wall_share <= 1:
        raise CertifyInputError("near_walls", f"the near-wall share must be in [0, 1], got {near_wall_share}")
    if problems is not None and problems < 1:
        raise CertifyInputError("problems", f"must be >= 1, got {problems}")
    uri = resolve_tracking_uri(tracking_uri)
    kernel = load_kernel(model, uri)
    ref = str(model) if model is not None else "shipped"
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a certify folder (never overwritten); choose another --out")
    content = {
        "format": FORMAT,
        "kernel": _kernel_digest(kernel),
        "dataset": dataset if dataset is None or not Path(dataset).is_dir() else str(Path(dataset).resolve()),
        "episodes": None if episodes is None else str(Path(episodes).resolve()),
        "problems": problems,
        "seed": seed,
        "near_wall_share": near_wall_share,
        "near_wall_gap": near_wall_gap,
        "alphas": alphas,
        "counterexample_alpha": counterexample_alpha,
        **({"vboc": vboc} if episodes is not None else {}),
    }
    config_hash = json_digest(content)
    manifest_file = out / "manifest.json"
    if out.is_dir() and any(out.iterdir()):
        stored = json.loads(manifest_file.read_text()) if manifest_file.is_file() else {}
        if stored.get("config_hash") != config_hash:
            what = "another certify run" if stored else "something else (no manifest.json of a certify run)"
            raise FileExistsError(f"{out} holds {what}; not overwriting: choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        manifest_file,
        json.dumps(
            {"format": FORMAT, "config_hash": config_hash, "code_version": code_version(), "config": content},
            indent=2,
            default=json_default,
        )
        + "\n",
    )
    if dataset is not None:
        rows, ocp, platform, source = _dataset_problems(
            dataset, problems, seed, near_wall_share, address, workers, progress
        )
    else:
        rows, ocp, platform, source = _episode_problems(
            episodes, model, problems or 200, seed or 0, vboc, out, address, workers, progress
        )
    X = rows[INPUT_COLUMNS].to_numpy(dtype=float)
    phi = np.atleast_1d(kernel(X)).astype(float) if len(X) else np.empty(0)
    r = float(platform["safety_radius"])
    gap_m = clearance(X[:, 9:15], r) if len(X) else np.empty(0)
    near = gap_m < near_wall_gap
    gamma = rows["gamma"].to_numpy(dtype=float)
    metrics = certify_metrics(phi, gamma, near, alphas)
    rows = rows.assign(phi=phi, clearance=gap_m, near_wall=near)
    bad = rows[np.isfinite(gamma) & ((1.0 - counterexample_alpha) * phi > gamma)].reset_index(drop=True)
    bad = bad.assign(alpha=counterexample_alpha, excess=(1.0 - counterexample_alpha) * bad["phi"] / bad["gamma"] - 1)
    with atomic_path(out / COUNTEREXAMPLES) as tmp:
        bad.to_parquet(tmp, index=False)
    notes = []
    trained_on = (kernel.meta.get("dataset") or {}).get("config_hash")
    if dataset is not None and trained_on and trained_on == source.get("config_hash"):
        notes.append("the kernel was trained on this dataset: not a fresh test set (its held-out split is a part)")
    if (kernel.horizon, kernel.dt) != (None, None) and (kernel.horizon, kernel.dt) != (ocp["horizon"], ocp["dt"]):
        notes.append(
            f"the kernel's labels have M = {kernel.horizon}, dt = {kernel.dt} s; these have "
            f"M = {ocp['horizon']}, dt = {ocp['dt']} s"
        )
    label = label or (source.get("path") if dataset is not None else f"episodes-{Path(episodes).name}")
    result = {
        "format": FORMAT,
        "config_hash": config_hash,
        "label": label,
        "model": {
            "ref": ref,
            "name": kernel.meta.get("name"),
            "digest": content["kernel"],
            "mlflow": kernel.meta.get("mlflow"),
            "trained_on": kernel.meta.get("dataset"),
        },
        "dataset": source if dataset is not None else None,
        "episodes": source if episodes is not None else None,
        "ocp": ocp,
        "platform": platform,
        "alphas": alphas,
        "near_wall_gap": near_wall_gap,
        "near_wall_definition": f"min_j |b_j| - r < {near_wall_gap:g} m (r = {r:g} m)",
        "counterexample_alpha": counterexample_alpha,
        "counterexamples": len(bad),
        "counterexamples_sha256": sha256_file(out / COUNTEREXAMPLES),
        "metrics": metrics,
        "notes": notes,
        "code_version": code_version(),
    }
    version = None
    if ref.startswith("models:/"):
        version = model_version(ref, uri)
        result["model"]["version"] = {"name": version.name, "version": str(version.version), "run_id": version.run_id}
    clean = json.loads(json.dumps(result, default=json_default).replace("NaN", "null"))
    atomic_write_text(out / "certify.json", json.dumps(clean, indent=2) + "\n")
    text = (
        f"# Kernel certification: {ref} on {label}\n\n" + certify_table(result) + "\n"
        f"False-safe at alpha: (1 - alpha) phi > gamma* (the certified VBOC maximum), over the solved problems, "
        f"95 % Wilson interval. Near a wall: {result['near_wall_definition']}. {len(bad)} counterexamples "
        f"(alpha = {counterexample_alpha:g}) in {COUNTEREXAMPLES}.\n" + "".join(f"- note: {n}\n" for n in notes)
    )
    atomic_write_text(out / "certify.md", text)
    if version is not None:
        _log_to_mlflow(version, uri, result, out, label)
    result["table"] = certify_table(result)
    result["out_dir"] = str(out)
    progress(f"[certify] {ref} on {label}: {len(bad)} counterexamples -> {out}")
    return result


def metric_label(label: str) -> str:
    """``label`` as a part of an MLflow metric / tag key: letters, digits, '-', '.'; anything else '_'."""
    return re.sub(r"[^A-Za-z0-9.-]", "_", label) or "_"


def _log_to_mlflow(version, uri: str, result: dict, out: Path, label: str) -> None:
    """Metrics on the version's run, the files as its artifacts, the headline numbers as the version's tags."""
    import time

    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    key = metric_label(label)
    values = {
        f"certify_{key}_{s}_{k}": v
        for s, m in result["metrics"].items()
        for k, v in m.items()
        if isinstance(v, int | float) and v is not None
    }
    if version.run_id:
        now = int(time.time() * 1000)
        metrics = [Metric(k, float(v), now, 0) for k, v in values.items() if math.isfinite(float(v))]
        client.log_batch(version.run_id, metrics=metrics)
        for name in ("certify.json", "certify.md", COUNTEREXAMPLES):
            client.log_artifact(version.run_id, str(out / name), f"certify/{label}")
    m = result["metrics"]
    tags = {
        "certify.last": key,
        f"certify.{key}.label": label,
        f"certify.{key}.counterexamples": str(result["counterexamples"]),
        f"certify.{key}.near_wall_gap": f"{result['near_wall_gap']:g}",
    }
    for s in SUBSETS:
        tags[f"certify.{key}.{s}.rel_err_median"] = f"{m[s]['rel_err_median']:.6g}"
        for a in result["alphas"]:
            tags[f"certify.{key}.{s}.falsesafe_{_akey(a)}"] = f"{m[s][f'falsesafe_{_akey(a)}']:.6g}"
    for k, v in tags.items():
        client.set_model_version_tag(version.name, version.version, k, v)
