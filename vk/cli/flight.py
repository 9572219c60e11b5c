"""``vk run``, ``vk simulate``, ``vk scene``: one flight, one scene."""

from __future__ import annotations

import argparse
import json
import sys

from vk.cli.common import (
    _presets,
    command,
    configured,
    flight_configs,
    flight_options,
    json_option,
    out_option,
    set_option,
)

FLIGHT_SET = "a field of the scenario, MPC or plant config: the key starts with scenario., mpc. or plant."


def _cmd_run(args: argparse.Namespace) -> int:
    """The main job: the paper's flight with the shipped kernel (``vk simulate`` with defaults)."""
    return _cmd_simulate(args)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from vk.service.flight import format_flight, run_flight, with_guidance
    from vk.service.scene import default_out_dir

    scenario, cfg, plant = flight_configs(args)
    cfg = with_guidance(cfg, getattr(args, "guidance", None))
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

    scenario = configured(load_scenario(args.scenario), args)
    summary = run_scene(scenario, args.out or default_out_dir(scenario.name))
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def add_parser(sub) -> None:
    for name, func, text, guidance in (
        ("run", _cmd_run, "the main job on embedded defaults: the paper's flight with the shipped kernel", None),
        ("simulate", _cmd_simulate, "a closed-loop flight: MPC + safe abort on the simulated plant", "route"),
    ):
        fl = command(sub, name, func, text)
        flight_options(fl)
        fl.add_argument(
            "--guidance",
            choices=("none", "route"),
            default=guidance,
            help="the MPC's reference: route (a planned route, vk.control.guidance) or none (the goal, as in the "
            "paper); overrides mpc.guidance.kind (default: "
            + ("route" if guidance else "the MPC config's, none for the paper preset: the paper's flight")
            + ")",
        )
        fl.add_argument("--plant", default="nominal", help=_presets("plant", "nominal"))
        out_option(fl, "folder", "output folder (default: results/<scenario>-<terminal>-<UTC>)", what="flight")
        set_option(fl, FLIGHT_SET, "mpc.horizon=25")
        json_option(fl)

    scn = command(sub, "scene", _cmd_scene, "a scenario's geometry: the greedy box at the start, printed and drawn")
    scn.add_argument("--scenario", default="paper", help=_presets("scenario", "paper"))
    out_option(scn, "folder", "output folder (default: results/<scenario>-<UTC timestamp>)", what="scene")
    set_option(scn, "a field of the scenario config", "duration=3")
    json_option(scn)
