import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vk.cli import main
from vk.config import load_scenario
from vk.geometry.boxes import ObstacleSet
from vk.geometry.shrinking import greedy_box

ROOT = Path(__file__).resolve().parents[2]


def paper_obstacles(tmp_path) -> Path:
    sc = load_scenario("paper")
    path = tmp_path / "obs.json"
    path.write_text(json.dumps([o.model_dump() for o in sc.obstacles]))
    return path


def test_box_prints_the_greedy_box_as_json(tmp_path, capsys):
    path = paper_obstacles(tmp_path)
    assert main(["box", "--obstacles", str(path), "--position", "0.5", "0", "1.0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"lo", "hi", "b"}
    obs = ObstacleSet.from_specs(json.loads(path.read_text()))
    g = greedy_box([0.5, 0, 1.0], obs, 2.0, 0.557)
    np.testing.assert_allclose(out["lo"], g.box.lo)
    np.testing.assert_allclose(out["hi"], g.box.hi)
    np.testing.assert_allclose(
        out["b"], np.array(out["hi"] + out["lo"])[[3, 0, 4, 1, 5, 2]] - np.repeat([0.5, 0, 1.0], 2)
    )


def test_box_options(tmp_path, capsys):
    path = paper_obstacles(tmp_path)
    args = ["box", "--obstacles", str(path), "--position", "0", "0", "0", "--half-width", "1", "1.5", "3"]
    assert main([*args, "--method", "paper", "--verbose"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "paper" and out["lo"][1] == -1.5
    assert out["b"][4:] == [-3.0, 2.75]  # the ceiling obstacle stops the z_hi face at 2.75


def test_box_errors_are_clear(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"center": [0, 0, 0], "size": [1, -1, 1]}]))
    assert main(["box", "--obstacles", str(bad), "--position", "5", "5", "5"]) == 2
    err = capsys.readouterr().err
    assert "[0].size.1" in err and "greater than 0" in err
    assert main(["box", "--obstacles", str(paper_obstacles(tmp_path)), "--position", "2", "0", "0.5"]) == 1
    assert "inside obstacle 0" in capsys.readouterr().err
    assert main(["box", "--obstacles", str(bad), "--position", "0", "0", "0", "--half-width", "1", "2"]) == 2
    assert "--half-width" in capsys.readouterr().err


def test_scene_writes_summary_and_png_and_never_overwrites(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["scene", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "greedy box (robust)" in text and "wrote" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["box"]["b"] == [-1.25, 1.75, -2.0, 2.0, -2.0, 2.0]
    assert summary["box"]["start_in_eroded_box"] is True
    assert summary["platform"]["fully_actuated"] is True
    png = (out / "scene.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    before = (out / "summary.json").read_text()
    assert main(["scene", "--out", str(out)]) == 1
    assert "is not empty" in capsys.readouterr().err
    assert (out / "summary.json").read_text() == before


@pytest.mark.parametrize("command", ["scene", "run", "simulate"])
def test_bad_scenario_is_rejected_before_anything_is_written(tmp_path, capsys, command):
    bad = tmp_path / "s.yaml"
    bad.write_text("name: s\ntarget: [1, 0, 1, 0, 0, 0]\nduration: 0\n")
    assert main([command, "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "duration" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_platform_json(capsys):
    assert main(["platform", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["wrench_map_rank"] == 6
    assert info["hover_input_level_hz2"][0] == pytest.approx(4059.84, abs=0.01)
    assert info["hover_tilt_limits_deg"]["square"] > 0


def test_layouts_command(tmp_path, capsys):
    path = tmp_path / "l.json"
    path.write_text(json.dumps([{"name": "a", "start": [0, 0, 0], "goal": [1, 1, 1], "obstacles": []}]))
    assert main(["layouts", str(path)]) == 0
    assert json.loads(capsys.readouterr().out)["layouts"] == 1
    path.write_text(json.dumps([{"name": "a", "start": [0, 0, 0], "goal": [1, 1, 1], "obstacles": "x"}]))
    assert main(["layouts", str(path)]) == 2
    assert "[0].obstacles" in capsys.readouterr().err


def test_console_script_and_job_entrypoint(tmp_path):
    exe = Path(sys.executable).with_name("vk")
    res = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True)
    assert "box" in res.stdout and "run" in res.stdout
    res = subprocess.run(
        [sys.executable, str(ROOT / "jobs" / "run.py"), "--out", str(tmp_path / "j"), "--json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["scenario"] == "paper" and summary["reached_target"]
    assert (tmp_path / "j" / "trajectory.parquet").exists() and (tmp_path / "j" / "snapshots.png").exists()


def test_vboc_solve_json(capsys):
    args = ["vboc", "solve", "--eta", "0", "0", "0", "--d", "0", "2", "0", "0", "0", "0"]
    args += ["--b", "-2", "2", "-2", "2", "-2", "2", "--horizon", "10", "--no-jit", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["success"] and out["gamma"] > 0 and out["horizon"] == 10
    assert {"status", "solve_time_ms", "iterations", "dt"} <= set(out)


def test_vboc_solve_rejects_bad_input(capsys):
    args = ["vboc", "solve", "--eta", "0", "0", "0", "--d", "0", "0", "0", "0", "0", "0"]
    assert main([*args, "--b", "-2", "2", "-2", "2", "-2", "2", "--no-jit"]) == 2
    assert "--d: the twist direction must be non-zero" in capsys.readouterr().err
    args[7] = "1"
    assert main([*args, "--b", "-2", "2", "-0.3", "2", "-2", "2", "--no-jit"]) == 2
    assert "--b: y_lo = -0.3 must be <= -0.557" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args[:5], "--b", "1", "2", "--no-jit"])
    with pytest.raises(SystemExit):
        main([*args, "--b", "-2", "2", "-2", "2", "-2", "2", "--horizon", "0"])


def test_vboc_slice_writes_points_and_png(tmp_path, capsys):
    out = tmp_path / "slice"
    assert main(["vboc", "slice", "--out", str(out), "--points", "5", "--horizon", "10", "--no-jit", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["points"] == 10 and info["solved"] == 10
    import pandas as pd

    df = pd.read_parquet(out / "slice.parquet")
    assert set(df["direction"]) == {1.0, -1.0} and (df["b_1"] == 2.0).all() and (df["eta_0"] == 0).all()
    assert (out / "slice.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["vboc", "slice", "--out", str(out), "--points", "5", "--no-jit"]) == 1  # never overwrites


@pytest.mark.parametrize("job", ["run.py", "generate.py", "train.py", "evaluate.py"])
def test_job_entrypoints_accept_help(job):
    res = subprocess.run([sys.executable, str(ROOT / "jobs" / job), "--help"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "--config" in res.stdout or "--scenario" in res.stdout


def _parsers(parser, path=("vk",)):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def test_every_command_help_renders():
    """``-h`` of every command and command group (a '%' in a help text once crashed ``vk kernel -h``)."""
    from vk.cli import _parser

    seen = []
    for path, parser in _parsers(_parser()):
        text = parser.format_help()
        assert text.startswith("usage: "), path
        seen.append(" ".join(path))
    assert "vk kernel" in seen and "vk kernel certify" in seen
    assert "95 % intervals" in dict(_parsers(_parser()))[("vk", "kernel")].format_help()
