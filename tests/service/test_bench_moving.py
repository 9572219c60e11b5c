"""``vk bench mpc --scenario paper-moving``: the MPC step time among moving obstacles (issue 26, docs/moving.md)."""

from __future__ import annotations

import json

from vk.cli import main


def run(capsys, scenario: str) -> dict:
    args = ["bench", "mpc", "--scenario", scenario, "--set", "scenario.duration=0.2", "--no-peer",
            "--baseline-every", "1000", "--json"]  # fmt: skip
    assert main(args) == 0
    return json.loads(capsys.readouterr().out)


def test_bench_mpc_flies_the_moving_paper_scene_and_says_so(capsys):
    moving = run(capsys, "paper-moving")
    assert moving["scenario"] == "paper-moving" and moving["moving_obstacles"] == 1
    assert moving["window_s"] == (60 + 50) * 0.02 + 1.0
    assert moving["steps"] == 10 and moving["median_ms"] > 0 and not moving["abort_triggered"]
    static = run(capsys, "paper")
    assert static["moving_obstacles"] == 0 and static["window_s"] is None and static["steps"] == 10
