"""Figures of a trained kernel: predicted vs true, error histogram, losses, and the paper's Fig. 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vk.service.slice import plot_slice
from vk.viability.kernel import Kernel
from vk.viability.vboc import slice_problems

__all__ = ["slice_background", "write_plots"]


def slice_background(kernel: Kernel, b_max: float, r: float, alpha: float = 0.0, points: int = 200):
    """``background(y, v) -> viable`` for :func:`plot_slice`: |v| below (1 - alpha) phi along +-y."""
    y0, problems = slice_problems(b_max, r, points)
    X = np.array([p.vector for p in problems])
    phi = (1.0 - alpha) * kernel(X)
    up, down = phi[0::2], phi[1::2]

    def background(yy: np.ndarray, vv: np.ndarray) -> np.ndarray:
        hi, lo = np.interp(yy, y0, up), -np.interp(yy, y0, down)
        return ((vv <= hi) & (vv >= lo)).astype(float)

    return background


def write_plots(out: Path, kernel: Kernel, X: np.ndarray, gamma: np.ndarray, history, slice_df, info) -> list[Path]:
    """Write the PNGs into ``out``; returns their paths."""
    import matplotlib.pyplot as plt

    from vk.service import plotting  # noqa: F401  (selects the Agg backend)

    phi = kernel(X)
    files = []

    fig, ax = plt.subplots(figsize=(5.5, 5))
    hb = ax.hexbin(gamma, phi, gridsize=80, bins="log", cmap="viridis", mincnt=1)
    lim = [0, float(max(gamma.max(), phi.max())) * 1.02]
    ax.plot(lim, lim, "r-", lw=0.8, label="phi = gamma")
    ax.plot(lim, [v / 0.95 for v in lim], "r--", lw=0.8, label="(1 - 5 %) phi = gamma")
    ax.set(xlim=lim, ylim=lim, xlabel="gamma (OCP label)", ylabel="phi (network)", title=f"test split ({len(gamma)})")
    ax.legend(fontsize=8, loc="upper left")
    fig.colorbar(hb, ax=ax, label="samples")
    files.append(_save(fig, out / "pred_vs_true.png"))

    fig, ax = plt.subplots(figsize=(6, 4))
    rel = (phi - gamma) / gamma
    ax.hist(np.clip(100 * rel, -30, 30), bins=120, color="tab:blue")
    for a, style in ((0, "-"), (2, ":"), (5, "--"), (10, "-.")):
        ax.axvline(
            100 * (1 / (1 - a / 100) - 1), color="tab:red", ls=style, lw=0.8, label=f"over-estimation at alpha {a} %"
        )
    ax.set(xlabel="relative error (phi - gamma) / gamma [%] (clipped to +-30)", ylabel="test samples", yscale="log")
    ax.legend(fontsize=7)
    files.append(_save(fig, out / "error_hist.png"))

    if history:
        fig, ax = plt.subplots(figsize=(6, 4))
        e = [h["epoch"] for h in history]
        ax.semilogy(e, [h["train_loss"] for h in history], label="train")
        ax.semilogy(e, [h["val_loss"] for h in history], label="validation")
        ax.set(xlabel="epoch", ylabel="loss")
        ax.legend()
        ax.grid(alpha=0.3)
        files.append(_save(fig, out / "losses.png"))

    if slice_df is not None and len(slice_df):
        bg = slice_background(kernel, info.b_max, info.safety_radius)
        fig = plot_slice(slice_df, info.b_max, info.safety_radius, background=bg)
        fig.axes[0].set_title(f"{fig.axes[0].get_title()}; shaded: network's viable set")
        files.append(_save(fig, out / "slice.png"))
    return files


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
