"""Route guidance in the services: a flight writes its route, an enclosed goal is outcome no-route (not
flown), the paper flight with guidance none is the paper's, the Python API plans and flies a layout."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from vk.config import ScenarioConfig, load_mpc, load_plant, load_scenario
from vk.geometry.layouts import Layout
from vk.service.evaluate import fly_layout
from vk.service.flight import plan_layout_route, run_flight, with_guidance
from vk.simulation.metrics import OUTCOMES, aggregate

WALL = [{"center": [0.0, 0.0, 2.0], "size": [3.0, 3.0, 0.3]}]


def _shell(c, h=1.5, t=0.2):
    out = []
    for a in range(3):
        for sgn in (-1, 1):
            centre, size = np.array(c, float), np.full(3, 2 * h + t)
            centre[a] += sgn * h
            size[a] = t
            out.append({"center": centre.tolist(), "size": size.tolist()})
    return out


def test_paper_flight_with_route_guidance_reaches_the_target(tmp_path):
    cfg = with_guidance(load_mpc("paper"), "route")
    s = run_flight(load_scenario("paper"), cfg, load_plant("nominal"), tmp_path / "f", progress=False)
    assert s["reached_target"] and s["collisions"] == 0 and s["outcome"] == "success"
    g = s["guidance"]
    assert g["kind"] == "route" and g["plans"] == 1 and g["route_found"] and g["plan_ms_total"] > 0
    route = json.loads((tmp_path / "f" / "route.json").read_text())
    assert route["route"]["found"] and len(route["route"]["points"]) >= 2
    df = pd.read_parquet(tmp_path / "f" / "trajectory.parquet")
    assert {"ref_x", "ref_y", "ref_z", "guidance_ms", "replanned"} <= set(df.columns)
    assert (tmp_path / "f" / "snapshots.png").is_file()


def test_enclosed_goal_is_no_route_and_not_flown(tmp_path):
    scenario = ScenarioConfig(name="shell", target=(0.0, 0.0, 4.0, 0, 0, 0), obstacles=_shell([0, 0, 4]))
    cfg = with_guidance(load_mpc("paper"), "route")
    s = run_flight(scenario, cfg, load_plant("nominal"), tmp_path / "f", progress=False)
    assert s["outcome"] == "no-route" and not s["reached_target"] and s["steps"] == 0
    assert "no route" in s["no_route_reason"] and not (tmp_path / "f" / "trajectory.parquet").exists()
    layout = Layout(name="shell", start=(0, 0, 0), goal=(0, 0, 4), obstacles=_shell([0, 0, 4]))
    assert not plan_layout_route(layout, load_scenario("paper").platform).found
    row, _df = fly_layout(layout, terminal="equilibrium")
    assert row["outcome"] == "no-route" and row["steps"] == 0 and row["plans"] == 1 and "no route" in row["reason"]
    assert "no-route" in OUTCOMES
    table = pd.DataFrame([row | {"variant": "equilibrium", "family": "custom"}])
    summary = aggregate(table)["variants"]["equilibrium"]
    assert summary["outcomes"]["no-route"]["count"] == 1 and summary["outcomes"]["timeout"]["count"] == 0
    assert summary["with_route"]["n"] == 0


def test_fly_layout_wall_route_vs_none():
    layout = Layout(name="wall", start=(0, 0, 0), goal=(0, 0, 4), obstacles=WALL)
    route = plan_layout_route(layout, load_scenario("paper").platform)
    assert route.found and route.length > 4.5
    guided, steps = fly_layout(layout, terminal="equilibrium", guidance="route")
    plain, _ = fly_layout(layout, terminal="equilibrium", guidance="none")
    assert guided["outcome"] == "success" and guided["collision"] is False
    assert plain["outcome"] != "success" and not plain["collision"]
    assert guided["budget_s"] == pytest.approx(max(5.0, guided["route_length_m"] / 1.0 + 2.0))
    assert np.isfinite(guided["time_to_goal_s"]) and json.loads(guided["route_points"])[-1] == [0, 0, 4]
    assert {"ref_x", "guidance_ms"} <= set(steps.columns) and plain["guidance"] == "none"
