"""``vk kernel predict | info | export | falsesafe | certify | uncertain`` (use or check a trained kernel) and
``vk train``."""

from __future__ import annotations

import argparse
import json

from vk.cli.common import (
    UsageError,
    _count,
    _presets,
    address_option,
    command,
    configured,
    json_option,
    model_options,
    out_option,
    set_label,
    set_option,
    tracking_option,
    workers_option,
)


def _cmd_train(args: argparse.Namespace) -> int:
    from vk.config import load_train
    from vk.service.outputs import check_tracking
    from vk.service.sweeps import run_sweep

    dataset = args.dataset
    if dataset is not None and "," in dataset:  # a union: --dataset base,counterexamples
        dataset = tuple(d.strip() for d in dataset.split(",") if d.strip())
    cfg = configured(load_train(args.config), args, {"--dataset": ("dataset", dataset)})
    source = "--tracking-uri" if args.tracking_uri else set_label(args, "mlflow.tracking_uri", "mlflow.tracking_uri")
    check_tracking(args.tracking_uri or cfg.mlflow.tracking_uri, source)  # well formed and answering, before any work
    result = run_sweep(cfg, address=args.address, tracking_uri=args.tracking_uri)
    if args.json:
        print(json.dumps(result.to_json(), indent=2, default=str))
    else:
        print(_sweep_table(result))
        print(f"MLflow: {result.tracking_uri} (experiment {cfg.mlflow.experiment}, parent run {result.parent_run_id})")
        if result.tracking_uri.startswith("sqlite:"):
            print(f"  browse: mlflow ui --backend-store-uri {result.tracking_uri}   (then open http://127.0.0.1:5000)")
    return 0 if result.champion is not None and result.champion.get("alias") else 1


def _sweep_table(result) -> str:
    from vk.service.sweeps import sweep_table

    c = result.champion
    if c and c.get("alias"):
        last = f"champion: {c['name']} -> models:/{c['model']}@{c['alias']} (version {c['version']}, run {c['run_id']})"
    elif c:
        why = f"; gate: {c['gate']['reason']}" if c.get("gate") else ""
        last = f"champion candidate: {c['name']} -> models:/{c['model']}/{c['version']}, NOT promoted{why}"
    else:
        last = "no champion: no finished trial met the over-estimation bound"
    return sweep_table(result.trials) + last


def _cmd_kernel_predict(args: argparse.Namespace) -> int:
    from vk.service.predict import predict_file

    info = predict_file(args.model, args.input, args.out, args.tracking_uri)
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
    if d and d.get("parts"):  # a union of datasets: each part by name, hash and folder
        print(f"trained on a union of {len(d['parts'])} datasets ({d.get('union_hash')}, {d.get('labelled')} labels) "
              "in folders under the dataset root (data/vboc by default):")  # fmt: skip
        for part in d["parts"]:
            src = f", counterexamples of {part['source_model']}" if part.get("source_model") else ""
            print(f"  {part.get('name')} ({part.get('config_hash')}, {part.get('labelled')} labels{src}) "
                  f"in folder {part.get('path')}")  # fmt: skip
    elif d:
        print(f"trained on dataset {d.get('name')} ({d.get('config_hash')}, {d.get('labelled')} labels) "
              f"in folder {d.get('path')} under the dataset root (data/vboc by default)")  # fmt: skip
    if d:
        print(f"  labelled with OCP horizon M = {d.get('horizon')}, dt = {d.get('dt')} s; platform {d.get('platform')}")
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

    kernel = load_kernel(args.model, args.tracking_uri)  # --out was checked before the command ran
    out = kernel.save(args.out)
    info = {"exported": str(out), "model": args.model or "shipped", "n_params": kernel.n_params}
    print(json.dumps(info))  # JSON with or without --json
    return 0


