"""The report of a closed-loop evaluation: figures (PNG), ``report.md`` and a standalone ``report.html``.

Inputs: the episodes table (one row per episode), the summary dict (rates and 95 % CIs per variant and per
family, computed elsewhere and shown as given), the layouts and a folder of per-step trajectories
``<episode_id>.parquet`` (missing files are skipped with a note). The plot functions return the figure
(the caller closes it) and write it atomically to ``path`` when one is given.
"""

from __future__ import annotations

import base64
import html
import itertools
import json
import re
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from vk.config import SuccessConfig
from vk.files import atomic_path, atomic_write_text
from vk.geometry.boxes import SAFETY_RADIUS, Box
from vk.geometry.layouts import Layout
from vk.service.flight_plots import _checked, _off_nominal_spans, _sphere
from vk.service.plotting import draw_scene  # also selects the Agg backend
from vk.simulation.metrics import OUTCOMES, describe_success, wilson

__all__ = [
    "OUTCOMES",
    "REQUIRED_COLUMNS",
    "plot_clearance",
    "plot_episode",
    "plot_outcomes",
    "plot_rate_curves",
    "plot_solve_times",
    "plot_step_time",
    "plot_time_to_goal",
    "study_axes",
    "study_rates",
    "worst_episodes",
    "write_report",
]

#: The episodes columns the report reads.
REQUIRED_COLUMNS = ("episode_id", "layout", "family", "variant", "outcome", "reason", "min_clearance_m")
REQUIRED_COLUMNS += ("time_to_goal_s", "final_position_error_m")
_COLOURS = dict(
    zip(
        OUTCOMES,
        ("tab:green", "tab:red", "tab:orange", "tab:blue", "tab:purple", "tab:gray", "tab:brown", "k"),
        strict=True,
    )
)
_MODES = {"nominal": "tab:blue", "backup": "tab:orange", "abort": "tab:red", "hold": "tab:purple"}
_POS, _VEL = ["p_x", "p_y", "p_z"], ["v_x", "v_y", "v_z"]
_BOX = ["box_lo_x", "box_lo_y", "box_lo_z", "box_hi_x", "box_hi_y", "box_hi_z"]
_DPI = 110
_MD = {"h1": "# ", "h2": "## ", "h3": "### "}
_ERR = {"linewidth": 0.8}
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


def _check(episodes: pd.DataFrame) -> pd.DataFrame:
    if len(episodes) == 0:
        raise ValueError("no episodes")
    missing = [c for c in REQUIRED_COLUMNS if c not in episodes.columns]
    if missing:
        raise ValueError(f"episodes table is missing columns: {', '.join(missing)}")
    return episodes


def _save(fig: Figure, path: str | Path | None) -> Figure:
    if path is not None:
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=_DPI, format="png")
    return fig


def _variants(episodes: pd.DataFrame) -> list[str]:
    return [str(v) for v in pd.unique(episodes["variant"])]


def _pct(entry: dict | None) -> str:
    """``12.5 % [8.1, 18.9]`` from ``{"rate": 0.125, "ci95": [0.081, 0.189]}`` (rates as fractions)."""
    if not entry or entry.get("rate") is None:
        return "–"
    lo, hi = entry.get("ci95") or (float("nan"), float("nan"))
    return f"{100 * entry['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _num(x: Any, fmt: str = ".3f") -> str:
    try:
        return "–" if x is None or not np.isfinite(float(x)) else format(float(x), fmt)
    except (TypeError, ValueError):
        return str(x)


def _finish(fig: Figure, ax, path: str | Path | None, title: str, xlabel: str, ylabel: str, **legend: Any) -> Figure:
    """Labels, grid and legend of a one-panel figure, then save it."""
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, **legend)
    fig.tight_layout()
    return _save(fig, path)


