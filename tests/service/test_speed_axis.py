"""Speed as an axis of an evaluation: cells ``<variant>@N<N>@v<v>``, the ``speed`` column, the guidance a
requested speed sets, bad lists refused before anything is written, and the claims table and checks."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import tiny_eval

from vk.cli import main
from vk.config import ConfigError, EvalConfig, load_eval
from vk.service.claims import claims_checks, claims_table, has_speed_axis, median_ci
from vk.service.evaluate import EpisodeRunner, eval_cells, eval_hash

ROUTED = [{"name": "kernel", "terminal": "kernel"}, {"name": "none", "terminal": "none"}]


def tiny(tmp_path, **over) -> EvalConfig:
    return tiny_eval(tmp_path, "tiny-v", **({"variants": ROUTED} | over))


def test_speed_cells_are_named_and_set_the_guidance(tmp_path):
    cfg = tiny(tmp_path, horizons=[15, 25], speeds=[1, 4.5])
    cells = eval_cells(cfg)
    names = [v.name for v, _ in cells]
    assert names[:4] == ["kernel@N15@v1", "none@N15@v1", "kernel@N15@v4.5", "none@N15@v4.5"]
    assert len(names) == 8 and len(set(names)) == 8
    runner = EpisodeRunner(cfg)
    fast = runner.mpc_config(runner.cell("kernel@N25@v4.5"))
    slow = runner.mpc_config(runner.cell("kernel@N25@v1"))
    assert fast.horizon == 25
    assert fast.guidance.reference_speed == 4.5 and fast.guidance.speed == 4.5 and fast.guidance.velocity_feedforward
    assert slow.guidance.reference_speed == 1.0
    assert fast.guidance.lookahead >= slow.guidance.lookahead
    # the rest of the MPC is the same
    assert fast.q == slow.q and fast.terminal == slow.terminal


def test_without_speeds_the_hash_and_guidance_are_unchanged(tmp_path):
    from vk.geometry.generators import generate_family_set

    cfg = tiny(tmp_path)
    layouts = generate_family_set([{"family": "clutter", "count": 1}], cfg.seed, cfg.platform.safety_radius, cfg.margin)
    assert eval_hash(cfg, layouts) == eval_hash(tiny(tmp_path, speeds=None), layouts)
    assert eval_hash(tiny(tmp_path, speeds=[2]), layouts) != eval_hash(cfg, layouts)
    g = EpisodeRunner(cfg).mpc_config(cfg.variants[0]).guidance
    assert not g.velocity_feedforward and g.reference_speed == 2.0


@pytest.mark.parametrize("bad", [[0], [-1], [2, 2], [], [float("nan")], [25]])
def test_bad_speed_lists_are_refused_in_the_config(tmp_path, bad):
    with pytest.raises((ConfigError, ValueError), match="speed"):
        path = tmp_path / "e.yaml"
        path.write_text("name: e\nfamilies: [{family: clutter, count: 1}]\n" + f"speeds: {json.dumps(bad)}\n")
        load_eval(str(path))


def test_speeds_need_route_guidance(tmp_path):
    with pytest.raises(ValueError, match="route guidance"):
        tiny(tmp_path, variants=[{"name": "k", "terminal": "kernel", "guidance": "none"}], speeds=[2])


@pytest.mark.parametrize("bad", ["0", "-1,2", "nan", "2,2", "", "fast", "1,,2", "inf"])
def test_bad_speeds_option_exits_2_before_anything_is_written(tmp_path, capsys, bad):
    out = tmp_path / "o"
    assert main(["evaluate", "--config", "quick", f"--speeds={bad}", "--no-mlflow", "--out", str(out)]) == 2
    assert "--speeds" in capsys.readouterr().err
    assert not out.exists()


def test_median_ci_brackets_the_median_and_is_deterministic():
    a = np.arange(1.0, 41.0)
    m, lo, hi = median_ci(a)
    assert m == 20.5 and lo < m < hi
    assert median_ci(a) == (m, lo, hi)
    assert np.isnan(median_ci([np.nan])[0])
    assert median_ci([3.0]) == (3.0, 3.0, 3.0)


def _episodes(kernel_t, eq_t, none_collisions, n=20):
    rows = []
    for variant, times in (("kernel", kernel_t), ("equilibrium", eq_t), ("none", kernel_t)):
        for i in range(n):
            collide = variant == "none" and i < none_collisions
            rows.append(
                {
                    "variant": f"{variant}@N15@v4",
                    "layout": f"layout-{i}",
                    "horizon": 15,
                    "speed": 4.0,
                    "outcome": "collision" if collide else "success",
                    "time_to_goal_s": np.nan if collide else times + 0.01 * i,
                    "min_clearance_m": 0.01,
                    "abort_triggered": False,
                    "speed_mean_ms": 2.0,
                    "speed_max_ms": 4.0,
                    "cost_ratio": 1.2,
                    "terminal_active_share": 0.1,
                }
            )
            rows.append(dict(rows[-1], variant=f"{variant}@N15@v2", speed=2.0))  # fmt: skip
    return pd.DataFrame(rows)


def test_claims_checks_say_met_and_missed():
    ep = _episodes(3.0, 4.0, none_collisions=4)
    assert has_speed_axis(ep)
    table = claims_table(ep)
    checks = {c["target"]: c for c in claims_checks(table)}
    assert checks["kernel: 0 collisions in every cell"]["met"] is True
    assert checks["none collides in >= 10 % of its episodes at some speed, N = 15"]["met"] is True
    faster = [c for t, c in checks.items() if t.startswith("kernel faster")]
    assert faster and all(c["met"] for c in faster)
    paired = {c["target"]: c for c in claims_checks(table, episodes=ep) if c["target"].startswith("paired")}
    assert len(paired) == 2 and all(c["met"] for c in paired.values())  # 1 s sooner on every layout
    assert "+1.00 s" in next(iter(paired.values()))["result"]
    # the other way round: equilibrium faster, none never collides
    table = claims_table(_episodes(4.0, 3.0, none_collisions=0))
    checks = {c["target"]: c for c in claims_checks(table)}
    assert checks["none collides in >= 10 % of its episodes at some speed, N = 15"]["met"] is False
    assert all(c["met"] is None for t, c in checks.items() if t.startswith("kernel faster"))


@pytest.mark.slow
def test_a_speed_study_runs_with_its_oracle_and_reports_the_claims(tmp_path, ray_session):
    from vk.service.evaluate import evaluate

    cfg = tiny(tmp_path, speeds=[1, 3], oracle=True, duration=1.0, workers=1)
    summary = evaluate(cfg, progress=lambda m: None, tracking=False)
    out = tmp_path / "eval" / summary["out_dir"].split("/")[-1]
    table = pd.read_parquet(out / "episodes.parquet")
    assert sorted(table["variant"]) == sorted(["kernel@v1", "none@v1", "kernel@v3", "none@v3"])
    assert sorted(set(table["speed"])) == [1.0, 3.0]
    for col in ("speed_mean_ms", "speed_max_ms", "cost_J", "oracle_J", "cost_ratio", "terminal_active_share",
                "rf_failures", "resumes", "aborts", "route_status"):  # fmt: skip
        assert col in table, col
    assert "rf_states" not in table
    # one oracle per (layout, speed), shared by the variants of that speed
    assert sorted(p.name for p in (out / "oracle").iterdir()) == [f"{table['layout'][0]}@v1.json",
                                                                   f"{table['layout'][0]}@v3.json"]  # fmt: skip
    for v in (1.0, 3.0):
        rows = table[table["speed"] == v]
        assert rows["oracle_J"].nunique(dropna=False) == 1
        assert rows["cost_steps"].nunique() == 1
    ratio = table["cost_ratio"].to_numpy(dtype=float)
    assert np.all(~np.isfinite(ratio) | (ratio > 0.5))  # J* is a near-optimum: no flight is far below it
    report = (out / "report.md").read_text()
    assert "The claims" in report and "claims_vs_speed.png" in report
    assert (out / "claims_vs_speed.png").is_file() and (out / "claims.json").is_file()
    # a re-run resumes: nothing is flown or solved again
    again = evaluate(cfg, progress=lambda m: None, tracking=False)
    assert again["run_episodes"] == 0
    pd.testing.assert_frame_equal(pd.read_parquet(out / "episodes.parquet")[["episode_id", "oracle_J"]],
                                  table[["episode_id", "oracle_J"]])  # fmt: skip


def test_an_episode_that_settles_at_its_goal_stops_and_keeps_its_cost(tmp_path):
    from vk.service.evaluate import build_layouts
    from vk.service.models import load_kernel

    full = tiny(tmp_path, variants=[{"name": "kernel", "terminal": "kernel"}], duration=6.0, seed=4)
    short = tiny(tmp_path, variants=[{"name": "kernel", "terminal": "kernel"}], duration=6.0, seed=4, stop_settled=0.5)
    layout = build_layouts(full)[0]
    kernel = load_kernel(None)
    a, _ = EpisodeRunner(full, kernel).run(layout, full.variants[0], 0)
    b, _ = EpisodeRunner(short, kernel).run(layout, short.variants[0], 0)
    assert a["outcome"] == b["outcome"] == "success"
    assert b["steps"] < a["steps"] == a["cost_steps"] == b["cost_steps"]
    assert b["time_to_goal_s"] == a["time_to_goal_s"]  # the same flight up to the stop
    # the rest of the window is the held cost of a vehicle at rest at its goal: within 1 % of flying it
    assert b["cost_J"] == pytest.approx(a["cost_J"], rel=0.01)


def test_recursive_feasibility_failures_go_to_their_own_table(tmp_path):
    from vk.control.abort import RF_COLUMNS
    from vk.service.results_store import write_rf_failures as _write_rf_failures

    row = {c: float(i) for i, c in enumerate(RF_COLUMNS)} | {"step": 4, "stage": 15, "reason": "terminal"}
    table = pd.DataFrame(
        [
            {"episode_id": "a__kernel", "variant": "kernel", "layout": "a", "rf_states": json.dumps([row, row])},
            {"episode_id": "b__kernel", "variant": "kernel", "layout": "b", "rf_states": ""},
        ]
    )
    _write_rf_failures(tmp_path, table)
    rf = pd.read_parquet(tmp_path / "rf_failures.parquet")
    assert len(rf) == 2 and set(rf["episode_id"]) == {"a__kernel"}
    assert {*RF_COLUMNS, "reason", "variant", "layout"} <= set(rf.columns)
    assert rf["step"].tolist() == [4, 4] and rf["x_0"].iloc[0] == row["x_0"]
    _write_rf_failures(tmp_path / "none", table.iloc[1:])  # no failure: no file
    assert not (tmp_path / "none" / "rf_failures.parquet").exists()
