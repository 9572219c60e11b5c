"""The ``vk`` command line: thin shells over the library and the service layer."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from vk.config import ConfigError
from vk.kernel import KernelFormatError
from vk.service.models import ModelRefError
from vk.service.reach import Unreachable

__all__ = ["main"]


class UsageError(ValueError):
    """A command-line argument that is well-formed but not acceptable (exit code 2)."""


def _cmd_run(args: argparse.Namespace) -> int:
    """The main job: the paper's flight with the shipped kernel (``vk simulate`` with defaults)."""
    return _cmd_simulate(args)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from vk.config import load_mpc, load_plant, load_scenario
    from vk.service.flight import format_flight, run_flight, with_terminal
    from vk.service.scene import default_out_dir

    scenario = load_scenario(args.scenario)
    cfg = with_terminal(load_mpc(args.mpc), args.terminal, args.model)
    plant = load_plant(args.plant)
    out = args.out or default_out_dir(f"{scenario.name}-{cfg.terminal.kind}")
    print(f"vk: flying '{scenario.name}' ({scenario.duration:g} s) with terminal {cfg.terminal.kind} -> {out}",
          file=sys.stderr)  # fmt: skip
    summary = run_flight(scenario, cfg, plant, out, tracking_uri=getattr(args, "tracking_uri", None))
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2, default=str))
    else:
        print(format_flight(summary))
    return 0


