"""``vk kernel uncertain``: the terminal margin that makes the nominal kernel a certificate for an uncertain model.

Thin service over :mod:`vk.viability.uncertain`: loads the VBOC preset and the plant, solves the sampled
problems for the nominal model and every vertex of the plant's parameter box (in this process, with
progress), and summarises kappa = uncertain label / nominal label and the margins alpha_u it implies.
The table is written to ``out`` (Parquet, never overwritten) when one is given.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from vk.config import load_plant, load_vboc
from vk.files import atomic_path
from vk.viability.uncertain import label_ratios, uncertain_alpha

__all__ = ["QUANTILES", "summary_table", "uncertain_margin"]

#: the quantiles of kappa the summary reports, and at which it gives alpha_u (0: the minimum)
QUANTILES = (0.0, 0.01, 0.05, 0.5)


def uncertain_margin(
    plant: str = "mismatch",
    vboc: str = "paper",
    problems: int = 200,
    seed: int = 0,
    alpha: float = 0.05,
    out: str | Path | None = None,
    progress: Callable[[str], None] | None = print,
) -> dict:
    """Solve ``problems`` VBOC problems of the ``vboc`` preset's distribution for the nominal model and every
    vertex of ``plant``'s mismatch; returns the summary (kappa quantiles, the worst vertices, alpha_u at each
    quantile for a kernel calibrated at ``alpha``) and writes the per-problem table to ``out``."""
    cfg, plant_cfg = load_vboc(vboc), load_plant(plant)
    if out is not None and Path(out).exists():
        raise FileExistsError(f"--out {out}: exists (never overwritten); choose another path")
    step = max(1, problems // 10)

    def report(done: int, total: int, seconds: float) -> None:
        if progress is not None and (done % step == 0 or done == total):
            rate = done / seconds if seconds > 0 else float("nan")
            eta = (total - done) / rate if rate > 0 else float("nan")
            progress(f"[uncertain {plant}] {done}/{total} problems  {rate:.2f} problems/s  ETA {eta:.0f} s")

    table = label_ratios(cfg.platform, cfg.ocp, cfg.sampling, plant_cfg, problems, seed, report)
    kappa = table["kappa"].to_numpy(dtype=float)
    labelled = int(np.isfinite(kappa).sum())
    summary = {
        "plant": plant_cfg.name,
        "vboc": cfg.name,
        "problems": problems,
        "labelled": labelled,
        "seed": seed,
        "alpha": alpha,
        "vertices": [c.removeprefix("gamma_") for c in table if c.startswith("gamma_") and c != "gamma_nominal"],
        "worst": {str(k): int(v) for k, v in table.loc[table["worst"] != "", "worst"].value_counts().items()},
        "kappa": {f"q{q:g}": float(np.nanquantile(kappa, q)) for q in QUANTILES} if labelled else {},
        "alpha_u": {f"q{q:g}": uncertain_alpha(kappa, alpha, q) for q in QUANTILES[:3]} if labelled else {},
    }
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(out)) as tmp:
            table.to_parquet(tmp, index=False)
        summary["out"] = str(out)
    return summary


def summary_table(summary: dict) -> str:
    """The summary as a small markdown table: kappa and alpha_u per quantile."""
    lines = [
        f"{summary['labelled']}/{summary['problems']} problems labelled for the nominal model and all "
        f"{len(summary['vertices'])} vertices of {summary['plant']!r} ({summary['vboc']} VBOC, seed {summary['seed']})",
        "",
        "| quantile of kappa | kappa | alpha_u (kernel calibrated at alpha = {:g}) |".format(summary["alpha"]),
        "|---|---|---|",
    ]
    for q in QUANTILES:
        k = summary["kappa"].get(f"q{q:g}", float("nan"))
        a = summary["alpha_u"].get(f"q{q:g}")
        name = "min" if q == 0 else f"{q:g}"
        lines.append(f"| {name} | {k:.4f} | {'' if a is None else f'{a:.4f}'} |")
    worst = ", ".join(f"{k} ({v})" for k, v in summary["worst"].items())
    return "\n".join([*lines, "", f"worst vertex: {worst}", ""])
