"""Benchmarks (speed) and quality measurements; not tests.  ``vk bench`` (:mod:`vk.cli.bench`) prints them.

* :func:`bench_box`, :func:`box_quality`: the greedy box's time per call on scenes of 3, 30 and 300 obstacles
  and, on random cluttered scenes, how often each method leaves a free start outside its eroded box or returns
  a box with a face that could still grow;
* :func:`bench_vboc`: labelled VBOC samples per second with 1, 2, ... Ray workers;
* :func:`bench_kernel`: the kernel's value and Jacobian time per call;
* :func:`bench_mpc`: the MPC step time on a closed-loop flight, against IPOPT (and the acados peer) on the same
  steps.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

import numpy as np

from vk.config.eval import EvalConfig
from vk.config.override import override
from vk.config.platform import PlatformConfig
from vk.geometry.boxes import Box, ObstacleSet
from vk.geometry.shrinking import greedy_box

__all__ = [
    "bench_box",
    "bench_kernel",
    "bench_mpc",
    "bench_study",
    "bench_vboc",
    "box_quality",
    "can_grow",
    "free_position",
    "random_scene",
]


def random_scene(
    rng: np.random.Generator, n: int, extent: float = 5.0, size: tuple[float, float] = (0.2, 2.0)
) -> ObstacleSet:
    """``n`` random boxes with centres uniform in [-extent, extent]^3 and sides uniform in ``size``."""
    c = rng.uniform(-extent, extent, (n, 3))
    s = rng.uniform(*size, (n, 3))
    return ObstacleSet(c - s / 2, c + s / 2)


def free_position(rng: np.random.Generator, obstacles: ObstacleSet, extent: float = 3.0) -> np.ndarray:
    """A uniform random position in [-extent, extent]^3 outside every obstacle."""
    while True:
        p = rng.uniform(-extent, extent, 3)
        if not obstacles.containing(p).any():
            return p


def can_grow(box: Box, initial: Box, obstacles: ObstacleSet, step: float = 0.01) -> list[int]:
    """Faces (indices in b order) that can move outward by ``step`` inside ``initial`` without overlap."""
    out = []
    for p in range(6):
        lo, hi = box.lo.copy(), box.hi.copy()
        a = p // 2
        if p % 2:
            hi[a] += step
        else:
            lo[a] -= step
        grown = Box(lo, hi)
        if initial.contains_box(grown) and not obstacles.overlapping(grown).any():
            out.append(p)
    return out


def bench_box(r: float, sizes: Sequence[int] = (3, 30, 300), calls: int = 200, seed: int = 0) -> list[dict]:
    """Median / p90 time per greedy_box call (microseconds) on random scenes of each size, safety radius ``r``.

    Two scene families: ``sparse`` keeps the obstacle density constant (the
    scene's extent grows with n^(1/3) from 3 obstacles in a 4 m cube, so few
    obstacles reach the initial box), ``dense`` packs all n obstacles (sides
    0.1-0.6 m) into the 6 m cube around p0, so most of them overlap it.
    One random free p0 per call.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for family in ("sparse", "dense"):
        for n in sizes:
            extent = 2.0 * (n / 3) ** (1 / 3) if family == "sparse" else 3.0
            size = (0.2, 2.0) if family == "sparse" else (0.1, 0.6)
            scenes = []
            for _ in range(calls):
                obs = random_scene(rng, n, extent=extent, size=size)
                scenes.append((obs, free_position(rng, obs, extent=min(extent, 1.0))))
            overlapping = [int(obs.overlapping(Box.around(p0, 2.0)).sum()) for obs, p0 in scenes]
            for method in ("robust", "paper"):
                times, moves = [], []
                for obs, p0 in scenes:
                    t0 = time.perf_counter()
                    g = greedy_box(p0, obs, 2.0, r, method)
                    times.append(time.perf_counter() - t0)
                    moves.append(len(g.moves))
                t = np.array(times) * 1e6
                rows.append(
                    {
                        "family": family,
                        "obstacles": n,
                        "method": method,
                        "calls": calls,
                        "median_us": float(np.median(t)),
                        "p90_us": float(np.percentile(t, 90)),
                        "mean_overlapping_initial_box": float(np.mean(overlapping)),
                        "mean_moves": float(np.mean(moves)),
                    }
                )
    return rows


