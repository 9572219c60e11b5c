"""Bad input on the command line: exit 2, a message naming the option or field and the reason, the
subcommand's usage, no traceback; an output that already exists is exit 1 and is never touched."""

import argparse
import json

import pytest
from helpers import run_cli

from vk.cli import _parser

run = run_cli


def no_traceback(err: str) -> bool:
    return "Traceback" not in err and "pydantic" not in err and "validation error" not in err


@pytest.fixture
def no_obstacles(tmp_path):
    path = tmp_path / "none.json"
    path.write_text("[]")
    return str(path)


# --- non-finite and impossible numbers ------------------------------------------------------------

BOX = ["box", "--position", "0", "0", "0"]
SOLVE = ["vboc", "solve", "--eta", "0", "0", "0", "--d", "0", "1", "0", "0", "0", "0", "--no-jit"]
BOX_B = ["--b", "-2", "2", "-2", "2", "-2", "2"]


@pytest.mark.parametrize("value", ["nan", "inf", "NaN", "1e999", "x"])
@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["box", "--position", "{v}", "0", "0"], "--position"),
        (["box", "--position", "0", "0", "0", "--half-width", "{v}"], "--half-width"),
        (["box", "--position", "0", "0", "0", "--radius", "{v}"], "--radius"),
        (["vboc", "solve", "--eta", "{v}", "0", "0", "--d", "0", "1", "0", "0", "0", "0", *BOX_B], "--eta"),
        (["vboc", "solve", "--eta", "0", "0", "0", "--d", "{v}", "1", "0", "0", "0", "0", *BOX_B], "--d"),
        (
            [
                "vboc",
                "solve",
                "--eta",
                "0",
                "0",
                "0",
                "--d",
                "0",
                "1",
                "0",
                "0",
                "0",
                "0",
                "--b",
                "-2",
                "{v}",
                "-2",
                "2",
                "-2",
                "2",
            ],
            "--b",
        ),
        ([*SOLVE, *BOX_B, "--dt", "{v}"], "--dt"),
    ],
)
def test_non_finite_numbers_are_refused_naming_the_option(capsys, no_obstacles, args, option, value):
    args = [a.format(v=value) for a in args]
    if args[0] == "box":
        args += ["--obstacles", no_obstacles]
    code, out, err = run(capsys, *args)
    assert code == 2 and out == ""
    assert option in err and ("finite" in err or "expected a number" in err)
    assert f"usage: vk {args[0]}" in err and no_traceback(err)


def test_a_radius_larger_than_the_box_is_refused(capsys, no_obstacles):
    code, out, err = run(capsys, *BOX, "--obstacles", no_obstacles, "--radius", "2.5")
    assert code == 2 and out == "" and "--radius" in err and "does not fit the initial box" in err
    code, out, err = run(capsys, *BOX, "--obstacles", no_obstacles, "--radius", "0.6", "--half-width", "0.5")
    assert code == 2 and out == "" and "--radius" in err
    # the platform's own r does not fit a small box either
    code, out, err = run(capsys, *BOX, "--obstacles", no_obstacles, "--half-width", "0.5")
    assert code == 2 and "safety radius of --platform" in err


def test_a_box_that_cannot_hold_the_sphere_is_not_printed(tmp_path, capsys):
    obstacles = tmp_path / "near.json"
    obstacles.write_text(json.dumps([{"center": [0.8, 0, 0], "size": [0.5, 0.5, 0.5]}]))  # 0.55 m from p0 < r
    code, out, err = run(capsys, *BOX, "--obstacles", str(obstacles))
    assert code == 1 and out == "" and "cannot hold the safety sphere" in err and "obstacle 0" in err
    code, out, _ = run(capsys, *BOX, "--obstacles", str(obstacles), "--radius", "0.3")
    assert code == 0 and json.loads(out)["hi"][0] == pytest.approx(0.55)


@pytest.mark.parametrize(
    ("option", "value", "reason"),
    [("--dt", "2", "less than or equal to 1"), ("--horizon", "1000", "less than or equal to 500"),
     ("--horizon", "1", "must be >= 2"), ("--substeps", "0", "must be >= 1"), ("--dt", "-0.1", "must be > 0")],
)  # fmt: skip
def test_out_of_range_ocp_options_name_the_option(capsys, option, value, reason):
    code, out, err = run(capsys, *SOLVE, *BOX_B, option, value)
    assert code == 2 and out == "" and option in err and reason in err and no_traceback(err)


