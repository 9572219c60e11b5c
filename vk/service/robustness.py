"""The mismatch sweep: how far the simulated vehicle may stray from the controller's model before a variant
collides.

An evaluation with several plants (``plants:`` in the eval config, ``vk evaluate --plants``, or variants with
their own ``plant``) flies every variant on the same layouts at each plant.  Each plant is read as a point on
the sweep's axes (:func:`plant_axes`: the fields of :data:`vk.config.plant.MISMATCH_FIELDS` it changes against
the nominal vehicle): a plant that changes one field is a level of that axis (``mass_scale`` 1.2,
``input_delay`` 2, ``wind_x`` 4 N); the nominal plant is the first level of every axis; a plant that changes
several fields at once (the ``mismatch`` preset) is a ``combined`` row, on no axis.

:func:`sweep_table`: per (variant, axis, level) the episodes, collisions, the smallest clearance and the
success share; :func:`largest_safe_levels`: per variant and axis the level farthest from nominal up to which
the variant keeps 0 collisions at every level; :func:`plot_sweep`: collisions and min clearance against the
level, one column of panels per axis.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from vk.config import ConfigError, PlantConfig, load_plant
from vk.config.eval import plant_label
from vk.config.plant import MISMATCH_FIELDS
from vk.simulation.metrics import wilson

__all__ = [
    "COMBINED",
    "SWEEP_COLUMNS",
    "axis_label",
    "format_level",
    "has_plant_axis",
    "largest_safe_levels",
    "nominal_level",
    "plant_axes",
    "plot_sweep",
    "sweep_table",
]

#: The axis of a plant that changes more than one field against nominal (not on any one axis).
COMBINED = "combined"
#: The axis of a plant that cannot be loaded where the report is written.
UNKNOWN = "unknown"
#: The columns of :func:`sweep_table`.
SWEEP_COLUMNS = ["variant", "axis", "level", "plant", "episodes", "collisions", "collision_rate", "collision_ci",
                 "min_clearance_m", "success_rate", "aborts"]  # fmt: skip
_LABELS = {
    "mass_scale": "mass scale",
    "inertia_scale": "inertia scale",
    "thrust_scale": "thrust scale",
    "input_delay": "input delay [samples]",
    "wind_x": "wind x [N]",
    "wind_y": "wind y [N]",
    "wind_z": "wind z [N]",
    "input_noise": "input noise [u_max]",
}
_NOMINAL = PlantConfig()


def axis_label(axis: str) -> str:
    """The axis in words, with its unit."""
    return _LABELS.get(axis, axis)


def nominal_level(axis: str) -> float:
    """The nominal vehicle's value on ``axis`` (1 for the scales, 0 otherwise)."""
    return float(getattr(_NOMINAL, axis))


def plant_axes(name: str) -> dict[str, float]:
    """The sweep fields (:data:`MISMATCH_FIELDS`) on which the plant ``name`` (a preset, YAML file or inline spec)
    differs from the nominal vehicle, with its values: ``{}`` for nominal, ``{"input_delay": 1}`` for
    ``input_delay=1``, four fields for ``mismatch``.  A plant that cannot be loaded raises :class:`ConfigError`."""
    cfg = load_plant(name)
    return {f: getattr(cfg, f) for f in MISMATCH_FIELDS if getattr(cfg, f) != getattr(_NOMINAL, f)}


def _base(variant: str, plant: str) -> str:
    """The variant's name without its ``@P<plant>`` suffix (the last one)."""
    suffix = f"@P{plant_label(plant)}"
    return variant[: -len(suffix)] if variant.endswith(suffix) else variant


def has_plant_axis(episodes: pd.DataFrame) -> bool:
    """Whether the evaluation flew more than one plant."""
    return "plant" in episodes and episodes["plant"].nunique() > 1


def _stats(cell: pd.DataFrame) -> dict:
    k = len(cell)
    coll = int((cell["outcome"] == "collision").sum())
    clr = cell["min_clearance_m"].to_numpy(dtype=float) if "min_clearance_m" in cell else np.zeros(0)
    clr = clr[np.isfinite(clr)]
    return {
        "episodes": k,
        "collisions": coll,
        "collision_rate": coll / k if k else float("nan"),
        "collision_ci": wilson(coll, k),
        "min_clearance_m": float(clr.min()) if clr.size else float("nan"),
        "success_rate": float((cell["outcome"] == "success").mean()) if k else float("nan"),
        "aborts": int(cell["abort_triggered"].astype(bool).sum()) if "abort_triggered" in cell else 0,
    }


