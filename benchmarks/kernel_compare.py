"""Two kernels on the same evaluation episodes: safety, success and time to goal, paired by episode.

    python benchmarks/kernel_compare.py OLD_EVAL_DIR NEW_EVAL_DIR [--names old,new] [--variant kernel]

Both folders are ``vk evaluate`` runs of the same config (same layouts, horizons, speeds) with different
``--model``.  Per (N, v) cell: episodes, collisions, success, the smallest clearance, the median time to goal,
and the paired difference new - old of the time to goal on the episodes both reach the goal (median, with a
bootstrap 95 % interval, 2000 resamples, seed 0): negative is sooner.  Markdown on stdout.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

KEY = ["layout", "horizon", "speed"]


def load(folder: str, variant: str) -> pd.DataFrame:
    path = Path(folder) / "episodes.parquet"
    if not path.is_file():
        raise SystemExit(f"{folder}: no episodes.parquet (not an evaluation folder)")
    df = pd.read_parquet(path)
    df = df[df["variant"].str.split("@").str[0] == variant].copy()
    if df.empty:
        raise SystemExit(f"{folder}: no episodes of variant {variant!r}")
    df["speed"] = df["speed"].fillna(-1.0)  # the default preset has no speed axis
    return df


def paired_ci(d: np.ndarray, rng: np.random.Generator) -> tuple[float, float, float]:
    if len(d) == 0:
        return (np.nan, np.nan, np.nan)
    boots = np.median(d[rng.integers(0, len(d), size=(2000, len(d)))], axis=1)
    return float(np.median(d)), float(np.quantile(boots, 0.025)), float(np.quantile(boots, 0.975))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--names", default="old,new", help="the two kernels' names in the table")
    ap.add_argument("--variant", default="kernel")
    args = ap.parse_args()
    na, nb = args.names.split(",")
    a, b = load(args.old, args.variant), load(args.new, args.variant)
    m = a.merge(b, on=KEY, suffixes=("_a", "_b"))
    if len(m) != len(a) or len(m) != len(b):
        raise SystemExit(f"the folders do not hold the same episodes ({len(a)}, {len(b)}, {len(m)} in common)")
    rng = np.random.default_rng(0)
    print(
        f"| N | v [m/s] | episodes | collisions {na} / {nb} | success {na} / {nb} | min clearance [mm] | "
        f"time to goal median [s] | paired {nb} - {na} [s] (both succeed) [95 % CI] | aborts | rf failures |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (n, v), g in m.groupby(["horizon", "speed"]):
        both = g[g["success_a"] & g["success_b"]]
        med, lo, hi = paired_ci((both["time_to_goal_s_b"] - both["time_to_goal_s_a"]).to_numpy(), rng)
        vs = "-" if v < 0 else f"{v:g}"
        print(
            f"| {n} | {vs} | {len(g)} | {int(g['collision_a'].sum())} / {int(g['collision_b'].sum())} | "
            f"{100 * g['success_a'].mean():.0f} / {100 * g['success_b'].mean():.0f} % | "
            f"{1000 * g['min_clearance_m_a'].min():.1f} / {1000 * g['min_clearance_m_b'].min():.1f} | "
            f"{g.loc[g['success_a'], 'time_to_goal_s_a'].median():.2f} / "
            f"{g.loc[g['success_b'], 'time_to_goal_s_b'].median():.2f} | "
            f"{med:+.2f} [{lo:+.2f}, {hi:+.2f}] (n = {len(both)}) | "
            f"{int(g['aborts_a'].sum())} / {int(g['aborts_b'].sum())} | "
            f"{int(g['rf_failures_a'].sum())} / {int(g['rf_failures_b'].sum())} |"
        )


if __name__ == "__main__":
    main()
