"""Bad input never loses work: one test per class of bad input a new user met (the issue "bad input never
loses work").  Each asserts the exit code, that the message names the option, file or field, and that
nothing was written (the folder listing and the bytes of every file before and after)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import run_cli

from vk.cli import EXIT_BROKEN_PIPE, _parser

VK = str(Path(sys.executable).with_name("vk"))


run = run_cli


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file and folder under ``folder``, with the bytes of each file."""
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>") for p in folder.rglob("*")}


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens once the socket is closed


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    """An empty working folder, no Ray or MLflow settings from the environment."""
    monkeypatch.chdir(tmp_path)
    for var in ("RAY_ADDRESS", "MLFLOW_TRACKING_URI", "MLFLOW_ALLOW_FILE_STORE"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path


@pytest.fixture
def tiny(cwd):
    """A one-layout, one-variant (no kernel, no guidance) evaluation config file, its results under cwd."""
    path = cwd / "tiny.yaml"
    path.write_text(
        "name: tiny\nseed: 1\nfamilies: [{family: clutter, count: 1}]\n"
        "variants: [{name: none, terminal: none, guidance: none}]\nduration: 0.2\nworkers: 1\n"
        f"root: {cwd / 'results'}\n"
    )
    return str(path)


def foreign(folder: Path) -> dict[str, bytes]:
    folder.mkdir()
    (folder / "theirs.txt").write_text("someone else's work\n")
    (folder / "sub").mkdir()
    (folder / "sub" / "data.csv").write_text("a,b\n1,2\n")
    return snapshot(folder)


# --- 1. --out never clobbered ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--set", "scenario.duration=0.1"],
        ["run"],
        ["scene"],
        ["kernel", "export"],
        ["vboc", "slice", "--points", "3", "--no-jit"],
    ],
)
def test_a_folder_with_someone_elses_files_is_refused_untouched(argv, cwd, capsys):
    out = cwd / "theirs"
    before = foreign(out)
    code, _, err = run(capsys, *argv, "--out", str(out))
    assert code == 1
    assert f"--out {out}: is not empty" in err and "theirs.txt" in err and "Traceback" not in err
    assert snapshot(out) == before
    assert sorted(p.name for p in cwd.iterdir()) == ["theirs"]


def test_evaluate_refuses_a_foreign_folder_and_another_evaluation_but_not_its_own(tiny, cwd, capsys):
    out = cwd / "theirs"
    before = foreign(out)
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--no-mlflow", "--out", str(out))
    assert code == 1 and "holds no evaluation" in err and "no config.json" in err
    assert snapshot(out) == before

    broken = cwd / "broken"  # a config.json that is not an evaluation's
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--no-mlflow", "--out", str(broken))
    assert code == 1 and "its config.json is damaged" in err and "holds no evaluation" in err
    assert snapshot(broken) == {"config.json": b"{not json"}

    other = cwd / "other"  # an evaluation of another config: the evaluation's own check, before it writes
    other.mkdir()
    from vk.config import load_eval

    (other / "config.json").write_text(load_eval(tiny).model_copy(update={"duration": 0.4}).model_dump_json())
    kept = snapshot(other)
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--no-mlflow", "--out", str(other))
    assert code == 1 and "another config" in err
    assert snapshot(other) == kept

    from vk.service.outputs import check_output

    check_output(other, "--out", "folder", "config.json", "evaluation")  # its own marker: resumable (no error)
    check_output(cwd / "new", "--out", "folder", "config.json", "evaluation")
    with pytest.raises(FileExistsError, match="exists"):
        check_output(other / "config.json", "--out", "file")


def test_out_help_says_what_is_refused():
    sub = {a.dest: a for a in _parser()._subparsers._group_actions[0].choices["evaluate"]._actions}
    assert "refused (exit 1, nothing written)" in sub["out"].help and "config.json" in sub["out"].help
    sim = {a.dest: a for a in _parser()._subparsers._group_actions[0].choices["simulate"]._actions}
    assert "never resumes" in sim["out"].help


# --- 2. --tracking-uri: malformed is exit 2, unreachable exit 3, both before any work -------------------


