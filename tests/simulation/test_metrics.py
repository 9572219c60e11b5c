"""Episode outcomes and metrics, Wilson intervals, aggregates."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vk.config import ScenarioConfig, SuccessConfig
from vk.geometry.boxes import ObstacleSet
from vk.simulation.metrics import (
    OUTCOMES,
    aggregate,
    at_goal,
    deadline_metrics,
    describe_success,
    episode_metrics,
    outcome,
    wilson,
)
from vk.simulation.plant import path_clearance

R = 0.557
WALL = ObstacleSet.from_specs([{"center": [1.0, 0.0, 1.0], "size": [0.2, 2.0, 2.0]}])
Q = [100.0] * 6 + [10.0] * 3 + [50.0] * 3


def flight(points: np.ndarray, modes=None, status=None, obstacles=WALL) -> tuple[pd.DataFrame, np.ndarray]:
    """A hand-made trajectory through ``points`` (n, 3): one step per point, clearance from the real geometry."""
    n = len(points)
    v = np.gradient(points, 0.02, axis=0)
    rows = []
    for k in range(n - 1):
        seg = np.linspace(points[k], points[k + 1], 11)
        rows.append(
            {
                "t": k * 0.02,
                "step": k,
                **dict(zip(["p_x", "p_y", "p_z"], points[k], strict=True)),
                **{c: 0.0 for c in ["eta_phi", "eta_theta", "eta_psi", "omega_x", "omega_y", "omega_z"]},
                **dict(zip(["v_x", "v_y", "v_z"], v[k], strict=True)),
                "clearance": path_clearance(seg, obstacles, R),
                "mode": modes[k] if modes else "nominal",
                "status": status[k] if status else "feasible",
                "solve_ms": 2.0 + 0.01 * k,
                "abort_status": "",
            }
        )
    final = np.zeros(12)
    final[:3] = points[-1]
    return pd.DataFrame(rows), final


def test_a_trajectory_through_an_obstacle_is_a_collision_and_a_graze_is_not():
    through = np.linspace([0.0, 0.0, 1.0], [2.0, 0.0, 1.0], 60)
    df, final = flight(through)
    assert outcome(df, final, [2.0, 0.0, 1.0]) == "collision"
    m = episode_metrics(df, final, [2.0, 0.0, 1.0], Q, 0.02)
    assert m["collision"] and m["min_clearance_m"] < 0 and not m["success"]
    # beside the wall, the sphere 5 mm clear of its side face (y = 1): not a collision, a success
    graze = np.linspace([0.0, 1.0 + R + 0.005, 1.0], [2.0, 1.0 + R + 0.005, 1.0], 60)
    goal = graze[-1]
    df, final = flight(graze)
    m = episode_metrics(df, final, goal, Q, 0.02)
    assert m["outcome"] == "success" and m["min_clearance_m"] == pytest.approx(0.005, abs=1e-9)
    assert m["path_length_m"] == pytest.approx(2.0)


def test_outcome_order_and_classes():
    path = np.linspace([0.0, -3.0, 0.0], [0.5, -3.0, 0.0], 30)  # far from the wall
    df, final = flight(path)
    goal = [3.0, -3.0, 0.0]
    assert outcome(df, final, goal) == "timeout"
    df_inf, _ = flight(path, status=["feasible"] * 25 + ["infeasible"] * 4)
    assert outcome(df_inf, final, goal) == "infeasible-stop"
    df_ab, _ = flight(path, modes=["nominal"] * 10 + ["backup"] * 10 + ["abort"] * 9)
    assert outcome(df_ab, final, goal) == "abort-triggered"  # final state at rest
    moving = final.copy()
    moving[6] = 1.0
    assert outcome(df_ab, moving, goal) == "abort-failed"
    # an abort that resumed its mission is judged as a flight once it no longer ends in the abort
    modes = ["nominal"] * 5 + ["backup"] * 5 + ["abort"] * 5 + ["hold"] * 4 + ["nominal"] * 10
    df_re, _ = flight(path, modes=modes)
    df_re["transition"] = ""
    df_re.loc[19, "transition"] = "hold->nominal"
    assert outcome(df_re, moving, goal) == "timeout"
    assert outcome(df_re, final, path[-1]) == "success"
    df_re.loc[25:, "mode"] = "hold"  # a second abort that holds to the end
    assert outcome(df_re, final, goal) == "abort-triggered"
    assert outcome(df, final, goal, error="FloatingPointError: nan") == "error"
    m = episode_metrics(df_inf, final, goal, Q, 0.02)
    assert m["infeasible_steps"] == 4 and m["max_consecutive_infeasible"] == 4
    assert set(OUTCOMES) >= {m["outcome"]}


def test_time_to_goal_is_the_first_step_within_the_thresholds():
    path = np.vstack([np.linspace([0, -3, 0], [1, -3, 0], 50), np.tile([1.0, -3.0, 0.0], (20, 1))])
    df, final = flight(path)
    m = episode_metrics(df, final, [1.0, -3.0, 0.0], Q, 0.02, SuccessConfig(position=0.2, speed=0.5))
    v = np.gradient(path, 0.02, axis=0)
    first = next(
        k for k in range(len(path)) if np.linalg.norm(path[k] - [1, -3, 0]) <= 0.2 and np.linalg.norm(v[k]) <= 0.5
    )
    assert m["time_to_goal_s"] == pytest.approx(first * 0.02)


def test_wilson_interval():
    lo, hi = wilson(0, 200)
    assert lo == 0.0 and hi == pytest.approx(0.01884, abs=1e-4)  # the rule of three is 0.015
    lo, hi = wilson(100, 200)
    assert lo == pytest.approx(0.4314, abs=1e-4) and hi == pytest.approx(0.5686, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


def test_aggregate_counts_and_intervals():
    rows = []
    for v, outs in {"kernel": ["success"] * 8 + ["timeout"] * 2, "none": ["success"] * 5 + ["collision"] * 5}.items():
        for i, o in enumerate(outs):
            rows.append(
                {"variant": v, "family": "gap" if i % 2 else "clutter", "outcome": o, "min_clearance_m": 0.1 - i * 0.01,
                 "time_to_goal_s": 1.0 if o == "success" else np.nan, "solve_ms_p50": 2.0, "solve_ms_p99": 5.0,
                 "solve_ms_max": 6.0 + i}
            )  # fmt: skip
    s = aggregate(pd.DataFrame(rows))
    k = s["variants"]["kernel"]
    assert k["n"] == 10 and k["outcomes"]["success"]["count"] == 8 and k["outcomes"]["success"]["rate"] == 0.8
    assert k["outcomes"]["success"]["ci95"] == pytest.approx(list(wilson(8, 10)))
    assert s["variants"]["none"]["outcomes"]["collision"]["count"] == 5
    assert s["variants"]["none"]["solve_ms"]["max"] == 15.0
    assert sum(f["n"] for f in s["by_family"]["kernel"].values()) == 10


def state(err: float, speed: float) -> np.ndarray:
    """A final state ``err`` m beside the goal (1, -3, 0) along x, moving at ``speed`` along z and spinning."""
    x = np.zeros(12)
    x[:3] = [1.0 + err, -3.0, 0.0]
    x[8], x[11] = 0.6 * speed, 0.8 * speed  # twist norm = speed
    return x


def test_one_success_definition_for_flights_and_evaluations():
    from vk.service.flight import summarize

    goal = [1.0, -3.0, 0.0]
    df, _ = flight(np.linspace([0.0, -3.0, 0.0], [1.0, -3.0, 0.0], 20))  # far from the wall, nominal, feasible
    df["counter"] = 0  # the flight summary also reads the supervisor's counter
    target = np.zeros(12)
    target[:3] = goal
    strict = SuccessConfig(position=0.05, speed=0.05)
    cases = [(0.0, 0.0), (0.1, 0.3), (0.1, 0.6), (0.3, 0.1), (0.04, 0.04), (0.19, 0.49), (0.06, 0.01)]
    for crit in (SuccessConfig(), strict):
        for err, speed in cases:
            x = state(err, speed)
            expected = err <= crit.position and speed <= crit.speed
            assert at_goal(x, goal, crit) == expected, (crit, err, speed)
            # the flight's "reached the target" and the evaluation's "success" are the same test
            s = summarize(df, x, target, 1.0, crit)
            assert s["reached_target"] == expected and s["success_criterion"] == crit.model_dump()
            assert (outcome(df, x, goal, crit) == "success") == expected
            assert episode_metrics(df, x, goal, Q, 0.02, crit)["success"] == expected
    # the default is the evaluations' 0.2 m / 0.5: a flight 0.1 m off at 0.3 m/s reached it, not the strict one
    assert SuccessConfig() == SuccessConfig(position=0.2, speed=0.5)
    assert at_goal(state(0.1, 0.3), goal) and not at_goal(state(0.1, 0.3), goal, strict)
    rows = np.stack([state(0.0, 0.0), state(0.3, 0.0), state(0.1, 0.3)])
    np.testing.assert_array_equal(at_goal(rows, goal), [True, False, True])  # row-wise, as time to goal uses it
    assert describe_success(strict) == "within 0.05 m of the goal with twist norm <= 0.05 (m/s, rad/s)"


def test_a_scenario_carries_its_success_criterion():
    base = {"name": "s", "target": [1.0, 0.0, 1.0, 0.0, 0.0, 0.0]}
    assert ScenarioConfig.model_validate(base).success == SuccessConfig()
    tight = ScenarioConfig.model_validate(base | {"success": {"position": 0.01, "speed": 0.02}})
    assert tight.success == SuccessConfig(position=0.01, speed=0.02)
    for bad in ({"position": 0.0}, {"speed": -1.0}, {"radius": 0.1}):
        with pytest.raises(ValueError):
            ScenarioConfig.model_validate(base | {"success": bad})


def test_deadline_misses_and_the_longest_overrun_of_known_solve_times():
    df = pd.DataFrame({"solve_ms": [5.0, 20.0, 21.5, np.nan, 35.0, 19.0], "mode": ["nominal"] * 6})
    # Ts = 20 ms: 20.0 is on time, 21.5 and 35.0 miss; NaN (untimed) counts as 0
    assert deadline_metrics(df, 0.02) == {"deadline_misses": 2, "max_overrun_ms": pytest.approx(15.0), "late_steps": 0}
    # guidance time counts when recorded: 19 + 2 misses, 35 + 1 is the longest
    df["guidance_ms"] = [1.0, 0.0, 0.0, np.nan, 1.0, 2.0]
    assert deadline_metrics(df, 0.02) == {"deadline_misses": 3, "max_overrun_ms": pytest.approx(16.0), "late_steps": 0}
    assert deadline_metrics(df, 0.05) == {"deadline_misses": 0, "max_overrun_ms": 0.0, "late_steps": 0}
    assert deadline_metrics(df.iloc[:0], 0.02) == {"deadline_misses": 0, "max_overrun_ms": 0.0, "late_steps": 0}


def test_an_episode_row_carries_its_deadline_misses():
    df, final = flight(np.linspace([0.0, -2.0, 1.0], [0.0, 2.0, 1.0], 11))
    m = episode_metrics(df, final, [0.0, 2.0, 1.0], Q, 0.02)
    assert m["deadline_misses"] == 0 and m["max_overrun_ms"] == 0.0
    df.loc[[2, 5], "solve_ms"] = [25.0, 40.0]
    m = episode_metrics(df, final, [0.0, 2.0, 1.0], Q, 0.02)
    assert m["deadline_misses"] == 2 and m["max_overrun_ms"] == pytest.approx(20.0)
    # the flight summary uses the same definition
    from vk.service.flight import summarize

    target = np.zeros(12)
    target[:3] = [0.0, 2.0, 1.0]
    s = summarize(df.assign(counter=0), final, target, 1.0, ts=0.02)
    assert s["deadline_misses"] == 2 and s["max_overrun_ms"] == pytest.approx(20.0)
    assert "deadline_misses" not in summarize(df.assign(counter=0), final, target, 1.0)  # no ts: no deadline columns


def test_aggregate_sums_deadline_misses_per_variant():
    rows = [
        {"variant": v, "family": "gap", "outcome": "success", "min_clearance_m": 0.1, "time_to_goal_s": 1.0,
         "solve_ms_p50": 2.0, "solve_ms_p99": 5.0, "solve_ms_max": 6.0, "steps": 100, "deadline_misses": k,
         "max_overrun_ms": o}
        for v, k, o in [("a", 3, 4.0), ("a", 1, 9.5), ("b", 0, 0.0), ("b", 0, 0.0)]
    ]  # fmt: skip
    s = aggregate(pd.DataFrame(rows))["variants"]
    assert s["a"]["deadline"] == {"misses": 4, "steps": 200, "share": 0.02, "max_overrun_ms": 9.5, "late_steps": 0}
    assert s["b"]["deadline"] == {"misses": 0, "steps": 200, "share": 0.0, "max_overrun_ms": 0.0, "late_steps": 0}
    late = aggregate(pd.DataFrame(rows).assign(late_steps=[2, 1, 0, 0]))["variants"]
    assert late["a"]["deadline"]["late_steps"] == 3 and late["b"]["deadline"]["late_steps"] == 0
    # an older table without the columns: no deadline entry, the rest unchanged
    old = aggregate(pd.DataFrame(rows).drop(columns=["deadline_misses", "max_overrun_ms"]))["variants"]
    assert "deadline" not in old["a"] and old["a"]["n"] == 2
