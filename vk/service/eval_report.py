"""The report of a closed-loop evaluation: figures (PNG), ``report.md`` and a standalone ``report.html``.

Inputs: the episodes table (one row per episode), the summary dict (rates and 95 % CIs per variant and per
family, computed elsewhere and shown as given), the layouts, a folder of per-step trajectories
``<episode_id>.parquet`` (missing files are skipped with a note) and the safety radius of the evaluated
platform.  :func:`write_report` assembles the report's sections; the figures are drawn by
:mod:`vk.service.eval_plots`, the tables computed by :mod:`vk.service.eval_tables` and the page rendered by
:mod:`vk.service.report_render`.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vk.config import SuccessConfig
from vk.files import atomic_write_text
from vk.geometry.layouts import Layout
from vk.service.eval_plots import (
    plot_clearance,
    plot_episode,
    plot_outcomes,
    plot_rate_curves,
    plot_solve_times,
    plot_step_time,
    plot_time_to_goal,
)
from vk.service.eval_tables import (
    CURVE_OUTCOMES,
    STUDY_AXES,
    check_episodes,
    guidance_pairs,
    model_error_table,
    route_points,
    step_time_rows,
    study_axes,
    study_rates,
    variant_names,
    worst_episodes,
)
from vk.service.report_render import format_number as _num
from vk.service.report_render import format_rate as _pct
from vk.service.report_render import render_report
from vk.simulation.metrics import OUTCOMES, describe_success

__all__ = ["write_report"]

_HOW_TO_READ = (
    "How to read: success = {success}; collision = the "
    "r-sphere overlapped an obstacle at any plant substep; infeasible-stop = the MPC stayed infeasible and the "
    "episode was stopped (no abort supervisor); abort-triggered = the supervisor switched to the safe abort and "
    "it brought the vehicle to rest collision-free; abort-failed = the abort was triggered but did not end at "
    "rest collision-free; timeout = the time limit passed before the goal was reached; no-route = the route "
    "planner (route guidance) concluded that no route to the goal exists, so the episode was not flown; error = "
    "the episode raised (see reason). Min clearance = smallest signed distance between the r-sphere and any obstacle "
    "(< 0: overlap). Rates are shown with their 95 % confidence interval as computed by the evaluation."
)


def _how_to_read(summary: dict) -> str:
    """The reading guide, with the success criterion the summary states (``success_criterion``)."""
    crit = summary.get("success_criterion") or (summary.get("config") or {}).get("success")
    if crit:
        success = f"no collision and the final state {describe_success(SuccessConfig.model_validate(crit))}"
    else:
        success = "reached the goal without collision (the summary states no criterion)"
    return _HOW_TO_READ.format(success=success)


_PAIR_HEAD = ["route variant", "none variant", "success (route / none)", "timeout", "collision", "no-route"]
_PAIR_HEAD += ["success with a route", "time to goal median [s]"]


def _pair_row(episodes: pd.DataFrame, a: str, b: str) -> list[str]:
    ra, rb = episodes[episodes["variant"] == a], episodes[episodes["variant"] == b]

    def rate(rows, o):
        return f"{100 * (rows['outcome'] == o).mean():.1f} %" if len(rows) else "–"

    def routable(rows):
        ok = rows[rows["outcome"] != "no-route"]
        return f"{100 * (ok['outcome'] == 'success').mean():.1f} % of {len(ok)}" if len(ok) else "–"

    def ttg(rows):
        t = pd.to_numeric(rows["time_to_goal_s"], errors="coerce")
        return _num(t[np.isfinite(t)].median(), ".2f") if np.isfinite(t).any() else "–"

    cells = [f"{rate(ra, o)} / {rate(rb, o)}" for o in ("success", "timeout", "collision", "no-route")]
    return [a, b, *cells, f"{routable(ra)} / {routable(rb)}", f"{ttg(ra)} / {ttg(rb)}"]


def _study_blocks(out: Path, episodes: pd.DataFrame, summary: dict, bench: dict | None, files: dict) -> list[tuple]:
    """The report's study section: rate curves and tables per axis, the step time against N (figures into
    ``files``)."""
    blocks: list[tuple] = []
    for axis in study_axes(episodes):
        name, label = f"rates_vs_{axis}.png", STUDY_AXES[axis][1]
        plt.close(plot_rate_curves(episodes, axis, out / name))
        files[name] = out / name
        rates = study_rates(episodes, axis)
        head = ["variant", label, "n", *(f"{o} [95 % CI]" for o in CURVE_OUTCOMES)]
        rows = []
        for (series, x), cell in rates.groupby(["series", "x"], sort=False):
            by = {r.outcome: r for r in cell.itertuples()}
            cells = [f"{by[o].count} = {100 * by[o].rate:.1f} % [{100 * by[o].lo:.1f}, {100 * by[o].hi:.1f}]"
                     for o in CURVE_OUTCOMES]  # fmt: skip
            rows.append([series, f"{x:g}", int(cell["n"].iloc[0]), *cells])
        blocks += [
            ("h2", f"Against {label}"),
            ("p", f"Outcome rates per variant at each {label} on the same layouts, with 95 % Wilson intervals."),
            ("table", head, rows),
            ("img", name),
        ]
        if axis == "horizon":
            step_rows, source = step_time_rows(bench, summary, episodes)
            if step_rows:
                plt.close(plot_step_time(step_rows, source, out / "step_time_vs_horizon.png"))
                files["step_time_vs_horizon.png"] = out / "step_time_vs_horizon.png"
                what = (
                    f"from vk bench mpc (bench.json: scenario {bench.get('scenario')}, MPC {bench.get('mpc')}, "
                    f"{bench.get('cpus')} CPUs, load average {_num(bench.get('load_average_1min_before'), '.2f')} "
                    f"before, {bench.get('created')})"
                    if source == "bench"
                    else "measured inside the sweep (episodes run in parallel: not real-time numbers; "
                    "vk evaluate --bench records vk bench mpc per N)"
                )
                rows = [[r["series"], r["horizon"], _num(r["median_ms"], ".2f"), _num(r["p99_ms"], ".2f")]
                        + ([str(r.get("steps")), "yes" if r.get("abort") else "no"] if source == "bench" else [])
                        for r in sorted(step_rows, key=lambda r: (r["series"], r["horizon"]))]  # fmt: skip
                head = ["terminal / variant", "N", "median [ms]", "p99 [ms]"]
                head += ["MPC steps timed", "abort in the flight"] if source == "bench" else []
                blocks += [
                    ("h3", "MPC step time against N"),
                    ("p", f"Step time {what}."),
                    ("table", head, rows),
                    ("img", "step_time_vs_horizon.png"),
                ]
    return blocks


def _verdict_rows(checks: list[dict]) -> list[list]:
    """Rows (target, measured, verdict) of a report's targets table from checks {target, result, met}."""
    return [[c["target"], c["result"], {True: "met", False: "NOT met", None: "n/a"}[c["met"]]] for c in checks]


