"""Evaluation report: figures, report.md and report.html on a synthetic evaluation (2 variants x 2 families x 6)."""

from __future__ import annotations

import html
import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from vk.config import ObstacleSpec
from vk.geometry.layouts import Layout
from vk.service.eval_plots import plot_episode, plot_solve_times, plot_time_to_goal
from vk.service.eval_report import write_report
from vk.service.eval_tables import worst_episodes
from vk.simulation.metrics import OUTCOMES

R = 0.557
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
VARIANTS = ("kernel+abort", "none <no abort>")
FAMILIES = ("clutter", "gap")
#: outcomes of the 6 layouts per family, per variant (cycled)
PLAN = {
    VARIANTS[0]: ["success", "success", "success", "abort-triggered", "success", "timeout"],
    VARIANTS[1]: ["success", "collision", "infeasible-stop", "success", "collision", "success"],
}
MISSING = "none-gap-3"  # the second-worst of the second variant (a collision): its steps file is not written


def _layouts() -> dict[str, Layout]:
    out = {}
    for fam in FAMILIES:
        for i in range(6):
            name = f"{fam}-{i}"
            obstacles = (ObstacleSpec(center=(1.0, 0.6 + 0.1 * i, 2.5), size=(0.8, 0.8, 0.8)),)
            out[name] = Layout(name=name, start=(0, 0, 0), goal=(2, 0, 5), obstacles=obstacles, family=fam)
    return out


def _episodes() -> pd.DataFrame:
    rows = []
    for v, tag in zip(VARIANTS, ("kernel", "none"), strict=True):
        for fam in FAMILIES:
            for i in range(6):
                outcome = PLAN[v][i] if fam == "clutter" else PLAN[v][(i + 1) % 6]
                eid = f"{tag}-{fam}-{i}"
                clearance = -0.05 - 0.01 * i if outcome == "collision" else 0.1 + 0.05 * i + (fam == "gap") * 0.02
                # a collision that passed the goal first keeps a finite time: it must not count as reached
                t_goal = 3.0 + 0.2 * i if outcome == "success" or (outcome == "collision" and i == 1) else math.nan
                rows.append(
                    {
                        "episode_id": eid,
                        "layout": f"{fam}-{i}",
                        "family": fam,
                        "variant": v,
                        "terminal": tag,
                        "abort": tag == "kernel",
                        "plant": "nominal",
                        "reachable": None,
                        "outcome": outcome,
                        "reason": "hit box <3> & stopped" if outcome == "collision" else "",
                        "min_clearance_m": clearance,
                        "time_to_goal_s": t_goal,
                        "final_position_error_m": 0.01 if outcome == "success" else 1.5,
                        "steps": 150,
                    }
                )
    return pd.DataFrame(rows)


def _entry(count: int, n: int) -> dict:
    """Count, rate and a Wilson 95 % interval (any interval would do: the report shows it as given)."""
    p, z = count / n, 1.96
    centre, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    half /= 1 + z * z / n
    return {"count": count, "rate": p, "ci95": [max(centre - half, 0.0), min(centre + half, 1.0)]}


def _outcomes(df: pd.DataFrame) -> dict:
    return {o: _entry(int((df["outcome"] == o).sum()), len(df)) for o in OUTCOMES}


def _summary(ep: pd.DataFrame) -> dict:
    variants, by_family = {}, {}
    for v, d in ep.groupby("variant", sort=False):
        c = d["min_clearance_m"]
        variants[v] = {
            "n": len(d),
            "outcomes": _outcomes(d),
            "min_clearance_m": {"min": c.min(), "p5": c.quantile(0.05), "median": c.median()},
            "solve_ms": {"median": 4.25, "p99": 17.5, "max": 31.0},
            "time_to_goal_s_median": d["time_to_goal_s"].median(),
        }
        by_family[v] = {f: {"n": len(g), "outcomes": _outcomes(g)} for f, g in d.groupby("family")}
    return {
        "variants": variants,
        "by_family": by_family,
        "config": {"dt": 0.02, "horizon": 30},
        "success_criterion": {"position": 0.3, "speed": 0.4},
        "model": "kernel-model@v3",
        "episodes_per_core_minute": 12.34,
        "wall_s": 98.7,
    }


