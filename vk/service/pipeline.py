"""The whole loop, end to end: dataset -> training sweep -> evaluation with the new champion (``vk pipeline``)."""

from __future__ import annotations

import time
from collections.abc import Callable

from vk.config import EvalConfig, TrainConfig, VbocDatasetConfig

__all__ = ["NoChampion", "run_pipeline"]


class NoChampion(ValueError):
    """The training sweep registered no model: nothing to evaluate (the CLI's exit code 2)."""


def run_pipeline(
    name: str,
    address: str | None = None,
    tracking_uri: str | None = None,
    log: Callable[[str], None] = print,
    *,
    vboc: VbocDatasetConfig | None = None,
    train: TrainConfig | None = None,
    ev: EvalConfig | None = None,
) -> dict:
    """Generate the dataset of the vboc preset ``name``, run the train preset ``name``'s sweep on it and
    evaluate the eval preset ``name`` with its champion; ``vboc``, ``train``, ``ev``: those configs as
    already loaded (e.g. with overrides).  Returns ``{dataset, model, model_version, tracking_uri,
    evaluation, seconds}`` (``evaluation``: the evaluation's summary).

    Before step 1, before anything is written: the Ray address (``address``, else ``RAY_ADDRESS``) and the
    tracking URIs (``tracking_uri``, else the train config's and ``MLFLOW_TRACKING_URI``) are well formed
    (:class:`vk.service.outputs.MalformedAddress`) and answer (:class:`vk.service.reach.Unreachable`)."""
    from vk.config import load_eval, load_train, load_vboc
    from vk.service.evaluate import evaluate
    from vk.service.generate import generate
    from vk.service.outputs import check_ray, check_tracking
    from vk.service.sweeps import run_sweep

    t0 = time.perf_counter()
    vboc = vboc or load_vboc(name)
    train = train or load_train(name)
    ev = ev or load_eval(name)
    # before step 1: the services every step uses
    check_ray(address)
    uri = check_tracking(tracking_uri, "--tracking-uri")  # the evaluation's (and the sweep's, when given)
    if not tracking_uri and train.mlflow.tracking_uri:
        check_tracking(train.mlflow.tracking_uri, "train.mlflow.tracking_uri")  # the sweep's
    log(f"vk pipeline {name}: 1/3 dataset {vboc.name} ({vboc.problems} VBOC problems)")
    manifest = generate(vboc, address=address, progress=log)
    # the dataset just made: the preset by name, or (a changed config) its folder
    dataset = name if vboc == load_vboc(name) else manifest["path"]
    train = train.model_copy(update={"dataset": dataset})
    if tracking_uri:
        train = train.model_copy(update={"mlflow": train.mlflow.model_copy(update={"tracking_uri": tracking_uri})})
    train = type(train).model_validate(train.model_dump())
    log(f"vk pipeline {name}: 2/3 training sweep {train.name}")
    sweep = run_sweep(train, address=address, tracking_uri=tracking_uri, log=log)
    if sweep.champion is None:
        raise NoChampion("the training sweep produced no champion (see the sweep table); evaluation skipped")
    ref = f"models:/{train.mlflow.registered_model}@{train.mlflow.alias}"
    mlflow_cfg = ev.mlflow.model_copy(update={"tracking_uri": tracking_uri})
    ev = type(ev).model_validate(ev.model_copy(update={"model": ref, "mlflow": mlflow_cfg}).model_dump())
    log(f"vk pipeline {name}: 3/3 evaluation {ev.name} with {ref}")
    summary = evaluate(ev, address=address, progress=log)
    return {
        "dataset": vboc.name,
        "model": ref,
        "model_version": sweep.champion.get("version"),
        "tracking_uri": uri,
        "evaluation": summary,
        "seconds": time.perf_counter() - t0,
    }