def _claims_blocks(out: Path, episodes: pd.DataFrame, files: dict) -> list[tuple]:
    """The claims section of an evaluation with a speed axis (:mod:`vk.service.claims`)."""
    from vk.service.claims import claims_checks, claims_table, has_speed_axis, plot_claims

    if not has_speed_axis(episodes):
        return []
    table = claims_table(episodes)
    plt.close(plot_claims(table, out / "claims_vs_speed.png"))
    files["claims_vs_speed.png"] = out / "claims_vs_speed.png"
    atomic_write_text(out / "claims.json", table.to_json(orient="records", indent=1) + "\n")

    def ci(x, fmt=".2f"):
        return f"[{_num(x[0], fmt)}, {_num(x[1], fmt)}]"

    head = ["variant", "N", "v [m/s]", "n", "collisions", "success [95 % CI]", "achieved mean / max speed [m/s]",
            "time to goal median [s] [95 % CI]", "J / J* median [95 % CI]", "terminal active", "aborts",
            "rf failures", "resumes"]  # fmt: skip
    rows = [
        [r.variant, r.horizon, f"{r.speed:g}", r.n, r.collisions,
         f"{100 * r.success_rate:.0f} % [{100 * r.success_ci[0]:.0f}, {100 * r.success_ci[1]:.0f}]",
         f"{_num(r.speed_mean_ms, '.2f')} / {_num(r.speed_max_ms, '.2f')}",
         f"{_num(r.time_to_goal_s, '.2f')} {ci(r.time_to_goal_ci)}",
         f"{_num(r.cost_ratio, '.2f')} {ci(r.cost_ratio_ci)}",
         _num(r.terminal_active_share, ".2f"), r.aborts, r.rf_failures, r.resumes]
        for r in table.sort_values(["horizon", "speed", "variant"]).itertuples()
    ]  # fmt: skip
    checks = _verdict_rows(claims_checks(table, episodes=episodes))
    return [
        ("h2", "The claims: safe and less conservative, against speed"),
        (
            "p",
            "Per (variant, N, requested speed) on the same layouts. Achieved speeds: the median over successful "
            "episodes of the mean twist-free speed ||v|| until the goal, and the largest ||v|| seen. J: the closed-"
            "loop cost over the first route's budget; J*: the full-knowledge whole-flight OCP per layout and "
            "speed (vk.control.oracle). Terminal active: the share of nominal steps at which the terminal "
            "constraint binds. rf failures: a feasible plan accepted by the terminal set followed by an "
            "infeasible problem.",
        ),
        ("table", ["target", "measured", "verdict"], checks),
        ("table", head, rows),
        ("img", "claims_vs_speed.png"),
    ]


