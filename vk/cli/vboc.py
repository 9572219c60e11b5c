"""``vk vboc solve | slice | horizon-check`` (single VBOC problems) and ``vk generate`` (a dataset on Ray)."""

from __future__ import annotations

import argparse
import json

import numpy as np

from vk.cli.common import (
    UsageError,
    _count,
    _count0,
    _fraction,
    _integer,
    _number,
    _positive,
    _presets,
    _unit_direction,
    address_option,
    command,
    configured,
    json_option,
    out_option,
    set_option,
    workers_option,
)


def _cmd_generate(args: argparse.Namespace) -> int:
    from vk.config import load_vboc
    from vk.service.datasets import SourceError
    from vk.service.generate import generate

    cfg = configured(
        load_vboc(args.config), args, {"--workers": ("workers", args.workers), "--root": ("root", args.root)}
    )
    if args.from_certify is not None:
        from vk.config.vboc import VbocSourceConfig

        if args.boundary < 0 or args.near_walls < 0:
            raise UsageError("--boundary / --near-walls: must be >= 0")
        source = VbocSourceConfig(certify=args.from_certify, boundary=args.boundary, near_walls=args.near_walls,
                                  model=args.model)  # fmt: skip
        name = args.name or f"{cfg.name}-cex"
        cfg = type(cfg).model_validate(
            cfg.model_dump(mode="json") | {"name": name, "problems": 1, "source": source.model_dump(mode="json")}
        )
    elif args.boundary or args.near_walls or args.model or args.name:
        raise UsageError("--boundary / --near-walls / --model / --name: only with --from-certify")
    try:
        manifest = generate(cfg, address=args.address)
    except SourceError as exc:
        option = {"source.certify": "--from-certify", "source.model": "--model"}.get(exc.field, "--from-certify")
        raise UsageError(f"{option}: {exc}") from None
    report = {k: manifest[k] for k in ("path", "totals", "throughput", "horizon", "dt")}
    if args.json:
        print(json.dumps(report, indent=2, default=str))
    else:
        t = manifest["totals"]
        print(f"dataset {manifest['path']}: {t.get('labelled')} labelled of {t.get('problems')} problems")
    return 0


def _vboc_setup(args: argparse.Namespace):
    from vk.config import load_vboc

    return configured(
        load_vboc(args.config),
        args,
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


def add_parser(sub, which: tuple[str, ...] = ("generate", "vboc")) -> None:
    """The group's commands, those of ``which`` (in ``vk --help``, generate and vboc are not side by side)."""
    if "generate" in which:
        _add_generate(sub)
    if "vboc" in which:
        _add_vboc(sub)


def _add_generate(sub) -> None:
    gen = command(sub, "generate", _cmd_generate, "generate (or resume) a VBOC dataset on Ray")
    gen.add_argument("--config", default="quick", help=_presets("vboc", "quick"))
    address_option(gen)
    workers_option(gen)
    gen.add_argument("--root", metavar="DIR", help="output root folder (default: the config's)")
    gen.add_argument("--from-certify", metavar="CERT_DIR",
                     help="a counterexample dataset: the problems of a `vk kernel certify` run (its counterexamples), "
                          "with the config's platform, OCP and seed (folder <name>-cex-<hash>)")  # fmt: skip
    gen.add_argument(
        "--boundary",
        type=int,
        default=0,
        metavar="N",
        help="with --from-certify: N perturbations of the counterexamples (near the kernel's boundary)",
    )
    gen.add_argument("--near-walls", type=int, default=0, metavar="N",
                     help="with --from-certify: N random problems next to a wall, d into it")  # fmt: skip
    gen.add_argument("--model", metavar="REF", help="with --from-certify: refuse a certify run of another model")
    gen.add_argument("--name", help="with --from-certify: the dataset's name (default: <config name>-cex)")
    set_option(gen, "a field of the vboc config", "problems=2000")
    json_option(gen)


def _add_vboc(sub) -> None:
    vb = sub.add_parser("vboc", help="single VBOC problems: solve, the y-axis slice, horizon adequacy")
    vsub = vb.add_subparsers(dest="vboc", required=True, metavar="WHAT")

    def ocp_options(c: argparse.ArgumentParser) -> None:
        c.add_argument("--config", default="quick", help=_presets("vboc", "quick") + ": platform, OCP, sampling")
        c.add_argument("--horizon", type=_integer(2), metavar="M", help="OCP steps M (default: the config's)")
        c.add_argument("--dt", type=_positive, metavar="S", help="OCP step, s (default: the config's)")
        c.add_argument("--substeps", type=_count, metavar="K", help="RK4 substeps per step (default: the config's)")
        text = "do not compile the NLP: no ~25 s compile when the user cache (VK_CACHE) is cold, but ~4x slower solves"
        c.add_argument("--no-jit", action="store_true", help=text)
        set_option(c, "a field of the vboc config", "ocp.dt=0.02")
        json_option(c)

    vs = command(vsub, "solve", _cmd_vboc_solve, "solve one problem (eta, d, b) and print gamma")
    vs.add_argument("--eta", type=_number, nargs=3, required=True, metavar="RAD", help="roll pitch yaw, rad")
    vs.add_argument("--d", type=_number, nargs=6, required=True, metavar="D",
                    help="twist direction [v; omega] (normalised; must be non-zero)")  # fmt: skip
    vs.add_argument("--b", type=_number, nargs=6, required=True, metavar="M",
                    help="box faces x_lo x_hi y_lo y_hi z_lo z_hi from p0, m (lo <= -r, hi >= r)")  # fmt: skip
    ocp_options(vs)

    vl = command(vsub, "slice", _cmd_vboc_slice, "the paper's Fig. 2 data: gamma along +-e_y across a box")
    out_option(vl, "folder", "output folder", what="slice", required=True)
    vl.add_argument("--points", type=_count, default=41, help="positions across the box (default 41)")
    ocp_options(vl)

    vh = command(vsub, "horizon-check", _cmd_vboc_horizon, "re-solve a sample with a longer horizon: does gamma grow?")
    vh.add_argument("--problems", type=_count, default=60, help="random problems to compare (default 60)")
    vh.add_argument("--longer", type=_integer(3), metavar="M2", help="the longer horizon (default 1.5 M)")
    vh.add_argument("--threshold", type=_fraction, default=0.02, help="relative growth counted (default 0.02)")
    vh.add_argument("--seed", type=_count0, default=12345, help="sampling seed (default 12345)")
    ocp_options(vh)
