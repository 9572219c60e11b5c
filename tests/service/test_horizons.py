"""Horizons as an axis of an evaluation: cells ``<variant>@N<N>``, the ``horizon`` column, resume, bad lists."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from vk.cli import main
from vk.config import ConfigError, EvalConfig, load_eval
from vk.service.evaluate import EpisodeRunner, eval_cells, eval_hash, evaluate


def tiny(tmp_path, **over) -> EvalConfig:
    data = {
        "name": "tiny-n",
        "seed": 1,
        "families": [{"family": "clutter", "count": 1}],
        "variants": [{"name": "kernel", "terminal": "kernel", "guidance": "none"}],
        "duration": 0.3,
        "workers": 2,
        "root": str(tmp_path / "eval"),
        "mlflow": {"tracking_uri": f"sqlite:///{tmp_path}/mlflow.db", "experiment": "vk-eval-test"},
    }
    return EvalConfig.model_validate(data | over)


def test_without_horizons_the_config_hash_is_unchanged(tmp_path):
    from vk.geometry.generators import generate_family_set
    from vk.service.datasets import json_digest

    cfg = tiny(tmp_path)
    layouts = generate_family_set([{"family": "clutter", "count": 1}], cfg.seed, cfg.platform.safety_radius, cfg.margin)
    # the hash as it was computed before ``horizons`` existed
    content = cfg.model_dump(mode="json", exclude={"root", "workers", "inflight_per_worker", "mlflow", "layout_file"})
    content.pop("horizons")
    old = json_digest({"config": content, "layouts": [lay.model_dump(mode="json") for lay in layouts]})
    assert eval_hash(cfg, layouts) == old
    assert eval_hash(tiny(tmp_path, horizons=[8, 10]), layouts) != old
    assert [(v.name, n) for v, n in eval_cells(cfg)] == [("kernel", None)]
    cells = eval_cells(tiny(tmp_path, horizons=[8, 10]))
    assert [(v.name, n) for v, n in cells] == [("kernel@N8", 8), ("kernel@N10", 10)]
    runner = EpisodeRunner(tiny(tmp_path, horizons=[8, 10]))
    assert [runner.mpc_config(v).horizon for v, _ in cells] == [8, 10]
    assert EpisodeRunner(cfg).mpc_config(cfg.variants[0]).horizon == 60  # the MPC config's own N


@pytest.mark.parametrize("bad", [[0], [-3], [8, 8], [8, 1.5], [8, 501], [], ["8"]])
def test_bad_horizon_lists_are_refused_in_the_config(tmp_path, bad):
    with pytest.raises(ConfigError, match="horizons"):
        load_eval_data(tmp_path, bad)


def load_eval_data(tmp_path, horizons):
    path = tmp_path / "e.yaml"
    text = "name: e\nfamilies: [{family: clutter, count: 1}]\n" + f"horizons: {json.dumps(horizons)}\n"
    path.write_text(text)
    return load_eval(str(path))


@pytest.mark.parametrize("bad", ["0,8", "-1", "8,8", "8.5", "a", "", "9999"])
def test_bad_horizons_option_is_refused_before_anything_is_written(tmp_path, capsys, bad):
    out = tmp_path / "o"
    assert main(["evaluate", "--config", "quick", "--horizons", bad, "--no-mlflow", "--out", str(out)]) == 2
    assert "--horizons" in capsys.readouterr().err
    assert not out.exists()


def test_bad_horizons_in_a_config_file_exit_2(tmp_path, capsys):
    path = tmp_path / "e.yaml"
    path.write_text(f"name: e\nfamilies: [{{family: clutter, count: 1}}]\nroot: {tmp_path / 'r'}\nhorizons: [8, 0]\n")
    assert main(["evaluate", "--config", str(path), "--no-mlflow"]) == 2
    assert "horizons" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_horizons_run_every_variant_at_each_n_and_resume(tmp_path, ray_session):
    cfg = tiny(tmp_path, horizons=[8, 10])
    s = evaluate(cfg, progress=lambda _: None)
    out = tmp_path / "eval" / s["out_dir"].split("/")[-1]
    eps = pd.read_parquet(out / "episodes.parquet")
    assert len(eps) == 2 == s["episodes"] == s["run_episodes"]
    assert dict(zip(eps["variant"], eps["horizon"], strict=True)) == {"kernel@N8": 8, "kernel@N10": 10}
    assert sorted(eps["episode_id"]) == ["clutter-1-000__kernel@N10", "clutter-1-000__kernel@N8"]
    assert set(s["variants"]) == {"kernel@N8", "kernel@N10"}
    assert (eps["steps"] == 15).all()
    # MLflow: the study's parent run and one child run per (variant, N)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(cfg.mlflow.tracking_uri)
    parent = client.get_run(s["mlflow_run_id"])
    assert parent.data.params["horizons"] == "8,10"
    children = json.loads((out / "mlflow_child_runs.json").read_text())
    assert set(children) == {"kernel@N8", "kernel@N10"}
    for name, run_id in children.items():
        run = client.get_run(run_id)
        assert run.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert run.data.params["horizon"] == name.split("@N")[1] and run.data.params["variant"] == "kernel"
        assert "success_rate" in run.data.metrics
    # a second run flies nothing new and reuses the runs
    again = evaluate(cfg, progress=lambda _: None)
    assert again["run_episodes"] == 0 and again["mlflow_run_id"] == s["mlflow_run_id"]
    assert json.loads((out / "mlflow_child_runs.json").read_text()) == children
    # without horizons: the horizon column is the MPC's N
    plain = evaluate(tiny(tmp_path), progress=lambda _: None, tracking=False)
    assert pd.read_parquet(plain["out_dir"] + "/episodes.parquet")["horizon"].tolist() == [60]