def _steps(layout: Layout, seed: int, n: int = 120) -> pd.DataFrame:
    """A straight flight start -> goal passing near the obstacle; the last 20 steps in abort mode."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n)[:, None]
    P = np.asarray(layout.start) + s * (np.asarray(layout.goal) - np.asarray(layout.start))
    V = np.gradient(P, 0.02, axis=0)
    df = pd.DataFrame({"t": 0.02 * np.arange(n), "step": np.arange(n)})
    for i, a in enumerate("xyz"):
        df[f"p_{a}"], df[f"v_{a}"] = P[:, i], V[:, i]
        df[f"box_lo_{a}"], df[f"box_hi_{a}"] = P[:, i] - 0.8, P[:, i] + 0.8
    df["mode"] = ["nominal"] * (n - 20) + ["abort"] * 20
    df["solve_ms"] = rng.lognormal(np.log(4.0), 0.5, n)
    df.loc[0, "solve_ms"] = np.nan  # an untimed step
    return df


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    steps_dir = root / "steps"
    steps_dir.mkdir()
    ep, layouts = _episodes(), _layouts()
    for k, row in enumerate(ep.itertuples()):
        if row.episode_id != MISSING:
            _steps(layouts[row.layout], k).to_parquet(steps_dir / f"{row.episode_id}.parquet")
    summary = _summary(ep)
    files = write_report(root / "report", ep, summary, layouts, steps_dir, r=R)
    return {"ep": ep, "summary": summary, "layouts": layouts, "steps": steps_dir, "files": files}


def test_worst_episodes_puts_collisions_first():
    ep = _episodes()
    worst = worst_episodes(ep, k=3)
    assert list(worst["variant"].unique()) == list(VARIANTS) and len(worst) == 6
    none = worst[worst["variant"] == VARIANTS[1]]
    assert list(none["episode_id"]) == ["none-clutter-4", MISSING, "none-clutter-1"]  # deepest overlap first
    kernel = worst[worst["variant"] == VARIANTS[0]]
    assert list(kernel["episode_id"]) == ["kernel-clutter-0", "kernel-gap-0", "kernel-clutter-1"]
    # a collision between control steps can leave a positive recorded clearance: it still ranks first
    ep.loc[ep["episode_id"] == "none-clutter-1", "min_clearance_m"] = 0.5
    none = worst_episodes(ep, k=4).query("variant == @VARIANTS[1]")
    assert list(none["outcome"]) == ["collision"] * 4 and none["episode_id"].iloc[-1] == "none-clutter-1"


def test_time_to_goal_cdf_tops_out_at_success_share():
    ep = _episodes()
    fig = plot_time_to_goal(ep)
    try:
        lines = fig.axes[0].get_lines()
        assert len(lines) == len(VARIANTS)
        for v, line in zip(VARIANTS, lines, strict=True):
            d = ep[ep["variant"] == v]
            y = np.asarray(line.get_ydata(), float)
            assert y[-1] == pytest.approx((d["outcome"] == "success").mean())
            assert np.all(np.diff(y) >= 0) and y[0] == 0
        assert not math.isclose(
            lines[1].get_ydata()[-1], np.isfinite(ep["time_to_goal_s"][ep["variant"] == VARIANTS[1]]).mean()
        )
    finally:
        plt.close(fig)


def test_report_files_are_pngs_and_reports(evaluation):
    files = evaluation["files"]
    for name in ("outcomes.png", "clearance.png", "time_to_goal.png", "solve_times.png", "report.md", "report.html"):
        assert name in files and files[name].is_file(), name
    pngs = [n for n in files if n.endswith(".png")]
    assert len([n for n in pngs if n.startswith("worst-")]) == 5  # 6 worst, one without steps file
    for n in pngs:
        data = files[n].read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, n
    assert not list(files["report.md"].parent.glob(".*.tmp"))  # no temp files left behind


def test_report_md_content(evaluation):
    md = evaluation["files"]["report.md"].read_text()
    summary, ep = evaluation["summary"], evaluation["ep"]
    for v, s in summary["variants"].items():
        assert v in md
        for o in ("success", "collision"):
            e = s["outcomes"][o]
            assert f"{100 * e['rate']:.1f} % [{100 * e['ci95'][0]:.1f}, {100 * e['ci95'][1]:.1f}]" in md, (v, o)
    gap = summary["by_family"][VARIANTS[1]]["gap"]["outcomes"]["collision"]
    assert f"{100 * gap['rate']:.1f} % [{100 * gap['ci95'][0]:.1f}" in md
    assert "kernel-model@v3" in md and "12.34" in md and "clutter 6" in md and f"Episodes: {len(ep)}" in md
    for eid in worst_episodes(ep)["episode_id"]:
        assert eid in md
        linked = f"(worst-{eid}.png)" in md
        assert linked == (eid != MISSING), eid
    for name in ("outcomes.png", "clearance.png", "time_to_goal.png", "solve_times.png"):
        assert f"]({name})" in md
    assert f"Steps files missing (skipped): {MISSING}" in md and f"worst episode {MISSING}: no steps file" in md
    assert "r-sphere overlapped an obstacle" in md
    # the success criterion the summary states, in words (in the HTML too)
    assert "success = no collision and the final state within 0.3 m of the goal with twist norm <= 0.4" in md
    assert "within 0.3 m of the goal with twist norm &lt;= 0.4" in evaluation["files"]["report.html"].read_text()


def test_the_reading_guide_names_the_criterion_it_is_given():
    from vk.service.eval_report import _how_to_read

    via_config = {"config": {"success": {"position": 0.2, "speed": 0.5}}}  # no success_criterion: the config's
    assert "within 0.2 m of the goal with twist norm <= 0.5" in _how_to_read(via_config)
    assert "within 0.1 m" in _how_to_read({"success_criterion": {"position": 0.1, "speed": 1.0}})
    assert "states no criterion" in _how_to_read({})


def test_report_html_is_standalone_and_escaped(evaluation):
    files = evaluation["files"]
    page = files["report.html"].read_text()
    assert page.count('<img src="data:image/png;base64,') == len([n for n in files if n.endswith(".png")])
    assert "<no abort>" not in page and html.escape("none <no abort>") in page
    assert "hit box <3>" not in page and html.escape("hit box <3> & stopped") in page
    assert 'src="outcomes.png"' not in page and "](" not in page


def test_solve_times_cdf_reads_steps_files(evaluation, tmp_path):
    ep = evaluation["ep"]
    fig = plot_solve_times(evaluation["steps"], ep)
    try:
        ax = fig.axes[0]
        assert ax.get_xscale() == "log" and "1 steps file(s) missing" in ax.get_title()
        curves = [ln for ln in ax.get_lines() if ln.get_label().startswith(VARIANTS)]
        assert [ln.get_label() for ln in curves] == [
            f"{VARIANTS[0]} ({12 * 119} steps)",
            f"{VARIANTS[1]} ({11 * 119} steps)",
        ]
        assert any(np.allclose(ln.get_xdata(), 20.0) for ln in ax.get_lines())  # the sampling period
    finally:
        plt.close(fig)


def test_plot_episode_colours_modes(evaluation, tmp_path):
    layout = evaluation["layouts"]["gap-2"]
    fig = plot_episode(_steps(layout, 0), layout, R, tmp_path / "e.png", title="x")
    try:
        labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
        assert "nominal" in labels and "abort" in labels
        assert (tmp_path / "e.png").read_bytes()[:8] == PNG_MAGIC
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="mode"):
        plot_episode(_steps(layout, 0).drop(columns="mode"), layout, R)


def test_validation(tmp_path):
    ep = _episodes()
    with pytest.raises(ValueError, match="min_clearance_m, time_to_goal_s"):
        write_report(tmp_path, ep.drop(columns=["min_clearance_m", "time_to_goal_s"]), _summary(ep), {}, tmp_path, r=R)
    with pytest.raises(ValueError, match="no episodes"):
        write_report(tmp_path, ep.iloc[:0], _summary(ep), {}, tmp_path, r=R)
    assert not list(tmp_path.iterdir())  # nothing written before the check


def test_report_shows_deadline_misses_per_variant(tmp_path):
    ep, layouts = _episodes(), _layouts()
    summary = _summary(ep)
    summary["variants"][VARIANTS[0]]["deadline"] = {"misses": 9, "steps": 1800, "share": 0.005, "max_overrun_ms": 7.25}
    summary["variants"][VARIANTS[1]]["deadline"] = {"misses": 0, "steps": 1800, "share": 0.0, "max_overrun_ms": 0.0}
    md = write_report(tmp_path / "report", ep, summary, layouts, tmp_path / "no-steps", r=R)["report.md"].read_text()
    assert "Deadline misses" in md and "worst overrun [ms]" in md
    assert "| kernel+abort | 9 | 1800 | 0.50 | 7.25 |" in md
    # a summary without deadline entries has no such section
    assert (
        "Deadline misses"
        not in write_report(tmp_path / "old", ep, _summary(ep), layouts, tmp_path / "no-steps", r=R)[
            "report.md"
        ].read_text()
    )


def _study(horizons=(15, 25), ranges=(None,)) -> pd.DataFrame:
    """A 2-variant study: cells ``<variant>@N<N>[@R<R>]``; collisions of ``none`` fall with N."""
    rows = []
    for n in horizons:
        for rr in ranges:
            for v in ("kernel", "none"):
                name = f"{v}@N{n}" + (f"@R{rr:g}" if rr else "")
                for i in range(10):
                    collide = v == "none" and i < (4 if n == horizons[0] else 1)
                    outcome = "collision" if collide else ("abort-triggered" if i == 9 else "success")
                    rows.append({
                        "episode_id": f"clutter-{i}__{name}", "layout": f"clutter-{i}", "family": "clutter",
                        "variant": name, "terminal": v, "horizon": n, "sensing_range": rr or float("nan"),
                        "outcome": outcome, "reason": "", "min_clearance_m": -0.01 if collide else 0.01,
                        "time_to_goal_s": 3.0 if outcome == "success" else math.nan, "final_position_error_m": 0.01,
                    })  # fmt: skip
    return pd.DataFrame(rows)


def test_study_rates_are_wilson_intervals_per_variant_and_n():
    from vk.service.eval_tables import study_axes, study_rates
    from vk.simulation.metrics import wilson

    rates = study_rates(_study(), "horizon")
    assert list(dict.fromkeys(rates["series"])) == ["kernel", "none"]
    r = rates[(rates["series"] == "none") & (rates["x"] == 15) & (rates["outcome"] == "collision")].iloc[0]
    assert (r["count"], r["n"], r["rate"]) == (4, 10, 0.4) and (r["lo"], r["hi"]) == wilson(4, 10)
    assert study_axes(_study()) == ["horizon"]
    assert study_axes(_study(horizons=(15,))) == []  # one N: no curve
    assert study_axes(_study(ranges=(2.0, 3.0))) == ["horizon", "sensing_range"]
    along_r = study_rates(_study(ranges=(2.0, 3.0)), "sensing_range")
    assert list(dict.fromkeys(along_r["series"])) == ["kernel@N15", "none@N15", "kernel@N25", "none@N25"]


def test_plot_rate_curves_has_one_line_and_band_per_variant_in_every_panel(tmp_path):
    from vk.service.eval_plots import plot_rate_curves
    from vk.service.eval_tables import CURVE_OUTCOMES

    fig = plot_rate_curves(_study(), "horizon", tmp_path / "c.png")
    assert (tmp_path / "c.png").read_bytes()[:8] == PNG_MAGIC
    axes = fig.axes
    assert [a.get_title() for a in axes] == list(CURVE_OUTCOMES)
    for ax in axes:
        assert [line.get_label() for line in ax.get_lines()] == ["kernel", "none"]
        assert len(ax.collections) == 2  # the Wilson bands
        assert all(list(line.get_xdata()) == [15, 25] for line in ax.get_lines())
    collision = dict(zip(["kernel", "none"], [list(li.get_ydata()) for li in axes[0].get_lines()], strict=True))
    assert collision == {"kernel": [0.0, 0.0], "none": [40.0, 10.0]}
    plt.close(fig)


def test_a_study_report_has_the_curves_and_the_step_time_from_the_bench_record(tmp_path):
    ep = _study(ranges=(2.0, 3.0))
    summary = _summary(ep)
    bench = {"rows": [{"terminal": t, "horizon": n, "median_ms": 1.0 + n / 10, "p99_ms": 2.0 + n / 10}
                      for t in ("kernel", "none") for n in (15, 25)], "scenario": "paper", "mpc": "paper", "cpus": 2,
             "load_average_1min_before": 0.1, "created": "2026-12-15T10:00:00Z"}  # fmt: skip
    files = write_report(tmp_path / "r", ep, summary, {}, tmp_path / "no-steps", r=R, bench=bench)
    for name in ("rates_vs_horizon.png", "rates_vs_sensing_range.png", "step_time_vs_horizon.png"):
        assert files[name].read_bytes()[:8] == PNG_MAGIC
    md = files["report.md"].read_text()
    assert "## Against MPC horizon N" in md and "## Against sensing range R [m]" in md
    assert "| none@R2 | 15 | 10 | 4 = 40.0 % [" in md
    assert "from vk bench mpc (bench.json" in md and "| kernel | 25 | 3.50 | 4.50 | None | no |" in md
    assert "rates_vs_horizon.png" in files["report.html"].read_text()
    # without a bench record: the sweep's own solve times, said to be no real-time numbers
    md = write_report(tmp_path / "s", ep, summary, {}, tmp_path / "no-steps", r=R)["report.md"].read_text()
    assert "not real-time numbers" in md and "| kernel@R2 | 15 | 4.25 | 17.50 |" in md
    # a plain evaluation has no study section
    md = write_report(tmp_path / "p", _episodes(), _summary(_episodes()), {}, tmp_path / "x", r=R)["report.md"]
    assert "Against" not in md.read_text() and not (tmp_path / "p" / "rates_vs_horizon.png").exists()


def test_model_error_table_reports_tracking_errors_and_the_strict_abort():
    import numpy as np
    import pandas as pd

    from vk.service.eval_report import _model_error_blocks
    from vk.service.eval_tables import model_error_table

    nan = float("nan")
    ep = pd.DataFrame({
        "variant": ["robust", "robust", "robust", "kernel"],
        "plant": ["mismatch"] * 3 + ["nominal"],
        "collision": [False, False, False, True],
        "min_clearance_m": [0.03, 0.05, 0.04, -0.01],
        "tracking_error_max_m": [0.01, nan, 0.03, nan],
        "aborts": [1, 0, 1, 0],
        "aborts_at_rest": [1, 0, 0, 0],
        "abort_replans": [1, 0, 0, 0],
        "abort_replan_failures": [0, 0, 1, 0],
        "abort_deviation_max_m": [0.02, nan, 0.06, nan],
    })  # fmt: skip
    t = model_error_table(ep).set_index("variant")
    assert t.loc["robust", "tracked_episodes"] == 2 and t.loc["robust", "tracking_error_max_m"] == 0.03
    assert t.loc["robust", "tracking_error_p50_m"] == pytest.approx(0.02)
    assert (t.loc["robust", "aborts"], t.loc["robust", "aborts_at_rest"]) == (2, 0 + 1)
    assert (t.loc["robust", "abort_replans"], t.loc["robust", "abort_replan_failures"]) == (1, 1)
    assert t.loc["robust", "abort_deviation_max_m"] == 0.06
    assert t.loc["kernel", "collisions"] == 1 and np.isnan(t.loc["kernel", "tracking_error_max_m"])
    assert _model_error_blocks(ep)[0][0] == "h2"
    assert _model_error_blocks(ep.assign(plant="nominal")) == []  # only where a plant differs from the model