def _cmd_scene(args: argparse.Namespace) -> int:
    from vk.config import load_scenario
    from vk.service.scene import default_out_dir, format_summary, run_scene

    scenario = load_scenario(args.scenario)
    summary = run_scene(scenario, args.out or default_out_dir(scenario.name))
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def _cmd_bench_mpc(args: argparse.Namespace) -> int:
    from vk.bench import bench_mpc
    from vk.config import load_mpc, load_scenario
    from vk.service.flight import with_terminal
    from vk.service.models import load_kernel

    cfg = with_terminal(load_mpc(args.mpc), args.terminal, args.model)
    kernel = load_kernel(cfg.terminal.model, args.tracking_uri) if cfg.terminal.kind == "kernel" else None
    report = bench_mpc(load_scenario(args.scenario), cfg, kernel, baseline_every=args.baseline_every)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(
            f"MPC step over {report['steps']} steps: median {report['median_ms']:.2f} ms, p99 {report['p99_ms']:.2f}, "
            f"max {report['max_ms']:.2f}; IPOPT on {report['baseline_steps']} of the same steps: median "
            f"{report['baseline_median_ms']:.1f} ms -> speedup {report['speedup']:.0f}x"
        )
        print("median per phase (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in report["breakdown_median_ms"].items()))
    return 0


def _cmd_box(args: argparse.Namespace) -> int:
    from vk.config import load_platform
    from vk.layouts import load_obstacles
    from vk.shrinking import greedy_box

    obstacles = load_obstacles(args.obstacles)
    r = args.radius if args.radius is not None else load_platform(args.platform).safety_radius
    half = args.half_width[0] if len(args.half_width) == 1 else args.half_width
    g = greedy_box(args.position, obstacles, half, r, args.method)
    out = {"lo": g.box.lo.tolist(), "hi": g.box.hi.tolist(), "b": g.b.tolist()}
    if args.verbose:
        eroded = g.eroded(r)
        out |= {
            "method": g.method,
            "radius": r,
            "eroded_lo": eroded.lo.tolist(),
            "eroded_hi": eroded.hi.tolist(),
            "moves": [
                {"face": m.face, "to": m.coordinate, "obstacles": list(m.obstacles), "kind": m.kind} for m in g.moves
            ],
        }
    print(json.dumps(out))
    return 0


def _cmd_platform(args: argparse.Namespace) -> int:
    from vk.config import load_platform
    from vk.equilibria import hover_input, max_hover_tilt
    from vk.platforms.hexarotor import hexarotor_model

    cfg = load_platform(args.platform)
    model = hexarotor_model(cfg)
    info = {
        "platform": cfg.model_dump(),
        "fully_actuated": model.is_fully_actuated(),
        "wrench_map_rank": int(np.linalg.matrix_rank(model.wrench_map)),
        "F": model.F.tolist(),
        "M": model.M.tolist(),
        "hover_input_level_hz2": hover_input(model).tolist(),
        "hover_tilt_limits_deg": max_hover_tilt(model).as_degrees(),
    }
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        tilt = info["hover_tilt_limits_deg"]
        print(f"platform {cfg.name}: m = {cfg.mass} kg, {cfg.n_rotors} rotors, tilt {cfg.tilt_deg} deg")
        print(f"rank [F; M] = {info['wrench_map_rank']} (fully actuated: {info['fully_actuated']})")
        print(f"level hover input: {np.round(info['hover_input_level_hz2'], 1).tolist()} Hz^2 (u_max {cfg.u_max})")
        print(f"hover-feasible roll  [{tilt['roll'][0]:.3f}, {tilt['roll'][1]:.3f}] deg (pitch 0)")
        print(f"hover-feasible pitch [{tilt['pitch'][0]:.3f}, {tilt['pitch'][1]:.3f}] deg (roll 0)")
        print(f"hover feasible for all |roll|, |pitch| <= {tilt['square']:.3f} deg")
    return 0


def _cmd_bench_box(args: argparse.Namespace) -> int:
    from vk.bench import bench_box, box_quality

    rows = bench_box(args.sizes, calls=args.calls, seed=args.seed)
    quality = box_quality(scenes=args.scenes, seed=args.seed) if args.scenes else []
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
    from vk.bench import bench_vboc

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


def _cmd_layouts(args: argparse.Namespace) -> int:
    from vk.config import load_platform
    from vk.layouts import load_layouts

    r = load_platform(args.platform).safety_radius
    layouts = load_layouts(args.file, safety_radius=r)
    print(json.dumps({"file": args.file, "layouts": len(layouts), "names": [lay.name for lay in layouts]}))
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from vk.config import load_vboc
    from vk.service.generate import generate

    cfg = load_vboc(args.config)
    updates = {k: v for k, v in (("workers", args.workers), ("root", args.root)) if v is not None}
    if updates:
        cfg = cfg.model_validate(cfg.model_dump() | updates)
    manifest = generate(cfg, address=args.address)
    if args.json:
        print(json.dumps({k: manifest[k] for k in ("path", "totals", "throughput", "horizon", "dt")}, indent=2))
    return 0


def _vboc_setup(args: argparse.Namespace):
    from vk.config import load_vboc

    cfg = load_vboc(args.config)
    ocp = cfg.ocp.model_dump()
    for key in ("horizon", "dt", "substeps"):
        if getattr(args, key, None) is not None:
            ocp[key] = getattr(args, key)
    if getattr(args, "no_jit", False):
        ocp["jit"] = False
    return cfg.model_validate(cfg.model_dump() | {"ocp": ocp})


def _cmd_vboc_solve(args: argparse.Namespace) -> int:
    from vk.boxes import FACES
    from vk.vboc import VbocProblem, VbocSolver

    cfg = _vboc_setup(args)
    d = np.array(args.d)
    if not np.linalg.norm(d) > 0:
        raise UsageError("--d: the twist direction must be non-zero")
    problem = VbocProblem(np.array(args.eta), d / np.linalg.norm(d), np.array(args.b))
    r = cfg.platform.safety_radius
    for i, face in enumerate(FACES):
        if (problem.b[i] > -r) if i % 2 == 0 else (problem.b[i] < r):
            bound = f"<= -{r}" if i % 2 == 0 else f">= {r}"
            raise UsageError(f"--b: {face} = {problem.b[i]} must be {bound} (the box eroded by r must contain p0)")
    res = VbocSolver(cfg.platform, cfg.ocp).solve(problem)
    out = {
        "gamma": None if np.isnan(res.gamma) else res.gamma,
        "success": res.success,
        "status": res.status,
        "iterations": res.iterations,
        "attempts": res.attempts,
        "solve_time_ms": res.solve_time * 1e3,
        "horizon": cfg.ocp.horizon,
        "dt": cfg.ocp.dt,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"gamma = {out['gamma']} ({res.status}, {res.iterations} iterations, {res.attempts} attempt(s), "
            f"{out['solve_time_ms']:.1f} ms; M = {cfg.ocp.horizon}, dt = {cfg.ocp.dt} s)"
        )
    return 0 if res.success else 1


def _cmd_vboc_slice(args: argparse.Namespace) -> int:
    from vk.service.slice import run_slice

    cfg = _vboc_setup(args)
    out = run_slice(cfg, args.out, points=args.points)
    print(json.dumps(out) if args.json else f"wrote {out['parquet']} and {out['png']}")
    return 0


def _cmd_vboc_horizon(args: argparse.Namespace) -> int:
    from vk.vboc import VbocSolver, horizon_check, roll_pitch_range, sample_problem

    cfg = _vboc_setup(args)
    longer = args.longer or int(np.ceil(1.5 * cfg.ocp.horizon))
    if longer <= cfg.ocp.horizon:
        raise UsageError(f"--longer ({longer}) must exceed the horizon ({cfg.ocp.horizon})")
    r = cfg.platform.safety_radius
    rp = roll_pitch_range(cfg.platform, cfg.sampling)
    problems = [
        sample_problem(np.random.default_rng([args.seed, i]), cfg.sampling, r, rp) for i in range(args.problems)
    ]
    short = VbocSolver(cfg.platform, cfg.ocp)
    long = VbocSolver(cfg.platform, cfg.ocp.model_copy(update={"horizon": longer}))
    report = horizon_check(short, long, problems, threshold=args.threshold)
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"M = {report['short_horizon']} vs {report['long_horizon']} (dt = {report['dt']} s), "
            f"{report['compared']} of {report['problems']} problems: gamma grows by > "
            f"{100 * args.threshold:.0f} % in {100 * report['grows_rate']:.1f} % "
            f"(median ratio {report['median_ratio']:.4f}, p90 {report['p90_ratio']:.4f}, max {report['max_ratio']:.4f})"
        )
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from vk.config import load_train
    from vk.service.training import run_sweep

    cfg = load_train(args.config)
    if args.dataset:
        cfg = cfg.model_validate(cfg.model_dump() | {"dataset": args.dataset})
    result = run_sweep(cfg, address=args.address, tracking_uri=args.tracking_uri)
    if args.json:
        print(json.dumps(result.to_json(), indent=2, default=str))
    else:
        print(_sweep_table(result))
        print(f"MLflow: {result.tracking_uri} (experiment {cfg.mlflow.experiment}, parent run {result.parent_run_id})")
        if result.tracking_uri.startswith("sqlite:"):
            print(f"  browse: mlflow ui --backend-store-uri {result.tracking_uri}   (then open http://127.0.0.1:5000)")
    return 0 if result.champion is not None else 1


