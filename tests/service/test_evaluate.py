"""The evaluation service on a local Ray: files, consistent counts, resume, errors, bad layouts."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from vk.cli import main
from vk.config import ConfigError, EvalConfig
from vk.service.evaluate import evaluate
from vk.service.models import ModelRefError

pytestmark = pytest.mark.slow


def tiny(tmp_path, **over) -> EvalConfig:
    data = {
        "name": "tiny",
        "seed": 1,
        "families": [{"family": "clutter", "count": 1}, {"family": "ceiling", "count": 1}],
        "variants": [{"name": "kernel", "terminal": "kernel"}, {"name": "none", "terminal": "none"}],
        "duration": 1.0,
        "workers": 2,
        "root": str(tmp_path / "eval"),
        "mlflow": {"tracking_uri": f"sqlite:///{tmp_path}/mlflow.db", "experiment": "vk-eval-test"},
    }
    return EvalConfig.model_validate(data | over)


def test_tiny_batch_writes_consistent_results_and_resumes(tmp_path, ray_session):
    cfg = tiny(tmp_path)
    s = evaluate(cfg, progress=lambda _: None, faults={"clutter-1-000__none"})
    out = tmp_path / "eval" / s["out_dir"].split("/")[-1]
    for name in ("episodes.parquet", "summary.json", "report.md", "report.html", "layouts.json", "config.json"):
        assert (out / name).is_file(), name
    eps = pd.read_parquet(out / "episodes.parquet")
    assert len(eps) == 4 == s["episodes"] and set(eps["variant"]) == {"kernel", "none"}
    assert sorted(p.stem for p in (out / "steps").glob("*.parquet")) == sorted(eps["episode_id"])
    for v in s["variants"].values():
        assert sum(o["count"] for o in v["outcomes"].values()) == v["n"] == 2
    # the injected failure is recorded, with its reason; the batch went on
    bad = eps.set_index("episode_id").loc["clutter-1-000__none"]
    assert bad["outcome"] == "error" and "injected" in bad["reason"]
    good = eps[eps["outcome"] != "error"]
    # route guidance (the variants' default): the time budget grows with the route, never below the duration
    assert len(good) == 3 and (good["steps"] == (good["budget_s"] / 0.02).round()).all() and (good["steps"] >= 50).all()
    steps = pd.read_parquet(out / "steps" / f"{good['episode_id'].iloc[0]}.parquet")
    assert len(steps) == good["steps"].iloc[0] and {"p_x", "mode", "clearance", "solve_ms", "ref_x"} <= set(
        steps.columns
    )
    assert steps["clearance"].min() == pytest.approx(good["min_clearance_m"].iloc[0])
    # deadline misses: per episode columns, per variant in the summary and the report
    assert {"deadline_misses", "max_overrun_ms"} <= set(eps.columns) and (eps["max_overrun_ms"] >= 0).all()
    for v, rows in eps.groupby("variant"):
        d = s["variants"][v]["deadline"]
        assert d["misses"] == rows["deadline_misses"].sum() and d["steps"] == rows["steps"].sum()
    assert "Deadline misses" in (out / "report.md").read_text()
    # MLflow: one run with rates and the report
    from mlflow.tracking import MlflowClient

    client = MlflowClient(cfg.mlflow.tracking_uri)
    run = client.get_run(s["mlflow_run_id"])
    assert run.data.metrics["kernel.error_rate"] == 0.0 and run.data.metrics["none.error_rate"] == 0.5
    assert {a.path for a in client.list_artifacts(run.info.run_id)} >= {"report.md", "report.html", "summary.json"}
    # re-running skips every finished episode and reuses the run
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "steps").glob("*.parquet")}
    again = evaluate(cfg, progress=lambda _: None)
    assert again["run_episodes"] == 0 and again["mlflow_run_id"] == s["mlflow_run_id"]
    assert {p.name: p.stat().st_mtime_ns for p in (out / "steps").glob("*.parquet")} == mtimes
    # a lost episode is run again, and only that one
    (out / "episodes" / "ceiling-1-000__kernel.json").unlink()
    third = evaluate(cfg, progress=lambda _: None, tracking=False)
    assert third["run_episodes"] == 1 and third["episodes"] == 4
    # vk report draws one flight
    png = tmp_path / "one.png"
    assert main(["report", "--episodes", str(out), "--episode", "ceiling-1-000__kernel", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["report", "--episodes", str(out), "--episode", "nope__kernel"]) == 2


def test_bad_layout_files_are_rejected_before_any_episode(tmp_path, capsys):
    covering = [
        {"name": "a", "start": [0, 0, 0], "goal": [3, 0, 0], "obstacles": [{"center": [0, 0, 0], "size": [1, 1, 1]}]}
    ]
    near = [
        {
            "name": "b",
            "start": [0, 0, 0],
            "goal": [3, 0, 0],
            "obstacles": [{"center": [0.5, 0, 0], "size": [0.4, 1, 1]}],  # the r-sphere at the start overlaps it
        }
    ]
    malformed = [
        {"name": "c", "start": [0, 0], "goal": [3, 0, 0], "obstacles": [{"center": [1, 1, 1], "size": [-1, 1, 1]}]}
    ]
    for i, (data, field) in enumerate([(covering, "[0]"), (near, "[0].start"), (malformed, "[0].start")]):
        path = tmp_path / f"l{i}.json"
        path.write_text(json.dumps(data))
        out = tmp_path / f"out{i}"
        assert main(["evaluate", "--layouts", str(path), "--out", str(out), "--no-mlflow"]) == 2
        err = capsys.readouterr().err
        assert field in err and str(path) in err
        assert not out.exists()
    assert "[0].obstacles.0.size.0" in err  # every bad field of the malformed entry is named
    with pytest.raises(ConfigError, match="families"):
        evaluate(tiny(tmp_path, families=[{"family": "gap", "count": 1, "params": {"width": 3}}]))
    with pytest.raises(ConfigError, match="nope"):
        evaluate(tiny(tmp_path, variants=[{"name": "k", "terminal": "none", "plant": "nope"}]))
    with pytest.raises(ConfigError, match="no mpc preset"):
        evaluate(tiny(tmp_path, variants=[{"name": "k", "terminal": "none", "mpc": "nope"}]))
    assert not (tmp_path / "eval").exists()


def test_an_episode_is_deterministic_and_controllers_are_reused(tmp_path):
    from vk.service.evaluate import EpisodeRunner, build_layouts
    from vk.service.models import load_kernel

    cfg = tiny(tmp_path, duration=0.6)
    layouts = build_layouts(cfg)
    runner = EpisodeRunner(cfg, load_kernel("shipped"))
    variant = cfg.variants[0]
    first, steps1 = runner.run(layouts[0], variant, 0)
    runner.run(layouts[1], variant, 1)  # another goal in between: the controller is re-targeted, not rebuilt
    again, steps2 = runner.run(layouts[0], variant, 0)
    assert len(runner._controllers) == 1
    for key in ("outcome", "min_clearance_m", "path_length_m", "final_position_error_m", "infeasible_steps"):
        assert first[key] == again[key], key
    cols = ["p_x", "p_y", "p_z", "v_x", "u_0", "mode", "status"]
    pd.testing.assert_frame_equal(steps1[cols], steps2[cols])


def test_a_refused_evaluation_writes_nothing_so_the_corrected_run_is_accepted(tmp_path, ray_session):
    out = tmp_path / "ev"
    one = {"families": [{"family": "clutter", "count": 1}], "variants": [{"name": "kernel", "terminal": "kernel"}],
           "duration": 0.2, "workers": 1}  # fmt: skip
    with pytest.raises(ModelRefError, match="no MLflow store"):
        evaluate(tiny(tmp_path, model="models:/no-such-model@champion", **one), out_dir=out, progress=lambda _: None)
    assert not out.exists() and not (tmp_path / "mlflow.db").exists()
    # the corrected run (another model: another config) is not refused by a config.json of the failed one
    s = evaluate(tiny(tmp_path, **one), out_dir=out, progress=lambda _: None, tracking=False)
    assert s["episodes"] == 1 and json.loads((out / "config.json").read_text())["model"] is None
    # the success criterion is stated in summary.json and in the report
    assert json.loads((out / "summary.json").read_text())["success_criterion"] == {"position": 0.2, "speed": 0.5}
    assert "within 0.2 m of the goal with twist norm <= 0.5" in (out / "report.md").read_text()
