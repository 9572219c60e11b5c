"""The paper's two claims, measured on an evaluation with a speed axis: safe where no terminal constraint is,
and faster than the equilibrium set.

Per cell (variant, N, requested speed v) on the same layouts: collision and success rates (95 % Wilson),
the achieved mean and maximum speed (so a reader sees whether the request was honoured), the median time to
goal and the median J / J* (the closed-loop cost over the oracle's, :mod:`vk.control.oracle`) with 95 %
bootstrap intervals of the median, the share of steps at which the terminal constraint binds, and the
recursive-feasibility failures.  :func:`claims_checks` states each target of the claims preset
(``experiments/eval/claims.yaml``) with the numbers that meet or miss it.

The bootstrap is seeded (:data:`BOOTSTRAP_SEED`): the report of a folder is the same every time.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from vk.simulation.metrics import wilson

__all__ = ["BOOTSTRAP_SEED", "claims_checks", "claims_table", "has_speed_axis", "median_ci", "plot_claims"]

BOOTSTRAP_SEED = 0
BOOTSTRAP_SAMPLES = 2000
#: the speed at which the default-speed target is read (GuidanceConfig's reference_speed)
DEFAULT_SPEED = 2.0


def median_ci(values, samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """(median, lo, hi): the median of the finite ``values`` and its 95 % percentile-bootstrap interval
    (NaNs without values; the interval is the point itself for one value)."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    meds = np.median(a[rng.integers(0, a.size, size=(samples, a.size))], axis=1)
    return float(np.median(a)), float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))


def _base(name: str) -> str:
    return str(name).split("@", 1)[0]


def has_speed_axis(episodes: pd.DataFrame) -> bool:
    """Whether the evaluation ran some variant at two or more requested speeds."""
    if "speed" not in episodes or not any("@v" in str(v) for v in episodes["variant"]):
        return False
    return bool(episodes.assign(_b=episodes["variant"].map(_base)).groupby("_b")["speed"].nunique().max() >= 2)