def _eval_config(args: argparse.Namespace):
    """The evaluation config from --config, narrowed by --layouts, --terminal, --model, --workers."""
    from pathlib import Path

    from vk.config import VariantSpec, load_eval

    cfg = load_eval(args.config or "quick")
    update: dict = {}
    if args.layouts:
        path = Path(args.layouts)
        if not path.is_file():
            raise UsageError(f"--layouts: no such file {path}")
        name = "".join(c if c.isalnum() or c in "_.-" else "-" for c in path.stem) or "layouts"
        update |= {"families": (), "layout_file": str(path.resolve()), "name": name}
    if args.terminal:
        kinds = [t.strip() for t in args.terminal.split(",") if t.strip()]
        bad = [t for t in kinds if t not in ("kernel", "equilibrium", "none")]
        if bad or not kinds:
            raise UsageError(f"--terminal: expected a comma-separated list of kernel, equilibrium, none; got {bad}")
        update["variants"] = tuple(VariantSpec(name=t, terminal=t) for t in dict.fromkeys(kinds))
    if args.model:
        update["model"] = args.model
    if args.workers:
        update["workers"] = args.workers
    if args.tracking_uri:
        update["mlflow"] = cfg.mlflow.model_copy(update={"tracking_uri": args.tracking_uri})
    return cfg.model_validate(cfg.model_dump() | update) if update else cfg


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from vk.service.evaluate import evaluate

    cfg = _eval_config(args)
    summary = evaluate(cfg, address=args.address, out_dir=args.out, tracking=not args.no_mlflow,
                       progress=lambda m: print(m, file=sys.stderr, flush=True))  # fmt: skip
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2, default=str))
    else:
        print(_eval_table(summary))
    return 0