def _guarantee_blocks(out: Path, episodes: pd.DataFrame, files: dict) -> list[tuple]:
    """Moving obstacles (issue 26): per cell, whether the guarantee's assumptions hold (docs/moving.md) and what
    happened; the targets checked; ``guarantee.json`` with the table.  Empty without moving obstacles."""
    from vk.service.eval_tables import guarantee_checks, guarantee_table

    table = guarantee_table(episodes)
    if not len(table):
        return []
    files["guarantee.json"] = atomic_write_text(out / "guarantee.json", table.to_json(orient="records", indent=1)
                                                + "\n")  # fmt: skip
    head = ["cell", "terminal", "box among", "obstacle speed [m/s]", "n", "covered", "collisions",
            "collisions without lapse", "episodes with a lapse", "success", "time to goal median [s]"]  # fmt: skip
    rows = [
        [r.variant, r.terminal, "sweep" if r.predict == "swept" else "snapshot", _num(r.obstacle_speed, "g"), r.n,
         "yes" if r.covered else "no", r.collisions,
         r.collisions_no_lapse, r.lapse_episodes, f"{100 * r.success_rate:.0f} % ({r.success})",
         _num(r.time_to_goal_s, ".2f")]
        for r in table.itertuples()
    ]  # fmt: skip
    checks = _verdict_rows(guarantee_checks(table))
    return [
        ("h2", "Moving obstacles: the guarantee, cell by cell"),
        (
            "p",
            "Covered: the cell is inside the guarantee's assumptions (docs/moving.md, A1-A5): obstacles moving as "
            "the layout says and all known (no sensing limit), the nominal plant, a hard terminal set of viable "
            "states (kernel, receding or rest) with the abort on and the mission resuming from rest, the box among "
            "the obstacles' sweep over the window (box among: sweep; snapshot: the obstacles where they are now, "
            "blind to motion, mpc.moving.predict: current). A lapse is a step "
            "flown outside the guarantee (a stored plan past its window, or no plan); collisions without a lapse "
            "are the ones that count against it.",
        ),
        ("table", ["target", "measured", "verdict"], checks),
        ("table", head, rows),
    ]


