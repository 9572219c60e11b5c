"""The whole loop, end to end (``vk pipeline``): generate -> train -> certify -> (counterexamples -> train) ->
gate -> evaluate.

1. the dataset of the vboc preset (:func:`vk.service.generate.generate`);
2. the train preset's sweep on it, the champion registered without the alias (round 0);
3. each of ``loop.rounds`` rounds: the round's model certified on the ``loop.probe`` dataset
   (:func:`vk.service.certification.certify`), a counterexample dataset generated from that certify run
   (its counterexamples, ``loop.boundary`` perturbations, ``loop.near_walls`` near-wall problems;
   ``vk generate --from-certify``) and the sweep run again on the union;
4. every round's model certified on the gate's fresh test set (``gate.certify``): the rounds table,
   data size against accuracy (``rounds.md``, ``rounds.parquet`` in the pipeline's folder, and MLflow
   artifacts and per-round metrics of the last round's run);
5. the promotion gate on the last round's model (:func:`vk.service.sweeps.apply_gate`): ``@alias`` only
   if it passes, else :class:`NoChampion` with the reason (tagged on the version);
6. the eval preset with the new champion.

Every step resumes: the datasets by their shards, the sweeps by their MLflow runs, the certify runs by
their folders (``<out>/round-<k>/probe`` and ``test``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from vk.config import EvalConfig, TrainConfig, VbocDatasetConfig

__all__ = ["NoChampion", "rounds_table", "run_pipeline"]


class NoChampion(ValueError):
    """The training sweep registered no model, or the gate refused it: nothing to evaluate (the CLI's exit
    code 2)."""


ROUND_COLUMNS = [
    "round",
    "datasets",
    "labels",
    "train_labels",
    "counterexamples_added",
    "version",
    "test_rel_err_median",
    "test_overest_0",
    "test_overest_5",
    "certify_problems",
    "rel_err_median",
    "falsesafe_0",
    "falsesafe_5",
    "near_wall_problems",
    "near_wall_falsesafe_0",
    "near_wall_rel_err_median",
]


def rounds_table(rounds: pd.DataFrame) -> str:
    """The rounds as Markdown: data size against accuracy (held-out split and the fresh test set)."""

    def pct(x) -> str:
        return "n/a" if x is None or pd.isna(x) else f"{100 * x:.2f} %"

    lines = [
        "| round | labels (train) | + counterexample problems | version | held-out median rel. err. "
        "| held-out over-est. @ 0 / 5 % | test set: median rel. err. | false-safe @ 0 % | @ 5 % "
        "| near walls: false-safe @ 0 % (n) | near walls: median rel. err. |",
        "|" + "---|" * 11,
    ]
    for r in rounds.itertuples():
        lines.append(
            f"| {r.round} | {r.labels} ({r.train_labels}) | {r.counterexamples_added} | {r.version} "
            f"| {pct(r.test_rel_err_median)} | {pct(r.test_overest_0)} / {pct(r.test_overest_5)} "
            f"| {pct(r.rel_err_median)} | {pct(r.falsesafe_0)} | {pct(r.falsesafe_5)} "
            f"| {pct(r.near_wall_falsesafe_0)} ({r.near_wall_problems}) | {pct(r.near_wall_rel_err_median)} |"
        )
    return "\n".join(lines) + "\n"


def _counterexample_config(vboc: VbocDatasetConfig, certify_dir: Path, k: int, loop, ref: str) -> VbocDatasetConfig:
    """Round ``k``'s counterexample dataset: the base's platform, OCP and sampling, the certify run's problems."""
    from vk.config.vboc import VbocSourceConfig

    source = VbocSourceConfig(certify=str(certify_dir), boundary=loop.boundary, near_walls=loop.near_walls, model=ref)
    data = vboc.model_dump(mode="json") | {
        "name": f"{vboc.name}-cex{k}",
        "seed": vboc.seed + 1000 * k,
        "problems": 1,
        "source": source.model_dump(mode="json"),
    }
    return VbocDatasetConfig.model_validate(data)