def _eval_table(summary: dict) -> str:
    lines = [f"{'variant':<14} {'n':>4}  {'success':>22}  {'collision':>22}  {'abort':>6} {'timeout':>7} {'error':>5}"]

    def rate(o: dict, key: str) -> str:
        lo, hi = o[key]["ci95"]
        return f"{100 * o[key]['rate']:5.1f} % [{100 * lo:4.1f}, {100 * hi:5.1f}]"

    for name, v in summary["variants"].items():
        o = v["outcomes"]
        aborts = o["abort-triggered"]["count"] + o["abort-failed"]["count"]
        lines.append(
            f"{name:<14} {v['n']:>4}  {rate(o, 'success'):>22}  {rate(o, 'collision'):>22}  {aborts:>6} "
            f"{o['timeout']['count']:>7} {o['error']['count']:>5}"
        )
    out = summary["out_dir"]
    lines.append(f"report: {out}/report.md, {out}/report.html; episodes: {out}/episodes.parquet")
    if summary.get("episodes_per_core_minute"):
        lines.append(
            f"{summary['run_episodes']} episodes run in {summary['wall_s']:.0f} s on {summary['workers']} workers: "
            f"{summary['episodes_per_core_minute']:.1f} episodes per core-minute"
        )
    if summary.get("mlflow_run_id"):
        lines.append(f"MLflow run {summary['mlflow_run_id']} (experiment vk-eval)")
    return "\n".join(lines)


def _cmd_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    import pandas as pd

    from vk.config import PlatformConfig
    from vk.layouts import load_layouts
    from vk.service.eval_report import plot_episode

    root = Path(args.episodes)
    steps = root / "steps" / f"{args.episode}.parquet"
    if not (root / "layouts.json").is_file():
        raise UsageError(f"--episodes: {root} holds no evaluation (layouts.json missing)")
    if not steps.is_file():
        known = sorted(p.stem for p in (root / "steps").glob("*.parquet"))[:5]
        raise UsageError(f"--episode: no episode {args.episode!r} in {root} (e.g. {', '.join(known)})")
    df = pd.read_parquet(steps)
    layout_name = args.episode.split("__")[0]
    layouts = {lay.name: lay for lay in load_layouts(root / "layouts.json")}
    if layout_name not in layouts:
        raise UsageError(f"--episode: layout {layout_name!r} is not in {root}/layouts.json")
    out = Path(args.out) if args.out else root / f"episode-{args.episode}.png"
    r = PlatformConfig().safety_radius
    plot_episode(df, layouts[layout_name], r, out, title=args.episode)
    print(out)
    return 0


def _cmd_pipeline(args: argparse.Namespace) -> int:
    from vk.config import load_eval, load_train, load_vboc
    from vk.service.evaluate import evaluate
    from vk.service.generate import generate
    from vk.service.models import checked_tracking_uri
    from vk.service.training import run_sweep

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    t0 = __import__("time").perf_counter()
    vboc, train, ev = load_vboc(args.preset), load_train(args.preset), load_eval(args.preset)
    uri = checked_tracking_uri(args.tracking_uri)  # before step 1
    log(f"vk pipeline {args.preset}: 1/3 dataset {vboc.name} ({vboc.problems} VBOC problems)")
    generate(vboc, address=args.address, progress=log)
    train = train.model_validate(train.model_dump() | {"dataset": args.preset})
    if args.tracking_uri:
        train = train.model_validate(
            train.model_dump() | {"mlflow": {**train.mlflow.model_dump(), "tracking_uri": args.tracking_uri}}
        )
    log(f"vk pipeline {args.preset}: 2/3 training sweep {train.name}")
    sweep = run_sweep(train, address=args.address, tracking_uri=args.tracking_uri, log=log)
    if sweep.champion is None:
        raise UsageError("the training sweep produced no champion (see the sweep table); evaluation skipped")
    ref = f"models:/{train.mlflow.registered_model}@{train.mlflow.alias}"
    mlflow_cfg = ev.mlflow.model_copy(update={"tracking_uri": args.tracking_uri})
    ev = ev.model_validate(ev.model_dump() | {"model": ref, "mlflow": mlflow_cfg.model_dump()})
    log(f"vk pipeline {args.preset}: 3/3 evaluation {ev.name} with {ref}")
    summary = evaluate(ev, address=args.address, progress=log)
    print(_eval_table(summary))
    print(f"registered model: {ref} (version {sweep.champion.get('version')})")
    print(f"MLflow: {uri}")
    if uri.startswith("sqlite:"):
        print(f"  browse: mlflow ui --backend-store-uri {uri}   (then open http://127.0.0.1:5000)")
    print(f"pipeline done in {__import__('time').perf_counter() - t0:.0f} s")
    return 0