def _model_error_blocks(episodes: pd.DataFrame) -> list[tuple]:
    """The model-error section: shown when a variant flew a plant other than the nominal one."""
    if "plant" not in episodes or set(map(str, episodes["plant"])) <= {"nominal"}:
        return []
    table = model_error_table(episodes)
    head = ["variant", "plant", "n", "collisions", "min clearance [m]", "episodes that flew a stored / abort plan",
            "tracking error p50 / p95 / max [m]", "aborts (at rest)", "abort re-plans (failed)",
            "abort start deviation max [m]"]  # fmt: skip
    rows = [
        [r.variant, r.plant, r.n, r.collisions, _num(r.min_clearance_m), r.tracked_episodes,
         f"{_num(r.tracking_error_p50_m)} / {_num(r.tracking_error_p95_m)} / {_num(r.tracking_error_max_m)}",
         f"{r.aborts} ({r.aborts_at_rest})", f"{r.abort_replans} ({r.abort_replan_failures})",
         _num(r.abort_deviation_max_m)]
        for r in table.itertuples()
    ]  # fmt: skip
    return [
        ("h2", "Model error: tracking the stored and abort plans"),
        (
            "p",
            "Tracking error: per episode, the largest distance between the vehicle and the state of the stored or "
            "abort plan it was flying (backup, abort, hold); the bound a tube's position_error must cover "
            "(experiments/mpc/robust.yaml). Aborts at rest: the vehicle was below the rest speed when the abort "
            "horizon ended (the strict abort). Abort start deviation: the vehicle's distance from the state the "
            "abort plan was solved from, when the abort began (re-planned from the actual state with "
            "abort.replan).",
        ),
        ("table", head, rows),
    ]


def _robustness_blocks(out: Path, episodes: pd.DataFrame, files: dict) -> list[tuple]:
    """The mismatch-sweep section of an evaluation with more than one plant (:mod:`vk.service.robustness`):
    the largest safe level per variant and axis, the sweep table, ``robustness_vs_level.png`` and
    ``robustness.json``."""
    from vk.service.robustness import (
        axis_label,
        format_level,
        has_plant_axis,
        largest_safe_levels,
        plot_sweep,
        sweep_table,
    )

    if not has_plant_axis(episodes):
        return []
    table = sweep_table(episodes)
    safe = largest_safe_levels(table)
    plt.close(plot_sweep(table, out / "robustness_vs_level.png"))
    files["robustness_vs_level.png"] = out / "robustness_vs_level.png"
    record = {"table": table.to_dict(orient="records"), "largest_safe_levels": safe.to_dict(orient="records")}
    atomic_write_text(out / "robustness.json", json.dumps(record, indent=1, default=str) + "\n")
    axes = list(dict.fromkeys(safe["axis"]))
    variants = list(dict.fromkeys(safe["variant"]))
    by = {(r.variant, r.axis): r for r in safe.itertuples()}

    def level(v: str, a: str) -> str:
        r = by.get((v, a))
        if r is None:
            return "–"
        if r.largest_safe_level is None:
            return "none (first: " + format_level(a, r.first_unsafe_level) + ")"
        more = "" if r.first_unsafe_level is None else f" (collides at {format_level(a, r.first_unsafe_level)})"
        return format_level(a, r.largest_safe_level) + more

    safe_rows = [[v, *(level(v, a) for a in axes)] for v in variants]
    rows = [
        [r.variant, axis_label(r.axis), format_level(r.axis, r.level), r.plant, r.episodes, r.collisions,
         f"{100 * r.collision_rate:.0f} % [{100 * r.collision_ci[0]:.0f}, {100 * r.collision_ci[1]:.0f}]",
         _num(r.min_clearance_m), f"{100 * r.success_rate:.0f} %", r.aborts]
        for r in table.itertuples()
    ]  # fmt: skip
    head = ["variant", "axis", "level", "plant", "episodes", "collisions", "collision rate [95 % CI]",
            "min clearance [m]", "success", "aborts"]  # fmt: skip
    blocks: list[tuple] = [
        ("h2", "Mismatch sweep: the simulated vehicle against the controller's model"),
        (
            "p",
            "Every variant on the same layouts at each plant; a plant that changes one field against the nominal "
            "vehicle is a level of that axis (the nominal plant is the first level of every axis), one that changes "
            "several (e.g. mismatch) is a combined row. Largest safe level: the level farthest from nominal such that "
            "it and every level nearer nominal had 0 collisions (none: even the nearest collided).",
        ),
    ]
    if axes:
        blocks.append(("table", ["variant", *(f"largest safe {axis_label(a)}" for a in axes)], safe_rows))
    blocks += [("table", head, rows), ("img", "robustness_vs_level.png")]
    return blocks