def sweep_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (variant, axis, level): episodes, collisions (outcome ``collision``) and their rate with its
    95 % Wilson interval, the smallest clearance (m), the success share and the aborts.

    ``variant`` is the cell's name without its ``@P<plant>`` suffix; each plant is placed by :func:`plant_axes`.
    The nominal plant's rows appear on every axis the sweep has (its level the nominal value), so each axis
    starts at nominal.  A plant changing several fields is one row on axis :data:`COMBINED` (level NaN), one that
    cannot be loaded here on axis ``unknown``.  Rows are sorted by variant (first seen), axis (the order of
    :data:`MISMATCH_FIELDS`) and level.
    """
    if not len(episodes) or "plant" not in episodes:
        return pd.DataFrame(columns=SWEEP_COLUMNS)
    frame = episodes.assign(plant=episodes["plant"].astype(str))
    frame = frame.assign(_variant=[_base(str(v), p) for v, p in zip(frame["variant"], frame["plant"], strict=True)])
    axes_of: dict[str, dict[str, float] | None] = {}
    for plant in pd.unique(frame["plant"]):
        try:
            axes_of[plant] = plant_axes(plant)
        except ConfigError:
            axes_of[plant] = None
    swept = [a for a in MISMATCH_FIELDS if any(ax is not None and list(ax) == [a] for ax in axes_of.values())]
    rows = []
    for (variant, plant), cell in frame.groupby(["_variant", "plant"], sort=False):
        ax = axes_of[plant]
        stats = {"variant": variant, "plant": plant, **_stats(cell)}
        if ax is None:
            rows.append({**stats, "axis": UNKNOWN, "level": float("nan")})
        elif not ax:  # nominal: the first level of every axis
            rows += [{**stats, "axis": a, "level": nominal_level(a)} for a in swept]
            if not swept:
                rows.append({**stats, "axis": "nominal", "level": float("nan")})
        elif len(ax) == 1:
            a, level = next(iter(ax.items()))
            rows.append({**stats, "axis": a, "level": float(level)})
        else:
            rows.append({**stats, "axis": COMBINED, "level": float("nan")})
    table = pd.DataFrame(rows)
    if table.empty:
        return pd.DataFrame(columns=SWEEP_COLUMNS)
    order = {a: i for i, a in enumerate([*MISMATCH_FIELDS, "nominal", COMBINED, UNKNOWN])}
    variants = {v: i for i, v in enumerate(dict.fromkeys(frame["_variant"]))}
    table = table.assign(_v=table["variant"].map(variants), _a=table["axis"].map(order))
    table = table.sort_values(["_v", "_a", "level", "plant"], kind="stable").drop(columns=["_v", "_a"])
    return table[SWEEP_COLUMNS].reset_index(drop=True)


def largest_safe_levels(table: pd.DataFrame) -> pd.DataFrame:
    """Per variant and swept axis: ``largest_safe_level``, the level farthest from nominal such that it and
    every level nearer nominal (nominal included, when flown) had 0 collisions, or None when even the nearest
    one collided; ``first_unsafe_level``, the nearest level with a collision (None: none collided); ``levels``,
    how many levels (nominal included) the axis has.

    Levels are ordered by their distance from nominal (|level - nominal value|), so a non-monotone result (a
    collision at 1.1, none at 1.2) stops at the first collision: 1.2 is not counted safe.
    """
    rows = []
    on_axes = table[table["axis"].isin(MISMATCH_FIELDS)] if len(table) else table
    for (variant, axis), cells in on_axes.groupby(["variant", "axis"], sort=False):
        nominal = nominal_level(axis)
        cells = cells.assign(distance=(cells["level"].astype(float) - nominal).abs()).sort_values(
            "distance", kind="stable"
        )
        safe, unsafe = None, None
        for r in cells.itertuples():
            if r.collisions > 0:
                unsafe = float(r.level)
                break
            if r.distance > 0:  # nominal itself is no level of mismatch
                safe = float(r.level)
        rows.append({"variant": variant, "axis": axis, "largest_safe_level": safe, "first_unsafe_level": unsafe,
                     "levels": len(cells)})  # fmt: skip
    columns = ["variant", "axis", "largest_safe_level", "first_unsafe_level", "levels"]
    # object columns: a level or None (pandas would turn None into NaN in a float column)
    return pd.DataFrame(
        {c: pd.Series([r[c] for r in rows], dtype=object if c.endswith("_level") else None) for c in columns}
    )


def plot_sweep(table: pd.DataFrame, path: str | Path | None = None) -> Figure:
    """Collisions (share of episodes, shaded 95 % Wilson band) and the smallest clearance against the level:
    one column per swept axis, one line per variant."""
    axes_list = [a for a in MISMATCH_FIELDS if a in set(table["axis"])]
    cols = max(1, len(axes_list))
    fig, axes = plt.subplots(2, cols, figsize=(3.6 * cols, 6.2), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    variants = list(dict.fromkeys(table["variant"]))
    for j, axis in enumerate(axes_list):
        top, bottom = axes[0, j], axes[1, j]
        for c, name in enumerate(variants):
            r = table[(table["axis"] == axis) & (table["variant"] == name)].sort_values("level")
            if not len(r):
                continue
            colour = colours[c % len(colours)]
            lo = np.array([x[0] for x in r["collision_ci"]], dtype=float) * 100
            hi = np.array([x[1] for x in r["collision_ci"]], dtype=float) * 100
            top.plot(r["level"], 100 * r["collision_rate"], marker="o", color=colour, label=name)
            top.fill_between(r["level"], lo, hi, color=colour, alpha=0.15, linewidth=0)
            bottom.plot(r["level"], 1e3 * r["min_clearance_m"], marker="o", color=colour, label=name)
        levels = sorted(set(table.loc[table["axis"] == axis, "level"].astype(float)))
        for ax in (top, bottom):
            ax.set_xticks(levels, [format_level(axis, v) for v in levels])
        bottom.axhline(0.0, color="k", linewidth=0.8, linestyle="--")
        top.axvline(nominal_level(axis), color="0.6", linewidth=0.8, linestyle=":")
        bottom.axvline(nominal_level(axis), color="0.6", linewidth=0.8, linestyle=":")
        top.set(title=axis_label(axis), ylabel="collisions [% of episodes]")
        bottom.set(xlabel=axis_label(axis), ylabel="min clearance [mm]")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    if not axes_list:
        axes[0, 0].text(0.5, 0.5, "no single-axis plants", ha="center", va="center")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Mismatch sweep: collisions and min clearance against each plant axis (dotted: nominal)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def format_level(axis: str, level) -> str:
    """A level as written in the report (``–`` for None / NaN)."""
    if level is None or (isinstance(level, float) and math.isnan(level)):
        return "–"
    return f"{int(level)}" if axis == "input_delay" else f"{float(level):g}"
