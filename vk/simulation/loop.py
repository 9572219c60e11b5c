"""The closed loop (paper Sec. V-A): ``u, info = controller.step(x, world)``, then ``x = plant.step(u)``.

:func:`fly` is the one closed loop of the package (the flight service, the evaluation's
episodes and the MPC benchmark use it).  A controller is anything with
``step(x, world) -> (u, StepInfo)`` (:class:`Controller`) and, optionally,
``prepare(x, world)``, the cold start run before the clock starts.  Every control step gives
one :class:`StepRecord` (state before it, input, clearance, the controller's :class:`StepInfo`);
an :class:`Episode` holds them and writes them as the documented trajectory table
(:meth:`Episode.to_frame`; column names of ``trajectory.parquet`` and the evaluation's
``steps/*.parquet``).

Names: a :class:`StepInfo` has a ``verdict`` (``feasible``, ``infeasible``, or ``abort`` /
``hold`` when the supervisor plays its abort plan; the table's ``status`` column) and a
``reason`` (``feasible`` or why the plan is not; the ``reason`` column).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import pandas as pd

from vk.control.info import StepInfo
from vk.geometry.boxes import ObstacleSet
from vk.simulation.plant import STATE_COLUMNS, Plant, path_clearance
from vk.simulation.sensing import Sensor

__all__ = [
    "Controller",
    "Episode",
    "StepInfo",
    "StepRecord",
    "fly",
    "trajectory_frame",
]


NAN = float("nan")


@runtime_checkable
class Controller(Protocol):
    """The loop's view of a controller.

    It may also have ``prepare(x, world)``, the cold start :func:`fly` runs once before the
    first step (a vehicle before take-off); its return value is not used; and ``prepare_next()`` (its own,
    or its MPC's as ``controller.mpc.prepare_next``), the preparation phase of a split real-time iteration,
    which :func:`fly` calls after each step's input is applied, between samples.
    """

    def step(self, x: np.ndarray, world: ObstacleSet) -> tuple[np.ndarray, StepInfo]: ...


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One control step: index, time, the state before it, the applied input, the controller's info and
    the smallest clearance of the r-sphere over the sample that followed (every plant substep; < 0: collision)."""

    step: int
    t: float
    x: np.ndarray
    u: np.ndarray
    clearance: float
    info: StepInfo

    def as_dict(self) -> dict[str, Any]:
        """The flat record (step, t, x, u, clearance and the info's fields,
        the verdict under ``status``)."""
        info = {f: getattr(self.info, f) for f in StepInfo.__dataclass_fields__}
        info["status"] = info.pop("verdict")
        return {"step": self.step, "t": self.t, "x": self.x, "u": self.u, "clearance": self.clearance, **info}


def trajectory_frame(records: Sequence[StepRecord]) -> pd.DataFrame:
    """The per-step records as the documented trajectory table (one row per step)."""
    rows = []
    for r in records:
        i = r.info
        row = {"step": r.step, "t": r.t}
        row.update(dict(zip(STATE_COLUMNS, r.x, strict=True)))
        row.update({f"u_{j}": float(v) for j, v in enumerate(r.u)})
        for a, ax in enumerate("xyz"):
            row[f"box_lo_{ax}"] = float(i.box.lo[a]) if i.box is not None else np.nan
            row[f"box_hi_{ax}"] = float(i.box.hi[a]) if i.box is not None else np.nan
        row.update(
            status=i.verdict,  # column name kept: "status" holds the verdict
            reason=i.reason,
            mode=i.mode,
            counter=int(i.counter),
            transition=i.transition,
            solve_ms=float(i.solve_ms),
            late=bool(i.late),
            iterations=int(i.iterations),
            terminal_margin=float(i.terminal_margin),
            abort_ms=float(i.abort_ms),
            abort_status=str(i.abort_status),
            safe_index=int(i.safe_index),
            row_stage=int(i.row_stage),
            rf_failure=bool(i.rf_failure),
            tracking_error=float(i.tracking_error),
            clearance=float(r.clearance),
        )
        rows.append(row)
    return pd.DataFrame(rows)


@dataclass
class Episode:
    """A flown (or partly flown) closed loop: the step records, the final state and the timings.

    ``prepare_ms``: the controller's cold start before the loop (NaN without one);
    ``wall_s``: the loop's wall time (without the cold start).
    """

    records: list[StepRecord]
    final_state: np.ndarray
    prepare_ms: float = NAN
    wall_s: float = NAN

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[StepRecord]:
        return iter(self.records)

    def __getitem__(self, k: int) -> StepRecord:
        return self.records[k]

    @property
    def infos(self) -> list[StepInfo]:
        return [r.info for r in self.records]

    @property
    def modes(self) -> list[str]:
        return [r.info.mode for r in self.records]

    def to_frame(self) -> pd.DataFrame:
        """The trajectory table (:func:`trajectory_frame`)."""
        return trajectory_frame(self.records)


def _preparation_of(controller: Controller) -> Callable[[], Any] | None:
    """The controller's ``prepare_next()`` (the preparation phase of a split real-time iteration, run between
    samples), or its MPC's (``controller.mpc``, through the supervisor and guidance layers); None without one."""
    f = getattr(controller, "prepare_next", None)
    if f is None:
        f = getattr(getattr(controller, "mpc", None), "prepare_next", None)
    return f if callable(f) else None


def fly(
    controller: Controller,
    plant: Plant,
    world: ObstacleSet,
    steps: int,
    *,
    radius: float | None = None,
    prepare: bool = True,
    before_step: Callable[[int, np.ndarray, Controller], None] | None = None,
    on_step: Callable[[int, StepRecord], None] | None = None,
    sensor: Sensor | None = None,
    budget: Callable[[], int] | None = None,
    until: Callable[[int, np.ndarray], bool] | None = None,
) -> Episode:
    """Run ``steps`` control steps of ``controller`` on ``plant`` among the obstacles ``world``.

    With ``prepare`` and a controller that has ``prepare(x, world)``, that cold start runs first,
    at the plant's state, before the clock starts (timed as ``Episode.prepare_ms``).
    ``before_step(k, x, controller)`` is called before step k's ``controller.step(x, world)``
    (e.g. to read the warm start the step will use); ``on_step(k, record)`` after the plant
    has flown the step.  ``radius``: the safety sphere of the clearance, the platform's r
    (``plant.platform.safety_radius``) unless given.  A non-finite input
    raises :class:`FloatingPointError` (the records so far went to ``on_step``).
    ``sensor`` (:class:`vk.simulation.sensing.Sensor`, range-limited sensing): the controller's
    ``prepare`` and every ``step`` get the obstacles sensed so far at the current position instead of
    ``world``; the plant and the clearance always use ``world``.
    Moving obstacles (``world.moving``, :class:`~vk.geometry.boxes.ObstacleSet`; ``world``'s origin is the start of
    the flight): ``prepare`` gets ``world.at(0)`` and step k ``world.at(k * ts)`` (through the sensor, which senses
    them where they are then), and the clearance of each plant substep j is taken against the obstacles at
    ``k * ts + j * ts / substeps`` (:func:`vk.simulation.plant.path_clearance`).  A static world takes exactly the
    code path it always had.
    ``budget`` (steps): a budget that may grow during the flight (e.g. with a replanned, longer route:
    ``lambda: round(guidance.budget_s(duration) / ts)``).  It is read after the cold start and after every
    step, and the loop runs while k < the largest of ``steps`` and every value read so far: a growing
    budget extends the flight, a smaller value never shortens it (below ``steps`` or below an earlier
    value).  ``until(k, x)``: read after step k with the plant's new state x; True ends the flight there
    (e.g. once it has settled at its goal).
    """

    moving = world.moving

    def known(x: np.ndarray, k: int) -> ObstacleSet:
        if not moving:  # a static world: exactly the calls it always had
            return world if sensor is None else sensor.sense(x[:3])
        t = k * plant.ts  # the obstacles where they are now (sensed there: the sensor senses at their positions)
        return world.at(t) if sensor is None else sensor.sense(x[:3], t)

    prepare_ms = NAN
    cold_start = getattr(controller, "prepare", None) if prepare else None
    if cold_start is not None:
        t0 = time.perf_counter()
        x = plant.x.copy()
        cold_start(x, known(x, 0))
        prepare_ms = (time.perf_counter() - t0) * 1e3
    records: list[StepRecord] = []
    prepare_next = _preparation_of(controller)
    r = plant.platform.safety_radius if radius is None else radius
    t0 = time.perf_counter()
    limit = steps if budget is None else max(steps, int(budget()))
    k = 0
    while k < limit:
        x = plant.x.copy()
        if before_step is not None:
            before_step(k, x, controller)
        u, info = controller.step(x, known(x, k))
        if not np.all(np.isfinite(u)):
            raise FloatingPointError(f"step {k}: the controller returned a non-finite input {u}")
        plant.step(u)
        if prepare_next is not None:  # between samples: the next real-time iteration's preparation
            prepare_next()
        if moving:  # each substep against the obstacles where they are at its time
            clearance = path_clearance(plant.path, world, r, k * plant.ts, plant.ts / plant.substeps)
        else:
            clearance = path_clearance(plant.path, world, r)
        rec = StepRecord(k, k * plant.ts, x, np.asarray(u, dtype=float), clearance, info)
        records.append(rec)
        if on_step is not None:
            on_step(k, rec)
        k += 1
        if until is not None and until(k - 1, plant.x):
            break
        if budget is not None:
            limit = max(limit, int(budget()))
    return Episode(records, plant.x.copy(), prepare_ms, time.perf_counter() - t0)