def _sweep_table(result) -> str:
    from vk.service.training import sweep_table

    c = result.champion
    if c:
        last = f"champion: {c['name']} -> models:/{c['model']}@{c['alias']} (version {c['version']}, run {c['run_id']})"
    else:
        last = "no champion: no finished trial met the over-estimation bound"
    return sweep_table(result.trials) + last


def _cmd_kernel_predict(args: argparse.Namespace) -> int:
    from pathlib import Path

    import pyarrow as pa
    import pyarrow.parquet as pq

    from vk.service.models import load_kernel
    from vk.vboc import INPUT_COLUMNS

    out = Path(args.output)
    if out.exists():
        raise UsageError(f"--output {out}: file exists (never overwritten); choose another path")
    try:
        table = pq.read_table(args.input)
    except (OSError, pa.ArrowInvalid) as exc:
        raise UsageError(f"--input {args.input}: cannot read as Parquet ({exc})") from None
    missing = [c for c in INPUT_COLUMNS if c not in table.column_names]
    if missing:
        raise UsageError(f"--input {args.input}: missing input columns {missing} (needs {', '.join(INPUT_COLUMNS)})")
    if "phi" in table.column_names:
        raise UsageError(f"--input {args.input}: already has a 'phi' column")
    X = np.column_stack([table[c].to_numpy(zero_copy_only=False).astype(float) for c in INPUT_COLUMNS])
    bad = ~np.all(np.isfinite(X), axis=1)
    if bad.any():
        raise UsageError(
            f"--input {args.input}: {int(bad.sum())} rows have missing or non-finite inputs "
            f"(first: row {int(np.argmax(bad))})"
        )
    kernel = load_kernel(args.model, args.tracking_uri)
    phi = kernel(X) if len(X) else np.zeros(0)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    pq.write_table(table.append_column("phi", pa.array(phi, pa.float64())), tmp)
    tmp.replace(out)
    print(json.dumps({"output": str(out), "rows": len(phi), "model": args.model or "shipped"}))
    return 0


def _cmd_kernel_info(args: argparse.Namespace) -> int:
    from vk.service.models import load_kernel

    kernel = load_kernel(args.model, args.tracking_uri)
    info = {"model": args.model or "shipped", **kernel.info()}
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    a, d = info["architecture"], info.get("dataset", {})
    print(
        f"kernel {info['model']}: {a['depth']} x {a['width']} {a['activation']}, features {a.get('features', 'raw')}, "
        f"output {a['output']}, {info['n_params']} parameters"
    )
    if d:
        print(
            f"trained on dataset {d.get('name')} ({d.get('config_hash')}, {d.get('labelled')} labels) "
            f"at {d.get('path')}\n"
            f"  labelled with OCP horizon M = {d.get('horizon')}, dt = {d.get('dt')} s; platform {d.get('platform')}"
        )
    test = info.get("metrics", {}).get("test")
    if test:
        print(
            f"test ({int(test['n'])} samples): RMSE {test['rmse']:.4f}, MAE {test['mae']:.4f}, R2 {test['r2']:.4f}, "
            f"rel err median {100 * test['rel_err_median']:.2f} % / p99 {100 * test['rel_err_p99']:.1f} % "
            f"/ max {100 * test['rel_err_max']:.0f} %"
        )
        print(
            "  over-estimation rate at alpha 0 / 2 / 5 / 10 %: "
            + " / ".join(f"{100 * test[f'overest_{k}']:.2f} %" for k in (0, 2, 5, 10))
        )
    return 0


def _cmd_kernel_export(args: argparse.Namespace) -> int:
    from vk.service.models import load_kernel

    kernel = load_kernel(args.model, args.tracking_uri)
    out = kernel.save(args.out)
    print(json.dumps({"exported": str(out), "model": args.model, "n_params": kernel.n_params}))
    return 0


