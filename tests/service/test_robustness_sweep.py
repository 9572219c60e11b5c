"""Plants as an axis of an evaluation: cells ``<variant>@P<plant>``, the ``plant`` column, the hash
of a config without plants, bad plants refused before anything is written, and the mismatch-sweep table,
largest safe levels and report section."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import tiny_eval

from vk.cli import main
from vk.config import ConfigError, EvalConfig, load_eval
from vk.config.eval import plant_label
from vk.service.evaluate import EpisodeRunner, check_plants, eval_cells, eval_hash, evaluate
from vk.service.robustness import (
    COMBINED,
    has_plant_axis,
    largest_safe_levels,
    plant_axes,
    plot_sweep,
    sweep_table,
)

VARIANTS = [{"name": "kernel", "terminal": "kernel", "guidance": "none"},
            {"name": "none", "terminal": "none", "guidance": "none"}]  # fmt: skip


def tiny(tmp_path, **over) -> EvalConfig:
    return tiny_eval(tmp_path, "tiny-p", **({"variants": VARIANTS} | over))


def _layouts(cfg):
    from vk.geometry.generators import generate_family_set

    return generate_family_set([{"family": "clutter", "count": 1}], cfg.seed, cfg.platform.safety_radius, cfg.margin)


def test_plant_cells_are_named_last_and_set_the_plant(tmp_path):
    cfg = tiny(tmp_path, plants=["nominal", "mismatch+input_delay=1"], horizons=[15, 25])
    cells = eval_cells(cfg)
    names = [v.name for v, _ in cells]
    assert names[:4] == ["kernel@N15@Pnominal", "none@N15@Pnominal", "kernel@N15@Pmismatch+input_delay=1",
                         "none@N15@Pmismatch+input_delay=1"]  # fmt: skip
    assert len(names) == 8 and len(set(names)) == 8
    assert [v.plant for v, _ in cells[:4]] == ["nominal", "nominal", "mismatch+input_delay=1", "mismatch+input_delay=1"]
    assert [n for _, n in cells] == [15] * 4 + [25] * 4
    runner = EpisodeRunner(cfg)
    assert runner.cell("kernel@N25@Pmismatch+input_delay=1").plant == "mismatch+input_delay=1"
    assert runner.mpc_config(runner.cell("kernel@N25@Pnominal")).horizon == 25
    # every other field of the variant is kept
    assert {v.terminal for v, _ in cells if v.name.startswith("none")} == {"none"}
    # with speeds the plant comes after the speed
    speeds = tiny(tmp_path, variants=[{"name": "k", "terminal": "kernel"}], speeds=[2], plants=["wind_x=1"])
    assert [v.name for v, _ in eval_cells(speeds)] == ["k@v2@Pwind_x=1"]


def test_a_yaml_plant_gets_a_file_safe_cell_name(tmp_path):
    path = tmp_path / "heavy.yaml"
    path.write_text("mass_scale: 1.3\n")
    cfg = tiny(tmp_path, plants=["nominal", str(path)])
    v = eval_cells(cfg)[2][0]
    assert v.plant == str(path) and "/" not in v.name and v.name == f"kernel@P{plant_label(str(path))}"
    check_plants(cfg)  # the file loads


def test_without_plants_the_config_hash_leaves_the_axis_out(tmp_path):
    from vk.service.datasets import json_digest

    cfg = tiny(tmp_path)
    layouts = _layouts(cfg)
    # the hash of the config's content without the axes' fields: an axis left unset does not change it
    content = cfg.model_dump(mode="json", exclude={"root", "workers", "inflight_per_worker", "mlflow", "layout_file"})
    for field in ("horizons", "sensing_ranges", "speeds", "oracle", "stop_settled", "plants", "obstacle_speeds"):
        content.pop(field)
    for v in content["variants"]:
        for field in ("sensing", "position_weight", "speed", "resume", "input_delay", "obstacle_speed"):
            v.pop(field, None)
    old = json_digest({"config": content, "layouts": [lay.model_dump(mode="json") for lay in layouts]})
    assert eval_hash(cfg, layouts) == old
    assert eval_hash(tiny(tmp_path, plants=None), layouts) == old
    assert eval_hash(tiny(tmp_path, plants=["nominal"]), layouts) != old
    assert eval_hash(tiny(tmp_path, plants=["nominal", "wind_x=1"]), layouts) != eval_hash(
        tiny(tmp_path, plants=["nominal", "wind_x=2"]), layouts
    )
    assert [v.name for v, _ in eval_cells(cfg)] == ["kernel", "none"]


@pytest.mark.parametrize("bad", [[], ["nominal", "nominal"], [""], [" nominal"], ["a/b", "a_b"], [3]])
def test_bad_plant_lists_are_refused_in_the_config(tmp_path, bad):
    path = tmp_path / "e.yaml"
    path.write_text("name: e\nfamilies: [{family: clutter, count: 1}]\n" + f"plants: {json.dumps(bad)}\n")
    with pytest.raises(ConfigError, match="plants"):
        load_eval(str(path))


def test_a_plant_that_does_not_load_is_refused_naming_the_field_before_anything_is_written(tmp_path):
    cfg = tiny(tmp_path, plants=["nominal", "input_delay=3", "nosuch"])
    with pytest.raises(ConfigError) as err:
        evaluate(cfg, progress=lambda m: None, tracking=False, out_dir=tmp_path / "out")
    fields = dict(err.value.errors)
    assert set(fields) == {"plants.1", "plants.2"}
    assert "input_delay" in fields["plants.1"] and "less than or equal to 2" in fields["plants.1"]
    assert "no plant preset or file named 'nosuch'" in fields["plants.2"]
    assert not (tmp_path / "out").exists() and not (tmp_path / "eval").exists()
    # a variant's own plant is checked under its own field
    own = tiny(tmp_path, variants=[{"name": "k", "terminal": "kernel", "guidance": "none", "plant": "wind_x=x"}])
    with pytest.raises(ConfigError) as err:
        check_plants(own)
    assert [f for f, _ in err.value.errors] == ["variants.0.plant"] and "not a number" in err.value.errors[0][1]


@pytest.mark.parametrize(
    ("bad", "says"),
    [
        ("", "comma-separated list"),
        ("nominal,,mismatch", "comma-separated list"),
        ("nominal,nominal", "duplicate"),
        ("nominal,nosuch", "nosuch"),
        ("input_delay=3", "input_delay"),
        ("mass=2", "unknown field"),
    ],
)
def test_bad_plants_option_exits_2_before_anything_is_written(tmp_path, capsys, bad, says):
    out = tmp_path / "o"
    assert main(["evaluate", "--config", "quick", f"--plants={bad}", "--no-mlflow", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--plants" in err and says in err
    assert not out.exists()


def test_the_plants_option_and_set_reach_the_config():
    import argparse

    from vk.cli.evaluate import _eval_config

    args = argparse.Namespace(config="quick", layouts=None, terminal=None, horizons=None, sensing_ranges=None,
                              speeds=None, plants=" nominal, wind_x=2 ", obstacle_speeds=None, model=None, workers=None,
                              tracking_uri=None, set=None)  # fmt: skip
    assert _eval_config(args).plants == ("nominal", "wind_x=2")


def test_the_sweep_preset_loads_and_every_plant_is_one_axis_alone():
    cfg = load_eval("mismatch-sweep")
    assert len(cfg.plants) == 20 and cfg.plants[:2] == ("nominal", "mismatch")
    assert sum(f.count for f in cfg.families) == 30
    check_plants(cfg)
    axes = [plant_axes(p) for p in cfg.plants]
    assert axes[0] == {} and len(axes[1]) == 4
    assert all(len(a) == 1 for a in axes[2:])
    assert {next(iter(a)) for a in axes[2:]} == {"mass_scale", "inertia_scale", "thrust_scale", "input_delay",
                                                  "wind_x", "input_noise"}  # fmt: skip


def test_plant_axes_are_the_fields_changed_against_nominal():
    assert plant_axes("nominal") == {}
    assert plant_axes("input_delay=2") == {"input_delay": 2}
    assert plant_axes("nominal+wind_x=-2+wind_y=1") == {"wind_x": -2.0, "wind_y": 1.0}
    assert plant_axes("mismatch") == {"mass_scale": 1.1, "inertia_scale": 1.15, "thrust_scale": 0.95,
                                      "input_noise": 0.01}  # fmt: skip
    assert plant_axes("seed=4") == {}  # the noise seed is no axis


def _episodes(cells: dict[tuple[str, str], list[tuple[str, float]]]) -> pd.DataFrame:
    """A synthetic episodes table: per (variant, plant) the (outcome, min clearance) of its episodes."""
    rows = []
    for (variant, plant), eps in cells.items():
        for i, (outcome, clearance) in enumerate(eps):
            rows.append({"episode_id": f"l{i}__{variant}@P{plant}", "layout": f"l{i}", "variant": f"{variant}@P{plant}",
                         "plant": plant, "outcome": outcome, "min_clearance_m": clearance,
                         "abort_triggered": outcome.startswith("abort")})  # fmt: skip
    return pd.DataFrame(rows)


OK, HIT = ("success", 0.2), ("collision", -0.01)
EPISODES = _episodes({
    ("robust", "nominal"): [OK, OK],
    ("robust", "mass_scale=1.1"): [OK, ("abort-triggered", 0.05)],
    ("robust", "mass_scale=1.2"): [OK, OK],
    ("robust", "mass_scale=1.3"): [HIT, OK],
    ("robust", "input_delay=1"): [OK, OK],
    ("robust", "input_delay=2"): [OK, ("timeout", 0.1)],
    ("robust", "mismatch"): [OK, OK],
    ("kernel", "nominal"): [OK, OK],
    ("kernel", "mass_scale=1.1"): [HIT, OK],  # non-monotone: a collision at 1.1, none at 1.2
    ("kernel", "mass_scale=1.2"): [OK, OK],
    ("kernel", "mass_scale=1.3"): [HIT, HIT],
    ("kernel", "input_delay=1"): [OK, OK],
    ("kernel", "input_delay=2"): [HIT, OK],
    ("kernel", "mismatch"): [HIT, OK],
})  # fmt: skip


def test_sweep_table_places_each_plant_on_its_axis_with_nominal_first():
    table = sweep_table(EPISODES)
    assert has_plant_axis(EPISODES) and not has_plant_axis(EPISODES[EPISODES["plant"] == "nominal"])
    assert list(dict.fromkeys(table["variant"])) == ["robust", "kernel"]
    mass = table[(table["variant"] == "robust") & (table["axis"] == "mass_scale")]
    assert list(mass["level"]) == [1.0, 1.1, 1.2, 1.3] and mass["plant"].iloc[0] == "nominal"
    assert list(mass["collisions"]) == [0, 0, 0, 1] and list(mass["episodes"]) == [2, 2, 2, 2]
    assert list(mass["success_rate"]) == [1.0, 0.5, 1.0, 0.5]
    assert mass["min_clearance_m"].tolist() == [0.2, 0.05, 0.2, -0.01]
    assert mass["aborts"].tolist() == [0, 1, 0, 0]
    delay = table[(table["variant"] == "kernel") & (table["axis"] == "input_delay")]
    assert list(delay["level"]) == [0.0, 1.0, 2.0] and list(delay["collisions"]) == [0, 0, 1]
    combined = table[table["axis"] == COMBINED]
    assert list(combined["plant"]) == ["mismatch", "mismatch"] and combined["level"].isna().all()
    assert list(combined["collisions"]) == [0, 1]
    lo, hi = table.loc[table["collisions"] == 2, "collision_ci"].iloc[0]
    assert 0 < lo < 1 and hi == pytest.approx(1.0)


def test_largest_safe_levels_stop_at_the_first_collision_from_nominal():
    safe = largest_safe_levels(sweep_table(EPISODES)).set_index(["variant", "axis"])
    assert safe.loc[("robust", "mass_scale"), "largest_safe_level"] == 1.2
    assert safe.loc[("robust", "mass_scale"), "first_unsafe_level"] == 1.3
    assert safe.loc[("robust", "input_delay"), "largest_safe_level"] == 2.0
    assert safe.loc[("robust", "input_delay"), "first_unsafe_level"] is None
    # non-monotone: 1.2 has no collision, but 1.1 (nearer nominal) has one
    assert safe.loc[("kernel", "mass_scale"), "largest_safe_level"] is None
    assert safe.loc[("kernel", "mass_scale"), "first_unsafe_level"] == 1.1
    assert safe.loc[("kernel", "input_delay"), "largest_safe_level"] == 1.0
    assert safe.loc[("kernel", "mass_scale"), "levels"] == 4
    assert COMBINED not in set(safe.index.get_level_values("axis"))


def test_levels_are_ordered_by_distance_from_nominal_and_a_colliding_nominal_is_no_safe_start():
    eps = _episodes({
        ("k", "nominal"): [OK],
        ("k", "thrust_scale=0.95"): [OK],
        ("k", "thrust_scale=0.85"): [HIT],
        ("k", "thrust_scale=0.9"): [OK],
        ("k", "wind_x=-2"): [OK],
        ("k", "wind_x=1"): [OK],
        ("k", "wind_x=4"): [HIT],
        ("bad", "nominal"): [HIT],
        ("bad", "wind_x=1"): [OK],
    })  # fmt: skip
    safe = largest_safe_levels(sweep_table(eps)).set_index(["variant", "axis"])
    assert safe.loc[("k", "thrust_scale"), "largest_safe_level"] == 0.9
    assert safe.loc[("k", "thrust_scale"), "first_unsafe_level"] == 0.85
    assert safe.loc[("k", "wind_x"), "largest_safe_level"] == -2.0  # |-2| > |1|, both before the collision at 4
    assert safe.loc[("bad", "wind_x"), "largest_safe_level"] is None
    assert safe.loc[("bad", "wind_x"), "first_unsafe_level"] == 0.0


def test_the_sweep_plot_has_a_column_per_axis(tmp_path):
    import matplotlib.pyplot as plt

    fig = plot_sweep(sweep_table(EPISODES), tmp_path / "s.png")
    assert len(fig.axes) == 4 and (tmp_path / "s.png").is_file()  # 2 rows x (mass_scale, input_delay)
    plt.close(fig)


@pytest.mark.slow
def test_a_two_plant_evaluation_runs_each_cell_at_its_plant_and_reports_the_sweep(tmp_path, ray_session):
    cfg = tiny(tmp_path, variants=VARIANTS[:1], plants=["nominal", "wind_x=2"], workers=1)
    summary = evaluate(cfg, progress=lambda m: None)
    out = tmp_path / "eval" / summary["out_dir"].split("/")[-1]
    eps = pd.read_parquet(out / "episodes.parquet")
    from mlflow.tracking import MlflowClient

    client = MlflowClient(cfg.mlflow.tracking_uri)  # one child run per cell: a cell name is no metric name
    assert client.get_run(summary["mlflow_run_id"]).data.params["plants"] == "nominal,wind_x=2"
    children = json.loads((out / "mlflow_child_runs.json").read_text())
    assert {client.get_run(c).data.params["plant"] for c in children.values()} == {"nominal", "wind_x=2"}
    assert dict(zip(eps["variant"], eps["plant"], strict=True)) == {"kernel@Pnominal": "nominal",
                                                                   "kernel@Pwind_x=2": "wind_x=2"}  # fmt: skip
    assert sorted(eps["episode_id"]) == ["clutter-1-000__kernel@Pnominal", "clutter-1-000__kernel@Pwind_x=2"]
    steps = {p: pd.read_parquet(out / "steps" / f"clutter-1-000__kernel@P{p}.parquet") for p in ("nominal", "wind_x=2")}
    # the wind pushes the vehicle: the two flights differ after the first step (same layout and controller)
    assert not np.allclose(steps["nominal"]["v_x"].to_numpy()[1:], steps["wind_x=2"]["v_x"].to_numpy()[1:])
    report = (out / "report.md").read_text()
    assert "Mismatch sweep" in report and "robustness_vs_level.png" in report and "largest safe wind x" in report
    assert (out / "robustness_vs_level.png").is_file()
    record = json.loads((out / "robustness.json").read_text())
    assert [r["plant"] for r in record["table"]] == ["nominal", "wind_x=2"]
    assert record["largest_safe_levels"][0]["axis"] == "wind_x"
    again = evaluate(cfg, progress=lambda m: None, tracking=False)
    assert again["run_episodes"] == 0
