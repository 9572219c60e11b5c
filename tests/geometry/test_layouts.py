import json

import numpy as np
import pytest

from vk.config import ConfigError
from vk.geometry.boxes import ObstacleSet
from vk.geometry.layouts import Layout, load_layouts, load_obstacles, write_layouts, write_obstacles


def dump(tmp_path, data, name="f.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def test_obstacles_file_round_trip(tmp_path):
    obs = ObstacleSet.from_specs([{"center": [1, 2, 3], "size": [0.5, 1, 2]}, {"center": [0, 0, 5], "size": [1, 1, 1]}])
    path = write_obstacles(tmp_path / "obs.json", obs)
    back = load_obstacles(path)
    np.testing.assert_allclose(back.lo, obs.lo)
    np.testing.assert_allclose(back.hi, obs.hi)
    with pytest.raises(FileExistsError):
        write_obstacles(path, obs)


@pytest.mark.parametrize(
    ("data", "field", "reason"),
    [
        ([{"center": [0, 0, 0], "size": [1, 0, 1]}], "[0].size.1", "greater than 0"),
        ([{"center": [0, 0, 0], "size": [1, 1, 1]}, {"center": [0, 0], "size": [1, 1, 1]}], "[1].center.2", "required"),
        ([{"center": [0, 0, 0]}], "[0].size", "required"),
        ([{"center": [0, 0, "x"], "size": [1, 1, 1]}], "[0].center.2", "valid number"),
        ({"center": [0, 0, 0]}, "", "JSON list"),
        ("[{", "", "not valid JSON"),
    ],
)
def test_bad_obstacles_file(tmp_path, data, field, reason):
    with pytest.raises(ConfigError) as info:
        load_obstacles(dump(tmp_path, data))
    errs = dict(info.value.errors)
    assert field in errs and reason in errs[field], errs


def test_missing_obstacles_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_obstacles(tmp_path / "none.json")


LAYOUT = {"name": "a", "start": [0, 0, 0], "goal": [2, 0, 4], "obstacles": [{"center": [1, 0, 2], "size": [1, 1, 1]}]}


def test_layout_round_trip(tmp_path):
    layouts = [Layout.model_validate(LAYOUT), Layout.model_validate({**LAYOUT, "name": "b", "obstacles": []})]
    path = write_layouts(tmp_path / "l.json", layouts)
    assert load_layouts(path, safety_radius=0.557) == layouts


def test_layout_errors_are_reported_before_use(tmp_path):
    covered = {**LAYOUT, "name": "covered", "obstacles": [{"center": [0, 0, 0.2], "size": [1, 1, 1]}]}
    near = {**LAYOUT, "name": "near", "obstacles": [{"center": [0.8, 0, 0], "size": [1, 1, 1]}]}
    nameless = {("nam" if k == "name" else k): v for k, v in LAYOUT.items()}
    with pytest.raises(ConfigError) as info:
        load_layouts(dump(tmp_path, [LAYOUT, covered, {**LAYOUT, "goal": [1, 0, 2]}, nameless]))
    errs = dict(info.value.errors)
    assert "start [0.0, 0.0, 0.0] lies inside obstacles[0]" in errs["[1]"]
    assert "goal [1.0, 0.0, 2.0] lies inside obstacles[0]" in errs["[2]"]
    assert errs["[3].nam"] == "unknown key" and "required" in errs["[3].name"]
    with pytest.raises(ConfigError) as info:
        load_layouts(dump(tmp_path, [LAYOUT, LAYOUT, near], "m.json"), safety_radius=0.557)
    errs = dict(info.value.errors)
    assert "duplicate name 'a'" in errs["[1].name"]
    assert "r-sphere" in errs["[2].start"] and "obstacles[0]" in errs["[2].start"]
