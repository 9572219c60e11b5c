"""Input-delay compensation: the controller plans from the state its input will act on."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import PlantConfig, load_mpc
from vk.control.delay import DelayCompensation
from vk.geometry.boxes import ObstacleSet
from vk.service.controller import compensated
from vk.service.flight import flight_controller, run_flight
from vk.simulation import Plant, fly


def test_the_prediction_is_the_state_when_the_command_acts(scenario):
    cfg = load_mpc("paper").model_copy(update={"input_delay": 2})
    ctrl = flight_controller(scenario, cfg)[0].outer
    assert isinstance(ctrl, DelayCompensation) and ctrl.delay == 2
    plant = Plant(scenario.platform, PlantConfig(input_delay=2), cfg.ts, np.zeros(12))
    preds = []
    keep = lambda k, rec: preds.append(ctrl.last_prediction.copy())  # noqa: E731
    ep = fly(ctrl, plant, ObstacleSet.from_specs(scenario.obstacles), 40, on_step=keep)
    X = np.array([r.x for r in ep.records] + [ep.final_state])
    # step k's prediction is the state at k + 2 (the plant applies the two queued commands in between)
    err = [np.linalg.norm(preds[k][:3] - X[k + 2, :3]) for k in range(1, 38)]
    drift = [np.linalg.norm(X[k][:3] - X[k + 2, :3]) for k in range(1, 38)]
    assert max(err) < 1e-3 < max(drift)
    assert ctrl.mpc is ctrl.inner.mpc and ctrl.aborts == 0  # the wrapped controller's interface passes through


def test_no_declared_delay_is_no_wrapper(scenario):
    ctrl = flight_controller(scenario, load_mpc("paper"))[0].outer
    assert not isinstance(ctrl, DelayCompensation)
    assert compensated(ctrl, ctrl.mpc) is ctrl
    with pytest.raises(ValueError, match="delay"):
        DelayCompensation(ctrl, ctrl.mpc.problem.model, 0.02, 0)


def test_compensation_keeps_the_paper_flight_on_a_two_sample_delay(tmp_path, scenario):
    """40 ms of actuator delay: the paper's controller unaware of it against the same with input_delay: 2."""
    plant = PlantConfig(input_delay=2)
    blind = run_flight(scenario, load_mpc("paper"), plant, tmp_path / "blind", progress=False)
    aware = run_flight(scenario, load_mpc("paper").model_copy(update={"input_delay": 2}), plant, tmp_path / "aware",
                       progress=False)  # fmt: skip
    assert aware["reached_target"] and aware["collisions"] == 0 and aware["min_clearance_m"] > 0
    assert aware["final_position_error_m"] < blind["final_position_error_m"] or blind["collisions"] > 0


def test_an_evaluation_variant_declares_the_delay_its_controller_compensates():
    from vk.config import load_eval
    from vk.service.evaluate import EpisodeRunner, config_content, eval_cells

    cfg = load_eval("delay")
    runner = EpisodeRunner(cfg)
    by_name = {v.name: v for v, _ in eval_cells(cfg)}
    assert runner.mpc_config(by_name["robust-aware-d2"]).input_delay == 2
    assert runner.mpc_config(by_name["robust-blind-d2"]).input_delay == 0
    # a variant without the field leaves it out of its content: an unset input_delay does not change the hash
    assert all("input_delay" not in v for v in config_content(load_eval("mismatch"))["variants"])
