"""The real-time mode: a step that overruns Ts flies the stored plan's next input and is counted."""

from __future__ import annotations

import numpy as np
import pandas as pd

from vk.control.info import StepInfo
from vk.control.realtime import Realtime
from vk.simulation.metrics import deadline_metrics


class Scripted:
    """A controller whose k-th step takes ``delays[k]`` s on a scripted clock and plans U_k[j] = 100 k + j."""

    def __init__(self, delays):
        self.delays, self.k, self.now = delays, 0, 0.0

    def clock(self) -> float:
        return self.now

    def plan(self, k):
        return np.repeat((100.0 * k + np.arange(10))[:, None], 6, axis=1)

    def prepare(self, x, obstacles):
        class P:
            feasible, U = True, self.plan(-1)

        return P()

    def step(self, x, obstacles):
        self.now += self.delays[self.k]
        U, self.k = self.plan(self.k), self.k + 1
        return U[0], StepInfo(verdict="feasible", solve_ms=0.0, inputs=U)


def fly(delays, ts):
    inner = Scripted(delays)
    rt = Realtime(inner, ts, clock=inner.clock)
    rt.prepare(np.zeros(12), None)
    return rt, [rt.step(np.zeros(12), None) for _ in delays]


def test_late_steps_fly_the_stored_plans_next_inputs():
    slow, fast = 0.02, 0.0
    rt, out = fly([fast, slow, slow, fast, slow], ts=0.005)
    u = [o[0][0] for o in out]
    late = [o[1].late for o in out]
    assert late == [False, True, True, False, True]
    # step 0 on time: plan 0's input 0; step 1 late: plan 0's input 1; step 2 late: plan 1's input 1 (plan 1
    # was ready during period 2); step 3 on time: plan 3's input 0; step 4 late: plan 3's input 1
    assert u == [0.0, 1.0, 101.0, 300.0, 301.0]
    assert rt.late_steps == 3


def test_a_late_first_step_plays_the_cold_starts_plan():
    rt, out = fly([0.02], ts=0.005)
    assert out[0][1].late and out[0][0][0] == -100.0  # the prepare plan (k = -1), its input 0
    rt, out = fly([0.0, 0.0], ts=10.0)
    assert [o[1].late for o in out] == [False, False] and rt.late_steps == 0


def test_late_steps_are_counted_in_the_flight_metrics():
    df = pd.DataFrame({"solve_ms": [1.0, 30.0, 2.0], "late": [False, True, False]})
    assert deadline_metrics(df, 0.02)["late_steps"] == 1


def test_an_evaluation_in_real_time_mode_counts_its_late_steps(monkeypatch):
    from vk.config import load_eval
    from vk.control import realtime
    from vk.service.evaluate import EpisodeRunner, build_layouts

    ticks = iter(range(10**6))
    monkeypatch.setattr(realtime, "_clock", lambda: float(next(ticks)))  # 1 s per reading: every step is late
    cfg = load_eval("quick").model_copy(update={"duration": 0.4})
    runner = EpisodeRunner(cfg, kernel=None)
    variant = next(v for v in cfg.variants if v.terminal == "none")
    layout = build_layouts(cfg)[0]
    mpc_cfg = runner.mpc_config(variant)
    runner._mpc_cfgs[variant.name] = mpc_cfg.model_copy(update={"realtime": True})
    row, df = runner.run(layout, variant, 0)
    assert row["outcome"] != "error", row.get("error")
    assert df["late"].all() and row["late_steps"] == len(df) > 0