def _cmd_bench_kernel(args: argparse.Namespace) -> int:
    from vk.bench import bench_kernel
    from vk.service.models import load_kernel

    report = bench_kernel(load_kernel(args.model, args.tracking_uri), calls=args.calls)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for name, row in report["per_call_us"].items():
            print(f"{name:<40} median {row['median']:8.1f} us   p99 {row['p99']:8.1f} us")
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vk", description="Safe flight by learned viability kernels.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def flight_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--scenario", default="paper", help="scenario preset name or YAML file (default: paper)")
        p.add_argument("--mpc", default="paper", help="MPC preset or YAML file (default: paper)")
        p.add_argument("--terminal", choices=("kernel", "equilibrium", "none"), help="override terminal.kind")
        p.add_argument(
            "--model",
            help="kernel: folder, 'shipped', runs:/<id>, models:/<name>@<alias> (default: the MPC config's, "
            "else the shipped kernel)",
        )
        p.add_argument("--tracking-uri", help="MLflow tracking URI for runs:/ and models:/ references")

    def address_option(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--address",
            help="Ray address host:6379, or 'auto' for the cluster started on this machine "
            "(default: RAY_ADDRESS, else a new local Ray)",
        )

    def tracking_option(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--tracking-uri",
            help="MLflow tracking URI (default: the config's mlflow.tracking_uri, else MLFLOW_TRACKING_URI, "
            "else sqlite:///mlflow.db)",
        )

    for name, func, text in (
        ("run", _cmd_run, "the main job on embedded defaults: the paper's flight with the shipped kernel"),
        ("simulate", _cmd_simulate, "a closed-loop flight: MPC + safe abort on the simulated plant"),
    ):
        fl = sub.add_parser(name, help=text)
        flight_options(fl)
        fl.add_argument("--plant", default="nominal", help="plant preset or YAML (nominal, mismatch)")
        fl.add_argument("--out", help="output folder (default: results/<scenario>-<terminal>-<UTC timestamp>)")
        fl.add_argument("--json", action="store_true", help="print the summary as JSON")
        fl.set_defaults(func=func)

    scn = sub.add_parser("scene", help="a scenario's geometry: the greedy box at the start, printed and drawn")
    scn.add_argument("--scenario", default="paper", help="scenario preset name or YAML file (default: paper)")
    scn.add_argument("--out", help="output folder (default: results/<scenario>-<UTC timestamp>)")
    scn.add_argument("--json", action="store_true", help="print the summary as JSON")
    scn.set_defaults(func=_cmd_scene)

    box = sub.add_parser("box", help="greedy obstacle-free box around a position, as JSON {lo, hi, b}")
    box.add_argument("--obstacles", required=True, help="obstacles JSON file: [{center: [x,y,z], size: [lx,ly,lz]}]")
    box.add_argument("--position", required=True, type=float, nargs=3, metavar=("X", "Y", "Z"))
    box.add_argument(
        "--half-width", type=float, nargs="+", default=[2.0], metavar="H", help="initial box p0 +- H (1 or 3 values)"
    )
    box.add_argument("--method", choices=("robust", "paper"), default="robust")
    box.add_argument("--radius", type=float, help="safety radius r (default: the platform's)")
    box.add_argument("--platform", default="alpha-ted6r", help="platform preset or YAML (for r)")
    box.add_argument("--verbose", action="store_true", help="also print the eroded box and the moves")
    box.set_defaults(func=_cmd_box)

    plat = sub.add_parser("platform", help="allocation, hover input and hover-feasible tilts of a platform")
    plat.add_argument("--platform", default="alpha-ted6r", help="platform preset or YAML file")
    plat.add_argument("--json", action="store_true")
    plat.set_defaults(func=_cmd_platform)

    lay = sub.add_parser("layouts", help="validate a layout file")
    lay.add_argument("file")
    lay.add_argument("--platform", default="alpha-ted6r", help="platform preset or YAML (for r)")
    lay.set_defaults(func=_cmd_layouts)

    gen = sub.add_parser("generate", help="generate (or resume) a VBOC dataset on Ray")
    gen.add_argument("--config", default="quick", help="VBOC dataset preset (quick, paper) or YAML file")
    address_option(gen)
    gen.add_argument("--workers", type=int, help="Ray workers (default: the config's, else all CPUs)")
    gen.add_argument("--root", help="output root folder (default: the config's)")
    gen.add_argument("--json", action="store_true")
    gen.set_defaults(func=_cmd_generate)

    tr = sub.add_parser("train", help="a kernel training sweep: trials on Ray, runs in MLflow, the best registered")
    tr.add_argument("--config", default="quick", help="training preset (quick, paper) or YAML file")
    tr.add_argument("--dataset", help="dataset preset, YAML or folder (default: the config's)")
    address_option(tr)
    tracking_option(tr)
    tr.add_argument("--json", action="store_true")
    tr.set_defaults(func=_cmd_train)

    ev = sub.add_parser("evaluate", help="closed-loop episodes over layouts x variants on Ray, with a report")
    ev.add_argument("--config", help="evaluation preset (quick, default) or YAML (default: quick)")
    ev.add_argument("--layouts", help="a layout file (JSON) to evaluate instead of the config's generated layouts")
    ev.add_argument("--terminal", help="variants, e.g. kernel,equilibrium,none (abort on; default: the config's)")
    ev.add_argument("--model", help="kernel reference (default: the config's, else the shipped kernel)")
    address_option(ev)
    ev.add_argument("--workers", type=int, help="Ray workers (default: the config's, else all CPUs)")
    tracking_option(ev)
    ev.add_argument("--no-mlflow", action="store_true", help="do not log an MLflow run")
    ev.add_argument("--out", help="output folder (default: <root>/<name>-<config hash>; re-running resumes)")
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(func=_cmd_evaluate)

    rp = sub.add_parser("report", help="draw one episode of an evaluation: 3D path, boxes, obstacles, traces")
    rp.add_argument("--episodes", required=True, help="the evaluation's output folder")
    rp.add_argument("--episode", required=True, help="episode id (<layout>__<variant>)")
    rp.add_argument("--out", help="PNG to write (default: <folder>/episode-<id>.png)")
    rp.set_defaults(func=_cmd_report)

    pl = sub.add_parser("pipeline", help="dataset -> training sweep -> evaluation, end to end")
    pl.add_argument("--preset", default="quick", help="the vboc, train and eval presets of this name (default quick)")
    address_option(pl)
    pl.add_argument("--tracking-uri", help="MLflow tracking URI (default: MLFLOW_TRACKING_URI, else mlflow.db)")
    pl.set_defaults(func=_cmd_pipeline)

    kn = sub.add_parser("kernel", help="use a trained kernel: predict, info, export")
    ksub = kn.add_subparsers(dest="kernel", required=True, metavar="WHAT")

    def model_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--model",
            help="kernel folder, runs:/<run_id>, models:/vk-kernel@champion or models:/vk-kernel/<version> "
            "(default: the shipped kernel)",
        )
        p.add_argument(
            "--tracking-uri",
            help="MLflow tracking URI for runs:/ and models:/ (default: MLFLOW_TRACKING_URI, else sqlite:///mlflow.db)",
        )

    kp = ksub.add_parser("predict", help="add a phi column to a Parquet file with the 15 input columns")
    kp.add_argument("--input", required=True, help="Parquet file with eta_0..2, d_0..5, b_0..5")
    kp.add_argument("--output", required=True, help="Parquet file to write (must not exist)")
    model_options(kp)
    kp.set_defaults(func=_cmd_kernel_predict)
    ki = ksub.add_parser("info", help="architecture, training data (horizon M, dt) and test metrics")
    ki.add_argument("--json", action="store_true")
    model_options(ki)
    ki.set_defaults(func=_cmd_kernel_info)
    ke = ksub.add_parser("export", help="copy a kernel (e.g. the champion) into a new folder")
    ke.add_argument("--out", required=True, help="new or empty folder")
    model_options(ke)
    ke.set_defaults(func=_cmd_kernel_export)

    vb = sub.add_parser("vboc", help="single VBOC problems: solve, the y-axis slice, horizon adequacy")
    vsub = vb.add_subparsers(dest="vboc", required=True, metavar="WHAT")

    def ocp_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", default="quick", help="VBOC dataset preset or YAML (platform, OCP, sampling)")
        p.add_argument("--horizon", type=int, help="M (default: the config's)")
        p.add_argument("--dt", type=float, help="OCP step, s (default: the config's)")
        p.add_argument("--substeps", type=int, help="RK4 substeps per step")
        p.add_argument("--no-jit", action="store_true", help="skip compiling the NLP (faster start, slower solves)")
        p.add_argument("--json", action="store_true")

    vs = vsub.add_parser("solve", help="solve one problem (eta, d, b) and print gamma")
    vs.add_argument("--eta", type=float, nargs=3, required=True, metavar="RAD", help="roll pitch yaw, rad")
    vs.add_argument("--d", type=float, nargs=6, required=True, metavar="D", help="twist direction (normalised)")
    vs.add_argument("--b", type=float, nargs=6, required=True, metavar="M", help="x_lo x_hi y_lo y_hi z_lo z_hi, m")
    ocp_options(vs)
    vs.set_defaults(func=_cmd_vboc_solve)

    vl = vsub.add_parser("slice", help="the paper's Fig. 2 data: gamma along +-e_y across a box, PNG + Parquet")
    vl.add_argument("--out", required=True, help="output folder")
    vl.add_argument("--points", type=int, default=41, help="positions across the box (default 41)")
    ocp_options(vl)
    vl.set_defaults(func=_cmd_vboc_slice)

    vh = vsub.add_parser("horizon-check", help="re-solve a sample with a longer horizon: does gamma still grow?")
    vh.add_argument("--problems", type=int, default=60)
    vh.add_argument("--longer", type=int, help="longer horizon (default 1.5 M)")
    vh.add_argument("--threshold", type=float, default=0.02)
    vh.add_argument("--seed", type=int, default=12345)
    ocp_options(vh)
    vh.set_defaults(func=_cmd_vboc_horizon)

    bench = sub.add_parser("bench", help="benchmarks (speed, not tests)")
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    bb = bsub.add_parser("box", help="greedy box time per call and quality on random scenes")
    bb.add_argument("--sizes", type=int, nargs="+", default=[3, 30, 300])
    bb.add_argument("--calls", type=int, default=500)
    bb.add_argument("--scenes", type=int, default=2000, help="random scenes for the quality comparison (0: skip)")
    bb.add_argument("--seed", type=int, default=0)
    bb.add_argument("--json", action="store_true")
    bb.set_defaults(func=_cmd_bench_box)
    bv = bsub.add_parser("vboc", help="labelled VBOC samples per second with 1 and 2 Ray workers")
    bv.add_argument("--config", default="quick")
    bv.add_argument("--problems", type=int, default=400)
    bv.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    bv.add_argument("--json", action="store_true")
    bv.set_defaults(func=_cmd_bench_vboc)
    bk = bsub.add_parser("kernel", help="kernel value and Jacobian time per call: numpy, CasADi")
    bk.add_argument("--calls", type=int, default=2000)
    bk.add_argument("--json", action="store_true")
    model_options(bk)
    bk.set_defaults(func=_cmd_bench_kernel)
    bm = bsub.add_parser("mpc", help="MPC step time on the paper flight, against IPOPT on the same steps")
    flight_options(bm)
    bm.add_argument("--baseline-every", type=int, default=10, help="solve IPOPT on every k-th step (default 10)")
    bm.add_argument("--json", action="store_true")
    bm.set_defaults(func=_cmd_bench_mpc)
    return p


