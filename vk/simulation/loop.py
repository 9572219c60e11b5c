"""The closed loop (paper Sec. V-A): ``u, info = controller.step(x, obstacles)``, then ``x = plant.step(u)``."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vk.geometry.boxes import ObstacleSet
from vk.simulation.plant import Plant, path_clearance

__all__ = ["closed_loop"]


def closed_loop(
    controller,
    plant: Plant,
    obstacles: ObstacleSet,
    steps: int,
    on_step: Callable[[int, dict], None] | None = None,
    radius: float = 0.0,
    prepare: bool = True,
) -> list[dict]:
    """Run ``steps`` control steps; one record per step (state before it, input, info, clearance).

    A controller with a ``prepare(state, obstacles)`` method (the MPC's cold start) has it
    called first, before the clock starts, as on a vehicle before take-off.
    ``clearance`` is the smallest clearance of the ``radius``-sphere to the obstacles over the
    sample that follows the step (every plant substep), negative on collision.
    """
    records = []
    if prepare and hasattr(controller, "prepare"):
        controller.prepare(plant.x.copy(), obstacles)
    for k in range(steps):
        x = plant.x.copy()
        u, info = controller.step(x, obstacles)
        if not np.all(np.isfinite(u)):
            raise FloatingPointError(f"step {k}: the controller returned a non-finite input {u}")
        plant.step(u)
        clearance = path_clearance(plant.path, obstacles, radius)
        rec = {"step": k, "t": k * plant.ts, "x": x, "u": np.asarray(u, dtype=float), "clearance": clearance, **info}
        records.append(rec)
        if on_step is not None:
            on_step(k, rec)
    return records
