"""The README's speed tables: ``vk bench mpc`` per horizon N and per QP backend (a benchmark, not a test).

    python benchmarks/mpc_table.py                       # N in 15 25 40 60, the default backend, with the peer
    python benchmarks/mpc_table.py --backends --horizons 25 60   # the QP backends side by side

Each row is one paper flight (MPC + safe abort, nominal plant), every step timed, IPOPT on every
10th step of the same flight (same state, box and warm start) and, when installed (``make
bench-peer``), acados' RTI replaying the same nominal steps.  Run it on an idle machine: the
numbers are wall times.  Prints markdown tables and writes the rows as JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from vk.config import load_mpc, load_scenario
from vk.service.bench import bench_mpc
from vk.service.models import load_kernel

BACKENDS = {
    "casadi-hpipm (CasADi's plugin, generic BLASFEO)": {"qp_solver": "casadi-hpipm"},
    "hpipm-ocp, generic BLASFEO (CasADi wheel's)": {"qp_solver": "hpipm-ocp", "hpipm_build": "casadi"},
    "hpipm-ocp, AVX2 BLASFEO": {"qp_solver": "hpipm-ocp", "hpipm_build": "avx2"},
}


def row(n: int, solver: dict, peer: bool) -> dict:
    scenario, cfg = load_scenario("paper"), load_mpc("paper")
    cfg = cfg.model_copy(update={"horizon": n, "solver": cfg.solver.model_copy(update=solver)})
    kernel = load_kernel(cfg.terminal.model)
    return bench_mpc(scenario, cfg, kernel, peer=peer)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[15, 25, 40, 60])
    ap.add_argument("--backends", action="store_true", help="compare the QP backends instead (no peer)")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--out", help="write the rows as JSON here")
    a = ap.parse_args(argv)
    rows = []
    if a.backends:
        print("| N | QP backend | median ms | p99 ms | QP median ms | IPM iterations |")
        print("|---|---|---|---|---|---|")
        for n in a.horizons:
            for name, solver in BACKENDS.items():
                r = row(n, solver, False)
                r["backend"] = name
                rows.append(r)
                b = r["breakdown_median_ms"]
                print(f"| {n} | {name} | {r['median_ms']:.2f} | {r['p99_ms']:.2f} | {b['qp']:.3f} | "
                      f"{r['qp_iterations_median']:.0f} |", flush=True)  # fmt: skip
    else:
        print(
            "| N | median ms | p99 ms | max ms | p99 / median | IPOPT median ms | speedup | acados median / p99 ms "
            "| vk / acados (median) | parts (box, lin, kernel, QP, line search, check, other) ms |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for n in a.horizons:
            r = row(n, {}, not a.no_peer)
            rows.append(r)
            b = r["breakdown_median_ms"]
            parts = ", ".join(f"{b.get(k, float('nan')):.3f}" for k in
                              ("box", "linearize", "kernel", "qp", "line_search", "check", "other"))  # fmt: skip
            peer = (f"{r['peer_median_ms']:.2f} / {r['peer_p99_ms']:.2f}", f"{r['peer_ratio']:.2f}") \
                if "peer_median_ms" in r else ("-", "-")  # fmt: skip
            print(f"| {n} | {r['median_ms']:.2f} | {r['p99_ms']:.2f} | {r['max_ms']:.2f} | {r['p99_over_median']:.1f} "
                  f"| {r['baseline_median_ms']:.0f} | {r['speedup']:.0f}x | {peer[0]} | {peer[1]} | {parts} |",
                  flush=True)  # fmt: skip
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(rows, fh, indent=2, default=lambda o: None if isinstance(o, float) and np.isnan(o) else str(o))
    return 0


if __name__ == "__main__":
    sys.exit(main())