def claims_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (variant, N, speed): rates, achieved speeds, time to goal and J / J* with intervals."""
    rows = []
    frame = episodes.assign(_base=episodes["variant"].map(_base))
    for (base, n, v), cell in frame.groupby(["_base", "horizon", "speed"], sort=False):
        k = len(cell)
        coll = int((cell["outcome"] == "collision").sum())
        ok = cell["outcome"] == "success"
        routed = cell[cell["outcome"] != "no-route"]
        t = median_ci(cell.loc[ok, "time_to_goal_s"])
        ratio = median_ci(cell["cost_ratio"]) if "cost_ratio" in cell else (float("nan"),) * 3
        moving = cell.loc[ok, "speed_mean_ms"] if "speed_mean_ms" in cell else pd.Series(dtype=float)
        rows.append(
            {
                "variant": base,
                "horizon": int(n),
                "speed": float(v),
                "n": k,
                "collisions": coll,
                "collision_rate": coll / k,
                "collision_ci": wilson(coll, k),
                "success": int(ok.sum()),
                "success_rate": float(ok.mean()),
                "success_ci": wilson(int(ok.sum()), k),
                "success_rate_routed": float((routed["outcome"] == "success").mean()) if len(routed) else float("nan"),
                "aborts": int(cell["abort_triggered"].sum()) if "abort_triggered" in cell else 0,
                "min_clearance_m": float(np.nanmin(cell["min_clearance_m"]))
                if cell["min_clearance_m"].notna().any()
                else float("nan"),
                "speed_mean_ms": float(np.nanmedian(moving)) if moving.notna().any() else float("nan"),
                "speed_max_ms": float(np.nanmax(cell["speed_max_ms"])) if "speed_max_ms" in cell else float("nan"),
                "time_to_goal_s": t[0],
                "time_to_goal_ci": (t[1], t[2]),
                "cost_ratio": ratio[0],
                "cost_ratio_ci": (ratio[1], ratio[2]),
                "terminal_active_share": float(np.nanmean(cell["terminal_active_share"]))
                if "terminal_active_share" in cell and cell["terminal_active_share"].notna().any()
                else float("nan"),
                "rf_failures": int(cell["rf_failures"].sum()) if "rf_failures" in cell else 0,
                "resumes": int(cell["resumes"].sum()) if "resumes" in cell else 0,
            }
        )
    return pd.DataFrame(rows)


#: the panels of :func:`plot_claims`: column of the claims table, its interval column, label, percent?
PANELS = (
    ("collision_rate", "collision_ci", "collisions [%]", True),
    ("success_rate", "success_ci", "success [%]", True),
    ("time_to_goal_s", "time_to_goal_ci", "median time to goal [s]", False),
    ("cost_ratio", "cost_ratio_ci", "median J / J*", False),
)


def plot_claims(table: pd.DataFrame, path: str | Path | None = None) -> Figure:
    """Collisions, success, time to goal and J / J* against the requested speed: one row of panels per N,
    one line per variant, shaded 95 % intervals (Wilson for rates, bootstrap of the median otherwise)."""
    horizons = sorted(table["horizon"].unique())
    fig, axes = plt.subplots(len(horizons), len(PANELS), figsize=(4.2 * len(PANELS), 3.2 * len(horizons)),
                             squeeze=False, sharex=True)  # fmt: skip
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    variants = list(dict.fromkeys(table["variant"]))
    for i, n in enumerate(horizons):
        for j, (col, ci, label, pct) in enumerate(PANELS):
            ax = axes[i, j]
            for c, name in enumerate(variants):
                r = table[(table["horizon"] == n) & (table["variant"] == name)].sort_values("speed")
                if not len(r):
                    continue
                scale = 100.0 if pct else 1.0
                lo = np.array([x[0] for x in r[ci]], dtype=float) * scale
                hi = np.array([x[1] for x in r[ci]], dtype=float) * scale
                colour = colours[c % len(colours)]
                ax.plot(r["speed"], scale * r[col], marker="o", color=colour, label=name)
                ax.fill_between(r["speed"], lo, hi, color=colour, alpha=0.15, linewidth=0)
            ax.set(title=f"N = {n}: {label}", ylabel=label)
            ax.grid(alpha=0.3)
            if i == len(horizons) - 1:
                ax.set_xlabel("requested cruise speed v [m/s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("The claims against speed (bands: 95 % intervals; same layouts in every cell)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _cell(table: pd.DataFrame, variant: str, n: int, v: float):
    r = table[(table["variant"] == variant) & (table["horizon"] == n) & (table["speed"] == v)]
    return None if r.empty else r.iloc[0]


def paired_difference(episodes: pd.DataFrame, a: str, b: str, n: int, v: float) -> tuple[int, float, float, float]:
    """(layouts, median, lo, hi): the time to goal of variant ``b`` minus ``a``'s on the layouts where both
    succeeded at N = ``n`` and speed ``v``, its median and 95 % bootstrap interval (> 0: ``a`` is faster)."""
    frame = episodes.assign(_base=episodes["variant"].map(_base))
    cell = frame[
        (frame["horizon"] == n) & np.isclose(frame["speed"].astype(float), v) & (frame["outcome"] == "success")
    ]
    ta = cell[cell["_base"] == a].set_index("layout")["time_to_goal_s"]
    tb = cell[cell["_base"] == b].set_index("layout")["time_to_goal_s"]
    both = ta.index.intersection(tb.index)
    m, lo, hi = median_ci((tb[both] - ta[both]).to_numpy(dtype=float))
    return len(both), m, lo, hi


def claims_checks(table: pd.DataFrame, kernel: str = "kernel", equilibrium: str = "equilibrium",
                  none: str = "none", episodes: pd.DataFrame | None = None) -> list[dict]:  # fmt: skip
    """The claims preset's targets, each {target, result, met} (met None: not measurable on this table).

    With ``episodes`` also the paired comparison of time to goal (kernel against equilibrium on the layouts
    both completed, :func:`paired_difference`), which removes the spread between layouts."""
    out = []
    ker = table[table["variant"] == kernel]
    if len(ker):
        worst = ker.sort_values("collisions", ascending=False).iloc[0]
        out.append({
            "target": f"{kernel}: 0 collisions in every cell",
            "result": f"{int(ker['collisions'].sum())} collisions in {len(ker)} cells "
                      f"(min clearance {np.nanmin(ker['min_clearance_m']) * 1e3:.1f} mm; worst cell N = "
                      f"{worst['horizon']}, v = {worst['speed']:g}: {worst['collisions']})",
            "met": bool(ker["collisions"].sum() == 0),
        })  # fmt: skip
    nn = table[table["variant"] == none]
    for n in (15, 25):
        rows = nn[nn["horizon"] == n]
        if not len(rows):
            continue
        best = rows.sort_values("collision_rate", ascending=False).iloc[0]
        out.append({
            "target": f"{none} collides in >= 10 % of its episodes at some speed, N = {n}",
            "result": f"highest: {100 * best['collision_rate']:.1f} % at v = {best['speed']:g} m/s",
            "met": bool(best["collision_rate"] >= 0.10),
        })  # fmt: skip
    misses = []
    compared = 0
    for _, e in table[table["variant"] == equilibrium].iterrows():
        k = _cell(table, kernel, e["horizon"], e["speed"])
        if k is None:
            continue
        compared += 1
        if k["success_rate"] < e["success_rate"] - 0.02:
            misses.append(f"N = {e['horizon']}, v = {e['speed']:g}: {100 * k['success_rate']:.0f} % vs "
                          f"{100 * e['success_rate']:.0f} %")  # fmt: skip
    if compared:
        out.append({
            "target": f"{kernel} success >= {equilibrium}'s - 2 points at every N and speed",
            "result": "met in every cell" if not misses else "missed: " + "; ".join(misses),
            "met": not misses,
        })  # fmt: skip
    for n in (15, 25):
        for _, e in table[(table["variant"] == equilibrium) & (table["horizon"] == n)].iterrows():
            k = _cell(table, kernel, n, e["speed"])
            if k is None or not np.isfinite(e["time_to_goal_s"]) or not np.isfinite(k["time_to_goal_s"]):
                continue
            if e["time_to_goal_s"] <= k["time_to_goal_s"]:
                out.append({
                    "target": f"{kernel} faster than {equilibrium} (N = {n}, v = {e['speed']:g})",
                    "result": f"{equilibrium} is not slower here: {e['time_to_goal_s']:.2f} s vs "
                              f"{kernel} {k['time_to_goal_s']:.2f} s",
                    "met": None,
                })  # fmt: skip
                continue
            sep = k["time_to_goal_ci"][1] < e["time_to_goal_ci"][0]
            out.append({
                "target": f"{kernel} faster than {equilibrium}, 95 % intervals apart (N = {n}, v = {e['speed']:g})",
                "result": f"{k['time_to_goal_s']:.2f} s [{k['time_to_goal_ci'][0]:.2f}, {k['time_to_goal_ci'][1]:.2f}]"
                          f" vs {e['time_to_goal_s']:.2f} s [{e['time_to_goal_ci'][0]:.2f}, "
                          f"{e['time_to_goal_ci'][1]:.2f}]",
                "met": bool(sep),
            })  # fmt: skip
    if episodes is not None:
        for n in (15, 25):
            for _, e in table[(table["variant"] == equilibrium) & (table["horizon"] == n)].iterrows():
                k, m, lo, hi = paired_difference(episodes, kernel, equilibrium, n, float(e["speed"]))
                if k == 0:
                    continue
                out.append({
                    "target": f"paired: {kernel} sooner than {equilibrium} on the same layouts (N = {n}, "
                              f"v = {e['speed']:g})",
                    "result": f"median {equilibrium} - {kernel} = {m:+.2f} s [{lo:+.2f}, {hi:+.2f}] on {k} layouts",
                    "met": bool(lo > 0),
                })  # fmt: skip
    default = ker[np.isclose(ker["speed"], DEFAULT_SPEED)] if len(ker) else ker
    if len(default):
        low = default.sort_values("success_rate_routed").iloc[0]
        out.append({
            "target": f"{kernel} success >= 95 % on layouts with a route at the default speed ({DEFAULT_SPEED:g} m/s)",
            "result": f"lowest: {100 * low['success_rate_routed']:.1f} % at N = {low['horizon']}",
            "met": bool(low["success_rate_routed"] >= 0.95),
        })  # fmt: skip
    return out
