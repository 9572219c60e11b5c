"""The closed loop: fly's hooks and order, the step records, the trajectory table."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vk.config import PlantConfig, PlatformConfig
from vk.geometry.boxes import Box, ObstacleSet
from vk.model.equilibria import hover_input
from vk.model.hexarotor import hexarotor_model
from vk.simulation import STATE_COLUMNS, Controller, Episode, Plant, StepInfo, fly

WALL = ObstacleSet.from_specs([{"center": [1.0, 0.0, 0.0], "size": [0.2, 2.0, 2.0]}])


class Hover:
    """A controller that holds the hover input and logs what the loop called."""

    def __init__(self, u_bad_at: int | None = None):
        self.u = hover_input(hexarotor_model(PlatformConfig()))
        self.calls: list[tuple] = []
        self.u_bad_at = u_bad_at

    def prepare(self, x, world):
        self.calls.append(("prepare", x.copy()))

    def step(self, x, world):
        k = sum(c[0] == "step" for c in self.calls)
        self.calls.append(("step", k))
        u = self.u * np.nan if k == self.u_bad_at else self.u
        return u, StepInfo(verdict="feasible", reason="feasible", solve_ms=1.0, box=Box.around(x[:3], 1.0))


def plant() -> Plant:
    return Plant(PlatformConfig(), PlantConfig(), 0.02, np.zeros(12))


def test_fly_prepares_once_then_calls_the_hooks_around_every_step():
    ctl, seen = Hover(), []
    assert isinstance(ctl, Controller)
    ep = fly(
        ctl,
        plant(),
        WALL,
        3,
        radius=0.3,
        before_step=lambda k, x, c: seen.append(("before", k, c is ctl)),
        on_step=lambda k, rec: seen.append(("after", k, rec.step)),
    )
    assert isinstance(ep, Episode) and len(ep) == 3 and [r.step for r in ep] == [0, 1, 2]
    assert [c[0] for c in ctl.calls] == ["prepare", "step", "step", "step"]
    assert seen == [(when, k, True if when == "before" else k) for k in range(3) for when in ("before", "after")]
    assert np.isfinite(ep.prepare_ms) and ep.wall_s > 0 and ep.modes == ["nominal"] * 3
    np.testing.assert_allclose(ep.final_state, np.zeros(12), atol=1e-8)
    assert ep[1].t == pytest.approx(0.02) and ep[0].clearance == pytest.approx(0.9 - 0.3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ep[0].info.mode = "abort"  # type: ignore[misc]
    assert fly(Hover(), plant(), WALL, 1, prepare=False).prepare_ms != fly(Hover(), plant(), WALL, 1).prepare_ms


def test_the_trajectory_table_has_the_documented_columns():
    df = fly(Hover(), plant(), WALL, 2, radius=0.3).to_frame()
    boxes = [f"box_{s}_{ax}" for ax in "xyz" for s in ("lo", "hi")]
    tail = ["status", "reason", "mode", "counter", "transition", "solve_ms", "late", "iterations", "terminal_margin"]
    tail += ["abort_ms", "abort_status", "safe_index", "row_stage", "rf_failure", "tracking_error", "clearance"]
    assert list(df.columns) == ["step", "t", *STATE_COLUMNS, *(f"u_{i}" for i in range(6)), *boxes, *tail]
    assert (df["status"] == "feasible").all() and (df["mode"] == "nominal").all() and df["abort_ms"].isna().all()
    assert df["box_lo_x"].iloc[0] == -1.0 and df["counter"].dtype.kind == "i"
    assert df["late"].dtype == bool and not df["late"].any()


def test_a_non_finite_input_stops_the_loop_after_the_steps_flown():
    got = []
    with pytest.raises(FloatingPointError):
        fly(Hover(u_bad_at=2), plant(), WALL, 5, on_step=lambda k, rec: got.append(rec))
    assert [r.step for r in got] == [0, 1]


def test_the_clearance_is_of_the_platforms_sphere_unless_a_radius_is_given():
    p = plant()
    r = p.platform.safety_radius
    own = fly(Hover(), p, WALL, 2).records
    bare = fly(Hover(), plant(), WALL, 2, radius=0.0).records
    assert r > 0 and [a.clearance for a in own] == pytest.approx([b.clearance - r for b in bare])
    flat = own[0].as_dict()
    assert flat["status"] == "feasible" and flat["mode"] == "nominal" and own[1].as_dict()["step"] == 1


def test_a_growing_budget_extends_the_flight_and_never_shortens_it():
    reads: list[int] = []

    def growing() -> int:
        # 3 steps at first; after step 1 (a replan found a longer route) 5
        reads.append(len(reads))
        return 3 if len(reads) <= 2 else 5

    ep = fly(Hover(), plant(), WALL, 2, budget=growing)
    assert [r.step for r in ep] == [0, 1, 2, 3, 4] and len(reads) == 6  # after the cold start and every step
    assert len(fly(Hover(), plant(), WALL, 3, budget=lambda: 1)) == 3  # below steps: steps
    values = iter([4, 6, 2, 2, 2, 2, 2])
    assert len(fly(Hover(), plant(), WALL, 1, budget=lambda: next(values))) == 6  # a later smaller value: kept
    assert len(fly(Hover(), plant(), WALL, 2)) == 2
