"""``vk bench box | vboc | kernel | mpc``: the benchmarks of :mod:`vk.service.bench`, printed (or as JSON).

``vk bench box`` prints the median time per greedy-box call for scenes
of 3, 30 and 300 obstacles, and, on random cluttered scenes, how often each
method leaves a free start outside its eroded box or returns a box with a face
that could still grow (with the safety radius r of the ``--scenario``'s platform).
"""

from __future__ import annotations

import argparse
import json

from vk.cli.common import (
    _count,
    _count0,
    _presets,
    command,
    flight_configs,
    flight_options,
    json_option,
    model_options,
    set_option,
)
from vk.control.terminal import uses_kernel
from vk.service.bench import bench_box, bench_kernel, bench_mpc, bench_vboc, box_quality

__all__ = ["add_parser"]


# --- the command group: ``vk bench box | vboc | kernel | mpc`` -------------------------------------------


def _cmd_bench_box(args: argparse.Namespace) -> int:
    from vk.config import load_scenario

    r = load_scenario(args.scenario).platform.safety_radius
    rows = bench_box(r, args.sizes, calls=args.calls, seed=args.seed)
    quality = box_quality(r, scenes=args.scenes, seed=args.seed) if args.scenes else []
    if args.json:
        print(json.dumps({"timing": rows, "quality": quality}, indent=2))
        return 0
    print(
        f"{'scene':>6} {'obstacles':>9} {'method':>7} {'median us':>10} {'p90 us':>8} {'overlap B0':>10} {'moves':>6}"
    )
    for r in rows:
        print(
            f"{r['family']:>6} {r['obstacles']:>9} {r['method']:>7} {r['median_us']:>10.1f} {r['p90_us']:>8.1f} "
            f"{r['mean_overlapping_initial_box']:>10.1f} {r['mean_moves']:>6.1f}"
        )
    for q in quality:
        print(
            f"{q['method']:>7}: start outside eroded box though a box exists {100 * q['core_lost_rate']:.1f} % "
            f"of {q['free_core_scenes']}; box not tight {100 * q['not_tight_rate']:.1f} % of {q['scenes']}"
        )
    return 0


def _cmd_bench_vboc(args: argparse.Namespace) -> int:
    report = bench_vboc(args.config, args.problems, args.workers)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"VBOC ({args.config}: M = {report['horizon']}, dt = {report['dt']} s), {args.problems} problems per run")
    print(
        f"{'workers':>7} {'labelled/s':>10} {'per worker':>10} {'speed-up':>8} {'success':>8} "
        f"{'wall s':>7} {'build s':>7}"
    )
    for r in report["rows"]:
        print(
            f"{r['workers']:>7} {r['labelled_per_s']:>10.2f} {r['labelled_per_s_per_worker']:>10.2f} "
            f"{r['speedup']:>8.2f} {100 * r['success_rate']:>7.1f}% {r['wall_s']:>7.1f} {r['build_s']:>7.1f}"
        )
    return 0


def _cmd_bench_kernel(args: argparse.Namespace) -> int:
    from vk.config import load_scenario
    from vk.service.models import load_kernel

    platform = load_scenario(args.scenario).platform
    report = bench_kernel(load_kernel(args.model, args.tracking_uri), platform, calls=args.calls)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for name, row in report["per_call_us"].items():
            print(f"{name:<40} median {row['median']:8.1f} us   p99 {row['p99']:8.1f} us")
    return 0


def _cmd_bench_mpc(args: argparse.Namespace) -> int:
    from vk.service.models import load_kernel

    scenario, cfg, _ = flight_configs(args, plant=False)
    kernel = load_kernel(cfg.terminal.model, args.tracking_uri) if uses_kernel(cfg.terminal.kind) else None
    report = bench_mpc(scenario, cfg, kernel, baseline_every=args.baseline_every, peer=args.peer)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(
            f"MPC step over {report['steps']} steps: median {report['median_ms']:.2f} ms, p99 {report['p99_ms']:.2f}, "
            f"max {report['max_ms']:.2f}; IPOPT on {report['baseline_steps']} of the same steps: median "
            f"{report['baseline_median_ms']:.1f} ms -> speedup {report['speedup']:.0f}x"
        )
        if report.get("moving_obstacles"):
            print(f"scenario {report['scenario']}: {report['moving_obstacles']} moving obstacle(s), the box among "
                  f"their sweep over {report['window_s']:.2f} s (docs/moving.md)")  # fmt: skip
        print(
            f"N = {report['horizon']}, QP: {report['qp_solver']} on the {report['hpipm_build']} HPIPM build, "
            f"interior-point iterations median {report['qp_iterations_median']:.0f}, max {report['qp_iterations_max']}"
        )
        print("median per part (ms): " + ", ".join(f"{k} {v:.3f}" for k, v in report["breakdown_median_ms"].items()))
        print(
            f"split real-time iteration: feedback median {report['feedback_median_ms']:.3f} ms, p99 "
            f"{report['feedback_p99_ms']:.3f}; preparation median {report['preparation_median_ms']:.3f}"
        )
        if "peer_median_ms" in report:
            print(_peer_lines(report))
        else:
            print(f"acados peer: {report.get('peer', 'not run (--no-peer)')}")
    return 0