def plot_outcomes(summary: dict, path: str | Path | None = None) -> Figure:
    """Grouped bars: per variant the rate of each outcome that occurs (success, collision always), 95 % CI."""
    stats = summary["variants"]
    variants = list(stats)
    shown = [
        o
        for o in OUTCOMES
        if o in ("success", "collision") or any(stats[v]["outcomes"].get(o, {}).get("count", 0) for v in variants)
    ]
    fig, ax = plt.subplots(figsize=(max(7.0, 1.4 * len(variants) * max(len(shown), 2) / 3), 4.8))
    width = 0.8 / len(shown)
    x = np.arange(len(variants))
    for j, outcome in enumerate(shown):
        ents = [stats[v]["outcomes"].get(outcome, {"rate": 0.0, "ci95": [0.0, 0.0]}) for v in variants]
        rate = np.array([100 * e["rate"] for e in ents])
        ci = np.array([[100 * c for c in e.get("ci95", (e["rate"], e["rate"]))] for e in ents]).reshape(-1, 2)
        err = np.clip(np.vstack([rate - ci[:, 0], ci[:, 1] - rate]), 0, None)
        off = (j - (len(shown) - 1) / 2) * width
        ax.bar(x + off, rate, width, yerr=err, capsize=2, label=outcome, color=_COLOURS[outcome], error_kw=_ERR)
    ax.set_xticks(x, [f"{v}\n(n = {stats[v]['n']})" for v in variants], fontsize=8)
    ax.set_ylim(0, 105)
    title = "Outcome rates per variant (error bars: 95 % CI)"
    return _finish(fig, ax, path, title, "", "episodes [%]", ncols=min(len(shown), 4), loc="upper right")


def plot_clearance(episodes: pd.DataFrame, path: str | Path | None = None) -> Figure:
    """Box plot plus the episodes (collisions in red) of ``min_clearance_m`` per variant; line at 0."""
    episodes = _check(episodes)
    variants = _variants(episodes)
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.7 * len(variants)))
    rng = np.random.default_rng(0)
    data = []
    for i, v in enumerate(variants):
        rows = episodes[episodes["variant"] == v]
        c = pd.to_numeric(rows["min_clearance_m"], errors="coerce").to_numpy(float)
        ok = np.isfinite(c)
        data.append(c[ok])
        colour = np.where(rows["outcome"].to_numpy()[ok] == "collision", "tab:red", "tab:blue")
        ax.scatter(c[ok], i + 1 + rng.uniform(-0.15, 0.15, ok.sum()), s=10, c=colour, alpha=0.6, zorder=3)
    ax.boxplot(data, orientation="horizontal", widths=0.5, showfliers=False, tick_labels=variants)
    ax.axvline(0.0, color="tab:red", linestyle="--", linewidth=1.2, label="0 m (collision below)")
    title = "Minimum clearance per episode (red points: collisions)"
    return _finish(fig, ax, path, title, "min clearance of the r-sphere [m]", "", loc="lower right")


def plot_time_to_goal(episodes: pd.DataFrame, path: str | Path | None = None) -> Figure:
    """Empirical CDF of ``time_to_goal_s`` per variant over all its episodes: tops out at the success share.

    Only successful episodes with a finite time count as reached; one line per variant (in order).
    """
    episodes = _check(episodes)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    times = pd.to_numeric(episodes["time_to_goal_s"], errors="coerce")
    reached = (episodes["outcome"] == "success") & np.isfinite(times)
    t_end = 1.05 * float(times[reached].max()) if reached.any() else 1.0
    for v in _variants(episodes):
        sel = episodes["variant"] == v
        t = np.sort(times[sel & reached].to_numpy(float))
        y = np.arange(1, t.size + 1) / sel.sum()
        top = y[-1] if t.size else 0.0
        ax.step(np.r_[0.0, t, t_end], np.r_[0.0, y, top], where="post", label=f"{v} ({t.size}/{sel.sum()} reached)")
    ax.set_ylim(0, 1.02)
    title = "Time to goal (empirical CDF; never reached = not counted)"
    return _finish(fig, ax, path, title, "time to goal [s]", "share of episodes at the goal", loc="upper left")


