"""The controller assembly: every layer of the chain as a field, the outermost one flown."""

from __future__ import annotations

import numpy as np

from vk.config import load_mpc, load_scenario
from vk.config.override import override
from vk.control.delay import DelayCompensation
from vk.control.guidance import RouteGuidance
from vk.control.realtime import Realtime
from vk.service.controller import build_controller


def _build(changes: dict):
    scenario = load_scenario("paper")
    cfg = override(load_mpc("paper"), {"terminal.kind": "equilibrium", **changes})
    return build_controller(cfg, scenario.platform, scenario.box, np.array(scenario.target))


def test_the_paper_controller_is_the_mpc_inside_the_abort_supervisor():
    c = _build({"guidance.kind": "none"})
    assert c.guidance is None and c.compensation is None and c.realtime is None
    assert c.outer is c.abort is c.supervisor and c.abort.mpc is c.mpc


def test_every_layer_wraps_the_one_inside_it():
    c = _build({"guidance.kind": "route", "input_delay": 2, "realtime": True})
    assert isinstance(c.guidance, RouteGuidance) and c.guidance.supervisor is c.abort and c.supervisor is c.guidance
    assert isinstance(c.compensation, DelayCompensation) and c.compensation.inner is c.guidance
    assert isinstance(c.realtime, Realtime) and c.realtime.inner is c.compensation and c.outer is c.realtime
    assert c.guidance.radius == load_scenario("paper").platform.safety_radius
