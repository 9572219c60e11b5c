"""The ``vk`` command line: thin shells over the library and the service layer."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from vk.config import ConfigError
from vk.service.models import ModelRefError
from vk.service.reach import Unreachable
from vk.viability.kernel import KernelFormatError

__all__ = ["main"]


class UsageError(ValueError):
    """A command-line argument that is well-formed but not acceptable (exit code 2)."""


# --- argument types: a bad value is an argparse error (exit 2, the subcommand's usage) -------------


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _nonnegative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _fraction(text: str) -> float:
    value = _number(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1), got {text!r}")
    return value


def _integer(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


_count, _count0 = _integer(1), _integer(0)


def _override(cfg, options: dict[str, tuple[str, object]]):
    """``cfg`` with fields replaced, ``{option: (dotted field path, value)}``; None values are skipped.

    A value the config refuses is a :class:`UsageError` naming the option the user typed.
    """
    from pydantic import ValidationError

    options = {opt: (path, value) for opt, (path, value) in options.items() if value is not None}
    if not options:
        return cfg
    data = cfg.model_dump()
    for path, value in options.values():
        *parents, leaf = path.split(".")
        node = data
        for key in parents:
            node = node[key]
        node[leaf] = value
    try:
        return type(cfg).model_validate(data)
    except ValidationError as exc:
        reasons = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"])
            option = next((o for o, (path, _) in options.items() if loc == path or loc.startswith(path + ".")), loc)
            reasons.append(f"{option}: {err['msg'].removeprefix('Value error, ')} (got {err.get('input')!r})")
        raise UsageError("; ".join(reasons)) from None


def _unit_direction(d, option: str = "--d") -> np.ndarray:
    """The twist direction d / ||d|| (every tool that takes d normalises it; d = 0 is refused)."""
    d = np.asarray(d, dtype=float)
    norm = np.linalg.norm(d)
    if not norm > 0:
        raise UsageError(f"{option}: the twist direction must be non-zero")
    return d / norm


def _check_free_output(path, option: str, kind: str = "folder") -> None:
    """An output that already holds something is never overwritten (exit 1, like every 'already exists')."""
    from pathlib import Path

    path = Path(path)
    if kind == "file" and path.exists():
        raise FileExistsError(f"{option} {path}: exists (never overwritten); choose another path")
    if kind == "folder" and path.exists() and (not path.is_dir() or any(path.iterdir())):
        what = "is a file" if not path.is_dir() else "is not empty"
        raise FileExistsError(f"{option} {path}: {what} (never overwritten); choose a new or empty folder")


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
    from vk.cli.bench import bench_mpc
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
    from vk.geometry.layouts import load_obstacles
    from vk.geometry.shrinking import PositionInObstacleError, greedy_box

    if len(args.half_width) not in (1, 3):
        raise UsageError(f"--half-width: give 1 or 3 values, got {len(args.half_width)}")
    obstacles = load_obstacles(args.obstacles)
    r = args.radius if args.radius is not None else load_platform(args.platform).safety_radius
    half = args.half_width[0] if len(args.half_width) == 1 else args.half_width
    if r >= min(args.half_width):
        source = "--radius" if args.radius is not None else f"the safety radius of --platform {args.platform}"
        raise UsageError(
            f"{source}: r = {r} m does not fit the initial box (--half-width {min(args.half_width)} m): "
            "the box eroded by r would be empty"
        )
    try:
        g = greedy_box(args.position, obstacles, half, r, args.method)
    except PositionInObstacleError as exc:
        raise ValueError(f"--position: {exc}") from None
    eroded = g.eroded(r)
    if eroded.is_empty or not eroded.contains(args.position):
        clear = obstacles.clearance(args.position, r) if len(obstacles) else np.zeros(0)
        j = int(np.argmin(clear)) if len(clear) else -1
        raise ValueError(
            f"--position: the greedy box {np.round(g.box.lo, 4).tolist()} .. {np.round(g.box.hi, 4).tolist()} "
            f"cannot hold the safety sphere (r = {r} m) at the position"
            + (f": the sphere overlaps obstacle {j} by {-clear[j]:.4f} m" if j >= 0 and clear[j] < 0 else "")
        )
    out = {"lo": g.box.lo.tolist(), "hi": g.box.hi.tolist(), "b": g.b.tolist()}
    if args.verbose:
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
    from vk.model.equilibria import hover_input, max_hover_tilt
    from vk.model.hexarotor import hexarotor_model

    cfg = load_platform(args.platform)
    model = hexarotor_model(cfg)
    info = {
        "platform": cfg.model_dump(),
        "extends": cfg.extends,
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
        based = f" (extends {cfg.extends})" if cfg.extends else ""
        print(f"platform {cfg.name}{based}: m = {cfg.mass} kg, {cfg.n_rotors} rotors, tilt {cfg.tilt_deg} deg")
        print(f"rank [F; M] = {info['wrench_map_rank']} (fully actuated: {info['fully_actuated']})")
        print(f"level hover input: {np.round(info['hover_input_level_hz2'], 1).tolist()} Hz^2 (u_max {cfg.u_max})")
        print(f"hover-feasible roll  [{tilt['roll'][0]:.3f}, {tilt['roll'][1]:.3f}] deg (pitch 0)")
        print(f"hover-feasible pitch [{tilt['pitch'][0]:.3f}, {tilt['pitch'][1]:.3f}] deg (roll 0)")
        print(f"hover feasible for all |roll|, |pitch| <= {tilt['square']:.3f} deg")
    return 0


def _cmd_bench_box(args: argparse.Namespace) -> int:
    from vk.cli.bench import bench_box, box_quality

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
    from vk.cli.bench import bench_vboc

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
    from vk.geometry.layouts import load_layouts

    r = load_platform(args.platform).safety_radius
    layouts = load_layouts(args.file, safety_radius=r)
    info = {"file": args.file, "layouts": len(layouts), "names": [lay.name for lay in layouts], "radius": r}
    print(json.dumps(info))  # JSON with or without --json
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from vk.config import load_vboc
    from vk.service.generate import generate

    cfg = _override(load_vboc(args.config), {"--workers": ("workers", args.workers), "--root": ("root", args.root)})
    manifest = generate(cfg, address=args.address)
    report = {k: manifest[k] for k in ("path", "totals", "throughput", "horizon", "dt")}
    if args.json:
        print(json.dumps(report, indent=2, default=str))
    else:
        t = manifest["totals"]
        print(f"dataset {manifest['path']}: {t.get('labelled')} labelled of {t.get('problems')} problems")
    return 0


def _vboc_setup(args: argparse.Namespace):
    from vk.config import load_vboc

    return _override(
        load_vboc(args.config),
        {
            "--horizon": ("ocp.horizon", getattr(args, "horizon", None)),
            "--dt": ("ocp.dt", getattr(args, "dt", None)),
            "--substeps": ("ocp.substeps", getattr(args, "substeps", None)),
            "--no-jit": ("ocp.jit", False if getattr(args, "no_jit", False) else None),
        },
    )


def _cmd_vboc_solve(args: argparse.Namespace) -> int:
    from vk.geometry.boxes import FACES
    from vk.viability.vboc import VbocProblem, VbocSolver

    cfg = _vboc_setup(args)
    d = _unit_direction(args.d)
    r, att = cfg.platform.safety_radius, cfg.platform.attitude_max_deg
    if max(abs(args.eta[0]), abs(args.eta[1])) > cfg.platform.attitude_max:
        raise UsageError(f"--eta: |roll| and |pitch| must be <= attitude_max_deg = {att} deg, got {args.eta[:2]} rad")
    bad = [
        f"{face} = {b:g} must be {'<= -' if i % 2 == 0 else '>= '}{r}"
        for i, (face, b) in enumerate(zip(FACES, args.b, strict=True))
        if ((b > -r) if i % 2 == 0 else (b < r))
    ]
    if bad:
        raise UsageError(f"--b: {'; '.join(bad)} (the box eroded by r = {r} m must contain the origin)")
    problem = VbocProblem(np.array(args.eta), d, np.array(args.b))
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
        "d": d.tolist(),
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
    from vk.viability.vboc import VbocSolver, horizon_check, roll_pitch_range, sample_problem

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
    from vk.service.sweeps import run_sweep

    cfg = _override(load_train(args.config), {"--dataset": ("dataset", args.dataset)})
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
    if update:
        from pydantic import ValidationError

        try:
            cfg = cfg.model_validate(cfg.model_dump() | update)
        except ValidationError as exc:
            option = {"layout_file": "--layouts", "name": "--layouts", "variants": "--terminal"}
            raise UsageError(
                "; ".join(f"{option.get(str(e['loc'][0]), e['loc'][0])}: {e['msg']}" for e in exc.errors())
            ) from None
    return _override(
        cfg,
        {
            "--model": ("model", args.model),
            "--workers": ("workers", args.workers),
            "--tracking-uri": ("mlflow.tracking_uri", args.tracking_uri),
        },
    )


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
    if summary.get("success_criterion"):
        from vk.config import SuccessConfig
        from vk.simulation.metrics import describe_success

        lines.append(f"success: {describe_success(SuccessConfig.model_validate(summary['success_criterion']))}")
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
    from vk.geometry.layouts import load_layouts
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
    if out.exists():
        raise FileExistsError(f"--out {out}: exists (never overwritten); choose another path")
    r = PlatformConfig().safety_radius
    plot_episode(df, layouts[layout_name], r, out, title=args.episode)
    print(json.dumps({"png": str(out), "episode": args.episode}) if args.json else out)
    return 0


def _cmd_pipeline(args: argparse.Namespace) -> int:
    from vk.config import load_eval, load_train, load_vboc
    from vk.service.evaluate import evaluate
    from vk.service.generate import generate
    from vk.service.models import checked_tracking_uri
    from vk.service.sweeps import run_sweep

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    t0 = __import__("time").perf_counter()
    vboc, train, ev = load_vboc(args.config), load_train(args.config), load_eval(args.config)
    uri = checked_tracking_uri(args.tracking_uri)  # before step 1
    log(f"vk pipeline {args.config}: 1/3 dataset {vboc.name} ({vboc.problems} VBOC problems)")
    generate(vboc, address=args.address, progress=log)
    train = train.model_validate(train.model_dump() | {"dataset": args.config})
    if args.tracking_uri:
        train = train.model_validate(
            train.model_dump() | {"mlflow": {**train.mlflow.model_dump(), "tracking_uri": args.tracking_uri}}
        )
    log(f"vk pipeline {args.config}: 2/3 training sweep {train.name}")
    sweep = run_sweep(train, address=args.address, tracking_uri=args.tracking_uri, log=log)
    if sweep.champion is None:
        raise UsageError("the training sweep produced no champion (see the sweep table); evaluation skipped")
    ref = f"models:/{train.mlflow.registered_model}@{train.mlflow.alias}"
    mlflow_cfg = ev.mlflow.model_copy(update={"tracking_uri": args.tracking_uri})
    ev = ev.model_validate(ev.model_dump() | {"model": ref, "mlflow": mlflow_cfg.model_dump()})
    log(f"vk pipeline {args.config}: 3/3 evaluation {ev.name} with {ref}")
    summary = evaluate(ev, address=args.address, progress=log)
    seconds = __import__("time").perf_counter() - t0
    if args.json:
        report = {
            "dataset": vboc.name,
            "model": ref,
            "model_version": sweep.champion.get("version"),
            "tracking_uri": uri,
            "evaluation": {k: v for k, v in summary.items() if k != "config"},
            "seconds": seconds,
        }
        print(json.dumps(report, indent=2, default=str))
        return 0
    print(_eval_table(summary))
    print(f"registered model: {ref} (version {sweep.champion.get('version')})")
    print(f"MLflow: {uri}")
    if uri.startswith("sqlite:"):
        print(f"  browse: mlflow ui --backend-store-uri {uri}   (then open http://127.0.0.1:5000)")
    print(f"pipeline done in {seconds:.0f} s")
    return 0


def _sweep_table(result) -> str:
    from vk.service.sweeps import sweep_table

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
    from vk.viability.vboc import INPUT_COLUMNS

    out = Path(args.out)
    _check_free_output(out, "--out", kind="file")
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
    norm = np.linalg.norm(X[:, 3:9], axis=1)
    if (norm == 0).any():
        raise UsageError(
            f"--input {args.input}: {int((norm == 0).sum())} rows have d = 0 (first: row {int(np.argmax(norm == 0))}); "
            "d is a twist direction"
        )
    X[:, 3:9] /= norm[:, None]  # every tool that takes d normalises it
    kernel = load_kernel(args.model, args.tracking_uri)
    phi = kernel(X) if len(X) else np.zeros(0)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    pq.write_table(table.append_column("phi", pa.array(phi, pa.float64())), tmp)
    tmp.replace(out)
    normalised = int((np.abs(norm - 1) > 1e-9).sum())
    info = {"output": str(out), "rows": len(phi), "d_normalised_rows": normalised, "model": args.model or "shipped"}
    print(json.dumps(info))  # JSON with or without --json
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
            f"in folder {d.get('path')} under the dataset root (data/vboc by default)\n"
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

    _check_free_output(args.out, "--out")
    kernel = load_kernel(args.model, args.tracking_uri)
    out = kernel.save(args.out)
    info = {"exported": str(out), "model": args.model or "shipped", "n_params": kernel.n_params}
    print(json.dumps(info))  # JSON with or without --json
    return 0


def _cmd_bench_kernel(args: argparse.Namespace) -> int:
    from vk.cli.bench import bench_kernel
    from vk.service.models import load_kernel

    report = bench_kernel(load_kernel(args.model, args.tracking_uri), calls=args.calls)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for name, row in report["per_call_us"].items():
            print(f"{name:<40} median {row['median']:8.1f} us   p99 {row['p99']:8.1f} us")
    return 0


def _presets(kind: str, default: str | None = None) -> str:
    from vk.config import presets

    names = ", ".join(presets(kind)) or "none"
    return f"{kind} preset ({names}) or YAML file" + (f" (default: {default})" if default else "")


JSON_HELP = "print the result as JSON (keys: see the README's CLI section)"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vk", description="Safe flight by learned viability kernels.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(parent, name: str, func, text: str) -> argparse.ArgumentParser:
        c = parent.add_parser(name, help=text, description=text)
        c.set_defaults(func=func, command_parser=c)
        return c

    def json_option(c: argparse.ArgumentParser, always: bool = False) -> None:
        c.add_argument("--json", action="store_true", help="accepted for uniformity: the output is JSON anyway"
                       if always else JSON_HELP)  # fmt: skip

    def model_options(c: argparse.ArgumentParser) -> None:
        c.add_argument(
            "--model",
            metavar="REF",
            help="kernel: a kernel folder, 'shipped', runs:/<run_id>, models:/<name>@<alias> or "
            "models:/<name>/<version> (default: the config's, else the shipped kernel)",
        )
        tracking_option(c)

    def tracking_option(c: argparse.ArgumentParser) -> None:
        c.add_argument(
            "--tracking-uri",
            metavar="URI",
            help="MLflow tracking URI (default: the config's mlflow.tracking_uri, else MLFLOW_TRACKING_URI, "
            "else sqlite:///mlflow.db in the working folder)",
        )

    def address_option(c: argparse.ArgumentParser) -> None:
        c.add_argument(
            "--address",
            metavar="RAY",
            help="Ray address host:6379, or 'auto' for the cluster started on this machine "
            "(default: RAY_ADDRESS, else a new local Ray)",
        )

    def workers_option(c: argparse.ArgumentParser) -> None:
        c.add_argument("--workers", type=_count, metavar="N", help="Ray workers (default: the config's, else all CPUs)")

    def flight_options(c: argparse.ArgumentParser) -> None:
        c.add_argument("--scenario", default="paper", help=_presets("scenario", "paper"))
        c.add_argument("--mpc", default="paper", help=_presets("mpc", "paper"))
        c.add_argument("--terminal", choices=("kernel", "equilibrium", "none"), help="override the MPC's terminal.kind")
        model_options(c)

    for name, func, text in (
        ("run", _cmd_run, "the main job on embedded defaults: the paper's flight with the shipped kernel"),
        ("simulate", _cmd_simulate, "a closed-loop flight: MPC + safe abort on the simulated plant"),
    ):
        fl = command(sub, name, func, text)
        flight_options(fl)
        fl.add_argument("--plant", default="nominal", help=_presets("plant", "nominal"))
        fl.add_argument("--out", metavar="DIR", help="new output folder (default: results/<scenario>-<terminal>-<UTC>)")
        json_option(fl)

    scn = command(sub, "scene", _cmd_scene, "a scenario's geometry: the greedy box at the start, printed and drawn")
    scn.add_argument("--scenario", default="paper", help=_presets("scenario", "paper"))
    scn.add_argument("--out", metavar="DIR", help="new output folder (default: results/<scenario>-<UTC timestamp>)")
    json_option(scn)

    box = command(sub, "box", _cmd_box, "greedy obstacle-free box around a position, as JSON {lo, hi, b}")
    box.add_argument("--obstacles", required=True, metavar="FILE",
                     help="obstacles JSON file: [{center: [x, y, z], size: [lx, ly, lz]}], m")  # fmt: skip
    box.add_argument("--position", required=True, type=_number, nargs=3, metavar=("X", "Y", "Z"),
                     help="the position p0 the box is grown around, m")  # fmt: skip
    box.add_argument("--half-width", type=_positive, nargs="+", default=[2.0], metavar="H",
                     help="initial box p0 +- H, m (1 value, or 3 per axis; default 2)")  # fmt: skip
    box.add_argument("--method", choices=("robust", "paper"), default="robust",
                     help="greedy shrinking: robust (vk's, default) or paper (Sec. IV-A as written)")  # fmt: skip
    box.add_argument("--radius", type=_nonnegative, metavar="R", help="safety radius r, m (default: the platform's)")
    box.add_argument("--platform", default="alpha-ted6r", help=_presets("platform", "alpha-ted6r") + ", for r")
    box.add_argument("--verbose", action="store_true", help="also print the eroded box and the moves")
    json_option(box, always=True)

    plat = command(sub, "platform", _cmd_platform, "allocation, hover input and hover-feasible tilts of a platform")
    plat.add_argument("--platform", default="alpha-ted6r", help=_presets("platform", "alpha-ted6r"))
    json_option(plat)

    lay = command(sub, "layouts", _cmd_layouts, "validate a layout file and list its layouts")
    lay.add_argument("file", help="layout JSON file: [{name, start, goal, obstacles}]")
    lay.add_argument("--platform", default="alpha-ted6r", help=_presets("platform", "alpha-ted6r") + ", for r")
    json_option(lay, always=True)

    gen = command(sub, "generate", _cmd_generate, "generate (or resume) a VBOC dataset on Ray")
    gen.add_argument("--config", default="quick", help=_presets("vboc", "quick"))
    address_option(gen)
    workers_option(gen)
    gen.add_argument("--root", metavar="DIR", help="output root folder (default: the config's)")
    json_option(gen)

    tr = command(
        sub, "train", _cmd_train, "a kernel training sweep: trials on Ray, runs in MLflow, the best registered"
    )
    tr.add_argument("--config", default="quick", help=_presets("train", "quick"))
    tr.add_argument("--dataset", help="dataset: a vboc preset, YAML or dataset folder (default: the config's)")
    address_option(tr)
    tracking_option(tr)
    json_option(tr)

    ev = command(sub, "evaluate", _cmd_evaluate, "closed-loop episodes over layouts x variants on Ray, with a report")
    ev.add_argument("--config", default="quick", help=_presets("eval", "quick"))
    ev.add_argument("--layouts", metavar="FILE", help="a layout file (JSON) instead of the config's generated layouts")
    ev.add_argument("--terminal", help="variants, e.g. kernel,equilibrium,none (abort on; default: the config's)")
    ev.add_argument("--model", metavar="REF", help="kernel reference (default: the config's, else the shipped kernel)")
    address_option(ev)
    workers_option(ev)
    tracking_option(ev)
    ev.add_argument("--no-mlflow", action="store_true", help="do not log an MLflow run")
    ev.add_argument("--out", metavar="DIR", help="output folder (default: <root>/<name>-<config hash>; re-run resumes)")
    json_option(ev)

    rp = command(sub, "report", _cmd_report, "draw one episode of an evaluation: 3D path, boxes, obstacles, traces")
    rp.add_argument("--episodes", required=True, metavar="DIR", help="the evaluation's output folder")
    rp.add_argument("--episode", required=True, metavar="ID", help="episode id (<layout>__<variant>)")
    rp.add_argument("--out", metavar="PNG", help="new PNG file (default: <folder>/episode-<id>.png)")
    rp.set_defaults(out_is="file")
    json_option(rp)

    pl = command(sub, "pipeline", _cmd_pipeline, "dataset -> training sweep -> evaluation, end to end")
    text = "the vboc, train and eval presets of this name (default: quick; --preset is the old name)"
    pl.add_argument("--config", "--preset", dest="config", default="quick", help=text)
    address_option(pl)
    tracking_option(pl)
    json_option(pl)

    kn = sub.add_parser("kernel", help="use a trained kernel: predict, info, export")
    ksub = kn.add_subparsers(dest="kernel", required=True, metavar="WHAT")
    kp = command(ksub, "predict", _cmd_kernel_predict, "add a phi column to a Parquet file with the 15 input columns")
    kp.add_argument("--input", required=True, metavar="FILE",
                    help="Parquet file with eta_0..2, d_0..5, b_0..5 (d is normalised, d = 0 refused)")  # fmt: skip
    kp.add_argument("--out", "--output", dest="out", required=True, metavar="FILE",
                    help="new Parquet file to write (--output is the old name)")  # fmt: skip
    model_options(kp)
    json_option(kp, always=True)
    kp.set_defaults(out_is="file")
    ki = command(ksub, "info", _cmd_kernel_info, "architecture, training data (horizon M, dt) and test metrics")
    model_options(ki)
    json_option(ki)
    ke = command(ksub, "export", _cmd_kernel_export, "copy a kernel (e.g. the champion) into a new folder")
    ke.add_argument("--out", required=True, metavar="DIR", help="new or empty folder")
    model_options(ke)
    json_option(ke, always=True)

    vb = sub.add_parser("vboc", help="single VBOC problems: solve, the y-axis slice, horizon adequacy")
    vsub = vb.add_subparsers(dest="vboc", required=True, metavar="WHAT")

    def ocp_options(c: argparse.ArgumentParser) -> None:
        c.add_argument("--config", default="quick", help=_presets("vboc", "quick") + ": platform, OCP, sampling")
        c.add_argument("--horizon", type=_integer(2), metavar="M", help="OCP steps M (default: the config's)")
        c.add_argument("--dt", type=_positive, metavar="S", help="OCP step, s (default: the config's)")
        c.add_argument("--substeps", type=_count, metavar="K", help="RK4 substeps per step (default: the config's)")
        text = "do not compile the NLP: no ~25 s compile when the user cache (VK_CACHE) is cold, but ~4x slower solves"
        c.add_argument("--no-jit", action="store_true", help=text)
        json_option(c)

    vs = command(vsub, "solve", _cmd_vboc_solve, "solve one problem (eta, d, b) and print gamma")
    vs.add_argument("--eta", type=_number, nargs=3, required=True, metavar="RAD", help="roll pitch yaw, rad")
    vs.add_argument("--d", type=_number, nargs=6, required=True, metavar="D",
                    help="twist direction [v; omega] (normalised; must be non-zero)")  # fmt: skip
    vs.add_argument("--b", type=_number, nargs=6, required=True, metavar="M",
                    help="box faces x_lo x_hi y_lo y_hi z_lo z_hi from p0, m (lo <= -r, hi >= r)")  # fmt: skip
    ocp_options(vs)

    vl = command(vsub, "slice", _cmd_vboc_slice, "the paper's Fig. 2 data: gamma along +-e_y across a box")
    vl.add_argument("--out", required=True, metavar="DIR", help="new output folder")
    vl.add_argument("--points", type=_count, default=41, help="positions across the box (default 41)")
    ocp_options(vl)

    vh = command(vsub, "horizon-check", _cmd_vboc_horizon, "re-solve a sample with a longer horizon: does gamma grow?")
    vh.add_argument("--problems", type=_count, default=60, help="random problems to compare (default 60)")
    vh.add_argument("--longer", type=_integer(3), metavar="M2", help="the longer horizon (default 1.5 M)")
    vh.add_argument("--threshold", type=_fraction, default=0.02, help="relative growth counted (default 0.02)")
    vh.add_argument("--seed", type=_count0, default=12345, help="sampling seed (default 12345)")
    ocp_options(vh)

    bench = sub.add_parser("bench", help="benchmarks (speed, not tests)")
    bsub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    bb = command(bsub, "box", _cmd_bench_box, "greedy box time per call and quality on random scenes")
    bb.add_argument("--sizes", type=_count, nargs="+", default=[3, 30, 300], help="obstacle counts (default 3 30 300)")
    bb.add_argument("--calls", type=_count, default=500, help="timed calls per size (default 500)")
    bb.add_argument("--scenes", type=_count0, default=2000, help="random scenes for the quality comparison (0: skip)")
    bb.add_argument("--seed", type=_count0, default=0, help="random seed (default 0)")
    json_option(bb)
    bv = command(bsub, "vboc", _cmd_bench_vboc, "labelled VBOC samples per second with 1 and 2 Ray workers")
    bv.add_argument("--config", default="quick", help=_presets("vboc", "quick"))
    bv.add_argument("--problems", type=_count, default=400, help="problems per run (default 400)")
    bv.add_argument("--workers", type=_count, nargs="+", default=[1, 2], help="worker counts to time (default 1 2)")
    json_option(bv)
    bk = command(bsub, "kernel", _cmd_bench_kernel, "kernel value and Jacobian time per call: numpy, CasADi")
    bk.add_argument("--calls", type=_count, default=2000, help="timed calls (default 2000)")
    model_options(bk)
    json_option(bk)
    bm = command(bsub, "mpc", _cmd_bench_mpc, "MPC step time on the paper flight, against IPOPT on the same steps")
    flight_options(bm)
    bm.add_argument("--baseline-every", type=_count, default=10, metavar="K",
                    help="solve IPOPT on every k-th step (default 10)")  # fmt: skip
    json_option(bm)
    return p


def _fail(args: argparse.Namespace, exc: Exception, code: int) -> int:
    """The error as argparse prints its own: the subcommand's usage, then ``vk <command>: error: ...``."""
    parser = getattr(args, "command_parser", None)
    if parser is not None and code == 2:
        parser.print_usage(sys.stderr)
    prog = parser.prog if parser is not None else "vk"
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    from pathlib import Path

    args = _parser().parse_args(argv)
    try:
        out = getattr(args, "out", None)
        if out and getattr(args, "out_is", "folder") == "folder" and Path(out).exists() and not Path(out).is_dir():
            raise FileExistsError(f"--out {out}: is a file, not a folder (never overwritten); choose another path")
        return args.func(args)
    except (ConfigError, UsageError, ModelRefError, KernelFormatError) as exc:
        return _fail(args, exc, 2)
    except Unreachable as exc:  # the cluster or the tracking server does not answer
        return _fail(args, exc, 3)
    except (ValueError, FileExistsError, FileNotFoundError, NotADirectoryError, IsADirectoryError) as exc:
        return _fail(args, exc, 1)


if __name__ == "__main__":
    sys.exit(main())
