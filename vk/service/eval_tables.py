"""The episodes table of a closed-loop evaluation: its checks and the tables the report computes from it.

One row per episode (:data:`REQUIRED_COLUMNS` at least); :func:`study_rates` gives the outcome rates along a
study axis, :func:`worst_episodes` the episodes the report draws, :func:`guidance_pairs` the route / none
variant pairs and :func:`model_error_table` the tracking errors of a plant other than the nominal one.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd

from vk.simulation.metrics import wilson

__all__ = [
    "CURVE_OUTCOMES",
    "MAX_CELLS_DRAWN",
    "REQUIRED_COLUMNS",
    "STUDY_AXES",
    "check_episodes",
    "guarantee_checks",
    "guarantee_table",
    "guidance_pairs",
    "model_error_table",
    "route_points",
    "step_time_rows",
    "study_axes",
    "study_rates",
    "variant_names",
    "worst_episodes",
]

#: The episodes columns the report reads.
REQUIRED_COLUMNS = ("episode_id", "layout", "family", "variant", "outcome", "reason", "min_clearance_m")
REQUIRED_COLUMNS += ("time_to_goal_s", "final_position_error_m")


def check_episodes(episodes: pd.DataFrame) -> pd.DataFrame:
    if len(episodes) == 0:
        raise ValueError("no episodes")
    missing = [c for c in REQUIRED_COLUMNS if c not in episodes.columns]
    if missing:
        raise ValueError(f"episodes table is missing columns: {', '.join(missing)}")
    return episodes


def variant_names(episodes: pd.DataFrame) -> list[str]:
    return [str(v) for v in pd.unique(episodes["variant"])]


#: The study axes of an evaluation: episodes column, the cell-name suffix it adds, axis label.
STUDY_AXES = {
    "horizon": (r"@N\d+", "MPC horizon N"),
    "sensing_range": (r"@R[^@]+", "sensing range R [m]"),
    "speed": (r"@v[^@]+", "requested cruise speed v [m/s]"),
    "obstacle_speed": (r"@o[^@]+", "obstacle speed [m/s]"),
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


def step_time_rows(bench: dict | None, summary: dict, episodes: pd.DataFrame) -> tuple[list[dict], str]:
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


def route_points(row) -> np.ndarray | None:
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


#: a study with more cells than this draws its worst episodes per variant (the cell name before ``@``), not per cell
MAX_CELLS_DRAWN = 8


def worst_episodes(episodes: pd.DataFrame, k: int = 3) -> pd.DataFrame:
    """Per variant the ``k`` episodes with the smallest min clearance, collisions first (NaN clearance last).

    A study of more than :data:`MAX_CELLS_DRAWN` cells groups its cells by variant (``kernel@N15@v4`` ->
    ``kernel``): k per variant, so that the figures stay a handful."""
    episodes = check_episodes(episodes)
    cells = variant_names(episodes)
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
    out = [key[key["variant"] == v].head(k) for v in variant_names(episodes)]
    return pd.concat(out).drop(columns=["_c", "_m"]).reset_index(drop=True)


def model_error_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per variant: its plant, episodes, collisions, min clearance, the tracking error (per episode the largest
    distance from the vehicle to the stored or abort plan it was flying: median, p95 and max over the episodes
    that flew one), aborts (at rest within the horizon) and the strict abort's re-plans.  The measurement that
    sizes a tube's ``position_error`` (:class:`vk.config.TubeConfig`)."""
    rows = []
    for v in variant_names(episodes):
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