#: the most animations (GIF) a report draws: the worst moving episode of each variant, up to this many
MAX_ANIMATIONS = 3


def _moving_blocks(out: Path, worst: pd.DataFrame, layouts: dict[str, Layout], steps_dir: Path, r: float,
                   missing: list[str], files: dict) -> list[tuple]:  # fmt: skip
    """Moving obstacles (issue 26): the worst episode among moving obstacles of each cell of ``worst`` over time,
    as snapshots (``moving-<id>.png``, :func:`vk.service.moving_plots.plot_snapshots`) and, for the worst of each
    variant (at most :data:`MAX_ANIMATIONS`), an animation (``moving-<id>.gif``); the obstacles are where they were
    in the cell's flight (its ``obstacle_speed``: :func:`vk.service.episodes.flown_layout`)."""
    if "moving_obstacles" not in worst.columns:
        return []
    rows = worst[pd.to_numeric(worst["moving_obstacles"], errors="coerce").fillna(0) > 0]
    rows = rows[[str(e) not in missing and lay in layouts for e, lay in zip(rows["episode_id"], rows["layout"],
                                                                          strict=True)]]  # fmt: skip
    if not len(rows):
        return []
    from vk.geometry.layouts import at_obstacle_speed
    from vk.service.moving_plots import animate_episode, plot_snapshots

    rows = rows.drop_duplicates("variant")  # the worst of each cell (or of each variant in a large study)
    base = rows["variant"].astype(str).str.split("@").str[0]
    animate = set(rows.groupby(base.to_numpy(), sort=False)["episode_id"].first().head(MAX_ANIMATIONS))
    blocks: list[tuple] = [
        ("h2", "Moving obstacles: the worst episodes over time"),
        ("p", "Snapshots of the worst episodes among moving obstacles: from above and from the side along the "
              "start-goal line, the obstacles where they were at that time (red: moving, the arrow their velocity "
              "over 0.5 s), the path so far and the vehicle's r-sphere; one snapshot is the step of the smallest "
              "clearance. Animations (GIF) of the worst episode of each variant are linked below."),
    ]  # fmt: skip
    links = []
    for _, w in rows.iterrows():
        eid = str(w["episode_id"])
        steps = pd.read_parquet(steps_dir / f"{eid}.parquet")
        if not len(steps):
            continue
        speed = pd.to_numeric(pd.Series([w.get("obstacle_speed")]), errors="coerce").iloc[0]
        layout = at_obstacle_speed(layouts[w["layout"]], float(speed) if np.isfinite(speed) else None)
        title = f"{eid}: {w['variant']}, {w['outcome']}, min clearance {_num(w['min_clearance_m'])} m"
        png = f"moving-{eid}.png"
        plt.close(plot_snapshots(steps, layout, r, out / png, title=title))
        files[png] = out / png
        blocks += [("h3", eid), ("img", png)]
        if eid in animate:
            gif = f"moving-{eid}.gif"
            animate_episode(steps, layout, r, out / gif, title=f"{eid} ({w['outcome']})")
            links.append([w["variant"], (gif, gif)])
    if links:
        blocks += [("h3", "Animations"), ("table", ["variant", "animation (GIF)"], links)]
    return blocks