def _check(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    if getattr(args, "half_width", None) is not None:
        if len(args.half_width) not in (1, 3):
            parser.error("--half-width: give 1 or 3 values")
        if any(h <= 0 for h in args.half_width):
            parser.error("--half-width: must be > 0")
    if getattr(args, "radius", None) is not None and args.radius < 0:
        parser.error("--radius: must be >= 0")
    for name in ("workers", "points", "problems", "horizon", "substeps", "baseline_every"):
        value = getattr(args, name, None)
        values = value if isinstance(value, list) else [value]
        if value is not None and min(values) < 1:
            parser.error(f"--{name}: must be >= 1")
    if getattr(args, "dt", None) is not None and args.dt <= 0:
        parser.error("--dt: must be > 0")
    for name in ("calls", "scenes"):
        if getattr(args, name, 1) < (1 if name == "calls" else 0):
            parser.error(f"--{name}: must be positive")


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    _check(args, parser)
    try:
        return args.func(args)
    except (ConfigError, UsageError, ModelRefError, KernelFormatError) as exc:
        print(f"vk: error: {exc}", file=sys.stderr)
        return 2
    except Unreachable as exc:  # the cluster or the tracking server does not answer
        print(f"vk: error: {exc}", file=sys.stderr)
        return 3
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"vk: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