def guarantee_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Moving obstacles (issue 26, docs/moving.md): per cell with moving obstacles, its terminal set, what its
    box was computed among (``predict``: ``swept``, or ``current``: blind to motion), obstacle speed, episodes,
    whether the cell is inside the guarantee's assumptions (``covered``: every episode's ``covered``),
    collisions, collisions in episodes without a lapse (the ones that count against the guarantee), episodes
    with a lapse (a step flown outside the guarantee), success and the median time to goal.  Empty when no
    episode met a moving obstacle."""
    cols = ["variant", "terminal", "predict", "obstacle_speed", "n", "covered", "collisions", "collisions_no_lapse",
            "lapse_episodes", "success", "success_rate", "time_to_goal_s"]  # fmt: skip
    if "moving_obstacles" not in episodes:
        return pd.DataFrame(columns=cols)
    movers = episodes[pd.to_numeric(episodes["moving_obstacles"], errors="coerce").fillna(0) > 0]
    rows = []
    for v in variant_names(movers):
        g = movers[movers["variant"] == v]
        lapses = pd.to_numeric(g["lapses"], errors="coerce").fillna(0) if "lapses" in g else pd.Series(0, g.index)
        collided = g["collision"].astype(bool)
        ok = g["outcome"] == "success"
        ttg = pd.to_numeric(g.loc[ok, "time_to_goal_s"], errors="coerce").dropna()
        speed = pd.to_numeric(g["obstacle_speed"], errors="coerce") if "obstacle_speed" in g else pd.Series()
        rows.append({
            "variant": v,
            "terminal": str(g["terminal"].iloc[0]),
            "predict": str(g["predict"].iloc[0]) if "predict" in g else "swept",
            "obstacle_speed": float(speed.iloc[0]) if len(speed) and np.isfinite(speed.iloc[0]) else float("nan"),
            "n": len(g),
            "covered": bool(g["covered"].astype(bool).all()) if "covered" in g else False,
            "collisions": int(collided.sum()),
            "collisions_no_lapse": int((collided & (lapses == 0)).sum()),
            "lapse_episodes": int((lapses > 0).sum()),
            "success": int(ok.sum()),
            "success_rate": float(ok.mean()),
            "time_to_goal_s": float(ttg.median()) if len(ttg) else float("nan"),
        })  # fmt: skip
    return pd.DataFrame(rows, columns=cols)


def guarantee_checks(table: pd.DataFrame, success_speed: float = 1.0, success_target: float = 0.8) -> list[dict]:
    """The moving-obstacle targets on :func:`guarantee_table` (issue 26): the covered cells have no collision;
    a cell without terminal set (``none``, box among the sweep) collides somewhere; a controller blind to motion
    (``predict: current``) collides somewhere (the study is not harmless); a kernel cell (box among the sweep) at
    ``success_speed`` m/s succeeds at least ``success_target``.  Each: target, result, met (None: no such cell)."""

    def rows(mask) -> pd.DataFrame:
        return table[mask] if len(table) else table

    def collides(cells: pd.DataFrame, target: str) -> dict:
        hit = cells[cells["collisions"] > 0] if len(cells) else cells
        named = f" ({', '.join(map(str, hit['variant']))})" if len(hit) else ""
        return {"target": target, "result": f"collides in {len(hit)} of {len(cells)} cells{named}" if len(cells)
                else "no such cell", "met": bool(len(hit) > 0) if len(cells) else None}  # fmt: skip

    swept = table["predict"] != "current" if len(table) else None
    cov = rows(table["covered"].astype(bool)) if len(table) else table
    out = [{
        "target": "kernel with abort: 0 collisions in every covered cell",
        "result": f"{int(cov['collisions'].sum())} collisions in {len(cov)} covered cells "
                  f"({', '.join(map(str, cov['variant'])) or 'none'})" if len(cov) else "no covered cell",
        "met": bool(cov["collisions"].sum() == 0) if len(cov) else None,
    }]  # fmt: skip
    out.append(collides(rows((table["terminal"] == "none") & swept) if len(table) else table,
                        "none (no terminal set, box among the sweep) collides in at least one cell"))  # fmt: skip
    out.append(collides(rows(~swept) if len(table) else table,
                        "a controller blind to motion (predict: current) collides in at least one cell"))  # fmt: skip
    kern = rows((table["terminal"] == "kernel") & swept & np.isclose(table["obstacle_speed"], success_speed)) if len(
        table) else table  # fmt: skip
    out.append({
        "target": f"kernel success >= {100 * success_target:.0f} % at obstacle speed {success_speed:g} m/s",
        "result": ", ".join(f"{r.variant}: {100 * r.success_rate:.0f} % ({r.success}/{r.n})"
                            for r in kern.itertuples()) or "no such cell",
        "met": bool((kern["success_rate"] >= success_target).all()) if len(kern) else None,
    })  # fmt: skip
    return out
