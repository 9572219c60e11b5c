"""Drawing scenes: obstacles, obstacle-free boxes, positions (matplotlib, no display needed)."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from vk.geometry.boxes import Box, ObstacleSet

__all__ = ["draw_box", "draw_scene"]

# The six faces of a box as indices into its 8 corners (bit k of a corner index picks hi on axis k).
_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def draw_box(ax, box: Box, color: str, alpha: float = 0.2, edge: str | None = None, label: str | None = None):
    """Add a box to a 3D axis as six translucent faces."""
    if box.is_empty:
        return None
    corners = np.array([[(box.lo, box.hi)[(i >> k) & 1][k] for k in range(3)] for i in range(8)])
    poly = Poly3DCollection(
        [corners[list(f)] for f in _FACES], facecolor=color, alpha=alpha, edgecolor=edge or color, linewidth=0.6
    )
    if label:
        poly.set_label(label)
    ax.add_collection3d(poly)
    return poly


def draw_scene(
    obstacles: ObstacleSet,
    boxes: Sequence[tuple[Box, str, str]] = (),
    points: Sequence[tuple[Sequence[float], str, str]] = (),
    title: str = "",
    ax=None,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
):
    """Obstacles in grey, each ``(box, color, label)``, each ``(point, color, label)``.

    Returns the figure (created when ``ax`` is None).
    """
    fig = None
    if ax is None:
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
    for i, ob in enumerate(obstacles):
        draw_box(ax, ob, "0.45", alpha=0.55, edge="0.25", label="obstacle" if i == 0 else None)
    for box, color, label in boxes:
        draw_box(ax, box, color, alpha=0.15, label=label)
    for p, color, label in points:
        ax.scatter(*np.asarray(p, dtype=float)[:3], color=color, s=40, label=label, depthshade=False)
    if limits is None:
        pts = [obstacles.lo, obstacles.hi] + [np.vstack([b.lo, b.hi]) for b, _, _ in boxes]
        pts += [np.asarray(p, dtype=float)[None, :3] for p, _, _ in points]
        allp = np.vstack([p for p in pts if p.size])
        limits = (allp.min(axis=0), allp.max(axis=0))
    lo, hi = limits
    centre, half = (lo + hi) / 2, max((hi - lo).max() / 2, 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return fig if fig is not None else ax.figure