@pytest.mark.parametrize("uri", ["nonsense", "htp:/x", "foo://bar", "sqlite://", "http://", "http://h:99999", " x"])
def test_a_malformed_tracking_uri_is_exit_2_before_anything(uri, tiny, cwd, capsys):
    out = cwd / "ev"
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--tracking-uri", uri, "--out", str(out))
    assert code == 2 and f"--tracking-uri {uri!r}" in err and "Traceback" not in err
    assert sorted(p.name for p in cwd.iterdir()) == ["tiny.yaml"]


def test_the_pipeline_checks_its_tracking_uri_before_the_dataset(cwd, capsys):
    code, _, err = run(capsys, "pipeline", "--tracking-uri", "nonsense")
    assert code == 2 and "--tracking-uri 'nonsense'" in err and "sqlite:///nonsense.db" in err
    code, _, err = run(capsys, "pipeline", "--tracking-uri", f"http://127.0.0.1:{closed_port()}")
    assert code == 3 and "unreachable" in err
    assert list(cwd.iterdir()) == []  # no dataset, no mlflow.db


def test_a_config_tracking_uri_is_checked_and_named(tiny, cwd, capsys):
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--set", "mlflow.tracking_uri=foo://x")
    assert code == 2 and "--set mlflow.tracking_uri 'foo://x'" in err
    code, _, err = run(capsys, "train", "--set", "mlflow.tracking_uri=nonsense")
    assert code == 2 and "--set mlflow.tracking_uri 'nonsense'" in err
    assert sorted(p.name for p in cwd.iterdir()) == ["tiny.yaml"]


def test_the_tracking_uri_forms_vk_takes(tmp_path, monkeypatch):
    from vk.service.outputs import MalformedAddress, tracking_uri_form

    for good in (f"sqlite:///{tmp_path}/m.db", "http://127.0.0.1:5000", "https://mlflow.example.org",
                 "postgresql://u:p@db:5432/mlflow", "postgresql+psycopg2://db/mlflow", "mysql://db/m",
                 "databricks", "databricks://profile", "databricks-uc"):  # fmt: skip
        tracking_uri_form(good)
    with pytest.raises(MalformedAddress, match="file store"):
        tracking_uri_form(f"file://{tmp_path}/mlruns")
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")
    tracking_uri_form(f"file://{tmp_path}/mlruns")
    tracking_uri_form("mlruns")
    with pytest.raises(MalformedAddress, match="postgresql://"):
        tracking_uri_form("postgresql:db")


# --- 3. --address: malformed is exit 2, unreachable exit 3 before the output folder -------------------


@pytest.mark.parametrize("address", ["my-head", "http://127.0.0.1:8265", "ray://h:99999", "host:port", "h:"])
def test_a_malformed_ray_address_is_exit_2(address, tiny, cwd, capsys):
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--no-mlflow", "--address", address,
                       "--out", str(cwd / "ev"))  # fmt: skip
    assert code == 2 and "--address" in err and "expected host:port" in err and "Traceback" not in err
    assert sorted(p.name for p in cwd.iterdir()) == ["tiny.yaml"]


def test_a_malformed_ray_address_in_the_environment_is_named(cwd, capsys, monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "my-head")
    code, _, err = run(capsys, "generate", "--set", "problems=10", "--root", str(cwd / "data"))
    assert code == 2 and "RAY_ADDRESS 'my-head'" in err
    assert list(cwd.iterdir()) == []


def test_an_unreachable_ray_address_is_exit_3_before_the_output_folder(tiny, cwd, capsys):
    dead = f"127.0.0.1:{closed_port()}"
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--no-mlflow", "--address", dead, "--out",
                       str(cwd / "ev"))  # fmt: skip
    assert code == 3 and f"Ray cluster at {dead} (--address) is unreachable" in err
    assert sorted(p.name for p in cwd.iterdir()) == ["tiny.yaml"]  # no evaluation folder, no results root


