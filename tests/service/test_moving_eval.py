"""Moving obstacles in an evaluation (issue 26): the ``moving`` family, the ``obstacle_speeds`` axis (cells
``@o<speed>``, the ``obstacle_speed`` column), the episode rows, the report's snapshots and animation, ``vk report``
on a moving episode, and the static case's hash unchanged."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import tiny_eval

from vk.cli import main
from vk.config import load_eval
from vk.geometry.generators import generate_family_set
from vk.service.episodes import EpisodeRunner, flown_layout
from vk.service.evaluate import eval_cells, eval_hash, evaluate

NONE = [{"name": "none", "terminal": "none", "guidance": "none"}]
MOVING = [{"family": "moving", "count": 1}]


def tiny(tmp_path, **over):
    return tiny_eval(tmp_path, "tiny-o", **({"variants": NONE, "families": MOVING, "duration": 0.6} | over))


def test_obstacle_speed_cells_are_named_after_the_speed_axis_and_before_the_plant(tmp_path):
    cfg = tiny(tmp_path, horizons=[15], obstacle_speeds=[0.5, 2], plants=["nominal", "mismatch"])
    names = [v.name for v, _ in eval_cells(cfg)]
    assert names == ["none@N15@o0.5@Pnominal", "none@N15@o0.5@Pmismatch", "none@N15@o2@Pnominal",
                     "none@N15@o2@Pmismatch"]  # fmt: skip
    runner = EpisodeRunner(cfg)
    assert runner.cell("none@N15@o2@Pmismatch").obstacle_speed == 2.0


def test_without_obstacle_speeds_the_hash_is_unchanged(tmp_path):
    cfg = tiny_eval(tmp_path, "tiny-h")
    layouts = generate_family_set([{"family": "clutter", "count": 1}], cfg.seed, cfg.platform.safety_radius, cfg.margin)
    assert eval_hash(cfg, layouts) == eval_hash(tiny_eval(tmp_path, "tiny-h", obstacle_speeds=None), layouts)
    assert eval_hash(tiny_eval(tmp_path, "tiny-h", obstacle_speeds=[1.0]), layouts) != eval_hash(cfg, layouts)
    # a static layout dumps exactly the keys it had before moving obstacles existed
    dumped = layouts[0].model_dump(mode="json")
    assert set(dumped) == {"name", "start", "goal", "obstacles", "family", "reachable"}
    assert all(set(o) == {"center", "size"} for o in dumped["obstacles"])


def test_the_moving_preset_is_the_issues_study():
    cfg = load_eval("moving")
    assert [f.family for f in cfg.families] == ["moving"] and all(f.count >= 50 for f in cfg.families)
    assert [v.terminal for v in cfg.variants] == ["kernel", "equilibrium", "none", "kernel", "none"]
    assert [v.mpc for v in cfg.variants] == [None, None, None, "paper-snapshot", "paper-snapshot"]
    assert cfg.obstacle_speeds == (0.5, 1.0, 2.0) and all(v.abort for v in cfg.variants)
    assert len(eval_cells(cfg)) == 15


@pytest.mark.slow
def test_the_moving_quick_preset_runs_end_to_end(tmp_path, ray_session, capsys):
    preset = load_eval("moving-quick")
    cfg = preset.model_copy(update={"root": str(tmp_path / "eval"), "workers": 2})
    s = evaluate(cfg, progress=lambda _: None, tracking=False)
    out = tmp_path / "eval" / s["out_dir"].split("/")[-1]
    eps = pd.read_parquet(out / "episodes.parquet").set_index("variant")
    assert sorted(eps.index) == ["kernel@o1", "kernel@o2", "none@o1", "none@o2"]
    assert eps.loc["none@o1", "obstacle_speed"] == 1.0 and eps.loc["kernel@o2", "obstacle_speed"] == 2.0
    assert (eps["moving_obstacles"] == 3).all()
    np.testing.assert_allclose(eps["max_obstacle_speed"], eps["obstacle_speed"])
    assert (eps["outcome"] != "error").all()
    # the guarantee's assumptions (docs/moving.md): kernel, abort, resume, nominal plant, every obstacle known
    assert eps["covered"].to_dict() == {"kernel@o1": True, "kernel@o2": True, "none@o1": False, "none@o2": False}
    assert (eps["lapses"] >= 0).all() and ((eps["lapses"] > 0) == (eps["lapse_step"] >= 0)).all()
    table = json.loads((out / "guarantee.json").read_text())
    assert sorted(r["variant"] for r in table) == sorted(eps.index)
    assert all(r["covered"] == eps.loc[r["variant"], "covered"] for r in table)
    # the stored steps and the layout place every obstacle at every step: the clearance is reproduced
    layout = flown_layout(json_layout(out), EpisodeRunner(cfg).cell("none@o2"))
    steps = pd.read_parquet(out / "steps" / "moving-26-000__none@o2.parquet")
    world, r = layout.obstacle_set(), cfg.platform.safety_radius
    at_start = [world.at(t).min_clearance(p, r) for t, p in zip(steps["t"], steps[["p_x", "p_y", "p_z"]].to_numpy(),
                                                                 strict=True)]  # fmt: skip
    assert np.all(steps["clearance"].to_numpy() <= np.array(at_start) + 1e-9)  # a step's clearance: over its substeps
    assert np.any(np.abs(np.diff(at_start)) > 0)  # the obstacles moved relative to the vehicle
    # the report: rates against the obstacle speed, snapshots and an animation of the worst moving episodes
    assert (out / "rates_vs_obstacle_speed.png").is_file()
    snaps = sorted(p.name for p in out.glob("moving-*.png"))
    assert snaps == [f"moving-moving-26-000__{c}.png" for c in ("kernel@o1", "kernel@o2", "none@o1", "none@o2")]
    gifs = sorted(p.name for p in out.glob("moving-*.gif"))
    assert len(gifs) == 2 and all((out / g).read_bytes()[:6] in (b"GIF87a", b"GIF89a") for g in gifs)
    report = (out / "report.md").read_text()
    assert "Moving obstacles: the worst episodes over time" in report and all(g in report for g in gifs)
    assert "Moving obstacles: the guarantee, cell by cell" in report
    # vk report on a moving episode: the PNG, its snapshots and its animation
    png = tmp_path / "one.png"
    assert main(["report", "--episodes", str(out), "--episode", "moving-26-000__none@o2", "--out", str(png),
                 "--json"]) == 0  # fmt: skip
    drawn = json.loads(capsys.readouterr().out)
    assert drawn["snapshots"] == str(tmp_path / "one-snapshots.png") and drawn["gif"] == str(tmp_path / "one.gif")
    assert png.is_file() and (tmp_path / "one-snapshots.png").is_file() and (tmp_path / "one.gif").is_file()


def json_layout(out):
    from vk.geometry.layouts import load_layouts

    return load_layouts(out / "layouts.json")[0]


def _synthetic_flight(n: int = 50) -> tuple[pd.DataFrame, object]:
    from vk.geometry.layouts import Layout

    lay = Layout(name="cross", start=(0, 0, 1), goal=(4, 0, 1),
                 obstacles=[{"center": (2, -3, 1), "size": (0.4, 0.4, 0.4), "velocity": (0, 2, 0)}])  # fmt: skip
    t = np.arange(n) * 0.04
    steps = pd.DataFrame({"t": t, "p_x": 2 * t, "p_y": 0.0, "p_z": 1.0})
    world = lay.obstacle_set()
    steps["clearance"] = [world.at(s).min_clearance((2 * s, 0, 1), 0.3) for s in t]
    return steps, lay


def test_snapshots_show_the_closest_step_and_the_animation_has_its_frames(tmp_path):
    from PIL import Image

    from vk.service.moving_plots import animate_episode, plot_snapshots, snapshot_times

    steps, lay = _synthetic_flight()
    idx = snapshot_times(steps["t"].to_numpy(), steps["clearance"].to_numpy(), 4)
    assert int(steps["clearance"].idxmin()) in idx and idx[0] == 0 and idx[-1] == len(steps) - 1
    fig = plot_snapshots(steps, lay, 0.3, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG" and len(fig.axes) == 2 * len(idx)
    gif = animate_episode(steps, lay, 0.3, tmp_path / "a.gif", max_frames=7)
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "s.png"]  # no temp file left
    with pytest.raises(ValueError, match="empty"):
        animate_episode(steps.iloc[:0], lay, 0.3, tmp_path / "b.gif")


def test_the_obstacle_speeds_option_sets_the_axis():
    from vk.cli import _parser
    from vk.cli.evaluate import _eval_config

    cfg = _eval_config(_parser().parse_args(["evaluate", "--config", "moving", "--obstacle-speeds", "0.5, 1.5"]))
    assert cfg.obstacle_speeds == (0.5, 1.5)
    assert [v.name for v, _ in eval_cells(cfg)][::5] == ["kernel@o0.5", "kernel@o1.5"]


def _cell(variant, terminal, speed, outcomes, lapses, covered, predict="swept"):
    return pd.DataFrame({"variant": variant, "terminal": terminal, "obstacle_speed": speed, "moving_obstacles": 3,
                         "predict": predict,
                         "outcome": outcomes, "collision": [o == "collision" for o in outcomes],
                         "lapses": lapses, "covered": covered, "time_to_goal_s": 4.0})  # fmt: skip


def test_the_guarantee_table_counts_collisions_outside_a_lapse_and_checks_the_targets():
    from vk.service.eval_tables import guarantee_checks, guarantee_table

    eps = pd.concat([
        _cell("kernel@o1", "kernel", 1.0, ["success"] * 4 + ["timeout"], [0, 0, 0, 0, 0], True),
        _cell("kernel@o2", "kernel", 2.0, ["success", "collision", "success"], [0, 3, 0], True),
        _cell("none@o1", "none", 1.0, ["success", "success"], [0, 0], False),
        _cell("none@o2", "none", 2.0, ["collision", "success"], [0, 0], False),
        _cell("snap@o1", "kernel", 1.0, ["success", "success"], [0, 0], False, "current"),
    ])  # fmt: skip
    table = guarantee_table(eps).set_index("variant")
    assert table.loc["kernel@o2", "collisions"] == 1 and table.loc["kernel@o2", "collisions_no_lapse"] == 0
    assert table.loc["kernel@o2", "lapse_episodes"] == 1 and table.loc["kernel@o1", "success_rate"] == 0.8
    checks = {c["target"].split(":")[0].split(" (")[0]: c for c in guarantee_checks(table.reset_index())}
    assert checks["kernel with abort"]["met"] is False  # a collision in a covered cell, lapse or not
    assert checks["none"]["met"] is True and "none@o2" in checks["none"]["result"]
    assert checks["kernel success >= 80 % at obstacle speed 1 m/s"]["met"] is True  # the snapshot cell: not counted
    assert "snap@o1" not in checks["kernel success >= 80 % at obstacle speed 1 m/s"]["result"]
    assert checks["a controller blind to motion"]["met"] is False  # it flew, and did not collide
    assert table.loc["snap@o1", "predict"] == "current" and not table.loc["snap@o1", "covered"]
    # no collision anywhere for none: the guarantee is vacuous on this study, and the check says so
    calm = eps[eps["variant"] != "none@o2"]
    assert {c["met"] for c in guarantee_checks(guarantee_table(calm)) if c["target"].startswith("none")} == {False}
    # a static study has no such section
    assert guarantee_table(eps.assign(moving_obstacles=0)).empty
