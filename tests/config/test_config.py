import json

import pytest

from vk.config import ConfigError, PlatformConfig, ScenarioConfig, load_platform, load_scenario, presets


def write(tmp_path, text, name="cfg.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def fields(exc: ConfigError) -> dict[str, str]:
    return dict(exc.errors)


def test_presets_ship_the_paper_values():
    assert "alpha-ted6r" in presets("platform") and "paper" in presets("scenario")
    assert load_platform("alpha-ted6r") == PlatformConfig()
    sc = load_scenario("paper")
    assert sc.target == (2.0, 0.0, 5.0, 0.0, 0.0, 0.0)
    assert [o.center for o in sc.obstacles] == [(2.0, 0.0, 0.5), (-1.5, 0.0, 1.0), (0.0, 0.0, 3.0)]
    assert [o.size for o in sc.obstacles] == [(0.5, 2.0, 2.0), (0.5, 3.0, 3.0), (2.0, 2.0, 0.5)]
    assert sc.box.half_width == 2.0 and sc.platform.u_max == 108.0**2


def test_configs_are_frozen():
    cfg = PlatformConfig()
    with pytest.raises(Exception, match="frozen"):
        cfg.mass = 1.0


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ("mass: -1.0", "mass", "greater than 0"),
        ("mass: heavy", "mass", "valid number"),
        ("mass: true", "mass", "valid number"),
        ("inertia: [0.1, 0.2]", "inertia.2", "required"),
        ("n_rotors: 5", "n_rotors", "must be even"),
        ("tilt_deg: 95", "tilt_deg", "less than 90"),
        ("colour: red", "colour", "unknown key"),
        ("u_max: .nan", "u_max", "finite"),
    ],
)
def test_bad_platform_value_names_the_field(tmp_path, text, field, reason):
    with pytest.raises(ConfigError) as info:
        load_platform(write(tmp_path, text))
    assert reason in fields(info.value)[field]
    assert str(tmp_path / "cfg.yaml") in str(info.value) and field in str(info.value)


SCENARIO = """
name: s
target: [1, 0, 1, 0, 0, 0]
obstacles:
  - {center: [2, 0, 0], size: [1, 1, 1]}
"""


@pytest.mark.parametrize(
    ("edit", "field", "reason"),
    [
        ("  - {center: [5, 0, 0], size: [1, -1, 1]}", "obstacles.1.size.1", "greater than 0"),
        ("  - {center: [5, 0], size: [1, 1, 1]}", "obstacles.1.center.2", "required"),
        ("  - {centre: [5, 0, 0], size: [1, 1, 1]}", "obstacles.1.centre", "unknown key"),
        ("  - {center: [0, 0, 0], size: [1, 1, 1]}", "start", "start [0.0, 0.0, 0.0] lies inside obstacles[1]"),
        ("  - {center: [1.0e308, 0, 0], size: [1, 1, 1]}", "obstacles.1.center.0", "less than or equal to 10000"),
        ("  - {center: [5, 0, 0], size: [1, 20000, 1]}", "obstacles.1.size.1", "less than or equal to 10000"),
        ("start: [0, 0, -1.0e5]", "start.2", "greater than or equal to -10000"),
        ("box: {half_width: 1.0e6}", "box.half_width", "less than or equal to 10000"),
        ("platform: {mass: 0}", "platform.mass", "greater than 0"),
        ("box: {method: fastest}", "box.method", "'robust' or 'paper'"),
        ("box: {half_width: [1, 2]}", "box.half_width", ""),
        ("duration: -5", "duration", "greater than 0"),
    ],
)
def test_bad_scenario_value_names_the_field(tmp_path, edit, field, reason):
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, SCENARIO + edit + "\n"))
    errs = fields(info.value)
    assert any(p.startswith(field) and reason in msg for p, msg in errs.items()), errs


def test_missing_key_and_missing_file(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, "name: s\n"))
    assert fields(info.value)["target"] == "Field required"
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="no scenario preset or file named 'nope'"):
        load_scenario("nope")


def test_yaml_syntax_error_gives_the_line(tmp_path):
    with pytest.raises(ConfigError, match=r"line \d+, column \d+"):
        load_platform(write(tmp_path, "mass: 3\ninertia: [0.1, 0.2\n"))


def test_scenario_obstacles_from_a_file(tmp_path):
    (tmp_path / "obs.json").write_text(json.dumps([{"center": [3, 0, 0], "size": [1, 1, 1]}]))
    sc = load_scenario(write(tmp_path, "name: s\ntarget: [1, 0, 1, 0, 0, 0]\nobstacles: obs.json\n"))
    assert sc.obstacles[0].center == (3.0, 0.0, 0.0)
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, "name: s\ntarget: [1, 0, 1, 0, 0, 0]\nobstacles: missing.json\n"))
    assert "file not found" in fields(info.value)["obstacles"]


def test_platform_preset_reference_inside_scenario(tmp_path):
    sc = load_scenario(write(tmp_path, "name: s\nplatform: alpha-ted6r\ntarget: [1, 0, 1, 0, 0, 0]\n"))
    assert sc.platform == PlatformConfig()
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, "name: s\nplatform: no-such-platform\ntarget: [1, 0, 1, 0, 0, 0]\n"))
    assert "no platform preset" in fields(info.value)["platform"]


def test_validation_is_the_same_in_python():
    with pytest.raises(Exception, match="greater than 0"):
        ScenarioConfig(name="s", target=(0, 0, 1, 0, 0, 0), duration=0)


def test_scientific_notation_is_a_number(tmp_path):
    text = "name: p\nextends: alpha-ted6r\nthrust_coefficient: 1.5e-3\ntorque_coefficient: 5e-5\nmass: 3\n"
    cfg = load_platform(write(tmp_path, text))
    assert cfg.torque_coefficient == 5e-5 and cfg.mass == 3.0


def test_a_rule_between_eval_fields_is_reported_at_its_field(tmp_path):
    from vk.config import load_eval

    text = "name: e\nfamilies: [{family: clutter, count: 1}]\nsensing_ranges: [0.5]\n"
    with pytest.raises(ConfigError) as info:
        load_eval(write(tmp_path, text))
    assert "smaller than box.half_width" in fields(info.value)["sensing_ranges"]
    with pytest.raises(ConfigError) as info:
        load_eval(write(tmp_path, "name: e\nvariants: [{name: a, terminal: none}, {name: a, terminal: kernel}]\n"))
    errs = fields(info.value)
    assert "give layouts" in errs["families"] and "names must be unique" in errs["variants"]
