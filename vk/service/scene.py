"""The main job at this stage: the paper scenario's geometry, printed and drawn.

Loads a scenario, computes the greedy obstacle-free box at the start with the
configured method and with the other one for comparison, and writes
``summary.json`` and ``scene.png`` to a fresh output folder.
"""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from vk.config import ScenarioConfig
from vk.geometry.boxes import ObstacleSet
from vk.geometry.shrinking import greedy_box
from vk.model.equilibria import hover_input, max_hover_tilt
from vk.model.hexarotor import hexarotor_model

__all__ = ["default_out_dir", "run_scene"]


def default_out_dir(name: str, root: str | Path = "results") -> Path:
    """``results/<name>-<UTC timestamp>``: a new folder per run, so nothing is overwritten."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(root) / f"{name}-{stamp}"


def _box_record(g, r: float) -> dict:
    eroded = g.eroded(r)
    return {
        "method": g.method,
        "lo": g.box.lo.tolist(),
        "hi": g.box.hi.tolist(),
        "b": g.b.tolist(),
        "volume_m3": g.box.volume,
        "eroded_lo": eroded.lo.tolist(),
        "eroded_hi": eroded.hi.tolist(),
        "start_in_eroded_box": bool(not eroded.is_empty and eroded.contains(g.p0)),
        "moves": [
            {"face": m.face, "to": m.coordinate, "obstacles": list(m.obstacles), "kind": m.kind} for m in g.moves
        ],
    }


def run_scene(scenario: ScenarioConfig, out_dir: str | Path) -> dict:
    """Compute and draw the scenario's geometry into ``out_dir`` (must not hold a previous run)."""
    from vk.service.plotting import draw_scene  # matplotlib only when drawing

    out = Path(out_dir)
    if (out / "summary.json").exists():
        raise FileExistsError(f"{out} already holds a run (summary.json); choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    platform = scenario.platform
    r = platform.safety_radius
    obstacles = ObstacleSet.from_specs(scenario.obstacles)
    model = hexarotor_model(platform)

    t0 = time.perf_counter()
    chosen = greedy_box(scenario.start, obstacles, scenario.box.half_width, r, scenario.box.method)
    box_ms = (time.perf_counter() - t0) * 1e3
    other_method = "paper" if scenario.box.method == "robust" else "robust"
    other = greedy_box(scenario.start, obstacles, scenario.box.half_width, r, other_method)

    summary = {
        "scenario": scenario.name,
        "platform": {
            "name": platform.name,
            "fully_actuated": model.is_fully_actuated(),
            "hover_input_level_hz2": hover_input(model).tolist(),
            "hover_tilt_limits_deg": max_hover_tilt(model).as_degrees(),
            "safety_radius_m": r,
        },
        "start": list(scenario.start),
        "target": list(scenario.target),
        "obstacles": [{"center": ob.center.tolist(), "size": ob.size.tolist()} for ob in obstacles],
        "start_min_clearance_m": obstacles.min_clearance(scenario.start, r),
        "box": _box_record(chosen, r),
        "box_other_method": _box_record(other, r),
        "box_time_ms": box_ms,
    }
    fig = draw_scene(
        obstacles,
        boxes=[
            (chosen.box, "tab:red", f"greedy box ({chosen.method})"),
            (chosen.eroded(r), "tab:orange", "eroded by r"),
        ],
        points=[(scenario.start, "tab:blue", "start"), (scenario.target, "tab:green", "target")],
        title=f"scenario '{scenario.name}': greedy box at the start",
    )
    fig.savefig(out / "scene.png", dpi=120, bbox_inches="tight")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    summary["out_dir"] = str(out)
    return summary


def format_summary(summary: dict) -> str:
    """A short human-readable table of a :func:`run_scene` summary."""
    p = summary["platform"]
    tilt = p["hover_tilt_limits_deg"]
    lines = [
        f"scenario {summary['scenario']}: start {summary['start']} -> target {summary['target']}",
        f"platform {p['name']}: fully actuated {p['fully_actuated']}, level hover u = "
        f"{np.round(p['hover_input_level_hz2'][0], 1)} Hz^2 per rotor, hover-feasible roll "
        f"[{tilt['roll'][0]:.2f}, {tilt['roll'][1]:.2f}] deg, pitch [{tilt['pitch'][0]:.2f}, "
        f"{tilt['pitch'][1]:.2f}] deg, square +-{tilt['square']:.2f} deg",
        "obstacles (centre; size) [m]:",
    ]
    lines += [f"  {i + 1}: {o['center']}; {o['size']}" for i, o in enumerate(summary["obstacles"])]
    for key in ("box", "box_other_method"):
        b = summary[key]
        lines.append(
            f"greedy box ({b['method']}): lo {np.round(b['lo'], 3).tolist()} hi {np.round(b['hi'], 3).tolist()} "
            f"volume {b['volume_m3']:.3f} m^3, start in eroded box: {b['start_in_eroded_box']}"
        )
    lines.append(f"start clearance of the r-sphere: {summary['start_min_clearance_m']:.3f} m")
    if "out_dir" in summary:
        lines.append(f"wrote {summary['out_dir']}/summary.json and scene.png")
    return "\n".join(lines)
