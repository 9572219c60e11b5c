"""``vk evaluate`` (episodes on Ray, with a report), ``vk report`` (one episode drawn), ``vk pipeline``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from vk.cli.common import (
    TERMINAL_KINDS,
    UsageError,
    _presets,
    _replace,
    address_option,
    check_duration,
    check_set_prefixes,
    command,
    configured,
    json_option,
    out_option,
    set_label,
    set_option,
    tracking_option,
    workers_option,
)


def _eval_config(args: argparse.Namespace):
    """The evaluation config from --config, narrowed by --layouts, --terminal, --horizons, --speeds, --plants,
    --obstacle-speeds, --model, --workers."""
    from pathlib import Path

    from vk.config import load_eval

    cfg = load_eval(args.config or "quick")
    options: dict[str, tuple[str, object]] = {}
    layouts: list[tuple[str, str, object]] = []
    if args.layouts:
        path = Path(args.layouts)
        if not path.is_file():
            raise UsageError(f"--layouts: no such file {path}")
        name = "".join(c if c.isalnum() or c in "_.-" else "-" for c in path.stem) or "layouts"
        layouts = [("--layouts", "families", []), ("--layouts", "layout_file", str(path.resolve())),
                   ("--layouts", "name", name)]  # fmt: skip
    if args.terminal:
        kinds = [t.strip() for t in args.terminal.split(",") if t.strip()]
        bad = [t for t in kinds if t not in TERMINAL_KINDS]
        if bad or not kinds:
            raise UsageError(f"--terminal: expected a comma-separated list of {', '.join(TERMINAL_KINDS)}; got {bad}")
        options["--terminal"] = ("variants", [{"name": t, "terminal": t} for t in dict.fromkeys(kinds)])
    if args.horizons is not None:
        options["--horizons"] = ("horizons", _horizons(args.horizons))
    if args.sensing_ranges is not None:
        options["--sensing-ranges"] = ("sensing_ranges", _ranges(args.sensing_ranges))
    if args.speeds is not None:
        options["--speeds"] = ("speeds", _speeds(args.speeds))
    if args.plants is not None:
        options["--plants"] = ("plants", _plants(args.plants))
    if args.obstacle_speeds is not None:
        options["--obstacle-speeds"] = ("obstacle_speeds", _obstacle_speeds(args.obstacle_speeds))
    options |= {
        "--model": ("model", args.model),
        "--workers": ("workers", args.workers),
        "--tracking-uri": ("mlflow.tracking_uri", args.tracking_uri),
    }
    cfg = configured(cfg, args)  # --set first: the options below win
    return _replace(cfg, [*layouts, *((o, p, v) for o, (p, v) in options.items() if v is not None)])


def _number_list(text: str, option: str, convert, what: str, example: str) -> list:
    """``text`` as a comma-separated list of ``convert``-ed values, or a :class:`UsageError` naming ``option``."""
    try:
        return [convert(t.strip()) for t in text.split(",")]
    except ValueError:
        raise UsageError(f"{option}: expected a comma-separated list of {what}, e.g. {example}; got {text!r}") from None


def _horizons(text: str) -> list[int]:
    """``--horizons 15,25,40``: a comma-separated list of integers (their range is the config's check)."""
    return _number_list(text, "--horizons", int, "integers", "15,25,40")


def _ranges(text: str) -> list[float]:
    """``--sensing-ranges 1,1.5,2``: a comma-separated list of numbers (m; their range is the config's check)."""
    return _number_list(text, "--sensing-ranges", float, "numbers (m)", "1.5,2,3")


def _speeds(text: str) -> list[float]:
    """``--speeds 1,2,4,6``: a comma-separated list of cruise speeds (m/s), each finite and > 0, no duplicates."""
    values = _number_list(text, "--speeds", float, "numbers (m/s)", "1,2,4,6")
    bad = [t.strip() for t, v in zip(text.split(","), values, strict=True) if not (math.isfinite(v) and v > 0)]
    if bad:
        raise UsageError(f"--speeds: every speed must be a finite number > 0 (m/s); got {', '.join(bad)} in {text!r}")
    if len(set(values)) != len(values):
        raise UsageError(f"--speeds: duplicate speeds in {text!r}")
    return values


def _obstacle_speeds(text: str) -> list[float]:
    """``--obstacle-speeds 0.5,1,2``: a comma-separated list of obstacle speeds (m/s), each finite, > 0 and at most
    MAX_OBSTACLE_SPEED_MPS, no duplicates."""
    from vk.config.base import MAX_OBSTACLE_SPEED_MPS

    values = _number_list(text, "--obstacle-speeds", float, "numbers (m/s)", "0.5,1,2")
    bad = [t.strip() for t, v in zip(text.split(","), values, strict=True)
           if not (math.isfinite(v) and 0 < v <= MAX_OBSTACLE_SPEED_MPS)]  # fmt: skip
    if bad:
        raise UsageError(f"--obstacle-speeds: every speed must be a finite number in (0, {MAX_OBSTACLE_SPEED_MPS:g}] "
                         f"(m/s, MAX_OBSTACLE_SPEED_MPS); got {', '.join(bad)} in {text!r}")  # fmt: skip
    if len(set(values)) != len(values):
        raise UsageError(f"--obstacle-speeds: duplicate speeds in {text!r}")
    return values


def _plants(text: str) -> list[str]:
    """``--plants nominal,mismatch,input_delay=1``: a comma-separated list of plants (presets, YAML files or inline
    specs ``<base>+<field>=<value>``), each loaded here, no empty entries, no duplicates."""
    from vk.config import ConfigError, load_plant

    names = [t.strip() for t in text.split(",")]
    if not any(names) or "" in names:
        raise UsageError(f"--plants: expected a comma-separated list of plants, e.g. nominal,mismatch,wind_x=2; "
                         f"got {text!r}")  # fmt: skip
    if len(set(names)) != len(names):
        raise UsageError(f"--plants: duplicate plants in {text!r}")
    for name in names:
        try:
            load_plant(name)
        except ConfigError as exc:
            reasons = "; ".join(f"{path}: {why}" if path else why for path, why in exc.errors)
            raise UsageError(f"--plants: plant {name!r}: {reasons}") from None
    return names


def _eval_checks(cfg, args: argparse.Namespace, prefix: str = "", tracking: bool = True) -> None:
    """What the evaluation ``cfg`` needs that its config alone does not check, before any work: its episode
    budget lasts a control step of every MPC it flies, and its tracking URI (``tracking``) is well formed and
    answers (exit 2 / exit 3)."""
    from vk.config import load_mpc
    from vk.service.outputs import check_tracking

    label = set_label(args, f"{prefix}duration", f"--config {args.config or 'quick'}: {prefix}duration")
    for mpc in dict.fromkeys([cfg.mpc, *(v.mpc for v in cfg.variants if v.mpc)]):
        check_duration(cfg.duration, load_mpc(mpc).ts, label, f"mpc {mpc}: ts")
    if tracking:
        uri = getattr(args, "tracking_uri", None)
        key = f"{prefix}mlflow.tracking_uri"
        source = "--tracking-uri" if uri else set_label(args, key, key)
        check_tracking(uri or cfg.mlflow.tracking_uri, source)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from vk.service.evaluate import evaluate

    cfg = _eval_config(args)
    _eval_checks(cfg, args, tracking=not args.no_mlflow)  # before --bench, before the evaluation's own checks
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    from vk.service.bench import bench_study

    bench = bench_study(cfg, log) if args.bench else None  # before the sweep: on an idle machine
    summary = evaluate(cfg, address=args.address, out_dir=args.out, tracking=not args.no_mlflow, progress=log,
                       bench=bench)  # fmt: skip
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2, default=str))
    else:
        print(_eval_table(summary))
    return 0