#: the check's arguments by their service names (``CheckInputError.argument``), as the user typed them
_FALSESAFE_ARGS = {"eval_dir": "EVAL_DIR", "samples": "--samples", "sample": "--sample", "models": "--models",
                   "variants": "--variants",
                   "model": "--model", "vboc": "--vboc", "shard_size": "--shard-size"}  # fmt: skip


def _names(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def _cmd_kernel_falsesafe(args: argparse.Namespace) -> int:
    from vk.service.falsesafe import CheckInputError, check_evaluation

    try:
        result = check_evaluation(
            args.eval_dir,
            args.samples,
            _names(args.models),
            args.seed,
            args.out,
            variants=_names(args.variants),
            modes=_names(args.modes),
            sample=args.sample,
            vboc=args.vboc,
            model=args.model,
            shard_size=args.shard_size,
            address=args.address,
            workers=args.workers,
            progress=(lambda _: None) if args.json else print,
        )
    except CheckInputError as exc:
        raise UsageError(f"{_FALSESAFE_ARGS.get(exc.argument, exc.argument)}: {exc}") from None
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2, default=str))
        return 0
    print(result["table"], end="")
    r = result["run"]
    rate = f", {r['states_per_s']:.2f} states/s" if r["states_per_s"] else ""
    print(f"{result['states']} checks ({r['states_solved']} solved in this run, {r['wall_s']:.1f} s{rate}) -> "
          f"{result['out_dir']} (falsesafe.parquet, falsesafe.json, falsesafe.md)")  # fmt: skip
    return 0


_CERTIFY_ARGS = {"dataset": "--dataset", "episodes": "--episodes", "alphas": "--alphas", "problems": "--problems",
                 "near_walls": "--near-walls", "near_wall_gap": "--near-wall-gap", "model": "MODEL",
                 "counterexample_alpha": "--counterexample-alpha", "vboc": "--vboc", "samples": "--problems",
                 "certify": "--out"}  # fmt: skip


def _alphas(text: str) -> list[float]:
    try:
        values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected margins like 0,0.05, got {text!r}") from None
    if not values or any(not 0 <= a < 1 for a in values):
        raise argparse.ArgumentTypeError(f"each margin must lie in [0, 1), got {text!r}")
    return values


def _cmd_kernel_certify(args: argparse.Namespace) -> int:
    from vk.service.certification import CertifyInputError, certify

    try:
        result = certify(
            args.model,
            args.out,
            dataset=args.dataset,
            episodes=args.episodes,
            problems=args.problems,
            seed=args.seed,
            near_wall_share=args.near_walls,
            near_wall_gap=args.near_wall_gap,
            alphas=args.alphas,
            counterexample_alpha=args.counterexample_alpha,
            vboc=args.vboc,
            tracking_uri=args.tracking_uri,
            address=args.address,
            workers=args.workers,
            progress=(lambda _: None) if args.json else print,
        )
    except CertifyInputError as exc:
        raise UsageError(f"{_CERTIFY_ARGS.get(exc.argument, exc.argument)}: {exc}") from None
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2, default=str))
        return 0
    print(result["table"], end="")
    print(f"{result['counterexamples']} counterexamples -> {result['out_dir']} (certify.json, certify.md, "
          "counterexamples.parquet)")  # fmt: skip
    return 0


def _cmd_kernel_uncertain(args: argparse.Namespace) -> int:
    from vk.config import ConfigError
    from vk.service.uncertain import summary_table, uncertain_margin

    if not 0 <= args.alpha < 1:
        raise UsageError(f"--alpha: must be in [0, 1), got {args.alpha:g}")
    try:
        summary = uncertain_margin(
            args.plant, args.vboc, args.problems, args.seed, args.alpha, args.out,
            progress=None if args.json else print,
        )  # fmt: skip
    except ConfigError as exc:
        raise UsageError(f"--plant / --vboc: {exc}") from None
    except ValueError as exc:
        raise UsageError(f"--plant: {exc}") from None
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(summary_table(summary), end="")
    return 0


