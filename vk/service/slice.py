"""The paper's Fig. 2: the viability kernel along the y axis, from the OCP.

Writes ``slice.parquet`` (the 15 kernel inputs, gamma, y0, direction) and
``slice.png`` (position y0 against the largest viable v_y toward +y and -y;
the viable set lies between the two curves).  The training issue overlays the
network's prediction on the same points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from vk.config import VbocDatasetConfig
from vk.service.datasets import INPUT_COLUMNS
from vk.viability.vboc import VbocSolver, slice_problems

__all__ = ["plot_slice", "run_slice", "slice_frame"]


def slice_frame(cfg: VbocDatasetConfig, points: int = 41, jit: bool | None = None) -> pd.DataFrame:
    """Solve the slice's OCPs: one row per (y0, direction) with the 15 inputs, gamma, y0, direction."""
    ocp = cfg.ocp if jit is None else cfg.ocp.model_copy(update={"jit": jit})
    solver = VbocSolver(cfg.platform, ocp)
    y0, problems = slice_problems(cfg.sampling.b_max, cfg.platform.safety_radius, points)
    rows = []
    for k, pr in enumerate(problems):
        res = solver.solve(pr, key=(k,))
        rows.append([*pr.vector, res.gamma, res.success, res.status, y0[k // 2], pr.d[1]])
    df = pd.DataFrame(rows, columns=[*INPUT_COLUMNS, "gamma", "success", "status", "y0", "direction"])
    df["horizon"], df["dt"] = cfg.ocp.horizon, cfg.ocp.dt
    df.attrs.update(b_max=cfg.sampling.b_max, safety_radius=cfg.platform.safety_radius)
    return df


def run_slice(cfg: VbocDatasetConfig, out_dir: str | Path, points: int = 41) -> dict:
    out = Path(out_dir)
    if (out / "slice.parquet").exists():
        raise FileExistsError(f"{out} already holds a slice (slice.parquet); choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    df = slice_frame(cfg, points)
    df.to_parquet(out / "slice.parquet", index=False)
    fig = plot_slice(df, cfg.sampling.b_max, cfg.platform.safety_radius)
    fig.savefig(out / "slice.png", dpi=120, bbox_inches="tight")
    return {
        "parquet": str(out / "slice.parquet"),
        "png": str(out / "slice.png"),
        "points": len(df),
        "solved": int(df["success"].sum()),
    }


def plot_slice(df: pd.DataFrame, b_max: float, r: float, background=None):
    """Fig. 2: OCP points (black) on the (y0, v_y) plane; ``background(y, v) -> viable`` shades a model's set."""
    import matplotlib.pyplot as plt

    from vk.service import plotting  # noqa: F401  (selects the Agg backend)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    up = df[df["direction"] > 0].sort_values("y0")
    down = df[df["direction"] < 0].sort_values("y0")
    if background is not None:
        yy, vv = np.meshgrid(np.linspace(-b_max + r, b_max - r, 200), np.linspace(-1.2, 1.2, 200) * df["gamma"].max())
        mask = background(yy, vv)
        ax.contourf(yy, vv, mask, levels=[0.5, 1.5], colors=["#f4a3a3"], alpha=0.7)
        ax.contour(yy, vv, mask, levels=[0.5], colors=["tab:red"], linewidths=1.2)
        ax.plot([], [], color="tab:red", lw=1.2, label="network: viable set boundary")
    ax.fill_between(
        up["y0"], -down["gamma"].to_numpy(), up["gamma"].to_numpy(), color="0.6", alpha=0.35, label="viable (OCP)"
    )
    ax.plot(up["y0"], up["gamma"], "k.", label="OCP: max v_y toward +y")
    ax.plot(down["y0"], -down["gamma"], "k.", label="OCP: max v_y toward -y (negated)")
    for wall in (-b_max + r, b_max - r):
        ax.axvline(wall, color="tab:red", lw=0.8, ls="--")
    M, dt = int(df["horizon"].iloc[0]), float(df["dt"].iloc[0])
    ax.set_xlabel("position y0 in the box [m] (box y in [-b_max, b_max], eroded by r: dashed)")
    ax.set_ylabel("v_y [m/s]")
    ax.set_title(f"viability kernel along y (eta0 = 0, M = {M}, dt = {dt} s)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return fig
