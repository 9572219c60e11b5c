"""``vk box``, ``vk platform``, ``vk layouts``: obstacle-free boxes, platforms, layout files."""

from __future__ import annotations

import argparse
import json

import numpy as np

from vk.cli.common import UsageError, _nonnegative, _number, _positive, _presets, command, json_option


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


def _cmd_layouts(args: argparse.Namespace) -> int:
    from vk.config import load_platform
    from vk.geometry.layouts import load_layouts

    r = load_platform(args.platform).safety_radius
    layouts = load_layouts(args.file, safety_radius=r)
    info = {"file": args.file, "layouts": len(layouts), "names": [lay.name for lay in layouts], "radius": r}
    print(json.dumps(info))  # JSON with or without --json
    return 0


def add_parser(sub) -> None:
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