def test_the_address_help_documents_the_exit_codes():
    ev = _parser()._subparsers._group_actions[0].choices["evaluate"]
    helps = {a.dest: a.help for a in ev._actions}
    assert "exit 2" in helps["address"] and "exit 3" in helps["address"]
    assert "exit 2" in helps["tracking_uri"] and "exit 3" in helps["tracking_uri"]
    assert "3 the Ray cluster or the MLflow tracking server does not answer" in ev.format_help().replace("\n", " ")


# --- 4. dataset manifests ------------------------------------------------------------------------------


def _manifest(folder: Path, text: str) -> Path:
    folder.mkdir()
    (folder / "manifest.json").write_text(text)
    return folder


GOOD = {"name": "d", "config_hash": "abc", "complete": True, "horizon": 20, "dt": 0.02,
        "config": {"platform": {"name": "p"}, "sampling": {}},
        "shards": [{"index": 0, "file": "shard-00000.parquet", "rows": 2, "sha256": "00"}]}  # fmt: skip


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("{}", "name: missing"),
        ('{"name": "d", "shards": [{"file": "sh', "not valid JSON (line 1, column"),
        ("[1, 2]", "must be a JSON object"),
        (json.dumps(GOOD | {"horizon": "20"}), "horizon: must be an integer"),
        (json.dumps(GOOD | {"shards": [GOOD["shards"][0] | {"file": "../x.parquet"}]}), "shards.0.file: must be"),
        (json.dumps(GOOD), "shards.0.file: names"),  # the shard is missing
    ],
)
def test_a_bad_manifest_is_exit_2_naming_the_file_and_field(text, field, cwd, capsys):
    folder = _manifest(cwd / "ds", text)
    before = snapshot(cwd)
    code, _, err = run(capsys, "train", "--dataset", str(folder), "--tracking-uri", f"sqlite:///{cwd}/m.db")
    assert code == 2, err
    assert f"dataset manifest {folder / 'manifest.json'}" in err and field in err
    assert "Traceback" not in err and "Errno" not in err
    assert snapshot(cwd) == before  # no mlflow.db


# --- 5. layout numbers ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("layout", "field"),
    [
        ({"goal": [1e308, 0, 1]}, "[0].goal.0"),
        ({"start": [0, -10000.5, 1]}, "[0].start.1"),
        ({"obstacles": [{"center": [3, 0, 1e5], "size": [1, 1, 1]}]}, "[0].obstacles.0.center.2"),
        ({"obstacles": [{"center": [3, 0, 1], "size": [1, 1e308, 1]}]}, "[0].obstacles.0.size.1"),
    ],
)
def test_layout_numbers_beyond_the_bound_are_refused(layout, field, cwd, capsys):
    from vk.config import MAX_COORDINATE_M, MAX_SIZE_M

    assert MAX_COORDINATE_M == MAX_SIZE_M == 1e4
    path = cwd / "far.json"
    path.write_text(json.dumps([{"name": "far", "start": [0, 0, 1], "goal": [1, 0, 1]} | layout]))
    code, _, err = run(capsys, "layouts", str(path))
    assert code == 2 and str(path) in err and field in err and "10000" in err


_BOX = {"center": [3, 0, 1], "size": [1, 1, 1]}


