"""The README's claims tables from an evaluation folder with a speed axis (``vk evaluate --config claims``).

    python benchmarks/claims_table.py results/eval/claims-<hash> [more folders...]

Prints, as Markdown: the targets with their verdicts (:func:`vk.service.claims.claims_checks`) and one row
per (N, v, variant) with collisions, success, achieved speeds, median time to goal and J / J* with their
95 % intervals, terminal-active share, aborts, rf failures and resumes.  Several folders (e.g. a study run
in parts) are read as one table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from vk.service.claims import claims_checks, claims_table


def _ci(x, fmt: str = ".2f") -> str:
    lo, hi = x
    return "–" if not np.isfinite(lo) else f"[{lo:{fmt}}, {hi:{fmt}}]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", help="evaluation folders (with episodes.parquet)")
    args = ap.parse_args(argv)
    frames = []
    for f in args.folders:
        path = Path(f) / "episodes.parquet"
        if not path.is_file():
            print(f"{path}: no such file (run the evaluation first)", file=sys.stderr)
            return 2
        frames.append(pd.read_parquet(path))
    episodes = pd.concat(frames).drop_duplicates("episode_id")
    table = claims_table(episodes)
    print("| target | measured | verdict |\n|---|---|---|")
    for c in claims_checks(table, episodes=episodes):
        print(f"| {c['target']} | {c['result']} | {({True: 'met', False: '**not met**', None: 'n/a'})[c['met']]} |")
    print()
    print("| N | v [m/s] | variant | n | collisions | success | mean / max speed [m/s] | time to goal [s] "
          "| J / J* | terminal active | aborts | rf failures | resumes |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in table.sort_values(["horizon", "speed", "variant"]).itertuples():
        print(f"| {r.horizon} | {r.speed:g} | {r.variant} | {r.n} | {r.collisions} | {100 * r.success_rate:.0f} % "
              f"| {r.speed_mean_ms:.2f} / {r.speed_max_ms:.2f} | {r.time_to_goal_s:.2f} {_ci(r.time_to_goal_ci)} "
              f"| {r.cost_ratio:.2f} {_ci(r.cost_ratio_ci)} | {r.terminal_active_share:.2f} | {r.aborts} "
              f"| {r.rf_failures} | {r.resumes} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
