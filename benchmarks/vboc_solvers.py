"""Compare NLP solvers / time grids on the same random VBOC problems (a benchmark, not a test).

    python benchmarks/vboc_solvers.py --problems 50            # uncompiled (CasADi's VM)
    python benchmarks/vboc_solvers.py --problems 50 --jit      # compiled, as dataset generation
    python benchmarks/vboc_solvers.py --variants ipopt fatrop  # a subset of the rows

Rows: the default grid (M = 25 x 40 ms, 2 RK4 substeps) solved by IPOPT and by fatrop
(the same NLP laid out stage-wise, ``ocp.solver: fatrop``), the 20 ms grid (M = 50 x
20 ms, the MPC's own step) by IPOPT, and CasADi's sqpmethod with the qrqp QP solver on
the default grid (3 problems only: minutes each).  The solvers take the problems in
turn (problem 1 by every solver, then problem 2, ...), so that a change in the load of a
shared machine falls on all of them alike.

Per row: the build (with ``--jit``: compiling the NLP's C, or loading it from the cache),
the median wall time per problem (all attempts), the success rate, the **labelled samples
per core-second** (labels / CPU seconds of this process over the solves, ``process_time``:
what one dataset worker yields per core), and the gamma agreement with the first row
(IPOPT on the default grid) on the problems both solved: the share within 1 % and the
largest relative difference.
"""

from __future__ import annotations

import argparse
import json
import time

import casadi as ca
import numpy as np

from vk.config import load_vboc
from vk.viability.vboc import VbocSolver, roll_pitch_range, sample_problem


class SqpSolver(VbocSolver):
    """The same NLP handed to CasADi's sqpmethod (exact Hessian, qrqp QPs)."""

    def __init__(self, platform, ocp):
        super().__init__(platform, ocp)
        nlp = self._nlp
        # Rebuild the NLP from the IPOPT one's expressions: same variables, parameters, objective, constraints.
        w, p = ca.MX.sym("w", nlp.size1_in(0)), ca.MX.sym("p", nlp.size1_in(1))
        f_g = nlp.oracle()
        f, g = f_g(w, p)[:2]
        opts = {"qpsol": "qrqp", "qpsol_options": {"print_iter": False, "error_on_fail": False}, "print_time": False}
        opts |= {"print_header": False, "print_iteration": False, "max_iter": 50, "tol_pr": 1e-6, "tol_du": 1e-6}
        self._nlp = ca.nlpsol("vboc_sqp", "sqpmethod", {"x": w, "p": p, "f": f, "g": g}, opts)


def solve_timed(solver, problem, key):
    """(wall s, CPU s, gamma or NaN) of one problem, all attempts."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        res = solver.solve(problem, key=key)
        gamma = res.gamma if res.success else np.nan
    except RuntimeError:
        gamma = np.nan
    return time.perf_counter() - t0, time.process_time() - c0, gamma


def agreement(gammas: np.ndarray, ref: np.ndarray, within: float = 0.01) -> dict:
    """Relative gamma difference against ``ref`` on the problems both solved."""
    both = np.isfinite(ref) & np.isfinite(gammas)
    if not both.any():
        return {"compared": 0, "within_1pct": None, "max_rel_diff": None, "median_ratio": None}
    rel = np.abs(gammas[both] - ref[both]) / np.maximum(np.abs(ref[both]), 1e-6)
    return {
        "compared": int(both.sum()),
        "within_1pct": float(np.mean(rel <= within)),
        "max_rel_diff": float(rel.max()),
        "median_ratio": float(np.median(gammas[both] / np.maximum(ref[both], 1e-12))),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", type=int, default=30)
    ap.add_argument("--config", default="quick")
    ap.add_argument("--jit", action="store_true", help="compiled NLPs (as in generation); the first build compiles")
    ap.add_argument("--variants", nargs="+", default=["ipopt", "fatrop", "ipopt-20ms", "sqp"])
    args = ap.parse_args()
    cfg = load_vboc(args.config)
    ocp = cfg.ocp.model_copy(update={"jit": args.jit})
    grid = f"{ocp.horizon} x {round(1e3 * ocp.dt)} ms"
    rp = roll_pitch_range(cfg.platform, cfg.sampling)
    problems = [
        sample_problem(np.random.default_rng([424242, i]), cfg.sampling, cfg.platform.safety_radius, rp)
        for i in range(args.problems)
    ]
    variants = {
        "ipopt": (f"ipopt {grid}", lambda: VbocSolver(cfg.platform, ocp.model_copy(update={"solver": "ipopt"}))),
        "fatrop": (f"fatrop {grid}", lambda: VbocSolver(cfg.platform, ocp.model_copy(update={"solver": "fatrop"}))),
        "ipopt-20ms": (
            "ipopt 50 x 20 ms",
            lambda: VbocSolver(
                cfg.platform, ocp.model_copy(update={"solver": "ipopt", "horizon": 50, "dt": 0.02, "substeps": 1})
            ),
        ),
        "sqp": (f"sqpmethod+qrqp {grid}", lambda: SqpSolver(cfg.platform, ocp.model_copy(update={"solver": "ipopt"}))),
    }
    chosen = [v for v in variants if v in args.variants]
    solvers, builds = {}, {}
    for v in chosen:
        t0 = time.perf_counter()
        solvers[v] = variants[v][1]()
        builds[v] = time.perf_counter() - t0
    n = {v: min(3, len(problems)) if v == "sqp" else len(problems) for v in chosen}  # sqpmethod: minutes each
    wall = {v: np.full(len(problems), np.nan) for v in chosen}
    cpu = {v: np.full(len(problems), np.nan) for v in chosen}
    gam = {v: np.full(len(problems), np.nan) for v in chosen}
    for k, pr in enumerate(problems):
        order = chosen[k % len(chosen) :] + chosen[: k % len(chosen)]  # who goes first rotates
        for v in order:
            if k < n[v]:
                wall[v][k], cpu[v][k], gam[v][k] = solve_timed(solvers[v], pr, (k,))
    ref = gam[chosen[0]]
    for v in chosen:
        labels = int(np.isfinite(gam[v]).sum())
        cpu_s = float(np.nansum(cpu[v]))
        row = {
            "variant": variants[v][0],
            "jit": args.jit,
            "compiled": getattr(solvers[v], "library", None) is not None,
            "build_s": round(builds[v], 2),
            "problems": n[v],
            "median_ms": round(1e3 * float(np.nanmedian(wall[v])), 1),
            "median_cpu_ms": round(1e3 * float(np.nanmedian(cpu[v])), 1),
            "success_rate": labels / n[v],
            "labelled_per_core_s": round(labels / cpu_s, 2) if cpu_s > 0 else None,
            "cpu_s": round(cpu_s, 2),
            "wall_s": round(float(np.nansum(wall[v])), 2),
        }
        row |= {f"vs_{chosen[0]}_{k}": x for k, x in agreement(gam[v], ref).items()}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
