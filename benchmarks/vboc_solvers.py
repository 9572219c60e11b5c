"""Compare NLP solvers / time grids on the same random VBOC problems (a benchmark, not a test).

    python benchmarks/vboc_solvers.py --problems 30

Rows: the default (IPOPT, M = 25 x 40 ms, 2 RK4 substeps), the 20 ms grid
(M = 50 x 20 ms, the MPC's own step), and CasADi's sqpmethod with the qrqp QP
solver on the default grid.  Reports median solve time, success rate and the
gamma ratio against the default on the problems both solved.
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


def run(solver, problems):
    times, gammas = [], []
    for k, pr in enumerate(problems):
        t0 = time.perf_counter()
        try:
            res = solver.solve(pr, key=(k,))
            ok, gamma = res.success, res.gamma
        except RuntimeError:
            ok, gamma = False, float("nan")
        times.append(time.perf_counter() - t0)
        gammas.append(gamma if ok else np.nan)
    return np.array(times), np.array(gammas)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", type=int, default=30)
    ap.add_argument("--config", default="quick")
    ap.add_argument("--jit", action="store_true", help="JIT-compile (as in generation); slower to build")
    args = ap.parse_args()
    cfg = load_vboc(args.config)
    ocp = cfg.ocp.model_copy(update={"jit": args.jit})
    rp = roll_pitch_range(cfg.platform, cfg.sampling)
    problems = [
        sample_problem(np.random.default_rng([424242, i]), cfg.sampling, cfg.platform.safety_radius, rp)
        for i in range(args.problems)
    ]
    variants = {
        "ipopt 25 x 40 ms (default)": lambda: VbocSolver(cfg.platform, ocp),
        "ipopt 50 x 20 ms": lambda: VbocSolver(
            cfg.platform, ocp.model_copy(update={"horizon": 50, "dt": 0.02, "substeps": 1})
        ),
        "sqpmethod+qrqp 25 x 40 ms": lambda: SqpSolver(cfg.platform, ocp),
    }
    ref = None
    rows = []
    for name, build in variants.items():
        t0 = time.perf_counter()
        solver = build()
        build_s = time.perf_counter() - t0
        subset = problems[:3] if name.startswith("sqp") else problems  # sqpmethod takes minutes per problem
        times, gammas = run(solver, subset)
        gammas = np.concatenate([gammas, np.full(len(problems) - len(subset), np.nan)])
        if ref is None:
            ref = gammas
        both = np.isfinite(ref) & np.isfinite(gammas)
        ratio = gammas[both] / ref[both]
        rows.append(
            {
                "variant": name,
                "build_s": round(build_s, 2),
                "median_ms": round(1e3 * float(np.median(times)), 1),
                "solved": f"{int(np.isfinite(gammas).sum())}/{len(subset)}",
                "gamma_ratio_median": float(np.median(ratio)) if ratio.size else None,
                "gamma_ratio_min": float(ratio.min()) if ratio.size else None,
                "gamma_ratio_max": float(ratio.max()) if ratio.size else None,
            }
        )
        print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    main()