def plot_solve_times(
    steps_dir: str | Path, episodes: pd.DataFrame, path: str | Path | None = None, period_ms: float = 20.0
) -> Figure:
    """Empirical CDF (log x) of the per-step ``solve_ms`` per variant from the steps files; missing skipped."""
    episodes = _check(episodes)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    skipped = 0
    for v in _variants(episodes):
        parts = []
        for eid in episodes.loc[episodes["variant"] == v, "episode_id"]:
            try:
                parts.append(pd.read_parquet(Path(steps_dir) / f"{eid}.parquet", columns=["solve_ms"])["solve_ms"])
            except (OSError, ValueError, KeyError):
                skipped += 1
        ms = pd.to_numeric(pd.concat(parts), errors="coerce").to_numpy(float) if parts else np.empty(0)
        ms = np.sort(ms[np.isfinite(ms) & (ms > 0)])
        if ms.size:
            ax.step(ms, np.arange(1, ms.size + 1) / ms.size, where="post", label=f"{v} ({ms.size} steps)")
    ax.axvline(period_ms, color="black", linestyle="--", linewidth=1.2, label=f"sampling period {period_ms:g} ms")
    ax.set_xscale("log")
    title = "Solve times (empirical CDF)" + (f"; {skipped} steps file(s) missing" if skipped else "")
    return _finish(fig, ax, path, title, "MPC solve time per step [ms]", "share of steps", loc="lower right")


#: The study axes of an evaluation (issue 17): episodes column, the cell-name suffix it adds, axis label.
STUDY_AXES = {
    "horizon": (r"@N\d+", "MPC horizon N"),
    "sensing_range": (r"@R[^@]+", "sensing range R [m]"),
    "speed": (r"@v[^@]+", "requested cruise speed v [m/s]"),
}
#: The outcomes drawn against a study axis, in panel order.
CURVE_OUTCOMES = ("collision", "abort-failed", "abort-triggered", "success")


def study_rates(episodes: pd.DataFrame, axis: str) -> pd.DataFrame:
    """Per (series, value of ``axis``) and outcome of :data:`CURVE_OUTCOMES`: count, n, rate and its 95 % Wilson
    interval (:func:`vk.simulation.metrics.wilson`, as in the tables).

    A series is a cell name without the axis' suffix (``kernel@N25@R1.5`` -> ``kernel@R1.5`` along
    ``horizon``): one line per variant when the study has only that axis.  Rows without a finite value of
    ``axis`` are left out.
    """
    suffix = STUDY_AXES[axis][0]
    if axis not in episodes.columns:
        return pd.DataFrame(columns=["series", "x", "outcome", "count", "n", "rate", "lo", "hi"])
    x = pd.to_numeric(episodes[axis], errors="coerce")
    rows = episodes.assign(_x=x, _series=[re.sub(suffix, "", str(v)) for v in episodes["variant"]])
    rows = rows[np.isfinite(rows["_x"])]
    out = []
    for (series, value), cell in rows.groupby(["_series", "_x"], sort=False):
        n = len(cell)
        for o in CURVE_OUTCOMES:
            k = int((cell["outcome"] == o).sum())
            lo, hi = wilson(k, n)
            out.append({"series": series, "x": float(value), "outcome": o, "count": k, "n": n, "rate": k / n,
                        "lo": lo, "hi": hi})  # fmt: skip
    return pd.DataFrame(out, columns=["series", "x", "outcome", "count", "n", "rate", "lo", "hi"])


def study_axes(episodes: pd.DataFrame) -> list[str]:
    """The study axes along which some series has at least two values (curves are drawn for those)."""
    axes = []
    for axis in STUDY_AXES:
        rates = study_rates(episodes, axis)
        if len(rates) and rates.groupby("series")["x"].nunique().max() >= 2:
            axes.append(axis)
    return axes