def box_quality(r: float, scenes: int = 2000, n: int = 30, extent: float = 4.0, seed: int = 1) -> list[dict]:
    """Rates of the paper's two weaknesses, per method, on random cluttered scenes, safety radius ``r``.

    ``core_lost``: among starts whose cube p0 +- r is free (so a box containing
    p0 in its eroded form exists), the share of boxes whose eroded form misses p0.
    ``not_tight``: the share of boxes with a face that could still move out 1 cm.
    """
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(scenes):
        obs = random_scene(rng, n, extent=extent)
        p0 = free_position(rng, obs, extent=3.0)
        core = Box.around(p0, r)
        cases.append((obs, p0, not obs.overlapping(core).any()))
    rows = []
    for method in ("paper", "robust"):
        lost = loose = free = 0
        for obs, p0, core_free in cases:
            g = greedy_box(p0, obs, 2.0, r, method)
            if core_free:
                free += 1
                eroded = g.eroded(r)
                lost += eroded.is_empty or not eroded.contains(p0)
            loose += bool(can_grow(g.box, g.initial, obs))
        rows.append(
            {
                "method": method,
                "scenes": scenes,
                "obstacles": n,
                "free_core_scenes": free,
                "core_lost_rate": lost / max(free, 1),
                "not_tight_rate": loose / scenes,
            }
        )
    return rows


