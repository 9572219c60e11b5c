"""`--set KEY=VALUE`: any field of a command's config, values as YAML; a bad key or value is exit 2 first."""

from __future__ import annotations

import argparse

import pytest

from vk.cli import main
from vk.cli.common import configured, flight_configs
from vk.config import load_mpc, load_vboc

SOLVE = ["vboc", "solve", "--eta", "0", "0", "0", "--d", "1", "0", "0", "0", "0", "0", "--b", "-1", "1", "-1", "1",
         "-1", "1"]  # fmt: skip


def run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


def sets(*pairs: str, **kw) -> argparse.Namespace:
    return argparse.Namespace(set=[tuple(p.split("=", 1)) for p in pairs], **kw)


def test_values_parse_as_yaml_and_the_options_win():
    cfg = configured(load_vboc("quick"), sets("ocp.dt=0.02", "ocp.horizon=25", "ocp.jit=false", "name=x-y"))
    assert (cfg.ocp.dt, cfg.ocp.horizon, cfg.ocp.jit, cfg.name) == (0.02, 25, False, "x-y")
    cfg = configured(
        load_vboc("quick"), sets("ocp.dt=0.02"), {"--dt": ("ocp.dt", 0.05), "--horizon": ("ocp.horizon", None)}
    )
    assert cfg.ocp.dt == 0.05 and cfg.ocp.horizon == load_vboc("quick").ocp.horizon
    q = [float(i + 1) for i in range(len(load_mpc("paper").q))]
    mpc = configured(load_mpc("paper"), sets(f"q=[{', '.join(map(str, q))}]"))
    assert list(mpc.q) == q


def test_flight_keys_name_their_config():
    args = sets("mpc.horizon=7", "scenario.duration=1.5", "plant.name=p", scenario="paper", mpc="paper",
                plant="nominal", terminal=None, model=None)  # fmt: skip
    scenario, mpc, plant = flight_configs(args)
    assert (mpc.horizon, scenario.duration, plant.name) == (7, 1.5, "p")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([*SOLVE, "--set", "ocp.dt=-1"], "--set ocp.dt: Input should be greater than 0 (got -1)"),
        ([*SOLVE, "--set", "ocp.nope=1"], "--set ocp.nope: no field 'nope' in ocp (fields: "),
        ([*SOLVE, "--set", "ocp.dt.x=1"], "--set ocp.dt.x: ocp.dt is a value, not a section"),
        ([*SOLVE, "--set", "ocp.dt=[1,"], "--set ocp.dt: '[1,' is not a YAML value"),
        ([*SOLVE, "--set", "ocp.dt"], "argument --set: expected KEY=VALUE"),
        (["simulate", "--set", "horizon=3"], "--set horizon: the key starts with the config it changes"),
        (["pipeline", "--set", "problems=3"], "--set problems: the key starts with the config it changes"),
        (["pipeline", "--set", "vboc.problems=-5"], "--set vboc.problems: Input should be greater than or equal to 1"),
        (["generate", "--set", "workers=0"], "--set workers: "),
        (["train", "--set", "optim.epochs=none"], "--set optim.epochs: "),
        (["evaluate", "--set", "duration=-1"], "--set duration: "),
    ],
)
def test_a_bad_key_or_value_is_exit_2_naming_it(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: vk ") and message in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_nothing_runs_or_is_written_before_the_check(tmp_path, capsys):
    out = tmp_path / "flight"
    assert main(["simulate", "--set", "mpc.horizon=abc", "--out", str(out)]) == 2
    assert "--set mpc.horizon: Input should be a valid integer" in capsys.readouterr().err and not out.exists()
