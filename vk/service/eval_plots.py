"""The figures of a closed-loop evaluation (PNG), drawn from the episodes table, the summary and the per-step
trajectories.  Each function returns the figure (the caller closes it) and writes it atomically to ``path``
when one is given.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from vk.files import atomic_path
from vk.geometry.boxes import Box
from vk.geometry.layouts import Layout
from vk.service.eval_tables import CURVE_OUTCOMES, STUDY_AXES, check_episodes, study_rates, variant_names
from vk.service.flight_plots import checked_trajectory, draw_sphere, off_nominal_spans
from vk.service.plotting import draw_scene  # also selects the Agg backend
from vk.simulation.metrics import OUTCOMES

__all__ = [
    "plot_clearance",
    "plot_episode",
    "plot_outcomes",
    "plot_rate_curves",
    "plot_solve_times",
    "plot_step_time",
    "plot_time_to_goal",
]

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
_ERR = {"linewidth": 0.8}


def _save(fig: Figure, path: str | Path | None) -> Figure:
    if path is not None:
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=_DPI, format="png")
    return fig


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
    episodes = check_episodes(episodes)
    variants = variant_names(episodes)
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
    episodes = check_episodes(episodes)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    times = pd.to_numeric(episodes["time_to_goal_s"], errors="coerce")
    reached = (episodes["outcome"] == "success") & np.isfinite(times)
    t_end = 1.05 * float(times[reached].max()) if reached.any() else 1.0
    for v in variant_names(episodes):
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
    episodes = check_episodes(episodes)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    skipped = 0
    for v in variant_names(episodes):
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


def plot_rate_curves(episodes: pd.DataFrame, axis: str = "horizon", path: str | Path | None = None) -> Figure:
    """Collision, abort-failed, abort-triggered and success rate against ``axis`` (``horizon`` or
    ``sensing_range``): one panel per outcome, one line per variant (series, :func:`study_rates`), shaded
    95 % Wilson bands."""
    rates = study_rates(check_episodes(episodes), axis)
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
    df = checked_trajectory(steps, ["t", *_POS, *_VEL, "mode", *_BOX])
    t, P = df["t"].to_numpy(float), df[_POS].to_numpy(float)
    mode = df["mode"].astype(str).to_numpy()
    # the listed obstacles (a workspace's slabs would hide the scene), where they are at t = 0
    obstacles, start, goal = layout.obstacle_set(walls=False), np.asarray(layout.start), np.asarray(layout.goal)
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
    draw_sphere(ax, P[-1], r, f"final position (r = {r:g} m)")
    ax.view_init(elev=18, azim=-75)
    ax.legend(loc="upper left", fontsize=7)
    for row, (cols, ref, unit) in enumerate(((_POS, goal, "m"), (_VEL, np.zeros(3), "m/s"))):
        tr = fig.add_subplot(grid[row, 1])
        for a, b in off_nominal_spans(t, mode):
            tr.axvspan(a, b, color="#ffb347", alpha=0.35, linewidth=0)
        for i, col in enumerate(cols):
            line = tr.plot(t, df[col].to_numpy(float), linewidth=1.3, label=col)[0]
            tr.axhline(ref[i], color=line.get_color(), linestyle=":", linewidth=1)
        tr.set_ylabel(f"{('position', 'velocity')[row]} [{unit}]")
        tr.grid(alpha=0.3)
        tr.legend(fontsize=7, ncols=3, loc="best")
    tr.set_xlabel("t [s]  (shaded: mode != nominal; dotted: goal / zero)")
    fig.suptitle((title or f"Episode on layout {layout.name}")
                 + (" (moving obstacles drawn where they are at t = 0)" if layout.moving else ""))  # fmt: skip
    fig.tight_layout()
    return _save(fig, path)
