"""Figures of episodes among moving obstacles (issue 26): snapshots (PNG) and an animation (GIF).

Both draw the obstacles where they were at each drawn time (:meth:`vk.geometry.boxes.ObstacleSet.at`, from the
layout the cell flew: :func:`vk.service.episodes.flown_layout`) beside the vehicle's r-sphere and its path so far,
in two views: from above (x, y) and from the side along the start-goal line (s, z; s the horizontal distance
along the line from the start).  An obstacle's box in the side view is the extent of its corners along s.

:func:`plot_snapshots` draws ``n`` times of the flight (default: evenly spaced, the time of the smallest
clearance among them); :func:`animate_episode` writes a GIF (Pillow, blitted frames) of at most ``max_frames``
frames.  Both are written atomically; the evaluation report draws them for its worst moving
episodes and ``vk report`` for a moving episode.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from vk.files import atomic_path
from vk.geometry.boxes import ObstacleSet
from vk.geometry.layouts import Layout
from vk.service.flight_plots import checked_trajectory
from vk.service.plotting import draw_scene  # noqa: F401  (selects the Agg backend, as the other figure modules)

__all__ = ["animate_episode", "plot_snapshots", "snapshot_times"]

_POS = ["p_x", "p_y", "p_z"]
_DPI = 80
_GIF_DPI = 72  # a GIF frame is drawn ~40 times: smaller than the PNGs


def _frame_data(steps: pd.DataFrame, layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray, ObstacleSet]:
    """(t, positions, clearance, world at t = 0 without the workspace's slabs) of an episode's per-step table."""
    df = checked_trajectory(steps, ["t", *_POS])
    t = df["t"].to_numpy(float)
    clearance = df["clearance"].to_numpy(float) if "clearance" in df else np.full(len(t), np.nan)
    return t, df[_POS].to_numpy(float), clearance, layout.obstacle_set(walls=False)


def snapshot_times(t: np.ndarray, clearance: np.ndarray, n: int = 4) -> np.ndarray:
    """``n`` step indices: evenly spaced over the flight, the one nearest the smallest clearance replaced by it."""
    if len(t) == 0:
        raise ValueError("an episode without steps has no snapshots")
    idx = np.unique(np.linspace(0, len(t) - 1, max(1, n)).round().astype(int))
    if np.isfinite(clearance).any():
        worst = int(np.nanargmin(clearance))
        if worst not in idx:
            idx[int(np.abs(idx - worst).argmin())] = worst
    return np.unique(idx)


class _Views:
    """The two views (top x-y, side s-z along the start-goal line) of one frame, and what stays fixed in them."""

    def __init__(self, layout: Layout, positions: np.ndarray, world: ObstacleSet, t_end: float, r: float):
        self.start, self.goal = np.asarray(layout.start, float), np.asarray(layout.goal, float)
        d = (self.goal - self.start)[:2]
        self.u = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else np.array([1.0, 0.0])
        self.world, self.P, self.r = world, positions, r
        # limits: the flight, start and goal, with a margin of 1.5 m (an obstacle passes through the view)
        pts = np.vstack([positions, self.start, self.goal])
        pad = r + 1.5
        self.xy = (pts[:, :2].min(axis=0) - pad, pts[:, :2].max(axis=0) + pad)
        s = self.along(pts)
        self.sz = (np.array([s.min(), pts[:, 2].min()]) - pad, np.array([s.max(), pts[:, 2].max()]) + pad)

    def along(self, p: np.ndarray) -> np.ndarray:
        """The horizontal distance along the start-goal line from the start."""
        return (np.atleast_2d(p)[:, :2] - self.start[:2]) @ self.u

    def _s_extent(self, world: ObstacleSet) -> tuple[np.ndarray, np.ndarray]:
        corners = [np.stack([a, b], axis=1) for a in (world.lo[:, 0], world.hi[:, 0]) for b in (world.lo[:, 1],
                   world.hi[:, 1])]  # fmt: skip
        s = np.stack([self.along(c) for c in corners], axis=1)
        return s.min(axis=1), s.max(axis=1)

    def setup(self, top, side) -> dict:
        """The artists of a frame in ``top`` and ``side`` (moved by :meth:`draw`): obstacles (moving ones red),
        their velocity arrows, the path so far, the vehicle's r-sphere, start and goal."""
        moving = np.linalg.norm(self.world.velocity, axis=1) > 0 if len(self.world) else np.zeros(0, bool)
        art: dict = {"top": top, "side": side, "moving": moving, "rects": [], "arrows": []}
        for i in range(len(self.world)):
            colour = "tab:red" if moving[i] else "0.45"
            art["rects"].append(
                (
                    top.add_patch(Rectangle((0, 0), 1, 1, color=colour, alpha=0.5, linewidth=0)),
                    side.add_patch(Rectangle((0, 0), 1, 1, color=colour, alpha=0.5, linewidth=0)),
                )
            )
            art["arrows"].append(top.plot([], [], color="tab:red", linewidth=1.2)[0] if moving[i] else None)
        art["path"] = (top.plot([], [], color="tab:blue", linewidth=1.5)[0],
                       side.plot([], [], color="tab:blue", linewidth=1.5)[0])  # fmt: skip
        art["sphere"] = (top.add_patch(Circle((0, 0), self.r, fill=False, color="tab:blue")),
                         side.add_patch(Circle((0, 0), self.r, fill=False, color="tab:blue")))  # fmt: skip
        for p, c, label in ((self.start, "tab:green", "start"), (self.goal, "black", "goal")):
            top.plot(*p[:2], marker="o", color=c, linestyle="none", label=label)
            side.plot(self.along(p)[0], p[2], marker="o", color=c, linestyle="none")
        top.set(xlim=(self.xy[0][0], self.xy[1][0]), ylim=(self.xy[0][1], self.xy[1][1]), aspect="equal",
                xlabel="x [m]", ylabel="y [m]")  # fmt: skip
        side.set(xlim=(self.sz[0][0], self.sz[1][0]), ylim=(self.sz[0][1], self.sz[1][1]), aspect="equal",
                 xlabel="along start-goal [m]", ylabel="z [m]")  # fmt: skip
        for ax in (top, side):
            ax.grid(alpha=0.3)
        return art

    def draw(self, art: dict, k: int, t: float, title: str = "") -> None:
        """Frame ``k`` (time ``t``): the obstacles where they are at t, the path so far, the vehicle's r-sphere."""
        now = self.world.at(t) if len(self.world) else self.world
        if len(now):
            s_lo, s_hi = self._s_extent(now)
        for i, (rt, rs) in enumerate(art["rects"]):
            lo, hi = now.lo[i], now.hi[i]
            rt.set_xy(lo[:2])
            rt.set_width(hi[0] - lo[0])
            rt.set_height(hi[1] - lo[1])
            rs.set_xy((s_lo[i], lo[2]))
            rs.set_width(s_hi[i] - s_lo[i])
            rs.set_height(hi[2] - lo[2])
            if art["arrows"][i] is not None:  # where it is heading: its velocity over 0.5 s
                c, v = (lo + hi) / 2, now.velocity[i] * 0.5
                art["arrows"][i].set_data([c[0], c[0] + v[0]], [c[1], c[1] + v[1]])
        P, s = self.P[: k + 1], self.along(self.P[: k + 1])
        art["path"][0].set_data(P[:, 0], P[:, 1])
        art["path"][1].set_data(s, P[:, 2])
        art["sphere"][0].set_center(P[-1, :2])
        art["sphere"][1].set_center((s[-1], P[-1, 2]))
        art["top"].set_title(title or f"t = {t:.2f} s", fontsize=9)


def plot_snapshots(
    steps: pd.DataFrame,
    layout: Layout,
    r: float,
    path: str | Path | None = None,
    n: int = 4,
    title: str | None = None,
) -> Figure:
    """``n`` snapshots of an episode (:func:`snapshot_times`): per time, the view from above and from the side,
    the obstacles where they were then (moving ones red, with an arrow: their velocity over 0.5 s), the path so
    far and the vehicle's r-sphere; the clearance of that step in each title."""
    t, P, clearance, world = _frame_data(steps, layout)
    idx = snapshot_times(t, clearance, n)
    views = _Views(layout, P, world, float(t[-1]), r)
    fig, axes = plt.subplots(2, len(idx), figsize=(3.4 * len(idx), 6.0), squeeze=False, layout="constrained")
    for j, k in enumerate(idx):
        art = views.setup(axes[0, j], axes[1, j])
        views.draw(art, int(k), float(t[k]), f"t = {t[k]:.2f} s, clearance {clearance[k]:.2f} m")
    fig.suptitle(title or f"{layout.name}: obstacles where they were (red: moving), path so far, r = {r:g} m")
    if path is not None:
        with atomic_path(Path(path)) as tmp:
            fig.savefig(tmp, dpi=_DPI, format="png")
    return fig


def animate_episode(
    steps: pd.DataFrame,
    layout: Layout,
    r: float,
    path: str | Path,
    max_frames: int = 40,
    fps: int = 10,
    title: str | None = None,
) -> Path:
    """An animated GIF of an episode: at most ``max_frames`` evenly spaced steps (the last one included), each
    drawn as :func:`plot_snapshots` draws one time; returns ``path`` (written atomically).

    The axes are drawn once and only what moves is redrawn per frame (blitting onto the Agg buffer); the frames are
    written by Pillow (the writer behind matplotlib's ``PillowWriter``)."""
    from PIL import Image

    t, P, clearance, world = _frame_data(steps, layout)
    if not len(t):
        raise ValueError("an episode without steps cannot be animated")
    frames = np.unique(np.linspace(0, len(t) - 1, max(2, min(max_frames, len(t)))).round().astype(int))
    views = _Views(layout, P, world, float(t[-1]), r)
    fig, (top, side) = plt.subplots(1, 2, figsize=(10, 4.6), dpi=_GIF_DPI)
    head = title or layout.name
    art = views.setup(top, side)
    views.draw(art, int(frames[0]), float(t[frames[0]]), f"{head}\n")  # (sizes the title for the layout)
    fig.tight_layout()
    moving = [a for pair in art["rects"] for a in pair] + [a for a in art["arrows"] if a is not None]
    moving += [*art["path"], *art["sphere"], top.title]
    for a in moving:
        a.set_animated(True)
    images = []
    try:
        fig.canvas.draw()
        background = fig.canvas.copy_from_bbox(fig.bbox)
        for k in frames:
            fig.canvas.restore_region(background)
            views.draw(art, int(k), float(t[k]), f"{head}\nt = {t[k]:.2f} s, clearance {clearance[k]:.2f} m")
            for a in moving:
                (a.axes or top).draw_artist(a)
            rgba = np.asarray(fig.canvas.buffer_rgba())
            images.append(Image.fromarray(rgba[..., :3].copy()).quantize(colors=64))
    finally:
        plt.close(fig)
    path = Path(path)
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps),
                       loop=0)  # fmt: skip
    return path
