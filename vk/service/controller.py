"""The controller of a flight, an evaluation episode and the MPC benchmark, built in one place.

:func:`build_controller` puts the MPC inside its wrappers, innermost first:

* :class:`~vk.control.abort.SafeAbort`, the supervisor (always);
* :class:`~vk.control.guidance.RouteGuidance` when ``cfg.guidance.kind`` is ``route``;
* :class:`~vk.control.delay.DelayCompensation` when ``cfg.input_delay`` declares an actuator delay;
* :class:`~vk.control.realtime.Realtime` when ``cfg.realtime``.

It returns a :class:`Controller`: every layer as a typed field (None when the config leaves it out), so a
caller reads the layer it needs instead of unwrapping the chain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vk.config import MpcConfig
from vk.config.platform import PlatformConfig
from vk.config.scenario import BoxConfig
from vk.control.abort import SafeAbort
from vk.control.delay import DelayCompensation
from vk.control.guidance import RouteGuidance
from vk.control.mpc import MpcController
from vk.control.realtime import Realtime

__all__ = ["Controller", "build_controller", "compensated"]


@dataclass(frozen=True)
class Controller:
    """The layers of one controller, innermost first; ``outer`` is the one a loop flies.

    ``mpc``: the MPC (the real one, also when ``wrap_mpc`` gave the supervisor a stand-in);
    ``abort``: the safe-abort supervisor (its counters: aborts, resumes, recursive-feasibility failures);
    ``guidance``: the route layer, or None; ``compensation``: the input-delay compensation, or None;
    ``realtime``: the deadline layer, or None.
    """

    mpc: MpcController
    abort: SafeAbort
    guidance: RouteGuidance | None
    compensation: DelayCompensation | None
    realtime: Realtime | None
    outer: object

    @property
    def supervisor(self) -> RouteGuidance | SafeAbort:
        """The outermost supervisor: the route layer when there is one, else the safe-abort supervisor."""
        return self.guidance if self.guidance is not None else self.abort


def build_controller(
    cfg: MpcConfig,
    platform: PlatformConfig,
    box: BoxConfig,
    target: np.ndarray,
    kernel=None,
    *,
    wrap_mpc: Callable[[MpcController], object] | None = None,
) -> Controller:
    """The controller of ``cfg`` for ``platform`` (its safety radius r is the route layer's) and ``box``.

    ``target``: the goal pose (6); ``kernel``: the viability kernel of a kernel terminal set (None otherwise).
    ``wrap_mpc(mpc)``, when given, returns what the supervisor gets instead of the MPC (an object with the
    MPC's public interface, e.g. a fault-injecting test double).
    """
    mpc = MpcController(cfg, platform, np.array(target, dtype=float), box, kernel)
    abort = SafeAbort(mpc if wrap_mpc is None else wrap_mpc(mpc), cfg.abort)
    guidance = None
    if cfg.guidance.kind == "route":
        guidance = RouteGuidance(abort, cfg.guidance, np.array(target, dtype=float), platform.safety_radius)
    supervisor = guidance if guidance is not None else abort
    compensation = _compensation(supervisor, mpc)
    outer = compensation if compensation is not None else supervisor
    realtime = Realtime(outer, cfg.ts) if cfg.realtime else None
    return Controller(mpc, abort, guidance, compensation, realtime, realtime if realtime is not None else outer)


def compensated(controller, mpc: MpcController):
    """``controller`` inside :class:`~vk.control.delay.DelayCompensation` when the MPC's config declares an
    ``input_delay``; itself otherwise."""
    compensation = _compensation(controller, mpc)
    return compensation if compensation is not None else controller


def _compensation(controller, mpc: MpcController) -> DelayCompensation | None:
    d = mpc.cfg.input_delay
    return DelayCompensation(controller, mpc.problem.model, mpc.cfg.ts, d, mpc.cfg.substeps) if d else None