def write_report(
    out_dir: str | Path,
    episodes: pd.DataFrame,
    summary: dict,
    layouts: dict[str, Layout],
    steps_dir: str | Path,
    r: float,
    bench: dict | None = None,
) -> dict[str, Path]:
    """Write the figures, ``report.md`` and ``report.html`` into ``out_dir``; returns file name -> path.

    ``r``: the safety radius (m) of the evaluated platform, drawn around the final position of each worst
    episode (``PlatformConfig.safety_radius``).

    A study (more than one horizon or sensing range, :func:`study_axes`) also gets the outcome rates against
    each axis (``rates_vs_<axis>.png`` and a table) and, along N, the MPC step time: from ``bench``
    (``bench.json``, ``vk evaluate --bench``) when given, else the sweep's own solve times.  An evaluation with
    more than one plant gets the mismatch sweep (:mod:`vk.service.robustness`: ``robustness_vs_level.png``,
    ``robustness.json`` and the largest safe level per variant and axis).
    """
    episodes = check_episodes(episodes)
    out, steps_dir = Path(out_dir), Path(steps_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    makers = {
        "outcomes.png": lambda p: plot_outcomes(summary, p),
        "clearance.png": lambda p: plot_clearance(episodes, p),
        "time_to_goal.png": lambda p: plot_time_to_goal(episodes, p),
        "solve_times.png": lambda p: plot_solve_times(steps_dir, episodes, p),
    }
    for name, make in makers.items():
        plt.close(make(out / name))
        files[name] = out / name
    missing = [str(e) for e in episodes["episode_id"] if not (steps_dir / f"{e}.parquet").is_file()]
    notes = [f"Steps files missing (skipped): {', '.join(missing)}."] if missing else []
    worst = worst_episodes(episodes)
    for _, w in worst.iterrows():
        eid, name = str(w["episode_id"]), f"worst-{w['episode_id']}.png"
        if eid in missing or w["layout"] not in layouts:
            why = "no steps file." if eid in missing else f"layout {w['layout']} not given."
            notes.append(f"No figure for worst episode {eid}: {why}")
            continue
        title = f"{eid}: {w['variant']}, {w['outcome']}, min clearance {_num(w['min_clearance_m'])} m"
        steps = pd.read_parquet(steps_dir / f"{eid}.parquet")
        if not len(steps):  # an episode that failed before its first step (outcome error)
            notes.append(f"No figure for worst episode {eid}: it has no steps ({w['reason']}).")
            continue
        route = route_points(w)
        plt.close(plot_episode(steps, layouts[w["layout"]], r, out / name, title=title, route=route))
        files[name] = out / name
    stats, fams = summary.get("variants", {}), summary.get("by_family", {})
    variants = list(dict.fromkeys([*stats, *variant_names(episodes)]))
    per_family = ", ".join(f"{f} {n}" for f, n in episodes.groupby("family")["layout"].nunique().items())
    intro = (
        f"Model: {summary.get('model') or '–'}. Variants: {', '.join(variants)}. Episodes: {len(episodes)}. "
        f"Layouts per family: {per_family}. Wall time: {_num(summary.get('wall_s'), '.1f')} s. "
        f"Episodes per core-minute: {_num(summary.get('episodes_per_core_minute'), '.2f')}."
    )
    blocks: list[tuple] = [
        ("h1", "Evaluation report"),
        ("p", intro),
        ("p", _how_to_read(summary)),
        *(("p", n) for n in notes),
        ("h2", "Outcomes per variant"),
    ]
    for v in variants:
        oc = stats.get(v, {}).get("outcomes", {})
        rows = [[o, oc.get(o, {}).get("count", 0), _pct(oc.get(o))] for o in dict.fromkeys([*OUTCOMES, *oc])]
        blocks += [
            ("h3", f"{v} (n = {stats.get(v, {}).get('n', '–')})"),
            ("table", ["outcome", "count", "rate [95 % CI]"], rows),
        ]
    rows = [
        [v, f, e.get("n", "–"), *(_pct(e.get("outcomes", {}).get(o)) for o in ("success", "collision"))]
        for v in variants
        for f, e in fams.get(v, {}).items()
    ]
    blocks += [("h2", "Per family"), ("table", ["variant", "family", "n", "success", "collision"], rows)]
    pairs = guidance_pairs(episodes)
    if pairs:
        blocks += [
            ("h2", "Route guidance vs none (same terminal, abort and plant)"),
            (
                "p",
                "Per pair: success / timeout / collision / no-route rates over all layouts, success over the "
                "layouts with a route (outcome not no-route), median time to goal.",
            ),
            ("table", _PAIR_HEAD, [_pair_row(episodes, a, b) for a, b in pairs]),
        ]
    blocks += [("img", "outcomes.png")]
    blocks += _study_blocks(out, episodes, summary, bench, files)
    blocks += _claims_blocks(out, episodes, files)
    blocks += _robustness_blocks(out, episodes, files)
    blocks += _model_error_blocks(episodes)
    blocks += _guarantee_blocks(out, episodes, files)
    blocks += [("h2", "Clearance, solve times, time to goal")]

    def stat(v: str, key: str, q: str | None = None, fmt: str = ".3f") -> str:
        value = stats.get(v, {}).get(key)
        return _num((value or {}).get(q) if q else value, fmt)

    rows = [[v, *(stat(v, "min_clearance_m", q) for q in ("min", "p5", "median"))] for v in variants]
    blocks.append(("table", ["variant", "min clearance: min [m]", "p5 [m]", "median [m]"], rows))
    rows = [[v, *(stat(v, "solve_ms", q, ".2f") for q in ("median", "p99", "max"))] for v in variants]
    rows = [[*row, stat(row[0], "time_to_goal_s_median", fmt=".2f")] for row in rows]
    head = ["variant", "solve median [ms]", "p99 [ms]", "max [ms]", "time to goal median [s]"]
    blocks += [("table", head, rows), *(("img", n) for n in ("clearance.png", "time_to_goal.png", "solve_times.png"))]
    if any("deadline" in stats.get(v, {}) for v in variants):
        rows = []
        for v in variants:
            d = stats.get(v, {}).get("deadline") or {}
            share = d.get("share")
            rows.append(
                [
                    v,
                    str(d.get("misses", "–")),
                    str(d.get("steps", "–")),
                    _num(None if share is None else 100 * share, ".2f"),
                    _num(d.get("max_overrun_ms"), ".2f"),
                ]
            )
        blocks += [
            ("h2", "Deadline misses (controller time over the sampling period)"),
            ("table", ["variant", "misses", "steps", "share [%]", "worst overrun [ms]"], rows),
        ]
    rows = []
    for _, w in worst.iterrows():
        row = [*w[["variant", "episode_id", "layout", "family", "outcome", "reason"]], _num(w["min_clearance_m"])]
        png = f"worst-{row[1]}.png"
        rows.append([*row, _num(w["final_position_error_m"])])
        rows[-1][1] = (row[1], png) if png in files else row[1]
    head = ["variant", "episode", "layout", "family", "outcome", "reason", "min clearance [m]", "final error [m]"]
    blocks += [("h2", "Worst episodes (smallest min clearance, collisions first)"), ("table", head, rows)]
    blocks += [("img", n) for n in files if n.startswith("worst-")]
    blocks += _moving_blocks(out, worst, layouts, steps_dir, r, missing, files)
    blocks += [
        ("h2", "Configuration"),
        ("pre", json.dumps(summary.get("config", {}), indent=1, sort_keys=True, default=str)),
    ]
    md, page = render_report(blocks, files)
    files["report.md"] = atomic_write_text(out / "report.md", md)
    files["report.html"] = atomic_write_text(out / "report.html", page)
    return files
