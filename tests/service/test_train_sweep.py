"""A training sweep on a local Ray with MLflow on SQLite: child runs, a failing trial, the registry, resume."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import absolute_paths
from mlflow.tracking import MlflowClient

from vk.cli import main
from vk.config import TrainConfig
from vk.service.models import load_kernel
from vk.service.sweeps import load_training_data, run_sweep, select_champion
from vk.viability.training import kernel_metrics


def config(dataset, uri, **kw) -> TrainConfig:
    data = {
        "name": "t",
        "dataset": str(dataset),
        "model": {"width": 32},
        "optim": {"epochs": 8, "batch_size": 32, "lr": 3e-3},
        "trials": [
            {"name": "small"},
            {"name": "boom", "optim": {"lr": 1.0e12}},  # diverges: logged FAILED, the sweep goes on
            {"name": "wide", "model": {"width": 48}, "seed": 1},
        ],
        "slice_points": 3,
        "selection": {"max_overestimation": 1.0},  # 8 epochs on 190 samples: any finished trial may win
        "mlflow": {"tracking_uri": uri, "experiment": "test-sweep"},
    } | kw
    return TrainConfig.model_validate(data)


@pytest.fixture(scope="module")
def sweep(small_dataset, tmp_path_factory):
    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow')}/mlflow.db"
    cfg = config(small_dataset, uri)
    logs = []
    result = run_sweep(cfg, log=logs.append)
    return cfg, result, logs, uri


def trial(result, name):
    return next(t for t in result.trials if t["name"] == name)


def test_a_failing_trial_does_not_stop_the_sweep_and_the_best_is_registered(sweep):
    _, result, logs, uri = sweep
    assert [t["status"] for t in result.trials] == ["FINISHED", "FAILED", "FINISHED"]
    assert "DivergedError" in trial(result, "boom")["error"]
    best = min((t for t in result.trials if t["status"] == "FINISHED"), key=lambda t: t["val"]["rel_err_mean"])
    assert result.champion["name"] == best["name"]
    client = MlflowClient(tracking_uri=uri)
    version = client.get_model_version_by_alias("vk-kernel", "champion")
    assert version.run_id == best["run_id"] == result.champion["run_id"]
    assert float(version.tags["test_rel_err_median"]) == pytest.approx(best["test"]["rel_err_median"], rel=1e-5)
    assert version.tags["horizon"] == "8" and "over-estimation" in version.description
    assert any("FAILED" in line for line in logs)


def test_the_runs_hold_params_metrics_and_artifacts(sweep):
    cfg, result, _, uri = sweep
    client = MlflowClient(tracking_uri=uri)
    children = client.search_runs(
        [result.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{result.parent_run_id}'"
    )
    assert sorted(r.data.tags["mlflow.runName"] for r in children) == ["boom", "small", "wide"]
    for run in children:
        name = run.data.tags["mlflow.runName"]
        p = run.data.params
        t = next(t for t in cfg.trial_configs() if t.name == name)
        assert p["model.width"] == str(t.model.width) and p["optim.lr"] == str(t.optim.lr)
        assert p["model.activation"] == "gelu" and p["optim.epochs"] == "8"
        assert p["dataset.horizon"] == "8" and p["dataset.dt"] == "0.04"
        assert len(p["dataset.manifest_sha256"]) == 64
        assert p["dataset.path"] == p["dataset.name"] + "-" + p["dataset.config_hash"]  # relative: the folder's name
        assert run.data.tags["vk.dataset.path"] == p["dataset.path"]
        assert p["code_version"].startswith("0.")
        if name == "boom":
            assert run.info.status == "FAILED"
            assert "DivergedError" in run.data.tags["vk.error"]
            assert [a.path for a in client.list_artifacts(run.info.run_id)] == ["error.txt"]
            continue
        assert run.info.status == "FINISHED"
        history = client.get_metric_history(run.info.run_id, "val_loss")
        assert [m.step for m in history] == list(range(1, 9))
        assert history[-1].value < history[0].value  # the validation loss falls
        assert len(client.get_metric_history(run.info.run_id, "train_loss")) == 8
        m = run.data.metrics
        for key in (
            "rmse",
            "mae",
            "rel_err_median",
            "rel_err_p99",
            "rel_err_max",
            "r2",
            "overest_0",
            "overest_2",
            "overest_5",
            "overest_10",
        ):
            assert f"test_{key}" in m and f"val_{key}" in m
        files = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"kernel", "plots", "metrics.json"} <= files
        assert {a.path for a in client.list_artifacts(run.info.run_id, "kernel")} == {
            "kernel/kernel.json",
            "kernel/weights.safetensors",
        }
        plots = {a.path for a in client.list_artifacts(run.info.run_id, "plots")}
        assert {"plots/pred_vs_true.png", "plots/error_hist.png", "plots/slice.png", "plots/losses.png"} <= plots
    parent = client.get_run(result.parent_run_id)
    assert parent.data.tags["vk.role"] == "sweep" and parent.data.metrics["trials_failed"] == 1
    assert {a.path for a in client.list_artifacts(result.parent_run_id)} >= {"sweep.md", "sweep.json"}


def test_the_registered_model_loads_by_alias_and_predicts_as_before_logging(sweep):
    cfg, result, _, uri = sweep
    champion = load_kernel("models:/vk-kernel@champion", uri)
    by_run = load_kernel(f"runs:/{result.champion['run_id']}", uri)
    by_version = load_kernel(f"models:/vk-kernel/{result.champion['version']}", uri)
    data, info = load_training_data(cfg.dataset, cfg.split)
    X, g = data["test"]
    np.testing.assert_array_equal(champion(X), by_run(X))
    np.testing.assert_array_equal(champion(X), by_version(X))
    again = kernel_metrics(champion(X), g)
    for key, value in result.champion["test"].items():  # the numbers computed in the worker before logging
        assert again[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    assert champion.horizon == 8 and champion.dt == 0.04
    assert champion.meta["dataset"]["manifest_sha256"] == info.manifest_sha256


def test_a_kernel_saved_by_training_names_no_absolute_path(sweep, small_dataset, tmp_path):
    import mlflow

    _, result, _, uri = sweep
    champion = result.champion["run_id"]
    local = mlflow.artifacts.download_artifacts(
        artifact_uri=f"runs:/{champion}/kernel/kernel.json", dst_path=str(tmp_path), tracking_uri=uri
    )
    doc = json.loads(Path(local).read_text())
    store = uri[len("sqlite:///") :]
    assert absolute_paths(doc, str(small_dataset), str(Path(store).parent), "/tmp/") == []
    dataset = doc["dataset"]
    assert dataset["path"] == Path(small_dataset).name == f"{dataset['name']}-{dataset['config_hash']}"
    assert doc["mlflow"] == {"run_id": champion, "tracking_uri": "sqlite:///mlflow.db"}  # the store's file name
    # the code: the commit in full and, when the tree had local changes, which (relative) files
    code = doc["code"]
    assert code["commit"] is None or re.fullmatch(r"[0-9a-f]{40}", code["commit"])
    assert doc["code_version"].endswith("-dirty") == bool(code["dirty"]) == bool(code["changed"])
    if code["commit"]:
        assert doc["code_version"].split("+g")[1].removesuffix("-dirty") == code["commit"][:12]


def test_rerunning_the_sweep_resumes_it(sweep):
    cfg, result, _, _ = sweep
    logs = []
    again = run_sweep(cfg, log=logs.append)
    assert again.parent_run_id == result.parent_run_id
    assert [t.get("reused") for t in again.trials] == [True, False, True]  # only the failed trial re-runs
    assert again.champion["version"] == result.champion["version"]  # the same run is not registered twice


def test_champion_selection_respects_the_overestimation_bound():
    cfg = TrainConfig(name="s", dataset="quick")
    trials = [
        {"name": "accurate-but-unsafe", "status": "FINISHED", "val": {"rel_err_mean": 0.01, "overest_5": 0.02}},
        {"name": "safe", "status": "FINISHED", "val": {"rel_err_mean": 0.03, "overest_5": 0.009}},
        {"name": "safer-worse", "status": "FINISHED", "val": {"rel_err_mean": 0.05, "overest_5": 0.0}},
        {"name": "failed", "status": "FAILED", "error": "x"},
    ]
    assert select_champion(trials, cfg)["name"] == "safe"
    assert select_champion(trials[:1], cfg) is None


def test_kernel_cli_on_the_registered_model(sweep, tmp_path, capsys):
    _, result, _, uri = sweep
    assert main(["kernel", "info", "--model", "models:/vk-kernel@champion", "--tracking-uri", uri, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["horizon"] == 8 and info["dt"] == 0.04 and info["architecture"]["width"] in (32, 48)
    assert info["metrics"]["test"]["rel_err_median"] == pytest.approx(result.champion["test"]["rel_err_median"])
    out = tmp_path / "exported"
    assert (
        main(["kernel", "export", "--model", "models:/vk-kernel@champion", "--tracking-uri", uri, "--out", str(out)])
        == 0
    )
    assert load_kernel(out).info() == load_kernel("models:/vk-kernel@champion", uri).info()
    assert main(["kernel", "export", "--model", str(out), "--out", str(out)]) == 1  # never overwritten
    assert main(["kernel", "info", "--model", "models:/no-such-model@champion", "--tracking-uri", uri]) == 2


def test_train_cli_reports_a_missing_dataset(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.yaml").write_text("name: t\ndataset: paper\nmlflow: {tracking_uri: 'sqlite:///x.db'}\n")
    assert main(["train", "--config", str(tmp_path / "t.yaml"), "--dataset", "quick"]) == 1
    err = capsys.readouterr().err
    assert "vk generate --config quick" in err


def test_an_interrupted_sweep_closes_its_runs_and_resumes(small_dataset, tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cfg = config(small_dataset, uri, trials=[{"name": "a"}, {"name": "b", "seed": 2}], slice_points=0)

    def interrupt(message: str) -> None:
        if "queued or starting" in message or "epoch" in message:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(cfg, log=interrupt, progress_every=0.05)
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("test-sweep").experiment_id
    first = {r.info.run_id: r.info.status for r in client.search_runs([exp])}
    assert "RUNNING" not in first.values() and "KILLED" in first.values()
    result = run_sweep(cfg, log=lambda _: None)
    assert [t["status"] for t in result.trials] == ["FINISHED", "FINISHED"]
    assert client.get_run(result.parent_run_id).info.status == "FINISHED"
    parents = client.search_runs([exp], filter_string="tags.`vk.role` = 'sweep'")
    assert len(parents) == 1  # the same parent run, resumed
    assert result.champion is not None


def test_train_cli_prints_the_table_and_where_the_runs_are(small_dataset, tmp_path, capsys):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    (tmp_path / "t.yaml").write_text(
        json.dumps(
            {"name": "cli", "dataset": str(small_dataset), "model": {"width": 16}, "optim": {"epochs": 2},
             "slice_points": 0, "selection": {"max_overestimation": 1.0}, "mlflow": {"tracking_uri": uri}}
        )
    )  # fmt: skip
    assert main(["train", "--config", str(tmp_path / "t.yaml")]) == 0
    out = capsys.readouterr().out
    assert "| base | FINISHED |" in out and "models:/vk-kernel@champion (version 1" in out
    assert f"mlflow ui --backend-store-uri {uri}" in out
    assert main(["train", "--config", str(tmp_path / "t.yaml"), "--json"]) == 0  # resumed: nothing to run
    result = json.loads(capsys.readouterr().out)
    assert result["trials"][0]["reused"] and str(result["champion"]["version"]) == "1"
