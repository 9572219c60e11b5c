"""vk.config.override: changing fields of a frozen config, and the values typed after --set."""

import pytest

from vk.config import load_mpc, load_scenario
from vk.config.override import OverrideError, override, override_labelled, parse_value


def test_override_changes_nested_fields_and_validates_again():
    mpc = load_mpc("paper")
    changed = override(mpc, {"horizon": 25, "terminal.alpha": 0.2})
    assert (changed.horizon, changed.terminal.alpha) == (25, 0.2)
    assert mpc.horizon != 25 or mpc.terminal.alpha != 0.2  # the original is untouched
    assert override(mpc, {}) is mpc


def test_override_reaches_into_lists():
    scenario = load_scenario("paper")
    if not scenario.obstacles:
        pytest.skip("the paper scenario has no inline obstacles")
    first = scenario.obstacles[0]
    changed = override(scenario, {"obstacles.0.center": [9.0, 9.0, 9.0]})
    assert tuple(changed.obstacles[0].center) == (9.0, 9.0, 9.0) and changed.obstacles[0].size == first.size


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"horizon": -3}, ["horizon", "greater than"]),
        ({"no_such_field": 1}, ["no field 'no_such_field'", "fields:"]),
        ({"horizon.deeper": 1}, ["horizon is a value"]),
        ({"": 1}, ["not a dotted field path"]),
    ],
)
def test_override_refusals_name_the_path(changes, words):
    with pytest.raises(OverrideError) as err:
        override(load_mpc("paper"), changes)
    for word in words:
        assert word in str(err.value)


def test_labelled_errors_name_the_option():
    with pytest.raises(OverrideError, match=r"^--set mpc\.horizon: "):
        override_labelled(load_mpc("paper"), [("--set mpc.horizon", "horizon", 0)])


@pytest.mark.parametrize(
    ("text", "value"),
    [("2e-2", 0.02), ("1e3", 1000.0), ("-1.5E+3", -1500.0), ("25", 25), ("0.02", 0.02), ("[2e-2, 1]", [0.02, 1]),
     ("true", True), ("fatrop", "fatrop")],
)  # fmt: skip
def test_values_are_read_as_yaml_12(text, value):
    parsed = parse_value("--set x", text)
    assert parsed == value and type(parsed) is type(value)


def test_a_value_that_is_not_yaml_names_the_option():
    with pytest.raises(OverrideError, match=r"--set mpc\.q: '\[1, 2' is not a YAML value"):
        parse_value("--set mpc.q", "[1, 2")
