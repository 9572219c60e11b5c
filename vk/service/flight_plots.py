"""Figures of a closed-loop flight, drawn from the trajectory DataFrame (one row per control step).

* :func:`plot_snapshots` — the paper's Fig. 3: 3D snapshots at t = 0.0 ... 2.0 s with the obstacles
  (grey), the obstacle-free box the controller used at that step (red), the path flown so far, the
  whole path (faint) and the vehicle as its safety sphere of radius r.
* :func:`plot_tracking` — the paper's Fig. 4: position (left) and linear velocity (right) per axis,
  states in blue over the reference in red (target position, zero velocity); steps whose mode is
  not ``nominal`` (backup, abort, hold) are shaded.
* :func:`plot_solve_times` — histogram of the MPC solve times with median, p99, max and the
  sampling period (no counterpart in the paper).

:func:`write_flight_figures` writes all three as PNGs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from vk.geometry.boxes import Box, ObstacleSet
from vk.service.plotting import draw_scene  # also selects the Agg backend

__all__ = [
    "FLIGHT_COLUMNS",
    "checked_trajectory",
    "draw_sphere",
    "off_nominal_spans",
    "plot_snapshots",
    "plot_solve_times",
    "plot_tracking",
    "write_flight_figures",
]

_POS = ["p_x", "p_y", "p_z"]
_VEL = ["v_x", "v_y", "v_z"]
_BOX = ["box_lo_x", "box_lo_y", "box_lo_z", "box_hi_x", "box_hi_y", "box_hi_z"]
_SNAPSHOT_COLUMNS = ["t", *_POS, *_BOX]
_TRACKING_COLUMNS = ["t", *_POS, *_VEL, "mode"]
_SOLVE_COLUMNS = ["solve_ms"]
#: The columns the three figures read (the trajectory may hold more).
FLIGHT_COLUMNS = list(dict.fromkeys(_SNAPSHOT_COLUMNS + _TRACKING_COLUMNS + _SOLVE_COLUMNS))
_DPI = 110
_OFF_NOMINAL = "#ffb347"  # light orange


def checked_trajectory(df: pd.DataFrame, columns: Sequence[str]) -> pd.DataFrame:
    """``df`` sorted by time, after checking it is non-empty and has ``columns``."""
    if len(df) == 0:
        raise ValueError("trajectory is empty")
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"trajectory is missing columns: {', '.join(missing)}")
    return df.sort_values("t", kind="stable").reset_index(drop=True) if "t" in df.columns else df


def _save(fig: Figure, path: str | Path | None) -> Figure:
    if path is not None:
        fig.savefig(path, dpi=_DPI)
    return fig


def draw_sphere(ax, centre: np.ndarray, r: float, label: str) -> None:
    """The sphere of radius ``r`` around ``centre`` as a wireframe on the 3D axes ``ax``."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 13), np.linspace(0, np.pi, 7))
    x, y, z = (centre[i] + r * w for i, w in enumerate((np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v))))
    ax.plot_wireframe(x, y, z, color="tab:blue", linewidth=0.6, alpha=0.8, label=label)