@pytest.mark.parametrize("face", range(6))
def test_every_face_of_b_is_checked_the_same_way(capsys, face):
    b = [-2.0, 2.0] * 3
    b[face] = -0.3 if face % 2 == 0 else 0.3
    code, out, err = run(capsys, *SOLVE, "--b", *map(str, b))
    assert code == 2 and out == ""
    assert "--b:" in err and ("<= -0.557" if face % 2 == 0 else ">= 0.557") in err and no_traceback(err)


def test_vboc_solve_normalises_d_and_says_so(capsys):
    args = [*SOLVE[:3], "0", "0", "0", "--d", "0", "3", "0", "0", "0", "0", "--no-jit", *BOX_B]
    code, out, _ = run(capsys, *args, "--horizon", "8", "--json")
    assert code == 0 and json.loads(out)["d"] == [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    code, _, err = run(capsys, *SOLVE, *BOX_B, "--eta", "1.2", "0", "0")
    assert code == 2 and "--eta" in err and "attitude_max_deg" in err


# --- platform files -------------------------------------------------------------------------------


def platform_file(tmp_path, text: str) -> str:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ("{}", "<root>", "missing fields name, mass"),
        ("name: p\nmass: 4.0\n", "<root>", "missing fields inertia"),
        ("name: p\nextends: alpha-ted6r\ntilt_deg: 0.0\n", "tilt_deg", "not fully actuated"),
        ("name: p\nextends: alpha-ted6r\nu_max: 1000.0\n", "u_max", "no hover-feasible attitude"),
        ("name: p\nextends: alpha-ted6r\nsafety_radius: 0.5\n", "safety_radius", "arm_length + propeller_radius"),
        ("name: p\nextends: no-such-platform\n", "extends", "no platform preset"),
        ("name: p\nextends: p.yaml\n", "extends", "in a circle"),
    ],
)
def test_bad_platform_files_fail_with_the_reason(tmp_path, capsys, text, field, reason):
    code, out, err = run(capsys, "platform", "--platform", platform_file(tmp_path, text))
    assert code == 2 and out == ""
    assert f"{field}: " in err and reason in err and no_traceback(err)


def test_a_platform_that_extends_another_is_listed_as_such(tmp_path, capsys):
    path = platform_file(tmp_path, "name: heavy\nextends: alpha-ted6r\nmass: 4.0\n")
    code, out, _ = run(capsys, "platform", "--platform", path, "--json")
    info = json.loads(out)
    assert code == 0 and info["extends"] == "alpha-ted6r"
    assert info["platform"]["mass"] == 4.0 and info["platform"]["inertia"] == [0.155, 0.147, 0.251]
    code, out, _ = run(capsys, "platform", "--platform", path)
    assert code == 0 and "platform heavy (extends alpha-ted6r)" in out