@pytest.mark.parametrize(
    ("obstacle", "field", "reason"),
    [
        (_BOX | {"velocity": [float("nan"), 0, 0]}, "[0].obstacles.0.velocity.0", "finite"),
        (_BOX | {"velocity": [0, 12, 0]}, "[0].obstacles.0.velocity", "above the bound"),
        (_BOX | {"path": {"points": [[3, 0, 1], [4, 0, 1], [9, 0, 1]], "times": [0, 1, 1]}},
         "[0].obstacles.0.path.times.2", "would jump"),
        (_BOX | {"path": {"points": [[5, 0, 1], [6, 0, 1]], "speed": 1}}, "[0].obstacles.0.path.points.0", "jump"),
        (_BOX | {"path": {"points": [[3, 0, 1], [40, 0, 1]], "times": [0, 1]}}, "[0].obstacles.0.path.times.1",
         "above the bound"),
    ],
)  # fmt: skip
def test_bad_moving_obstacles_are_exit_2_naming_the_field(obstacle, field, reason, cwd, capsys):
    path = cwd / "moving.json"
    path.write_text(json.dumps([{"name": "m", "start": [0, 0, 1], "goal": [6, 0, 1], "obstacles": [obstacle]}]))
    before = snapshot(cwd)
    code, _, err = run(capsys, "layouts", str(path))
    assert code == 2 and str(path) in err and field in err and reason in err, err
    assert snapshot(cwd) == before


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf", "11", "1,1", "fast", ""])
def test_bad_obstacle_speeds_are_exit_2_before_anything_is_written(bad, tiny, cwd, capsys):
    before = snapshot(cwd)
    code, _, err = run(capsys, "evaluate", "--config", tiny, f"--obstacle-speeds={bad}", "--no-mlflow")
    assert code == 2 and "--obstacle-speeds" in err, err
    assert snapshot(cwd) == before


def test_bad_obstacle_speeds_in_the_config_name_the_field(tiny, cwd, capsys):
    before = snapshot(cwd)
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--set", "obstacle_speeds=[0.5,20]", "--no-mlflow")
    assert code == 2 and "obstacle_speeds" in err and "(0, 10]" in err, err
    assert snapshot(cwd) == before


def test_the_bound_is_in_the_field_descriptions_and_its_edge_is_accepted(cwd, capsys):
    from vk.config import ObstacleSpec, ScenarioConfig

    assert "10000 m" in ObstacleSpec.model_fields["center"].description
    assert "(0, 10000] m" in ObstacleSpec.model_fields["size"].description
    assert "10000 m" in ScenarioConfig.model_fields["start"].description
    path = cwd / "edge.json"
    path.write_text(json.dumps([{"name": "edge", "start": [0, 0, 1], "goal": [1e4, -1e4, 1],
                                 "obstacles": [{"center": [5e3, 5e3, 0], "size": [1e4, 1, 1]}]}]))  # fmt: skip
    code, out, _ = run(capsys, "layouts", str(path))
    assert code == 0 and json.loads(out)["names"] == ["edge"]


def test_a_scenario_position_beyond_the_bound_names_the_set(cwd, capsys):
    code, _, err = run(capsys, "simulate", "--set", "scenario.start=[0, 0, 2e4]")
    assert code == 2 and "--set scenario.start" in err and "10000" in err
    assert list(cwd.iterdir()) == []


# --- 6. kernel predict: a text column -------------------------------------------------------------------


def test_a_text_input_column_names_the_file_and_column(cwd, capsys):
    from vk.viability.vboc import INPUT_COLUMNS

    df = pd.DataFrame(np.ones((3, 15)), columns=INPUT_COLUMNS)
    df["d_2"] = ["1", "2", "x"]
    path = cwd / "text.parquet"
    df.to_parquet(path)
    code, _, err = run(capsys, "kernel", "predict", "--input", str(path), "--out", str(cwd / "o.parquet"))
    assert code == 2 and f"--input {path}: column 'd_2' holds text" in err
    assert "could not convert" not in err
    assert sorted(p.name for p in cwd.iterdir()) == ["text.parquet"]


# --- 7. a duration shorter than a control step ------------------------------------------------------------


def test_a_duration_shorter_than_a_step_is_exit_2_and_leaves_no_folder(tiny, cwd, capsys):
    out = cwd / "flight"
    code, _, err = run(capsys, "simulate", "--set", "scenario.duration=1e-9", "--out", str(out))
    assert code == 2 and "--set scenario.duration: 1e-09 s is shorter than one control step (mpc.ts = 0.02 s)" in err
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--set", "duration=1e-9", "--no-mlflow")
    assert code == 2 and "--set duration: 1e-09 s" in err
    code, _, err = run(capsys, "pipeline", "--set", "eval.duration=1e-9")
    assert code == 2 and "--set eval.duration: 1e-09 s" in err
    assert sorted(p.name for p in cwd.iterdir()) == ["tiny.yaml"]  # no results folder at all