def bench_vboc(
    config: str = "quick", problems: int = 400, workers: Sequence[int] = (1, 2), root: str | None = None
) -> dict:
    """Labelled VBOC samples per second with 1, 2, ... Ray workers, and the speed-up.

    Each worker count generates a fresh dataset of ``problems`` problems (the
    config's OCP and sampling, seed varied per run) in a temporary folder.
    ``labelled_per_s`` excludes the one-off solver build (JIT compile) per worker, not the Ray
    workers' start (seconds, a large share of a short run's wall time); ``labelled_per_solve_s`` is
    labels over the seconds inside the solver calls (one thread each: labels per core-second), and
    ``solve_s``, ``mean_iterations`` and ``median_solve_ms`` (over every row, retries summed) say where
    that time goes.
    """
    import tempfile

    from vk.config import load_vboc
    from vk.service.datasets import load_dataset
    from vk.service.generate import generate
    from vk.service.pool import ensure_ray

    base = load_vboc(config)
    ensure_ray(num_cpus=max(workers))
    rows = []
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        for w in workers:
            shard = max(1, problems // (4 * w))
            cfg = override(
                base, {"problems": problems, "shard_size": shard, "workers": w, "root": tmp, "seed": 1000 + w}
            )
            t0 = time.perf_counter()
            m = generate(cfg, progress=lambda _m: None)
            wall = time.perf_counter() - t0
            build = float(np.mean(m.get("solver_build_seconds") or [0.0]))
            labelled = m["totals"]["labelled"]
            table = load_dataset(m["path"], labelled_only=False)
            rows.append(
                {
                    "workers": w,
                    "problems": problems,
                    "labelled": labelled,
                    "success_rate": m["totals"]["success_rate"],
                    "wall_s": wall,
                    "build_s": build,
                    "labelled_per_s": labelled / max(wall - build, 1e-9),
                    "labelled_per_solve_s": m["totals"]["labelled_per_solve_second"],
                    "solve_s": m["totals"]["solve_seconds"],
                    "mean_iterations": float(table["iterations"].mean()),
                    "median_solve_ms": 1e3 * float(table["solve_time_s"].median()),
                }
            )
    one = next((r for r in rows if r["workers"] == 1), None)
    for r in rows:
        r["speedup"] = r["labelled_per_s"] / one["labelled_per_s"] if one else None
        r["labelled_per_s_per_worker"] = r["labelled_per_s"] / r["workers"]
    return {"config": config, "horizon": base.ocp.horizon, "dt": base.ocp.dt, "rows": rows}


def bench_kernel(kernel, platform: PlatformConfig, calls: int = 2000, seed: int = 0) -> dict:
    """Time per call of phi and its input Jacobian at single points (the MPC's terminal use), at states sampled
    for ``platform`` (its tilt range; the kernel's own safety radius r, else the platform's)."""
    import casadi as ca

    from vk.config import VbocSamplingConfig
    from vk.viability.vboc import roll_pitch_range, sample_problem

    rng = np.random.default_rng(seed)
    sampling = VbocSamplingConfig()
    r, tilt = kernel.features.get("r", platform.safety_radius), roll_pitch_range(platform, sampling)
    X = np.array([sample_problem(rng, sampling, r, tilt).vector for _ in range(max(calls, 1))])
    x = ca.MX.sym("x", 15)
    f_explicit = kernel.casadi(explicit_jacobian=True)
    f_ad = kernel.casadi(explicit_jacobian=False)
    f_numpy = kernel.casadi_callback()
    # the kernel composed with an expression of the input, as in the MPC's terminal constraint
    jac_explicit = ca.Function("J", [x], [ca.jacobian(f_explicit(x + 0.0), x)])
    jac_ad = ca.Function("J", [x], [ca.jacobian(f_ad(x + 0.0), x)])
    jac_numpy = ca.Function("J", [x], [ca.jacobian(f_numpy(x + 0.0), x)])
    cases = {
        "numpy value": lambda v: kernel(v),
        "numpy value + gradient": lambda v: kernel.value_and_grad(v),
        "casadi callback (numpy) value": lambda v: f_numpy(v),
        "casadi callback (numpy) jacobian": lambda v: jac_numpy(v),
        "casadi graph value": lambda v: f_explicit(v),
        "casadi graph jacobian (hand-written reverse)": lambda v: jac_explicit(v),
        "casadi graph jacobian (casadi AD)": lambda v: jac_ad(v),
    }
    out = {}
    for name, fn in cases.items():
        n = calls if "graph" not in name else max(1, calls // 4)
        for v in X[:20]:
            fn(v)
        times = []
        for v in X[:n]:
            t0 = time.perf_counter()
            fn(v)
            times.append(time.perf_counter() - t0)
        t = np.array(times) * 1e6
        out[name] = {"median": float(np.median(t)), "p99": float(np.quantile(t, 0.99)), "calls": n}
    return {"architecture": kernel.arch.model_dump(), "n_params": kernel.n_params, "per_call_us": out}


def bench_mpc(
    scenario, cfg, kernel=None, baseline_every: int = 10, baseline_max_iter: int = 500, peer: bool = False
) -> dict:
    """Time every MPC step of the scenario's closed-loop flight, against IPOPT on the same steps.

    The flight is the real one (MPC + safe abort, nominal plant; the controller of
    :func:`vk.service.controller.build_controller`, flown without its route, delay or real-time layers).  At every
    ``baseline_every``-th step the full NLP of the same OCP (same state, same box, warm-started
    from the same shifted plan) is solved by IPOPT with an exact Hessian, after the flight (nothing else runs
    between two MPC steps, as on a vehicle); ``speedup`` is the
    IPOPT median over the real-time median.  The cold start (many SQP iterations from hover)
    runs before the loop, as before take-off, and is reported apart as ``prepare_ms``.  Each step is a split
    real-time iteration (:meth:`vk.control.mpc.MpcController.prepare_next`): ``feedback_median_ms`` /
    ``feedback_p99_ms`` are the wait from the measured state to the input, ``preparation_median_ms`` the part
    run between samples; ``median_ms`` and the breakdown are of the whole step.
    With ``peer`` and the acados peer installed (``make bench-peer``, :mod:`vk.service.peer`),
    acados' RTI replays the same nominal feasible steps (state, box; its own shifted warm start):
    ``peer_median_ms``, ``peer_p99_ms``, ``peer_ratio`` (vk median / peer median on those steps).
    The scene is the scenario's (``vk bench mpc --scenario``): with moving obstacles (``paper-moving``, docs/moving.md)
    each step gets them where they are then, and the box is computed among their sweep over the window
    (``moving_obstacles``, ``window_s`` in the report); the step time includes the sweep.
    """
    from vk.config import PlantConfig
    from vk.control.ocp import IpoptReference
    from vk.service.controller import build_controller
    from vk.service.peer import PeerStep
    from vk.simulation.loop import StepRecord, fly
    from vk.simulation.plant import Plant

    controller = build_controller(cfg, scenario.platform, scenario.box, np.array(scenario.target), kernel)
    mpc = controller.mpc
    ref = IpoptReference(mpc.problem, tol=1e-6, max_iter=baseline_max_iter)
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    x0 = np.zeros(12)
    x0[:3] = scenario.start
    plant = Plant(scenario.platform, PlantConfig(), cfg.ts, x0)
    steps = round(scenario.duration / cfg.ts)
    ms, phases, base, modes, qp_iters, feedback, preparation = [], [], [], [], [], [], []
    guess: list[np.ndarray] = []
    warm: list[np.ndarray] = []
    peer_steps: list = []
    baseline_steps: list = []

    def before_step(k: int, x: np.ndarray, _controller) -> None:
        if peer:
            warm[:] = [mpc.warm_start(x)]  # for the peer: the warm start vk's step starts from
        if k and k % baseline_every == 0:
            guess[:] = [mpc.warm_start(x)]  # the warm start the step will use

    def on_step(k: int, rec: StepRecord) -> None:
        info = rec.info
        modes.append(info.mode)
        if info.mode in ("nominal", "backup"):
            ms.append(info.solve_ms)
            parts = dict(info.timings)
            fb, prep = parts.pop("feedback_ms", info.solve_ms), parts.pop("preparation_ms", 0.0)
            feedback.append(fb)
            preparation.append(prep)
            parts["other"] = max(info.solve_ms - sum(parts.values()), 0.0)  # glue, warm start, bounds, plan
            phases.append(parts)
            q = getattr(mpc.solver, "_ocp", None)
            if q is not None:
                qp_iters.append(int(q.out[1]))
        if peer and info.mode == "nominal" and info.verdict == "feasible" and info.box is not None:
            box = info.box
            peer_steps.append(
                PeerStep(rec.x, box.lo, box.hi, warm[0], rec.u / mpc.u_max, info.solve_ms, dict(info.timings))
            )
        if k and k % baseline_every == 0 and info.box is not None:
            baseline_steps.append((rec.x.copy(), info.box, guess[0]))

    episode = fly(controller.abort, plant, obstacles, steps, radius=scenario.platform.safety_radius,
                  before_step=before_step, on_step=on_step)  # fmt: skip
    # IPOPT after the flight, on the recorded steps (state, box, warm start): solved in between, each of its
    # solves left the caches cold for the next two or three MPC steps (the median step 0.71 -> 0.87 ms at N = 60)
    for x, box, w in baseline_steps:
        sol = ref.solve(x, box, w)
        base.append((sol.solve_ms, sol.success))
    prepare_ms, base_ok = episode.prepare_ms, sum(ok for _, ok in base)
    ms_a, base_a = np.array(ms), np.array([t for t, _ in base])
    breakdown = {key: float(np.median([p.get(key, 0.0) for p in phases])) for key in phases[0]} if phases else {}
    med = float(np.median(ms_a))
    peer_part = _peer_part(peer_steps, mpc, cfg) if peer else {}
    return {
        "scenario": scenario.name,
        "moving_obstacles": int(sum(bool(getattr(o, "moving", False)) for o in scenario.obstacles)),
        "window_s": cfg.window_s if obstacles.moving else None,
        "terminal": cfg.terminal.kind,
        "kernel": None if kernel is None else kernel.meta.get("name"),
        "steps": len(ms_a),
        "median_ms": med,
        "mean_ms": float(ms_a.mean()),
        "p99_ms": float(np.percentile(ms_a, 99)),
        "max_ms": float(ms_a.max()),
        "min_ms": float(ms_a.min()),
        "prepare_ms": prepare_ms,
        "breakdown_median_ms": breakdown,
        "p99_over_median": float(np.percentile(ms_a, 99)) / med,
        # the split real-time iteration: what the vehicle waits for after the state is measured (feedback), and
        # what runs between samples (preparation); median_ms etc. are of the whole step (the two together)
        "feedback_median_ms": float(np.median(feedback)),
        "feedback_p99_ms": float(np.percentile(feedback, 99)),
        "preparation_median_ms": float(np.median(preparation)),
        "horizon": cfg.horizon,
        "qp_solver": mpc.solver.qp_solver,
        "hpipm_build": mpc.solver.hpipm_build,
        "qp_iterations_median": float(np.median(qp_iters)) if qp_iters else float("nan"),
        "qp_iterations_max": int(max(qp_iters)) if qp_iters else None,
        "baseline": "IPOPT, exact Hessian, same OCP, warm-started",
        "baseline_steps": len(base_a),
        "baseline_converged": int(base_ok),
        "baseline_median_ms": float(np.median(base_a)) if base_a.size else float("nan"),
        "baseline_max_ms": float(base_a.max()) if base_a.size else float("nan"),
        "speedup": float(np.median(base_a) / med) if base_a.size else float("nan"),
        "final_position_error_m": float(np.linalg.norm(episode.final_state[:3] - np.array(scenario.target[:3]))),
        "abort_triggered": "abort" in modes,
        **peer_part,
    }


def _peer_part(steps: list, mpc, cfg) -> dict:
    """The acados peer's numbers on the same steps for :func:`bench_mpc` (or why there are none).

    Two ratios: ``peer_ratio``, the whole step (vk's median over the peer's median wall time,
    Python glue included), and ``peer_solver_ratio``, like for like: vk's solver work (its step
    less what the peer is not given: the box, the line search and the rollout check, from the
    step's ``timings``) over acados' own ``time_tot`` median.  With vk's split iteration
    (``feedback_ms`` in the timings), ``peer_feedback_ratio`` compares the feedback phases.
    """
    from vk.service.peer import NOT_INSTALLED, PeerError, peer_python, run_peer

    if peer_python() is None:
        print(f"vk: the acados peer is {NOT_INSTALLED}; skipping it", file=sys.stderr)
        return {"peer": NOT_INSTALLED}
    try:
        rep = run_peer(steps, mpc.problem, terminal_upper=cfg.terminal.upper, qp_max_iter=cfg.solver.qp_max_iter)
    except PeerError as exc:
        print(f"vk: {exc}", file=sys.stderr)
        return {"peer": f"failed: {str(exc).splitlines()[0]}"}
    if rep is None:
        return {"peer": NOT_INSTALLED}
    used = steps[: rep["steps"]]
    vk_ms = np.array([s.vk_ms for s in used], float)
    vk_med, vk_p99 = float(np.median(vk_ms)), float(np.percentile(vk_ms, 99))
    # vk's solver work: the step less the box, the line search and the rollout check (the peer gets its box
    # from the export and does neither); nan where a step carries no timings
    not_given = ("box", "line_search", "check")
    work = np.array(
        [s.vk_ms - sum(s.timings.get(k, 0.0) for k in not_given) if s.timings else np.nan for s in used], float
    )
    vk_work = float(np.median(work)) if work.size and np.all(np.isfinite(work)) else float("nan")
    fb = np.array([s.timings.get("feedback_ms", np.nan) if s.timings else np.nan for s in used], float)
    vk_fb = float(np.median(fb)) if fb.size and np.all(np.isfinite(fb)) else float("nan")
    st = rep.get("settings", {})
    tot_med = rep.get("time_tot_median_ms", rep["solver_stats_ms"]["median"])
    return {
        "peer": rep["peer"] + f", HPIPM partial condensing N_cond = {rep['qp_solver_cond_N']}, "
        f"QP warm start {rep.get('qp_solver_warm_start', 0)}",
        "peer_settings": st,
        "peer_sweep": rep.get("sweep", []),
        "peer_cond_N": rep["qp_solver_cond_N"],
        "peer_warm_start": rep.get("qp_solver_warm_start", 0),
        "peer_steps": rep["steps"],
        "peer_vk_median_ms": vk_med,
        "peer_vk_p99_ms": vk_p99,
        "peer_vk_solver_median_ms": vk_work,
        "peer_vk_feedback_median_ms": vk_fb,
        "peer_median_ms": rep["median_ms"],
        "peer_p99_ms": rep["p99_ms"],
        "peer_max_ms": rep["max_ms"],
        "peer_time_tot_median_ms": tot_med,
        "peer_time_tot_p99_ms": rep.get("time_tot_p99_ms", rep["solver_stats_ms"]["p99"]),
        "peer_time_lin_median_ms": rep.get("time_lin_median_ms", rep["solver_lin_median_ms"]),
        "peer_time_qp_median_ms": rep.get("time_qp_median_ms", rep["solver_qp_median_ms"]),
        "peer_time_sim_median_ms": rep.get("time_sim_median_ms", float("nan")),
        "peer_preparation_median_ms": rep.get("preparation_median_ms", float("nan")),
        "peer_feedback_median_ms": rep.get("feedback_median_ms", float("nan")),
        "peer_feedback_p99_ms": rep.get("feedback_p99_ms", float("nan")),
        "peer_solver_median_ms": rep["solver_stats_ms"]["median"],
        "peer_solver_p99_ms": rep["solver_stats_ms"]["p99"],
        "peer_solver_lin_median_ms": rep["solver_lin_median_ms"],
        "peer_solver_qp_median_ms": rep["solver_qp_median_ms"],
        "peer_qp_iterations_median": rep["qp_iterations_median"],
        "peer_ratio": vk_med / rep["median_ms"],
        "peer_p99_ratio": vk_p99 / rep["p99_ms"],
        "peer_solver_ratio": vk_work / tot_med,
        "peer_feedback_ratio": vk_fb / rep.get("feedback_median_ms", float("nan")),
        "peer_u0_abs_diff_median": rep["u0_abs_diff_median"],
        "peer_u0_abs_diff_max": rep["u0_abs_diff_max"],
        "peer_status_counts": rep["status_counts"],
        "peer_build_s": rep["build_s"],
    }


def bench_study(cfg: EvalConfig, progress=print) -> dict:
    """The MPC step time per (terminal, N) of an evaluation, for its report: ``vk bench mpc`` (the paper's
    flight, MPC + safe abort, nominal plant, no IPOPT baseline) with the evaluation's MPC preset at each of
    its horizons (the MPC config's N without ``horizons``), for every terminal kind its variants use."""
    import os
    import time

    from vk.config import load_mpc, load_scenario
    from vk.control.terminal import uses_kernel
    from vk.service.flight import with_terminal
    from vk.service.models import load_kernel
    from vk.service.provenance import code_version

    scenario = load_scenario("paper")
    base = load_mpc(cfg.mpc)
    terminals = list(dict.fromkeys(v.terminal for v in cfg.variants))
    kernel = load_kernel(cfg.model, cfg.mlflow.tracking_uri) if any(map(uses_kernel, terminals)) else None
    rows = []
    load = os.getloadavg()[0]
    for n in cfg.horizons or (base.horizon,):
        for terminal in terminals:
            mpc = override(with_terminal(base, terminal), {"horizon": n})
            t0 = time.perf_counter()
            r = bench_mpc(scenario, mpc, kernel if uses_kernel(terminal) else None, baseline_every=10**9)
            keep = ("steps", "median_ms", "mean_ms", "p99_ms", "max_ms", "min_ms", "prepare_ms", "abort_triggered")
            rows.append({"terminal": terminal, "horizon": n, **{k: r.get(k) for k in keep}})
            progress(f"[bench] {terminal} N = {n}: median {r['median_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms "
                     f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return {
        "what": "vk bench mpc: MPC step time (nominal and backup steps) on the paper flight, per terminal and N",
        "scenario": scenario.name,
        "mpc": cfg.mpc,
        "rows": rows,
        "cpus": os.cpu_count(),
        "load_average_1min_before": load,
        "load_average_1min_after": os.getloadavg()[0],
        "code_version": code_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
