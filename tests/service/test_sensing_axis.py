"""Sensing range as an evaluation axis: the rule (R >= box.half_width), cells ``@R<R>``, the column, resume."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import tiny_eval

from vk.cli import main
from vk.config import ConfigError, EvalConfig, load_eval
from vk.geometry.generators import generate_family_set
from vk.service.evaluate import eval_cells, evaluate, fly_layout


def tiny(tmp_path, **over) -> EvalConfig:
    return tiny_eval(tmp_path, "tiny-r", **over)


def write(tmp_path, text: str) -> str:
    path = tmp_path / "e.yaml"
    path.write_text(f"name: e\nfamilies: [{{family: clutter, count: 1}}]\nroot: {tmp_path / 'r'}\n" + text)
    return str(path)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("sensing_ranges: [1.5, 3.0]\n", "sensing_ranges = 1.5 m"),
        ("box: {half_width: 1.0}\nsensing_ranges: [0.9]\n", "sensing_ranges = 0.9 m"),
        ("variants: [{name: k, terminal: kernel, sensing: {range: 1.0}}]\n", "variants.0.sensing.range = 1 m"),
        ("box: {half_width: [1.0, 2.5, 1.0]}\nsensing_ranges: [2.0]\n", "sensing_ranges = 2 m"),
    ],
)
def test_a_range_below_the_box_half_width_is_refused_naming_both_fields(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        load_eval(write(tmp_path, text))
    assert field in str(err.value) and "box.half_width" in str(err.value)


@pytest.mark.parametrize("bad", ["[0]", "[-1.0]", "[]", "[2.0, 2.0]", "[.inf]"])
def test_bad_sensing_range_lists_are_refused(tmp_path, bad):
    with pytest.raises(ConfigError, match="sensing_ranges"):
        load_eval(write(tmp_path, f"sensing_ranges: {bad}\n"))


@pytest.mark.parametrize("bad", ["1.5", "a", "2,,3"])
def test_bad_sensing_ranges_option_exits_2_before_anything_is_written(tmp_path, capsys, bad):
    out = tmp_path / "o"
    assert main(["evaluate", "--config", "quick", "--sensing-ranges", bad, "--no-mlflow", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "sensing" in err and (bad != "1.5" or "box.half_width" in err)
    assert not out.exists()


def test_cells_combine_horizons_and_ranges(tmp_path):
    cfg = tiny(tmp_path, horizons=[8, 10], sensing_ranges=[2.0, 3.5])
    cells = [(v.name, n, v.sensing.range) for v, n in eval_cells(cfg)]
    assert cells == [
        ("kernel@N8@R2", 8, 2.0), ("kernel@N8@R3.5", 8, 3.5), ("kernel@N10@R2", 10, 2.0), ("kernel@N10@R3.5", 10, 3.5),
    ]  # fmt: skip
    only = [(v.name, n, v.sensing.range) for v, n in eval_cells(tiny(tmp_path, sensing_ranges=[2.0]))]
    assert only == [("kernel@R2", None, 2.0)]
    assert [v.sensing for v, _ in eval_cells(tiny(tmp_path))] == [None]


def test_a_sensed_flight_keeps_its_box_inside_the_sensed_cube(tmp_path):
    lay = generate_family_set([{"family": "clutter", "count": 1}], 1, 0.557, 0.1)[0]
    R = 1.5
    with pytest.raises(ValueError, match=r"box\.half_width"):
        fly_layout(lay, terminal="none", sensing_range=R)  # the default box (+-2 m) would reach past R
    row, df = fly_layout(lay, terminal="none", horizon=15, sensing_range=R, duration=1.5, box={"half_width": R})
    assert row["sensing_range"] == R and row["horizon"] == 15
    assert 0 < row["sensed_obstacles"] < row["obstacles"] == len(lay.obstacles)
    ok = df["box_lo_x"].notna()
    assert ok.sum() > 50
    P = df.loc[ok, ["p_x", "p_y", "p_z"]].to_numpy()
    lo = df.loc[ok, ["box_lo_x", "box_lo_y", "box_lo_z"]].to_numpy()
    hi = df.loc[ok, ["box_hi_x", "box_hi_y", "box_hi_z"]].to_numpy()
    assert np.all(lo >= P - R - 1e-9) and np.all(hi <= P + R + 1e-9)
    assert (df["clearance"] >= 0).all()


@pytest.mark.slow
def test_ranges_run_every_cell_write_the_column_and_resume(tmp_path, ray_session):
    cfg = tiny(tmp_path, horizons=[8], sensing_ranges=[2.0, 3.0])
    s = evaluate(cfg, progress=lambda _: None)
    out = tmp_path / "eval" / s["out_dir"].split("/")[-1]
    eps = pd.read_parquet(out / "episodes.parquet")
    assert dict(zip(eps["variant"], eps["sensing_range"], strict=True)) == {"kernel@N8@R2": 2.0, "kernel@N8@R3": 3.0}
    assert sorted(eps["episode_id"]) == ["clutter-1-000__kernel@N8@R2", "clutter-1-000__kernel@N8@R3"]
    assert (eps["horizon"] == 8).all() and s["run_episodes"] == 2
    assert (eps["sensed_obstacles"] <= eps["obstacles"]).all()
    from mlflow.tracking import MlflowClient

    client = MlflowClient(cfg.mlflow.tracking_uri)
    assert client.get_run(s["mlflow_run_id"]).data.params["sensing_ranges"] == "2,3"
    children = json.loads((out / "mlflow_child_runs.json").read_text())
    assert {client.get_run(c).data.params["sensing_range"] for c in children.values()} == {"2.0", "3.0"}
    again = evaluate(cfg, progress=lambda _: None, tracking=False)
    assert again["run_episodes"] == 0 and again["episodes"] == 2
    # without sensing: the column is NaN and every obstacle is known
    plain = pd.read_parquet(evaluate(tiny(tmp_path), progress=lambda _: None, tracking=False)["out_dir"]
                            + "/episodes.parquet")  # fmt: skip
    assert plain["sensing_range"].isna().all() and (plain["sensed_obstacles"] == plain["obstacles"]).all()
