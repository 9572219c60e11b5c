"""`vk pipeline` end to end on shrunk presets: dataset -> sweep (MLflow, registry) -> evaluation."""

from __future__ import annotations

import json

import pytest

from vk.cli import main

pytestmark = pytest.mark.slow


def test_pipeline_on_tiny_presets(tmp_path, monkeypatch, capsys, ray_session):
    exp = tmp_path / "experiments"
    for kind in ("vboc", "train", "eval"):
        (exp / kind).mkdir(parents=True)
    (exp / "vboc" / "tiny.yaml").write_text(
        f"name: tiny\nseed: 5\nproblems: 120\nshard_size: 60\nroot: {tmp_path / 'data'}\nworkers: 2\n"
        "ocp: {horizon: 8, dt: 0.04, substeps: 2, jit: false}\n"
    )
    (exp / "train" / "tiny.yaml").write_text(
        "name: tiny\ndataset: tiny\nmodel: {width: 16, depth: 1, features: physics}\n"
        "optim: {epochs: 3, batch_size: 32}\nslice_points: 0\n"
        "selection: {alpha: 0.05, max_overestimation: 1.0}\n"
    )
    (exp / "eval" / "tiny.yaml").write_text(
        f"name: tiny\nfamilies: [{{family: clutter, count: 1}}]\nvariants: [{{name: kernel, terminal: kernel}}]\n"
        f"duration: 0.4\nworkers: 1\nroot: {tmp_path / 'eval'}\n"
    )
    monkeypatch.setenv("VK_EXPERIMENTS", str(exp))
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert main(["pipeline", "--preset", "tiny", "--tracking-uri", uri]) == 0
    out = capsys.readouterr().out
    assert "registered model: models:/vk-kernel@champion (version 1)" in out and "report:" in out
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    version = client.get_model_version_by_alias("vk-kernel", "champion")
    assert str(version.version) == "1"
    summary_path = next((tmp_path / "eval").glob("tiny-*/summary.json"))
    summary = json.loads(summary_path.read_text())
    assert summary["episodes"] == 1 and summary["model_info"]["ref"] == "models:/vk-kernel@champion"
    run = client.get_run(summary["mlflow_run_id"])
    assert run.data.params["model"] == "models:/vk-kernel@champion"


def test_pipeline_runs_the_counterexample_loop_and_the_gate(tmp_path, monkeypatch, capsys, ray_session):
    """generate -> train -> certify -> counterexamples -> train -> gate -> evaluate, with a rounds table."""
    import pandas as pd

    exp = tmp_path / "experiments"
    for kind in ("vboc", "train", "eval"):
        (exp / kind).mkdir(parents=True)
    ocp = "ocp: {horizon: 8, dt: 0.04, substeps: 2, jit: false}\n"
    common = f"shard_size: 40\nroot: {tmp_path / 'data'}\nworkers: 2\n" + ocp
    (exp / "vboc" / "loop.yaml").write_text("name: loop\nseed: 5\nproblems: 120\n" + common)
    near = "sampling: {near_wall_share: 0.5}\n"
    (exp / "vboc" / "loop-probe.yaml").write_text("name: loop-probe\nseed: 6\nproblems: 40\n" + common + near)
    (exp / "vboc" / "loop-test.yaml").write_text("name: loop-test\nseed: 7\nproblems: 40\n" + common + near)
    (exp / "train" / "loop.yaml").write_text(
        "name: loop\ndataset: loop\nmodel: {width: 16, depth: 1, features: physics}\n"
        "optim: {epochs: 3, batch_size: 32}\nslice_points: 0\n"
        "selection: {alpha: 0.05, max_overestimation: 1.0}\n"
        "gate: {alpha: 0.05, max_heldout_overestimation: 1.0, max_falsesafe: 1.0, max_median_rel_error: 10.0, "
        "certify: loop-test}\n"
        "loop: {rounds: 1, probe: loop-probe, boundary: 4, near_walls: 4}\n"
    )
    (exp / "eval" / "loop.yaml").write_text(
        f"name: loop\nfamilies: [{{family: clutter, count: 1}}]\nvariants: [{{name: kernel, terminal: kernel}}]\n"
        f"duration: 0.4\nworkers: 1\nroot: {tmp_path / 'eval'}\n"
    )
    monkeypatch.setenv("VK_EXPERIMENTS", str(exp))
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert main(["pipeline", "--config", "loop", "--tracking-uri", uri]) == 0
    out = capsys.readouterr().out
    assert "registered model: models:/vk-kernel@champion (version 2)" in out
    folder = next((tmp_path / "pipeline").glob("loop-*"))
    rounds = pd.read_parquet(folder / "rounds.parquet")
    assert list(rounds["round"]) == [0, 1] and list(rounds["version"]) == ["1", "2"]
    assert rounds["labels"].iloc[1] > rounds["labels"].iloc[0]  # the counterexample dataset's labels were added
    assert (
        rounds["train_labels"].iloc[1] - rounds["train_labels"].iloc[0]
        == rounds["labels"].iloc[1] - rounds["labels"].iloc[0]
    )  # all of them into the training split
    assert (rounds["certify_problems"] > 0).all() and "| round |" in (folder / "rounds.md").read_text()
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    v = client.get_model_version_by_alias("vk-kernel", "champion")
    assert str(v.version) == "2" and v.tags["gate.passed"] == "true"
    assert "certify.test-round-1.all.falsesafe_5" in v.tags and v.tags["certify.last"] == "test-round-1"
    assert client.get_model_version("vk-kernel", "1").tags.get("gate.passed") is None  # round 0: never gated
    assert client.get_metric_history(v.run_id, "pipeline_rel_err_median")