def plot_rate_curves(episodes: pd.DataFrame, axis: str = "horizon", path: str | Path | None = None) -> Figure:
    """Collision, abort-failed, abort-triggered and success rate against ``axis`` (``horizon`` or
    ``sensing_range``): one panel per outcome, one line per variant (series, :func:`study_rates`), shaded
    95 % Wilson bands."""
    rates = study_rates(_check(episodes), axis)
    series = list(dict.fromkeys(rates["series"]))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, outcome in zip(axes.ravel(), CURVE_OUTCOMES, strict=True):
        for i, name in enumerate(series):
            r = rates[(rates["series"] == name) & (rates["outcome"] == outcome)].sort_values("x")
            c = colours[i % len(colours)]
            ax.plot(r["x"], 100 * r["rate"], marker="o", color=c, label=name)
            ax.fill_between(r["x"], 100 * r["lo"], 100 * r["hi"], color=c, alpha=0.15, linewidth=0)
        values = sorted(set(rates["x"]))
        ax.set_xticks(values, [f"{v:g}" for v in values])
        top = 102 if outcome == "success" else max(5.0, 115 * float(rates.loc[rates["outcome"] == outcome, "hi"].max()))
        ax.set(title=outcome, ylabel="episodes [%]", ylim=(-0.02 * top, min(top, 102)))
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel(STUDY_AXES[axis][1])
    n = int(rates["n"].min()) if len(rates) else 0
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"Outcome rates against {STUDY_AXES[axis][1]} (bands: 95 % Wilson interval; >= {n} episodes a point)")
    fig.tight_layout()
    return _save(fig, path)


def _step_rows(bench: dict | None, summary: dict, episodes: pd.DataFrame) -> tuple[list[dict], str]:
    """(rows of series, horizon, median_ms, p99_ms; their source): the bench record's rows when given, else
    the sweep's own solve times per (variant, N) cell (not real-time numbers)."""
    if bench and bench.get("rows"):
        rows = [{"series": r["terminal"], "horizon": r["horizon"], "median_ms": r["median_ms"], "p99_ms": r["p99_ms"],
                 "steps": r.get("steps"), "abort": r.get("abort_triggered")} for r in bench["rows"]]  # fmt: skip
        return rows, "bench"
    rows = []
    stats = summary.get("variants", {})
    first = episodes.drop_duplicates("variant")
    for _, e in first.iterrows():
        s = stats.get(str(e["variant"]), {}).get("solve_ms", {})
        n = pd.to_numeric(pd.Series([e.get("horizon")]), errors="coerce").iloc[0]
        if np.isfinite(n) and s:
            name = re.sub(STUDY_AXES["horizon"][0], "", str(e["variant"]))
            rows.append({"series": name, "horizon": int(n), "median_ms": s.get("median"), "p99_ms": s.get("p99")})
    return rows, "sweep"