def test_a_platform_mapping_inside_another_config_follows_the_same_rule(tmp_path, capsys):
    from vk.config import ConfigError, load_scenario

    scenario = tmp_path / "s.yaml"
    scenario.write_text("name: s\ntarget: [1, 0, 1, 0, 0, 0]\nplatform: {mass: 4.0}\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario)
    assert "platform" in dict(info.value.errors) and "missing fields" in dict(info.value.errors)["platform"]
    scenario.write_text("name: s\ntarget: [1, 0, 1, 0, 0, 0]\nplatform: {extends: alpha-ted6r, mass: 4.0}\n")
    sc = load_scenario(scenario)
    assert sc.platform.mass == 4.0 and sc.platform.extends == "alpha-ted6r"


# --- layout files ---------------------------------------------------------------------------------


def layout(name="a", start=(0, 0, 0), goal=(3, 0, 0), obstacles=()):
    return {"name": name, "start": list(start), "goal": list(goal), "obstacles": list(obstacles)}


def layouts_file(tmp_path, data) -> str:
    path = tmp_path / "layouts.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_a_goal_whose_sphere_touches_an_obstacle_is_refused(tmp_path, capsys):
    wall = {"center": [3.8, 0, 0], "size": [1, 1, 1]}  # 0.3 m from the goal, closer than r = 0.557
    code, _, err = run(capsys, "layouts", layouts_file(tmp_path, [layout(obstacles=[wall])]))
    assert code == 2 and "[0].goal" in err and "overlaps obstacles[0]" in err


def test_an_empty_layout_list_is_refused(tmp_path, capsys):
    code, _, err = run(capsys, "layouts", layouts_file(tmp_path, []))
    assert code == 2 and "holds no layouts" in err


def test_every_layout_problem_is_reported_at_once(tmp_path, capsys):
    data = [
        layout("a"),
        layout("a", goal=(1, 1, 1)),  # duplicate name
        layout("b", start=(0, 0)),  # a field error
        layout("c", obstacles=[{"center": [0.7, 0, 0], "size": [0.4, 0.4, 0.4]}]),  # start sphere overlaps
        layout("d", goal=(0, 0, 5), obstacles=[{"center": [0, 0, 5.5], "size": [1, 1, 0.4]}]),  # goal overlaps
    ]
    code, _, err = run(capsys, "layouts", layouts_file(tmp_path, data))
    assert code == 2
    for where in ("[1].name", "[2].start", "[3].start", "[4].goal"):
        assert where in err, (where, err)


# --- outputs that exist, tracebacks ---------------------------------------------------------------


def test_kernel_export_to_an_existing_file_is_a_clear_error(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("keep me")
    code, out, err = run(capsys, "kernel", "export", "--out", str(taken))
    assert code == 1 and out == "" and "is a file" in err and no_traceback(err)
    assert taken.read_text() == "keep me"
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    code, _, err = run(capsys, "kernel", "export", "--out", str(tmp_path / "full"))
    assert code == 1 and "not empty" in err and (tmp_path / "full" / "x").read_text() == "keep me"
    code, out, _ = run(capsys, "kernel", "export", "--out", str(tmp_path / "new"), "--json")
    assert code == 0 and (tmp_path / "new" / "kernel.json").is_file() and json.loads(out)["model"] == "shipped"


# --- consistency ----------------------------------------------------------------------------------


def subcommands(parser: argparse.ArgumentParser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from subcommands(sub, (*prefix, name))
    if prefix and not any(isinstance(a, argparse._SubParsersAction) for a in parser._actions):
        yield prefix, parser


COMMANDS = dict(subcommands(_parser()))


def test_every_option_of_every_command_has_help():
    assert len(COMMANDS) >= 20
    missing = [
        f"vk {' '.join(name)} {action.option_strings or action.dest}"
        for name, parser in COMMANDS.items()
        for action in parser._actions
        if not isinstance(action, argparse._HelpAction) and not action.help
    ]
    assert not missing, missing


REPORTERS = [name for name in COMMANDS if name not in (("run",),)]  # run is simulate with defaults: it has --json too


@pytest.mark.parametrize("name", sorted(COMMANDS), ids=" ".join)
def test_every_command_takes_json_and_one_name_per_concept(name):
    options = {o for a in COMMANDS[name]._actions for o in a.option_strings}
    assert "--json" in options
    # one name per concept: --config for presets, --out for outputs (the old names are aliases only)
    assert "--preset" not in options or "--config" in options
    assert "--output" not in options or "--out" in options


def test_config_help_lists_every_preset(capsys):
    from vk.config import presets

    for name, kind in ((("evaluate",), "eval"), (("generate",), "vboc"), (("train",), "train")):
        action = next(a for a in COMMANDS[name]._actions if "--config" in a.option_strings)
        assert all(p in action.help for p in presets(kind)), (name, action.help)
    assert {"default", "quick", "mismatch"} <= set(presets("eval"))


def test_errors_print_the_subcommand_usage(capsys, tmp_path):
    code, _, err = run(capsys, "box", "--obstacles", "x.json", "--position", "0", "0", "0", "--half-width", "1", "2")
    assert code == 2 and err.startswith("usage: vk box") and "vk box: error: --half-width" in err
    code, _, err = run(capsys, "kernel", "predict", "--input", str(tmp_path / "nope.parquet"), "--out", "o.parquet")
    assert code == 2 and err.startswith("usage: vk kernel predict") and "--input" in err
    code, _, err = run(capsys, "vboc", "solve", "--eta", "0", "0")
    assert code == 2 and err.startswith("usage: vk vboc solve")


@pytest.mark.parametrize(
    "args",
    [["scene"], ["simulate"], ["vboc", "slice", "--points", "3", "--no-jit"], ["evaluate", "--no-mlflow"]],
    ids=" ".join,
)
def test_an_output_folder_that_is_a_file_is_refused_untouched(tmp_path, capsys, args):
    taken = tmp_path / "taken"
    taken.write_text("keep me")
    code, out, err = run(capsys, *args, "--out", str(taken))
    assert code == 1 and out == "" and "is a file" in err and no_traceback(err)
    assert taken.read_text() == "keep me"