def run_pipeline(
    name: str,
    address: str | None = None,
    tracking_uri: str | None = None,
    log: Callable[[str], None] = print,
    *,
    vboc: VbocDatasetConfig | None = None,
    train: TrainConfig | None = None,
    ev: EvalConfig | None = None,
    out: str | Path | None = None,
) -> dict:
    """Run the loop of the presets ``name`` (see the module docstring); ``vboc``, ``train``, ``ev``: those configs
    as already loaded (e.g. with overrides); ``out``: the pipeline's folder (default: ``pipeline/<name>-<hash>``
    beside the dataset root).  Returns ``{dataset, datasets, model, model_version, tracking_uri, rounds, gate,
    out, evaluation, seconds}`` (``evaluation``: the evaluation's summary).

    Before step 1, before anything is written: the Ray address (``address``, else ``RAY_ADDRESS``) and the
    tracking URIs (``tracking_uri``, else the train config's and ``MLFLOW_TRACKING_URI``) are well formed
    (:class:`vk.service.outputs.MalformedAddress`) and answer (:class:`vk.service.reach.Unreachable`)."""
    from mlflow.tracking import MlflowClient

    from vk.config import load_eval, load_train, load_vboc
    from vk.files import atomic_path, atomic_write_text
    from vk.service.certification import certify
    from vk.service.datasets import json_digest
    from vk.service.evaluate import evaluate
    from vk.service.generate import generate
    from vk.service.outputs import check_ray, check_tracking
    from vk.service.sweeps import _metric_list, apply_gate, run_sweep

    t0 = time.perf_counter()
    vboc = vboc or load_vboc(name)
    train = train or load_train(name)
    ev = ev or load_eval(name)
    # before step 1: the services every step uses
    check_ray(address)
    uri = check_tracking(tracking_uri, "--tracking-uri")  # the evaluation's (and the sweep's, when given)
    if not tracking_uri and train.mlflow.tracking_uri:
        check_tracking(train.mlflow.tracking_uri, "train.mlflow.tracking_uri")  # the sweep's
    sweep_uri = tracking_uri or train.mlflow.tracking_uri or uri
    loop, gate = train.loop, train.gate
    rounds = loop.rounds if loop is not None and loop.probe else 0
    steps = 4 + 2 * rounds
    digest = json_digest(
        [vboc.model_dump(mode="json", exclude={"root", "workers"}), train.model_dump(mode="json"), sweep_uri]
    )
    out = Path(out) if out is not None else Path(vboc.root).parent / "pipeline" / f"{name}-{digest}"
    out.mkdir(parents=True, exist_ok=True)
    step = 1
    log(f"vk pipeline {name}: {step}/{steps} dataset {vboc.name} ({vboc.problems} VBOC problems) -> {out}")
    manifest = generate(vboc, address=address, progress=log)
    # the dataset just made: the preset by name, or (a changed config) its folder
    datasets = [name if vboc == load_vboc(name) else manifest["path"]]
    if tracking_uri:
        train = train.model_copy(update={"mlflow": train.mlflow.model_copy(update={"tracking_uri": tracking_uri})})

    def sweep(k: int):
        cfg = type(train).model_validate(train.model_dump() | {"dataset": tuple(datasets) if k else datasets[0]})
        log(f"vk pipeline {name}: {step}/{steps} training sweep {cfg.name}, round {k} ({len(datasets)} dataset(s))")
        res = run_sweep(cfg, address=address, tracking_uri=tracking_uri, log=log, promote=False)
        if res.champion is None:
            raise NoChampion(f"round {k}: the training sweep produced no champion (see the sweep table); stopped")
        return cfg, res

    rows, added = [], 0
    step += 1
    cfg, res = sweep(0)
    certified = None
    for k in range(rounds + 1):
        champion = res.champion
        ref = f"models:/{champion['model']}/{champion['version']}"
        test = champion["test"]
        row = {
            "round": k,
            "datasets": len(datasets),
            "labels": None,
            "train_labels": None,
            "counterexamples_added": added,
            "version": champion["version"],
            "test_rel_err_median": test.get("rel_err_median"),
            "test_overest_0": test.get("overest_0"),
            "test_overest_5": test.get("overest_5"),
        }
        row |= _labels(res)
        if gate is not None and gate.certify:
            c = certify(
                ref,
                out / f"round-{k}" / "test",
                dataset=gate.certify,
                alphas=(0.0, gate.alpha),
                tracking_uri=sweep_uri,
                address=address,
                progress=log,
                label=f"test-round-{k}",
            )
            certified = c["metrics"]
            a, w = certified["all"], certified["near_wall"]
            row |= {
                "certify_problems": a["solved"],
                "rel_err_median": a["rel_err_median"],
                "falsesafe_0": a["falsesafe_0"],
                "falsesafe_5": a.get("falsesafe_5"),
                "near_wall_problems": w["solved"],
                "near_wall_falsesafe_0": w["falsesafe_0"],
                "near_wall_rel_err_median": w["rel_err_median"],
            }
        rows.append(row)
        if k == rounds:
            break
        step += 1
        log(f"vk pipeline {name}: {step}/{steps} round {k + 1}: certify {ref} on the probe set {loop.probe}")
        probe = certify(
            ref,
            out / f"round-{k}" / "probe",
            dataset=loop.probe,
            alphas=(0.0, 0.05),
            tracking_uri=sweep_uri,
            address=address,
            progress=log,
            label=f"probe-round-{k}",
        )
        cex = _counterexample_config(vboc, Path(probe["out_dir"]), k + 1, loop, ref)
        log(
            f"vk pipeline {name}: round {k + 1}: {probe['counterexamples']} counterexamples + {loop.boundary} "
            f"near them + {loop.near_walls} near walls -> dataset {cex.name}"
        )
        m = generate(cex, address=address, progress=log)
        datasets.append(m["path"])
        added += m["totals"]["problems"]
        step += 1
        cfg, res = sweep(k + 1)
    table = pd.DataFrame(rows).reindex(columns=ROUND_COLUMNS)
    text = rounds_table(table)
    with atomic_path(out / "rounds.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    atomic_write_text(out / "rounds.md", f"# vk pipeline {name}: the counterexample rounds\n\n" + text)
    log(text)
    client = MlflowClient(tracking_uri=res.tracking_uri, registry_uri=res.tracking_uri)
    run_id = res.champion["run_id"]
    for r in rows:
        values = {f"pipeline_{k}": v for k, v in r.items() if isinstance(v, int | float) and k != "round"}
        client.log_batch(run_id, metrics=_metric_list(values, step=int(r["round"])))
    client.log_artifact(run_id, str(out / "rounds.md"), "pipeline")
    client.log_artifact(run_id, str(out / "rounds.parquet"), "pipeline")
    # the gate: the last round's model, with its test-set certification
    step += 1
    champion = res.champion
    if gate is not None:
        log(f"vk pipeline {name}: {step}/{steps} gate on version {champion['version']}")
        champion = apply_gate(
            client, cfg, champion, res.tracking_uri, out, certified=certified, address=address, log=log
        )
        if not champion.get("alias"):
            atomic_write_text(
                out / "pipeline.json",
                json.dumps({"rounds": rows, "gate": champion["gate"], "datasets": datasets}, indent=2, default=str),
            )
            raise NoChampion(
                f"the gate refused version {champion['version']} of {champion['model']}: "
                f"{champion['gate']['reason']} (tagged gate.reason); evaluation skipped; rounds in "
                f"{out / 'rounds.md'}"
            )
    else:
        client.set_registered_model_alias(champion["model"], cfg.mlflow.alias, champion["version"])
    ref = f"models:/{train.mlflow.registered_model}@{train.mlflow.alias}"
    mlflow_cfg = ev.mlflow.model_copy(update={"tracking_uri": tracking_uri})
    ev = type(ev).model_validate(ev.model_copy(update={"model": ref, "mlflow": mlflow_cfg}).model_dump())
    step += 1
    log(f"vk pipeline {name}: {step}/{steps} evaluation {ev.name} with {ref}")
    summary = evaluate(ev, address=address, progress=log)
    result = {
        "dataset": vboc.name,
        "datasets": datasets,
        "model": ref,
        "model_version": champion.get("version"),
        "tracking_uri": uri,
        "rounds": rows,
        "gate": champion.get("gate"),
        "out": str(out),
        "evaluation": summary,
        "seconds": time.perf_counter() - t0,
    }
    atomic_write_text(
        out / "pipeline.json",
        json.dumps(
            {k: v for k, v in result.items() if k != "evaluation"} | {"evaluation_dir": summary.get("out_dir")},
            indent=2,
            default=str,
        ),
    )
    return result


def _labels(res) -> dict:
    """The round's label counts, from the champion's kernel record (total and training split)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=res.tracking_uri)
    run = client.get_run(res.champion["run_id"])
    labelled = run.data.params.get("dataset.labelled")
    parts = run.data.params.get("dataset.parts")
    total = int(labelled) if labelled else None
    if parts:
        total = sum(p["labelled"] for p in json.loads(parts))
    test_n, val_n = res.champion["test"].get("n"), res.champion["val"].get("n")
    train_n = int(total - test_n - val_n) if total and test_n and val_n else None
    return {"labels": total, "train_labels": train_n}