def plot_snapshots(
    df: pd.DataFrame,
    obstacles: ObstacleSet,
    r: float,
    target: Sequence[float],
    times: Sequence[float] = (0.0, 0.4, 0.6, 1.0, 1.4, 2.0),
    path: str | Path | None = None,
    route: np.ndarray | None = None,
) -> Figure:
    """3D snapshots (paper Fig. 3), one panel per time: the last step at or before it.

    ``route`` (n, 3): the planned route (route guidance), drawn beside the flown path.
    """
    df = checked_trajectory(df, _SNAPSHOT_COLUMNS)
    if len(times) == 0:
        raise ValueError("times is empty")
    t = df["t"].to_numpy(float)
    P = df[_POS].to_numpy(float)
    goal = np.asarray(target, dtype=float).ravel()[:3]
    route = None if route is None or len(route) == 0 else np.asarray(route, dtype=float).reshape(-1, 3)
    pts = np.vstack([obstacles.lo, obstacles.hi, P, goal[None, :]] + ([route] if route is not None else []))
    limits = (pts.min(axis=0) - r, pts.max(axis=0) + r)  # the sphere stays inside
    cols = min(len(times), 3)
    rows = -(-len(times) // cols)
    fig = plt.figure(figsize=(5.2 * cols, 4.8 * rows))
    for n, when in enumerate(times):
        ax = fig.add_subplot(rows, cols, n + 1, projection="3d")
        k = max(int(np.searchsorted(t, when + 1e-9, side="right")) - 1, 0)
        title = f"t = {when:.2f} s"
        if when > t[-1] + 1e-9:
            title += f" (after the end: last step, t = {t[-1]:.2f} s)"
        elif when < t[0] - 1e-9:
            title += f" (before the start: first step, t = {t[0]:.2f} s)"
        boxes = []
        corners = df.loc[k, _BOX].to_numpy(float)
        if np.all(np.isfinite(corners)):
            clipped = Box(np.maximum(corners[:3], limits[0]), np.minimum(corners[3:], limits[1]))
            if not clipped.is_empty:
                boxes.append((clipped, "red", "obstacle-free box"))
        else:
            title += " (no box)"
        points = [(P[0], "tab:green", "start"), (goal, "tab:red", "target")]
        draw_scene(obstacles, boxes=boxes, points=points, title=title, ax=ax, limits=limits)
        ax.plot(*P.T, color="tab:blue", linewidth=0.9, alpha=0.45, linestyle="--", label="whole path")
        ax.plot(*P[: k + 1].T, color="tab:blue", linewidth=1.8, label="flown")
        if route is not None:
            ax.plot(*route.T, color="tab:orange", linewidth=1.4, marker=".", markersize=4, label="planned route")
        draw_sphere(ax, P[k], r, f"vehicle (r = {r:g} m)")
        ax.view_init(elev=18, azim=-75)
        ax.set_proj_type("ortho")
        if ax.get_legend() is not None:
            ax.get_legend().remove()
        if n == 0:
            ax.legend(loc="upper left", fontsize=7)
    fig.suptitle("Closed-loop flight: snapshots (paper Fig. 3)")
    fig.tight_layout()
    return _save(fig, path)


def off_nominal_spans(t: np.ndarray, mode: np.ndarray) -> list[tuple[float, float]]:
    """[start, end) time intervals of consecutive steps whose mode is not nominal."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    ends = np.append(t[1:], t[-1] + dt)
    off = np.concatenate([[False], mode != "nominal", [False]])
    starts, stops = np.flatnonzero(~off[:-1] & off[1:]), np.flatnonzero(off[:-1] & ~off[1:])
    return [(float(t[a]), float(ends[b - 1])) for a, b in zip(starts, stops, strict=True)]


def plot_tracking(df: pd.DataFrame, target: Sequence[float], path: str | Path | None = None) -> Figure:
    """Position and linear velocity against the reference (paper Fig. 4), off-nominal steps shaded."""
    df = checked_trajectory(df, _TRACKING_COLUMNS)
    t = df["t"].to_numpy(float)
    goal = np.asarray(target, dtype=float).ravel()[:3]
    mode = df["mode"].astype(str).to_numpy()
    spans = off_nominal_spans(t, mode)
    shade = f"mode != nominal ({', '.join(sorted(set(mode) - {'nominal'}))})"
    fig, axes = plt.subplots(3, 2, sharex=True, figsize=(11, 7.5))
    for i, axis in enumerate("xyz"):
        for j, (col, ref, unit) in enumerate(((_POS[i], goal[i], "m"), (_VEL[i], 0.0, "m/s"))):
            ax = axes[i, j]
            for s, (a, b) in enumerate(spans):
                ax.axvspan(a, b, color=_OFF_NOMINAL, alpha=0.35, linewidth=0, label=shade if s == 0 else None)
            ax.plot(t, df[col].to_numpy(float), color="tab:blue", linewidth=1.4, label=col)
            ax.axhline(ref, color="tab:red", linestyle="--", linewidth=1.2, label="reference")
            ax.set_ylabel(f"{('p', 'v')[j]}_{axis} [{unit}]")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(("position", "linear velocity")[j])
                ax.legend(loc="best", fontsize=8)
            if i == 2:
                ax.set_xlabel("t [s]")
    fig.suptitle("Closed-loop flight: position and linear velocity (paper Fig. 4)")
    fig.tight_layout()
    return _save(fig, path)


def plot_solve_times(df: pd.DataFrame, path: str | Path | None = None, period_ms: float | None = 20.0) -> Figure:
    """Histogram of the finite ``solve_ms`` with median, p99, max and the sampling period marked."""
    df = checked_trajectory(df, _SOLVE_COLUMNS)
    ms = pd.to_numeric(df["solve_ms"], errors="coerce").to_numpy(float)
    ms = ms[np.isfinite(ms)]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if ms.size:
        counts, _, _ = ax.hist(ms, bins=int(np.clip(np.sqrt(ms.size), 10, 60)), color="tab:blue", alpha=0.75)
        marks = (("median", np.median(ms), "tab:green"), ("p99", np.percentile(ms, 99), "tab:orange"))
        for name, value, color in (*marks, ("max", ms.max(), "tab:red")):
            ax.axvline(value, color=color, linewidth=1.5, label=f"{name} {value:.2f} ms")
        if counts.max() >= 100 * counts[counts > 0].min():
            ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no finite solve times", ha="center", va="center", transform=ax.transAxes)
    if period_ms is not None:
        ax.axvline(period_ms, color="black", linestyle="--", linewidth=1.2, label=f"sampling period {period_ms:g} ms")
    ax.set_xlabel("solve time [ms]")
    ax.set_ylabel("steps")
    ax.set_title(f"MPC solve times ({ms.size} of {len(df)} steps timed)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def write_flight_figures(
    df: pd.DataFrame,
    obstacles: ObstacleSet,
    r: float,
    target: Sequence[float],
    out_dir: str | Path,
    route: np.ndarray | None = None,
) -> list[Path]:
    """Write ``snapshots.png``, ``tracking.png`` and ``solve_times.png`` into ``out_dir``; returns their paths.

    ``route``: the planned route (n, 3), drawn in the snapshots beside the flown path.
    """
    df = checked_trajectory(df, FLIGHT_COLUMNS)  # before anything is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "snapshots.png", out / "tracking.png", out / "solve_times.png"]
    makers = (
        lambda p: plot_snapshots(df, obstacles, r, target, path=p, route=route),
        lambda p: plot_tracking(df, target, path=p),
        lambda p: plot_solve_times(df, path=p),
    )
    for make, p in zip(makers, paths, strict=True):
        plt.close(make(p))
    return paths