def plot_step_time(rows: list[dict], source: str, path: str | Path | None = None, period_ms: float = 20.0) -> Figure:
    """MPC step time (median: solid, p99: dashed) against N, one colour per series (terminal or variant)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    frame = pd.DataFrame(rows)
    for i, (name, r) in enumerate(frame.groupby("series", sort=False)):
        r = r.sort_values("horizon")
        c = colours[i % len(colours)]
        ax.plot(r["horizon"], r["median_ms"], marker="o", color=c, label=f"{name} median")
        ax.plot(r["horizon"], r["p99_ms"], marker="s", linestyle="--", color=c, label=f"{name} p99")
    ax.axhline(period_ms, color="black", linestyle=":", linewidth=1.2, label=f"sampling period {period_ms:g} ms")
    ax.set_yscale("log")
    values = sorted(set(frame["horizon"]))
    ax.set_xticks(values, [str(v) for v in values])
    what = "vk bench mpc (bench.json)" if source == "bench" else "in the sweep, not real-time numbers"
    return _finish(fig, ax, path, f"MPC step time against N ({what})", "MPC horizon N", "step time [ms]",
                   loc="upper left")  # fmt: skip


def plot_episode(
    steps: pd.DataFrame,
    layout: Layout,
    r: float,
    path: str | Path | None = None,
    title: str | None = None,
    route: np.ndarray | None = None,
) -> Figure:
    """One flight: 3D path coloured by mode with every 50th box and the final r-sphere; p and v traces.

    ``route`` (n, 3): the planned route (route guidance), drawn beside the flown path.
    """
    df = _checked(steps, ["t", *_POS, *_VEL, "mode", *_BOX])
    t, P = df["t"].to_numpy(float), df[_POS].to_numpy(float)
    mode = df["mode"].astype(str).to_numpy()
    obstacles, start, goal = layout.obstacle_set(), np.asarray(layout.start), np.asarray(layout.goal)
    route = None if route is None or len(route) == 0 else np.asarray(route, dtype=float).reshape(-1, 3)
    pts = np.vstack([obstacles.lo, obstacles.hi, P, start, goal] + ([route] if route is not None else []))
    limits = (pts.min(axis=0) - r, pts.max(axis=0) + r)
    fig = plt.figure(figsize=(13, 6))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.2, 1))
    ax = fig.add_subplot(grid[:, 0], projection="3d")
    boxes = []
    for k in range(0, len(df), 50):
        c = df.loc[k, _BOX].to_numpy(float)
        if np.all(np.isfinite(c)):
            clipped = Box(np.maximum(c[:3], limits[0]), np.minimum(c[3:], limits[1]))
            if not clipped.is_empty:
                boxes.append((clipped, "red", "box (every 50th step)" if not boxes else ""))
    draw_scene(
        obstacles, boxes=boxes, points=[(start, "tab:green", "start"), (goal, "black", "goal")], ax=ax, limits=limits
    )
    cuts = np.r_[0, np.flatnonzero(mode[1:] != mode[:-1]) + 1, len(mode)]
    seen: set[str] = set()
    for a, b in itertools.pairwise(cuts):
        m = mode[a]
        ax.plot(*P[a : b + 1].T, color=_MODES.get(m, "0.5"), linewidth=2, label=None if m in seen else m)
        seen.add(m)
    if route is not None:
        ax.plot(*route.T, color="tab:orange", linewidth=1.4, linestyle="--", marker=".", label="planned route")
    _sphere(ax, P[-1], r, f"final position (r = {r:g} m)")
    ax.view_init(elev=18, azim=-75)
    ax.legend(loc="upper left", fontsize=7)
    for row, (cols, ref, unit) in enumerate(((_POS, goal, "m"), (_VEL, np.zeros(3), "m/s"))):
        tr = fig.add_subplot(grid[row, 1])
        for a, b in _off_nominal_spans(t, mode):
            tr.axvspan(a, b, color="#ffb347", alpha=0.35, linewidth=0)
        for i, col in enumerate(cols):
            line = tr.plot(t, df[col].to_numpy(float), linewidth=1.3, label=col)[0]
            tr.axhline(ref[i], color=line.get_color(), linestyle=":", linewidth=1)
        tr.set_ylabel(f"{('position', 'velocity')[row]} [{unit}]")
        tr.grid(alpha=0.3)
        tr.legend(fontsize=7, ncols=3, loc="best")
    tr.set_xlabel("t [s]  (shaded: mode != nominal; dotted: goal / zero)")
    fig.suptitle(title or f"Episode on layout {layout.name}")
    fig.tight_layout()
    return _save(fig, path)


def _route_points(row) -> np.ndarray | None:
    """The route of an episode row (``route_points``, JSON), or None."""
    text = row.get("route_points") if hasattr(row, "get") else None
    if not isinstance(text, str) or not text:
        return None
    try:
        return np.asarray(json.loads(text), dtype=float).reshape(-1, 3)
    except (ValueError, TypeError):
        return None


def guidance_pairs(episodes: pd.DataFrame) -> list[tuple[str, str]]:
    """(route variant, none variant) pairs with the same terminal, abort and plant (by the ``guidance`` column)."""
    if "guidance" not in episodes.columns:
        return []
    keys = [c for c in ("terminal", "abort", "plant") if c in episodes.columns]
    first = episodes.drop_duplicates("variant")
    pairs = []
    for _, a in first[first["guidance"] == "route"].iterrows():
        match = first[(first["guidance"] == "none") & np.all([first[k] == a[k] for k in keys], axis=0)]
        if len(match):
            pairs.append((str(a["variant"]), str(match.iloc[0]["variant"])))
    return pairs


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


#: a study with more cells than this draws its worst episodes per variant (the cell name before ``@``), not per cell
MAX_CELLS_DRAWN = 8


def worst_episodes(episodes: pd.DataFrame, k: int = 3) -> pd.DataFrame:
    """Per variant the ``k`` episodes with the smallest min clearance, collisions first (NaN clearance last).

    A study of more than :data:`MAX_CELLS_DRAWN` cells groups its cells by variant (``kernel@N15@v4`` ->
    ``kernel``): k per variant, so that the figures stay a handful."""
    episodes = _check(episodes)
    cells = _variants(episodes)
    if len(cells) > MAX_CELLS_DRAWN:
        base = episodes["variant"].astype(str).str.split("@").str[0]
        key = episodes.assign(
            _c=(episodes["outcome"] != "collision").astype(int),
            _m=pd.to_numeric(episodes["min_clearance_m"], errors="coerce"),
            _b=base,
        ).sort_values(["_c", "_m"], kind="stable", na_position="last")
        out = [key[key["_b"] == b].head(k) for b in dict.fromkeys(base)]
        return pd.concat(out).drop(columns=["_c", "_m", "_b"]).reset_index(drop=True)
    key = episodes.assign(
        _c=(episodes["outcome"] != "collision").astype(int),
        _m=pd.to_numeric(episodes["min_clearance_m"], errors="coerce"),
    )
    key = key.sort_values(["_c", "_m"], kind="stable", na_position="last")
    out = [key[key["variant"] == v].head(k) for v in _variants(episodes)]
    return pd.concat(out).drop(columns=["_c", "_m"]).reset_index(drop=True)


def _md(c: Any) -> str:
    text = str(c[0] if isinstance(c, tuple) else c).replace("|", "\\|").replace("\n", " ")
    return f"[{text}]({c[1]})" if isinstance(c, tuple) else text


def _ht(c: Any, tag: str = "td") -> str:
    text = html.escape(str(c[0] if isinstance(c, tuple) else c))
    return (
        f'<{tag}><a href="#{html.escape(c[1])}">{text}</a></{tag}>'
        if isinstance(c, tuple)
        else f"<{tag}>{text}</{tag}>"
    )


def _render(blocks: list[tuple], images: dict[str, Path]) -> tuple[str, str]:
    """(markdown, html) of ``(h1|h2|h3|p|pre, text)``, ``("table", head, rows)`` and ``("img", png name)`` blocks.

    A table cell ``(text, png name)`` links to the PNG (markdown) or to its embedded figure (HTML).
    """
    md, ht = [], []
    for kind, *rest in blocks:
        if kind == "table":
            head, rows = rest
            md.append("\n".join("| " + " | ".join(map(_md, row)) + " |" for row in [head, ["---"] * len(head), *rows]))
            trs = ["".join(_ht(c, "th") for c in head), *("".join(map(_ht, row)) for row in rows)]
            ht.append("<table>" + "".join(f"<tr>{tr}</tr>" for tr in trs) + "</table>")
        elif kind == "img":
            name = html.escape(rest[0])
            data = base64.b64encode(images[rest[0]].read_bytes()).decode("ascii")
            md.append(f"![{rest[0]}]({rest[0]})")
            ht.append(f'<figure id="{name}"><img src="data:image/png;base64,{data}" alt="{name}"><figcaption>{name}')
            ht[-1] += "</figcaption></figure>"
        else:
            md.append(f"```\n{rest[0]}\n```" if kind == "pre" else _MD.get(kind, "") + rest[0])
            ht.append(f"<{kind}>{html.escape(rest[0])}</{kind}>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:2px 6px;font-size:90%}img{max-width:100%}"
    )
    page = f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>Evaluation report</title><style>{style}</style>'
    return "\n\n".join(md) + "\n", page + "</head><body>\n" + "\n".join(ht) + "\n</body></html>\n"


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
            step_rows, source = _step_rows(bench, summary, episodes)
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
    checks = [[c["target"], c["result"], {True: "met", False: "NOT met", None: "n/a"}[c["met"]]]
              for c in claims_checks(table, episodes=episodes)]  # fmt: skip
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


def model_error_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per variant: its plant, episodes, collisions, min clearance, the tracking error (per episode the largest
    distance from the vehicle to the stored or abort plan it was flying: median, p95 and max over the episodes
    that flew one), aborts (at rest within the horizon) and the strict abort's re-plans.  The measurement that
    sizes a tube's ``position_error`` (:class:`vk.config.TubeConfig`)."""
    rows = []
    for v in _variants(episodes):
        g = episodes[episodes["variant"] == v]
        t = pd.to_numeric(g.get("tracking_error_max_m", pd.Series(dtype=float)), errors="coerce").dropna()

        def col(name: str, g=g) -> pd.Series:
            return pd.to_numeric(g[name], errors="coerce") if name in g else pd.Series(0, index=g.index)

        rows.append({
            "variant": v,
            "plant": ", ".join(sorted(set(map(str, g["plant"])))) if "plant" in g else "",
            "n": len(g),
            "collisions": int(g["collision"].sum()),
            "min_clearance_m": float(g["min_clearance_m"].min()),
            "tracked_episodes": len(t),
            "tracking_error_p50_m": float(t.median()) if len(t) else float("nan"),
            "tracking_error_p95_m": float(t.quantile(0.95)) if len(t) else float("nan"),
            "tracking_error_max_m": float(t.max()) if len(t) else float("nan"),
            "aborts": int(col("aborts").sum()),
            "aborts_at_rest": int(col("aborts_at_rest").sum()),
            "abort_replans": int(col("abort_replans").sum()),
            "abort_replan_failures": int(col("abort_replan_failures").sum()),
            "abort_deviation_max_m": float(col("abort_deviation_max_m").max()) if "abort_deviation_max_m" in g
            else float("nan"),
        })  # fmt: skip
    return pd.DataFrame(rows)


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


