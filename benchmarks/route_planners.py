"""Compare route planners (:mod:`vk.geometry.route`) on the default evaluation's layouts (a benchmark, not a test).

    python benchmarks/route_planners.py --layouts 50

Layouts: the families of ``experiments/eval/<--eval>.yaml`` with ``--layouts`` per family, generated with
the evaluation's seed and margin.  Per planner: planning time (median, p90, max ms), route length
against the shortest route any planner found on that layout (median and max ratio), the share of
reachable layouts solved and of unreachable ones refused.  A gap layout counts as reachable when its
opening is wider than 2 (r + margin) on both axes (the generator's flag uses 2 r) and its bounds are the
wall's y-z extent, so that the wall is a barrier as the generator means it (the default bounds would
let a route go around the finite wall).  Layouts whose reachability is not known (None) count as reachable.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vk.config import RouteConfig, load_eval
from vk.geometry.boxes import Box
from vk.geometry.generators import WALL_Y, WALL_Z, generate_family_set
from vk.geometry.route import default_bounds, plan_route


def gap_opening(layout) -> float:
    """The smaller side of a gap layout's opening (the wall boxes not spanning the wall's full y range)."""
    obs = layout.obstacle_set()
    (y0, y1), (z0, z1) = WALL_Y, WALL_Z
    mid = [b for b in obs if b.size[1] < (y1 - y0) - 1e-6 and b.hi[1] - b.lo[1] < (y1 - y0) - 1e-6]
    side = [b for b in mid if abs(b.hi[2] - b.lo[2] - (z1 - z0)) < 1e-6]
    cap = [b for b in mid if b not in side]
    if cap:
        w = cap[0].size[1]
        ya, yb = cap[0].lo[1], cap[0].hi[1]
    else:
        ya = max([b.hi[1] for b in side if b.lo[1] <= y0 + 1e-6], default=y0)
        yb = min([b.lo[1] for b in side if b.hi[1] >= y1 - 1e-6], default=y1)
        w = yb - ya
    below = [b.hi[2] for b in cap if b.lo[2] <= z0 + 1e-6]
    above = [b.lo[2] for b in cap if b.hi[2] >= z1 - 1e-6]
    h = min(above, default=z1) - max(below, default=z0)
    return float(min(w, h))


def bounds_for(layout, cfg: RouteConfig) -> Box:
    world = layout.obstacle_set()
    box = default_bounds(world, layout.start, layout.goal, cfg.bounds_pad)
    if layout.family != "gap":
        return box
    return Box([box.lo[0], WALL_Y[0], WALL_Z[0]], [box.hi[0], WALL_Y[1], WALL_Z[1]])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--layouts", type=int, default=50, help="layouts per family")
    ap.add_argument("--eval", default="default", help="evaluation preset or YAML (families, seed, margin)")
    ap.add_argument("--planners", default="grid,rrtconnect,bitstar")
    ap.add_argument("--time-limit", type=float, default=1.0)
    args = ap.parse_args()
    ev = load_eval(args.eval)
    r = ev.platform.safety_radius  # the evaluated platform's safety radius
    specs = [{"family": f.family, "count": args.layouts, **f.params} for f in ev.families]
    layouts = generate_family_set(specs, ev.seed, r, ev.margin)
    planners = args.planners.split(",")
    cfgs = {p: RouteConfig(planner=p, time_limit=args.time_limit) for p in planners}
    margin = next(iter(cfgs.values())).margin
    reach = []
    for lay in layouts:
        ok = lay.reachable is not False
        if lay.family == "gap":
            ok = gap_opening(lay) > 2 * (r + margin)
        reach.append(ok)
    # warm up (imports, OMPL's first call) on the first layout, outside the timings
    for p in planners:
        lay = layouts[0]
        plan_route(lay.obstacle_set(), lay.start, lay.goal, r, cfgs[p], bounds_for(lay, cfgs[p]))
    routes = {p: [] for p in planners}
    t0 = time.perf_counter()
    for k, lay in enumerate(layouts):
        world = lay.obstacle_set()
        for p in planners:
            r = plan_route(world, lay.start, lay.goal, r, cfgs[p], bounds_for(lay, cfgs[p]))
            routes[p].append(r)
        if (k + 1) % 25 == 0:
            print(f"  {k + 1}/{len(layouts)} layouts, {time.perf_counter() - t0:.0f} s", flush=True)
    best = [min((routes[p][k].length for p in planners), default=np.inf) for k in range(len(layouts))]
    n_reach, n_unreach = sum(reach), len(layouts) - sum(reach)
    print(
        f"\n{len(layouts)} layouts ({args.layouts} per family of eval {ev.name!r}, seed {ev.seed}), "
        f"r = {r} m, margin = {margin} m, resolution = {cfgs[planners[0]].resolution} m, "
        f"time limit {args.time_limit} s; {n_reach} reachable, {n_unreach} not\n"
    )
    print(
        "| planner | time median (ms) | p90 | max | length / shortest, median | max | reachable solved "
        "| unreachable refused | mean corners |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for p in planners:
        rs = routes[p]
        ms = np.array([r.plan_ms for r in rs])
        ratios = np.array([r.length / best[k] for k, r in enumerate(rs) if r.found and reach[k] and best[k] > 0])
        solved = sum(r.found for r, ok in zip(rs, reach, strict=True) if ok)
        refused = sum(not r.found for r, ok in zip(rs, reach, strict=True) if not ok)
        corners = np.mean([r.corners for r in rs if r.found])
        print(
            f"| {p} | {np.median(ms):.1f} | {np.percentile(ms, 90):.1f} | {ms.max():.1f} | "
            f"{np.median(ratios):.3f} | {ratios.max():.3f} | {solved}/{n_reach} | {refused}/{n_unreach} | "
            f"{corners:.2f} |"
        )
    for p in planners:
        misses = [
            (lay.name, r.reason) for lay, r, ok in zip(layouts, routes[p], reach, strict=True) if ok and not r.found
        ]
        for name, why in misses[:5]:
            print(f"  {p} missed {name}: {why}")


if __name__ == "__main__":
    main()