def _eval_table(summary: dict) -> str:
    lines = [
        f"{'variant':<16} {'n':>4}  {'success':>22}  {'collision':>22}  {'abort':>6} {'timeout':>7} "
        f"{'no-route':>8} {'error':>5}"
    ]

    def rate(o: dict, key: str) -> str:
        lo, hi = o[key]["ci95"]
        return f"{100 * o[key]['rate']:5.1f} % [{100 * lo:4.1f}, {100 * hi:5.1f}]"

    for name, v in summary["variants"].items():
        o = v["outcomes"]
        aborts = o["abort-triggered"]["count"] + o["abort-failed"]["count"]
        lines.append(
            f"{name:<16} {v['n']:>4}  {rate(o, 'success'):>22}  {rate(o, 'collision'):>22}  {aborts:>6} "
            f"{o['timeout']['count']:>7} {o.get('no-route', {}).get('count', 0):>8} {o['error']['count']:>5}"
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
    import pandas as pd

    from vk.config import ConfigError, EvalConfig, validate
    from vk.geometry.layouts import load_layouts
    from vk.service.eval_plots import plot_episode
    from vk.service.outputs import check_output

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
    check_output(out, "--out", kind="file")  # the default path too (a given --out was checked before)
    stored = root / "config.json"
    try:  # the radius the evaluation flew with: its own platform's
        r = validate(EvalConfig, json.loads(stored.read_text()), str(stored)).platform.safety_radius
    except (OSError, ValueError) as exc:
        reason = exc if isinstance(exc, ConfigError) else f"{stored}: {exc}"
        raise UsageError(f"--episodes: {root} holds no readable evaluation config ({reason})") from None
    layout = _flown_layout(root, args.episode, layouts[layout_name])
    extra: dict[str, Path] = {}
    if layout.moving and len(df):  # moving obstacles: snapshots and an animation beside the PNG
        extra = {"snapshots": out.with_name(f"{out.stem}-snapshots.png"), "gif": out.with_suffix(".gif")}
        for p in extra.values():
            check_output(p, "--out", kind="file")
    plot_episode(df, layout, r, out, title=args.episode)
    if extra:
        import matplotlib.pyplot as plt

        from vk.service.moving_plots import animate_episode, plot_snapshots

        plt.close(plot_snapshots(df, layout, r, extra["snapshots"], title=args.episode))
        animate_episode(df, layout, r, extra["gif"], title=args.episode)
    if args.json:
        print(json.dumps({"png": str(out), "episode": args.episode, **{k: str(p) for k, p in extra.items()}}))
    else:
        print("\n".join(str(p) for p in [out, *extra.values()]))
    return 0


def _flown_layout(root, episode: str, layout):
    """The layout an episode flew: at its cell's obstacle speed (the ``obstacle_speed`` of its stored row, else the
    ``@o<speed>`` of its cell name; :func:`vk.service.episodes.flown_layout`)."""
    import re

    from vk.geometry.layouts import at_obstacle_speed

    speed = None
    row_file = root / "episodes" / f"{episode}.json"
    try:
        value = json.loads(row_file.read_text()).get("obstacle_speed") if row_file.is_file() else None
        speed = float(value) if value is not None and math.isfinite(float(value)) else None
    except (OSError, ValueError, TypeError):
        speed = None
    if speed is None:
        m = re.search(r"@o([0-9.eE+-]+)(?=@|$)", episode.split("__", 1)[-1])
        speed = float(m.group(1)) if m else None
    return at_obstacle_speed(layout, speed)


def _cmd_pipeline(args: argparse.Namespace) -> int:
    from vk.config import load_eval, load_train, load_vboc
    from vk.service.pipeline import run_pipeline

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    check_set_prefixes(args, ("vboc", "train", "eval"))
    vboc = configured(load_vboc(args.config), args, prefix="vboc")
    train = configured(load_train(args.config), args, prefix="train")
    ev = configured(load_eval(args.config), args, prefix="eval")
    _eval_checks(ev, args, "eval.", tracking=False)  # the tracking URIs: run_pipeline checks them before step 1
    result = run_pipeline(args.config, args.address, args.tracking_uri, log, vboc=vboc, train=train, ev=ev)
    summary, uri = result["evaluation"], result["tracking_uri"]
    if args.json:
        print(json.dumps(result | {"evaluation": {k: v for k, v in summary.items() if k != "config"}}, indent=2,
                         default=str))  # fmt: skip
        return 0
    print(_eval_table(summary))
    print(f"registered model: {result['model']} (version {result['model_version']})")
    print(f"MLflow: {uri}")
    if uri.startswith("sqlite:"):
        print(f"  browse: mlflow ui --backend-store-uri {uri}   (then open http://127.0.0.1:5000)")
    print(f"pipeline done in {result['seconds']:.0f} s")
    return 0


def add_parser(sub) -> None:
    ev = command(sub, "evaluate", _cmd_evaluate, "closed-loop episodes over layouts x variants on Ray, with a report")
    ev.add_argument("--config", default="quick", help=_presets("eval", "quick"))
    ev.add_argument("--layouts", metavar="FILE", help="a layout file (JSON) instead of the config's generated layouts")
    ev.add_argument("--terminal", help="variants, e.g. kernel,equilibrium,none (abort on; default: the config's)")
    ev.add_argument("--horizons", metavar="N,N,...",
                    help="run every variant at each MPC horizon N on the same layouts, e.g. 15,25,40,60")  # fmt: skip
    ev.add_argument("--sensing-ranges", metavar="R,R,...",
                    help="run every variant at each sensing range R (m; >= box.half_width) on the same layouts, "
                         "e.g. 2,3,4")  # fmt: skip
    ev.add_argument("--speeds", metavar="V,V,...",
                    help="run every variant at each requested cruise speed v (m/s; route guidance) on the same "
                         "layouts, e.g. 1,2,4,6")  # fmt: skip
    ev.add_argument("--plants", metavar="P,P,...",
                    help="run every variant at each simulated plant on the same layouts: presets, YAML files or "
                         "inline specs <base>+<field>=<value>[+...] (a bare <field>=<value> means nominal+...), "
                         "e.g. nominal,mismatch,mismatch+input_delay=1,wind_x=2")  # fmt: skip
    ev.add_argument("--obstacle-speeds", metavar="V,V,...",
                    help="run every variant with the layouts' moving obstacles at each speed (m/s; each keeps where "
                         "and when it crosses the start-goal line) on the same layouts, e.g. 0.5,1,2")  # fmt: skip
    ev.add_argument("--bench", action="store_true",
                    help="before the sweep, time the MPC step (vk bench mpc) at each horizon and terminal; stored as "
                         "bench.json in the evaluation folder and drawn in the report")  # fmt: skip
    ev.add_argument("--model", metavar="REF", help="kernel reference (default: the config's, else the shipped kernel)")
    address_option(ev)
    workers_option(ev)
    tracking_option(ev)
    ev.add_argument("--no-mlflow", action="store_true", help="do not log an MLflow run")
    out_option(ev, "folder", "output folder (default: <root>/<name>-<config hash>)", resume="config.json",
               what="evaluation")  # fmt: skip
    set_option(ev, "a field of the eval config", "duration=2")
    json_option(ev)

    rp = command(sub, "report", _cmd_report, "draw one episode of an evaluation: 3D path, boxes, obstacles, traces")
    rp.add_argument("--episodes", required=True, metavar="DIR", help="the evaluation's output folder")
    rp.add_argument("--episode", required=True, metavar="ID", help="episode id (<layout>__<variant>)")
    out_option(rp, "file", "the PNG file to draw (default: <folder>/episode-<id>.png)", what="figure")
    json_option(rp)

    pl = command(sub, "pipeline", _cmd_pipeline, "dataset -> training sweep -> evaluation, end to end")
    text = "the vboc, train and eval presets of this name (default: quick; --preset is the old name)"
    pl.add_argument("--config", "--preset", dest="config", default="quick", help=text)
    address_option(pl)
    tracking_option(pl)
    set_option(
        pl, "a field of the vboc, train or eval config: the key starts with vboc., train. or eval.", "vboc.problems=200"
    )
    json_option(pl)