def write_report(
    out_dir: str | Path,
    episodes: pd.DataFrame,
    summary: dict,
    layouts: dict[str, Layout],
    steps_dir: str | Path,
    r: float = SAFETY_RADIUS,
    bench: dict | None = None,
) -> dict[str, Path]:
    """Write the figures, ``report.md`` and ``report.html`` into ``out_dir``; returns file name -> path.

    A study (more than one horizon or sensing range, :func:`study_axes`) also gets the outcome rates against
    each axis (``rates_vs_<axis>.png`` and a table) and, along N, the MPC step time: from ``bench``
    (``bench.json``, ``vk evaluate --bench``) when given, else the sweep's own solve times.  An evaluation with
    more than one plant gets the mismatch sweep (:mod:`vk.service.robustness`: ``robustness_vs_level.png``,
    ``robustness.json`` and the largest safe level per variant and axis).
    """
    episodes = _check(episodes)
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
        route = _route_points(w)
        plt.close(plot_episode(steps, layouts[w["layout"]], r, out / name, title=title, route=route))
        files[name] = out / name
    stats, fams = summary.get("variants", {}), summary.get("by_family", {})
    variants = list(dict.fromkeys([*stats, *_variants(episodes)]))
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
    blocks += [
        ("h2", "Configuration"),
        ("pre", json.dumps(summary.get("config", {}), indent=1, sort_keys=True, default=str)),
    ]
    md, page = _render(blocks, files)
    files["report.md"] = atomic_write_text(out / "report.md", md)
    files["report.html"] = atomic_write_text(out / "report.html", page)
    return files