def _faster(ratio: float) -> str:
    """vk / acados as words: "vk 1.40x faster" or "acados 1.20x faster"."""
    if not ratio == ratio:  # nan
        return "n/a"
    return f"vk {1 / ratio:.2f}x faster" if ratio <= 1 else f"acados {ratio:.2f}x faster"


def _peer_lines(r: dict) -> str:
    """The peer's two ratios (whole step, like for like), its feedback and the setting that gave them."""
    st = r.get("peer_settings", {})
    return "\n".join(
        [
            f"acados peer on {r['peer_steps']} of the same steps ({r['peer']}):",
            f"  whole step: acados {r['peer_median_ms']:.3f} ms wall (its Python glue included) vs vk "
            f"{r['peer_vk_median_ms']:.3f} -> {_faster(r['peer_ratio'])} (p99 {_faster(r['peer_p99_ratio'])})",
            f"  like for like: acados time_tot {r['peer_time_tot_median_ms']:.3f} ms vs vk's solver work "
            f"{r['peer_vk_solver_median_ms']:.3f} (its step less box, line search, check) -> "
            f"{_faster(r['peer_solver_ratio'])}",
            f"  feedback: acados rti_phase 2 {r['peer_feedback_median_ms']:.3f} ms vs vk "
            f"{r['peer_vk_feedback_median_ms']:.3f} -> {_faster(r['peer_feedback_ratio'])}",
            f"  first input vs vk: max |du| {r['peer_u0_abs_diff_max']:.1e} (u / u_max); settings: "
            + ", ".join(f"{k} {st[k]}" for k in ("nlp_solver", "qp_solver", "hpipm_mode", "integrator") if k in st),
        ]
    )


def add_parser(sub) -> None:
    bench = sub.add_parser("bench", help="benchmarks (speed, not tests)")
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    bb = command(bsub, "box", _cmd_bench_box, "greedy box time per call and quality on random scenes")
    bb.add_argument("--sizes", type=_count, nargs="+", default=[3, 30, 300], help="obstacle counts (default 3 30 300)")
    bb.add_argument("--calls", type=_count, default=500, help="timed calls per size (default 500)")
    bb.add_argument("--scenes", type=_count0, default=2000, help="random scenes for the quality comparison (0: skip)")
    bb.add_argument("--seed", type=_count0, default=0, help="random seed (default 0)")
    bb.add_argument("--scenario", default="paper", help="the platform's scenario (its safety radius r); "
                    + _presets("scenario", "paper"))  # fmt: skip
    json_option(bb)
    bv = command(bsub, "vboc", _cmd_bench_vboc, "labelled VBOC samples per second with 1 and 2 Ray workers")
    bv.add_argument("--config", default="quick", help=_presets("vboc", "quick"))
    bv.add_argument("--problems", type=_count, default=400, help="problems per run (default 400)")
    bv.add_argument("--workers", type=_count, nargs="+", default=[1, 2], help="worker counts to time (default 1 2)")
    json_option(bv)
    bk = command(bsub, "kernel", _cmd_bench_kernel, "kernel value and Jacobian time per call: numpy, CasADi")
    bk.add_argument("--calls", type=_count, default=2000, help="timed calls (default 2000)")
    bk.add_argument("--scenario", default="paper", help="the platform's scenario (its tilt range); "
                    + _presets("scenario", "paper"))  # fmt: skip
    model_options(bk)
    json_option(bk)
    bm = command(bsub, "mpc", _cmd_bench_mpc, "MPC step time on the paper flight (or --scenario, e.g. paper-moving), "
                 "against IPOPT on the same steps")  # fmt: skip
    flight_options(bm)
    bm.add_argument("--baseline-every", type=_count, default=10, metavar="K",
                    help="solve IPOPT on every k-th step (default 10)")  # fmt: skip
    bm.add_argument("--peer", action=argparse.BooleanOptionalAction, default=True,
                    help="replay the steps through acados when installed (make bench-peer; default on)")  # fmt: skip
    set_option(bm, "a field of the scenario or MPC config: the key starts with scenario. or mpc.", "mpc.horizon=25")
    json_option(bm)
