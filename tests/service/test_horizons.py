"""Horizons as an axis of an evaluation: cells ``<variant>@N<N>``, the ``horizon`` column, resume, bad lists."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from helpers import tiny_eval

from vk.cli import main
from vk.config import ConfigError, EvalConfig, load_eval
from vk.service.evaluate import EpisodeRunner, eval_cells, eval_hash, evaluate


def tiny(tmp_path, **over) -> EvalConfig:
    return tiny_eval(tmp_path, "tiny-n", **over)


def test_without_horizons_the_config_hash_leaves_the_axis_out(tmp_path):
    from vk.geometry.generators import generate_family_set
    from vk.service.datasets import json_digest

    cfg = tiny(tmp_path)
    layouts = generate_family_set([{"family": "clutter", "count": 1}], cfg.seed, cfg.platform.safety_radius, cfg.margin)
    # a config that sets none of the study axes (``horizons``, ``sensing_ranges``, ``speeds``, ``plants``), no oracle
    # and no variant's ``sensing``, ``position_weight``, ``speed``, ``resume`` or ``input_delay`` is hashed without them
    content = cfg.model_dump(mode="json", exclude={"root", "workers", "inflight_per_worker", "mlflow", "layout_file"})
    for field in ("horizons", "sensing_ranges", "speeds", "oracle", "stop_settled", "plants", "obstacle_speeds"):
        content.pop(field)
    for v in content["variants"]:
        for field in ("sensing", "position_weight", "speed", "resume", "input_delay", "obstacle_speed"):
            v.pop(field)
    old = json_digest({"config": content, "layouts": [lay.model_dump(mode="json") for lay in layouts]})
    assert eval_hash(cfg, layouts) == old
    assert eval_hash(tiny(tmp_path, horizons=[8, 10]), layouts) != old
    assert eval_hash(tiny(tmp_path, sensing_ranges=[2.0]), layouts) != old
    sensed = [{"name": "kernel", "terminal": "kernel", "guidance": "none", "sensing": {"range": 2.0}}]
    assert eval_hash(tiny(tmp_path, variants=sensed), layouts) != old
    eager = [{"name": "kernel", "terminal": "kernel", "guidance": "none", "position_weight": 10.0}]
    assert eval_hash(tiny(tmp_path, variants=eager), layouts) != old
    q = EpisodeRunner(tiny(tmp_path, variants=eager)).mpc_config(tiny(tmp_path, variants=eager).variants[0]).q
    assert q[:4] == (1000.0, 1000.0, 1000.0, 100.0) and q[6:] == EpisodeRunner(cfg).mpc_config(cfg.variants[0]).q[6:]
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


#: clutter-7-008 (``generate_family_set([{"family": "clutter", "count": 9}], 7, r, 0.1)[8]``), pinned: at N = 15
#: without route guidance the unconstrained terminal set collides and the kernel does not
N15_LAYOUT = {
    "name": "clutter-7-008",
    "start": [1.4469625935708113, 2.1962348933680413, 0.5965015043438546],
    "goal": [-2.196379342481887, -1.146176546026072, 3.286689138701298],
    "obstacles": [
        {"center": [0.9656880982570444, -1.668690824524807, 2.419692712836116],
         "size": [0.6407960990507233, 0.4524288265909564, 1.0971217059756593]},
        {"center": [1.1286007326359133, 2.988873869248871, 3.7371267416697873],
         "size": [0.6179038795185197, 0.644011397550067, 0.37528169620126645]},
        {"center": [2.9865251848376024, 2.920132405126939, 4.901714868452896],
         "size": [1.246103380215952, 0.44117670654863483, 0.5368846860538208]},
        {"center": [1.7450132899315811, -0.23869795876860378, 1.8847352402459654],
         "size": [0.4261126283965011, 0.899442171262127, 0.848394404015707]},
        {"center": [-0.9119175520682479, -0.6345675892408718, 3.4035992782414453],
         "size": [0.5847415578249173, 0.8928046840271795, 1.2418971280420814]},
        {"center": [0.5340767500535444, -0.30290262218103425, 0.18765331751110337],
         "size": [0.5209648702683967, 0.9686819760789409, 0.42255314266588195]},
    ],
    "family": "clutter",
}  # fmt: skip


def test_at_n15_none_collides_where_the_kernel_does_not():
    from vk.geometry.layouts import Layout
    from vk.service.evaluate import fly_layout

    layout = Layout.model_validate(N15_LAYOUT)
    none, none_steps = fly_layout(layout, terminal="none", guidance="none", horizon=15)
    kernel, kernel_steps = fly_layout(layout, terminal="kernel", guidance="none", horizon=15)
    assert none["horizon"] == kernel["horizon"] == 15
    assert none["outcome"] == "collision" and none_steps["clearance"].min() < 0 and none["min_clearance_m"] < 0
    assert kernel["outcome"] != "collision"
    assert kernel_steps["clearance"].min() >= 0 and kernel["min_clearance_m"] >= 0


@pytest.mark.slow
def test_bench_option_records_the_step_time_per_n_with_the_study(tmp_path, ray_session, capsys):
    path = tmp_path / "e.yaml"
    path.write_text(
        "name: e\nseed: 1\nfamilies: [{family: clutter, count: 1}]\nduration: 0.3\n"
        "variants: [{name: none, terminal: none, guidance: none}]\nhorizons: [8, 10]\n"
    )
    out = tmp_path / "o"
    assert main(["evaluate", "--config", str(path), "--bench", "--no-mlflow", "--out", str(out), "--json"]) == 0
    bench = json.loads((out / "bench.json").read_text())
    assert [(r["terminal"], r["horizon"]) for r in bench["rows"]] == [("none", 8), ("none", 10)]
    assert all(r["steps"] > 0 and 0 < r["median_ms"] <= r["p99_ms"] for r in bench["rows"])
    md = (out / "report.md").read_text()
    assert "from vk bench mpc (bench.json" in md and (out / "step_time_vs_horizon.png").is_file()
    assert (out / "rates_vs_horizon.png").is_file()
    # a re-run without --bench keeps the record and flies nothing new
    assert main(["evaluate", "--config", str(path), "--no-mlflow", "--out", str(out), "--json"]) == 0
    assert json.loads((out / "bench.json").read_text()) == bench
    assert '"run_episodes": 0' in capsys.readouterr().out
