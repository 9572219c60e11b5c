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