def add_parser(sub, which: tuple[str, ...] = ("train", "kernel")) -> None:
    """The group's commands, those of ``which`` (in ``vk --help``, train and kernel are not side by side)."""
    if "train" in which:
        _add_train(sub)
    if "kernel" in which:
        _add_kernel(sub)


def _add_train(sub) -> None:
    tr = command(
        sub, "train", _cmd_train, "a kernel training sweep: trials on Ray, runs in MLflow, the best registered"
    )
    tr.add_argument("--config", default="quick", help=_presets("train", "quick"))
    tr.add_argument(
        "--dataset", help="dataset: a vboc preset, YAML or dataset folder, or a union A,B,... (default: the config's)"
    )
    address_option(tr)
    tracking_option(tr)
    set_option(tr, "a field of the train config", "optim.epochs=5")
    json_option(tr)


def _add_kernel(sub) -> None:
    kn = sub.add_parser(
        "kernel", help="use or check a trained kernel: predict, info, export, falsesafe, certify, uncertain"
    )
    ksub = kn.add_subparsers(dest="kernel", required=True, metavar="WHAT")
    kp = command(ksub, "predict", _cmd_kernel_predict, "add a phi column to a Parquet file with the 15 input columns")
    kp.add_argument("--input", required=True, metavar="FILE",
                    help="Parquet file with eta_0..2, d_0..5, b_0..5 (d is normalised, d = 0 refused)")  # fmt: skip
    kp.add_argument("--out", "--output", dest="out", required=True, metavar="FILE",
                    help="new Parquet file to write (--output is the old name); never overwritten: an existing "
                         "file is refused (exit 1)")  # fmt: skip
    model_options(kp)
    json_option(kp, always=True)
    kp.set_defaults(out_is="file", out_resume=None, out_what="table")
    ki = command(ksub, "info", _cmd_kernel_info, "architecture, training data (horizon M, dt) and test metrics")
    model_options(ki)
    json_option(ki)
    ke = command(ksub, "export", _cmd_kernel_export, "copy a kernel (e.g. the champion) into a new folder")
    out_option(ke, "folder", "the folder to copy the kernel into", what="kernel export", required=True)
    model_options(ke)
    json_option(ke, always=True)
    kf = command(ksub, "falsesafe", _cmd_kernel_falsesafe,
                 "re-solve VBOC on an evaluation's visited states the kernel called viable: the false-safe rate "
                 "per variant, plant and model, on Ray")  # fmt: skip
    kf.add_argument("eval_dir", metavar="EVAL_DIR", help="an evaluation folder (`vk evaluate --out`)")
    kf.add_argument(
        "--samples",
        type=_count,
        default=200,
        metavar="N",
        help="states per cell (variant, plant), drawn among the kernel-viable ones (default: 200)",
    )
    kf.add_argument(
        "--models",
        default="nominal,mismatch",
        metavar="M,M",
        help="models to re-solve with: nominal (the controller's platform) and plant presets or "
        "files, e.g. mismatch (default: nominal,mismatch)",
    )
    kf.add_argument("--seed", type=int, default=0, help="the sample's seed (default: 0)")
    out_option(kf, "folder", "output folder (default: EVAL_DIR/falsesafe; a re-run of the same check resumes there)",
               resume="manifest.json", what="check")  # fmt: skip
    kf.add_argument("--variants", metavar="V,V", help="variants to check (default: every variant of the evaluation)")
    kf.add_argument(
        "--modes",
        default="nominal",
        metavar="MODE,MODE",
        help="supervisor modes whose steps are sampled (default: nominal, the MPC's own steps)",
    )
    kf.add_argument(
        "--sample",
        choices=("uniform", "boundary"),
        default="uniform",
        help="which kernel-viable states: drawn uniformly, or the N nearest the kernel's boundary (smallest h / phi)",
    )
    kf.add_argument("--vboc", default="paper", help=_presets("vboc", "paper") + ": the OCP re-solved")
    kf.add_argument("--shard-size", type=_count, default=25, metavar="N", help="states per Ray task (default: 25)")
    kf.add_argument(
        "--model", metavar="REF", help="the kernel, when not the evaluation's own (its config's model; default)"
    )
    address_option(kf)
    workers_option(kf)
    json_option(kf)
    kc = command(ksub, "certify", _cmd_kernel_certify,
                 "the kernel against certified VBOC labels (a dataset, generated on Ray when missing, or an "
                 "evaluation's visited states, re-solved on Ray): false-safe rate with 95 % intervals, relative "
                 "error, near walls; the counterexamples as Parquet, MLflow metrics on a model version")  # fmt: skip
    kc.add_argument(
        "model",
        metavar="MODEL",
        help="kernel: a folder, 'shipped', 'shipped-ipopt', runs:/<run_id>, models:/<name>@<alias> or "
        "models:/<name>/<n>",
    )
    src = kc.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", metavar="REF",
                     help="a VBOC preset or YAML file (generated or resumed; a fresh test set: a new --seed) or a "
                          "dataset folder")  # fmt: skip
    src.add_argument("--episodes", metavar="EVAL_DIR", help="an evaluation folder: its kernel-viable visited states")
    out_option(kc, "folder", "output folder (a re-run of the same certification resumes there)",
               resume="manifest.json", what="certify run", required=True)  # fmt: skip
    kc.add_argument(
        "--problems",
        type=_count,
        metavar="N",
        help="with a preset: its problem count; with --episodes: states per cell (default 200)",
    )
    kc.add_argument(
        "--seed",
        type=int,
        metavar="S",
        help="with a preset: its seed (a new seed: problems never seen); with --episodes: the sample's",
    )
    kc.add_argument(
        "--near-walls",
        type=float,
        metavar="SHARE",
        help="with a preset: the share of problems moved next to a wall (sampling.near_wall_share)",
    )
    kc.add_argument(
        "--near-wall-gap",
        type=float,
        default=0.1,
        metavar="M",
        help="near a wall: the smallest clearance min_j |b_j| - r below M metres (default 0.1)",
    )
    kc.add_argument("--alphas", type=_alphas, default=[0.0, 0.05], metavar="A,A",
                    help="the margins of the false-safe rate (default 0,0.05)")  # fmt: skip
    kc.add_argument("--counterexample-alpha", type=float, default=0.0, metavar="A",
                    help="counterexamples: (1 - A) phi > gamma* (default 0)")  # fmt: skip
    kc.add_argument("--vboc", default="paper", help=_presets("vboc", "paper") + ": the OCP (with --episodes)")
    tracking_option(kc)
    address_option(kc)
    workers_option(kc)
    json_option(kc)
    ku = command(ksub, "uncertain", _cmd_kernel_uncertain,
                 "VBOC labels for the nominal model and every vertex of a plant's mismatch on sampled problems: "
                 "kappa = uncertain / nominal label and the kernel margin alpha_u it implies")  # fmt: skip
    ku.add_argument(
        "--plant", default="mismatch", help="the uncertain set: a plant preset, file or spec (default: mismatch)"
    )
    ku.add_argument(
        "--vboc", default="paper", help=_presets("vboc", "paper") + ": the OCP and its problem distribution"
    )
    ku.add_argument("--problems", type=_count, default=200, metavar="N", help="problems to sample (default: 200)")
    ku.add_argument("--seed", type=int, default=0, help="problem i is drawn from default_rng([seed, i]) (default: 0)")
    ku.add_argument("--alpha", type=float, default=0.05, help="the nominal kernel's calibration margin (default: 0.05)")
    out_option(ku, "file", "write the per-problem table (Parquet)", what="table")
    json_option(ku)