# --- 8. --set reads YAML numbers ----------------------------------------------------------------------------


def test_set_reads_exponent_numbers_as_numbers(capsys):
    from vk.cli.common import flight_configs

    args = _parser().parse_args(["simulate", "--set", "mpc.ts=2e-2", "--set", "scenario.duration=1e1"])
    scenario, mpc, _ = flight_configs(args)
    assert mpc.ts == 0.02 and isinstance(mpc.ts, float) and scenario.duration == 10.0
    code, _, err = run(capsys, "simulate", "--set", "mpc.ts=4e-2", "--set", "scenario.duration=1e-2")
    assert code == 2 and "(mpc.ts = 0.04 s)" in err  # 4e-2 reached the MPC config as the number 0.04


# --- 9. messages name the option / --set path ----------------------------------------------------------------


def test_rules_between_fields_name_the_option_or_set(tiny, cwd, capsys):
    code, _, err = run(capsys, "evaluate", "--config", tiny, "--sensing-ranges", "0.5", "--no-mlflow")
    assert code == 2
    message = err.splitlines()[-1]
    assert message.startswith("vk evaluate: error: --sensing-ranges: sensing_ranges = 0.5 m is smaller than")
    assert "'variants'" not in message  # the value, not the whole config
    code, _, err = run(capsys, "pipeline", "--set", "eval.sensing_ranges=[0.5]")
    assert code == 2 and "error: --set eval.sensing_ranges: sensing_ranges = 0.5 m" in err
    code, _, err = run(capsys, "simulate", "--set", "scenario.start=[2, 0, 0]",
                       "--set", "scenario.obstacles=[{center: [2, 0, 0], size: [1, 1, 1]}]")  # fmt: skip
    assert code == 2 and "error: --set scenario.start: start [2.0, 0.0, 0.0] lies inside obstacles[0]" in err
    assert sorted(p.name for p in cwd.iterdir()) == ["tiny.yaml"]


# --- 10. a closed output pipe ----------------------------------------------------------------------------------


def test_a_closed_pipe_ends_quietly_with_141(cwd):
    path = cwd / "one.json"
    path.write_text(json.dumps([{"name": "a", "start": [0, 0, 1], "goal": [1, 0, 1]}]))
    proc = subprocess.Popen([VK, "layouts", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # like `| head` that has read what it wanted: every write fails with EPIPE
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == EXIT_BROKEN_PIPE == 141
    assert err == ""
    with subprocess.Popen([VK, "layouts", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE) as ok:
        assert ok.wait(timeout=120) == 0 and json.loads(ok.stdout.read())["names"] == ["a"]


# --- vk report: the radius is the evaluation's own platform's -------------------------------------------------


def test_report_draws_with_the_evaluations_safety_radius(tiny, cwd, capsys, monkeypatch):
    import types

    from vk.config import load_eval
    from vk.geometry.layouts import Layout, write_layouts

    folder = cwd / "ev"
    (folder / "steps").mkdir(parents=True)
    cfg = load_eval(tiny)
    cfg = cfg.model_copy(update={"platform": cfg.platform.model_copy(update={"safety_radius": 0.42})})
    (folder / "config.json").write_text(cfg.model_dump_json())
    write_layouts(folder / "layouts.json", [Layout(name="L", start=(0, 0, 1), goal=(1, 0, 1))])
    pd.DataFrame({"step": [0], "t": [0.0]}).to_parquet(folder / "steps" / "L__none.parquet")
    seen = {}
    fake = types.ModuleType("vk.service.eval_plots")
    fake.plot_episode = lambda df, layout, r, out, title: seen.update(r=r, layout=layout.name)
    monkeypatch.setitem(sys.modules, "vk.service.eval_plots", fake)
    code, _, err = run(capsys, "report", "--episodes", str(folder), "--episode", "L__none")
    assert code == 0, err
    assert seen == {"r": 0.42, "layout": "L"}
    (folder / "config.json").write_text("{")
    code, _, err = run(capsys, "report", "--episodes", str(folder), "--episode", "L__none")
    assert code == 2 and "holds no readable evaluation config" in err
