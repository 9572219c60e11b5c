"""The closed-loop evaluation (``experiments/eval/``): layouts (generated families and/or a
layout file) x controller variants, the success criterion, where results go.

``layout_file`` is resolved relative to the YAML file that names it (the base folder of the
validation context).
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, ValidationInfo, field_validator, model_validator

from vk.config.base import MAX_OBSTACLE_SPEED_MPS, Frozen, Name, PosInt, PosReal, context_base, field_errors
from vk.config.mpc import TerminalKind
from vk.config.platform import PlatformConfig, PlatformRef
from vk.config.scenario import BoxConfig, SuccessConfig
from vk.config.train import MlflowConfig

__all__ = [
    "SPEED_MAX",
    "EvalConfig",
    "LayoutFamilySpec",
    "SensingConfig",
    "VariantSpec",
    "plant_label",
    "sensing_problem",
]

#: m/s: the fastest cruise speed a cell may request (the hexarotor's thrust limits it well below this)
SPEED_MAX = 20.0


def _relative_file(value: Any, info: ValidationInfo) -> Any:
    """A path relative to the file naming it becomes absolute (no base: left as given)."""
    base = context_base(info)
    return str((base / value).resolve()) if isinstance(value, str) and base is not None else value


class LayoutFamilySpec(Frozen):
    """``count`` layouts of a generator family (``vk.geometry.generators``), with its keyword ``params``."""

    family: Literal["paper-like", "clutter", "gap", "ceiling", "moving"]
    count: Annotated[int, Field(strict=True, ge=0, le=100000)]
    params: dict[str, Any] = {}  # noqa: RUF012 (a pydantic field: copied per instance)


class SensingConfig(Frozen):
    """Range-limited sensing (:mod:`vk.simulation.sensing`): only obstacles that meet the cube p +- ``range``
    around the vehicle are known to the box and the planner, accumulated as a map while it flies.

    The rule: the box's initial half-width (``box.half_width``) must be at most ``range``, so the box never
    reaches into space that has not been sensed (:func:`sensing_problem`).
    """

    range: PosReal


def sensing_problem(sensing_range: float | None, half_width: Any, where: str = "sensing.range") -> str | None:
    """Why ``sensing_range`` breaks the rule (smaller than the largest ``box.half_width``), or None.

    ``where``: the range's field name in the message.  None (everything known) never breaks it.
    """
    if sensing_range is None:
        return None
    h = max(half_width) if isinstance(half_width, tuple | list) else half_width
    if float(sensing_range) >= float(h):
        return None
    return (
        f"{where} = {sensing_range:g} m is smaller than box.half_width = {h:g} m: the box would reach into "
        f"space that has not been sensed; set box.half_width <= {sensing_range:g} or {where} >= {h:g}"
    )


class VariantSpec(Frozen):
    """A controller to evaluate: terminal constraint, abort supervisor on/off, plant (preset or YAML).

    ``mpc``: an MPC preset or YAML for this variant (default: the evaluation's ``mpc``).
    ``guidance``: the MPC's reference (``mpc.guidance.kind``, :class:`vk.config.mpc.GuidanceConfig`):
    ``route`` (default: a planned route, :mod:`vk.control.guidance`) or ``none`` (the paper: the goal).
    The planner and guidance parameters are the MPC config's ``guidance`` block.
    ``sensing``: range-limited sensing (:class:`SensingConfig`); None (default): every obstacle is known.
    ``position_weight``: aggressiveness, a factor on the MPC cost's position weights ``q[0:3]`` (stage and
    terminal cost): > 1 pulls harder toward the reference, so the vehicle flies faster and closer to the
    box faces.  1 (default): the MPC config's weights.
    ``speed``: the requested cruise speed, m/s, with route guidance (:func:`cruise_guidance`): the reference
    moves along the route at this speed and carries it as its velocity, and the episode budget is sized for
    it.  None (default): the MPC config's guidance as it is.
    ``resume``: after an abort has brought the vehicle to rest, the mission resumes from rest
    (``mpc.abort.resume``); None (default): the MPC config's setting.
    ``input_delay``: the actuator delay (samples) the controller compensates (``mpc.input_delay``,
    :mod:`vk.control.delay`); None (default): the MPC config's.
    ``obstacle_speed``: m/s, every constant-velocity obstacle of the layouts moves at this speed, keeping its
    direction and where and when it crosses the start-goal line (:func:`vk.geometry.layouts.at_obstacle_speed`);
    None (default): the layouts' own speeds.
    """

    name: Name
    terminal: TerminalKind
    abort: bool = True
    plant: str = "nominal"
    mpc: str | None = None
    guidance: Literal["none", "route"] = "route"
    sensing: SensingConfig | None = None
    position_weight: PosReal = 1.0
    speed: Annotated[float | None, Field(strict=True, gt=0, le=SPEED_MAX, allow_inf_nan=False)] = None
    resume: bool | None = None
    input_delay: Annotated[int | None, Field(strict=True, ge=0, le=10)] = None
    obstacle_speed: Annotated[
        float | None, Field(strict=True, gt=0, le=MAX_OBSTACLE_SPEED_MPS, allow_inf_nan=False)
    ] = None


def plant_label(plant: str) -> str:
    """A plant's name as it appears in cell names (``@P<label>``) and so in episode ids and file names: every
    character other than a letter, digit or ``_ . + = -`` (a YAML path's ``/``) becomes ``_``."""
    return re.sub(r"[^A-Za-z0-9_.+=-]", "_", plant)


def horizon_range() -> tuple[int, int]:
    """The smallest and largest MPC horizon an MPC config accepts (``MpcConfig.horizon``'s bounds)."""
    from vk.config.mpc import MpcConfig

    meta = MpcConfig.model_fields["horizon"].metadata
    low = next(m.ge for m in meta if getattr(m, "ge", None) is not None)
    return low, next(m.le for m in meta if getattr(m, "le", None) is not None)


class EvalConfig(Frozen):
    """An evaluation: layouts (generated families and/or a layout file) x variants, as Ray work.

    ``layout_file`` is relative to the YAML file that names it.  ``model`` is the kernel
    reference of the ``kernel`` variants (None: the shipped kernel).  ``margin``: the
    clearance start and goal keep from every obstacle in generated layouts.  ``success``: the
    success criterion (:class:`SuccessConfig`, the same definition and default as a flight's).
    Results go to ``<root>/<name>-<config hash>``; re-running the same config resumes there.
    ``duration``: the time budget of an episode, s; with route guidance it grows with the route
    (``max(duration, route length / speed + settle)``, see :class:`vk.config.mpc.GuidanceConfig`).
    ``horizons``: MPC horizons N to run every variant at, on the same layouts (each N overrides the
    MPC config's ``horizon`` for its cell; the cells are named ``<variant>@N<N>``, see
    :func:`vk.service.evaluate.eval_cells`).  None (the default): every variant at its MPC config's
    N, and the config hash is the one it had before this field existed.
    ``sensing_ranges``: sensing ranges R (m) to run every variant (and horizon) at, each cell with
    ``sensing: {range: R}`` (:class:`SensingConfig`; cells named ``<variant>@R<R>``, after ``@N<N>``).
    Every R, and every variant's own ``sensing.range``, must be >= ``box.half_width`` (refused otherwise).
    None (the default): the hash is the one it had before this field existed.
    ``speeds``: requested cruise speeds v (m/s) to run every variant (and horizon, range) at, each cell with
    ``speed: v`` (:class:`VariantSpec`; cells named ``<variant>@N<N>@v<v>``); route guidance only.
    ``oracle``: solve the full-knowledge whole-flight OCP once per (layout, speed) after the episodes
    (:mod:`vk.control.oracle`) for the ``cost_ratio`` column J / J*; off by default (it costs a solve each).
    ``stop_settled``: s; an episode ends once it has met the success criterion, in nominal mode, for this
    long (it stays there: the MPC holds the goal at rest), and its cost J over the rest of the window is the
    last step's cost held (:func:`vk.simulation.metrics.episode_metrics`); None (default): every episode
    flies its whole budget.
    ``plants``: simulated vehicles (plant presets, YAML files or inline specs such as ``mismatch+input_delay=1``,
    :func:`vk.config.load.plant_from_spec`) to run every variant (and horizon, range, speed) at, each cell with
    ``plant`` set (it replaces the variant's own; cells named ``...@P<plant>``, after the other suffixes, the
    name's characters outside ``[A-Za-z0-9_.+=-]`` as ``_``: :func:`plant_label`).
    Names unique and non-empty; that each loads is checked by the evaluation before it writes.  None (the
    default): every variant at its own plant, and the hash is the one it had before this field existed.
    ``obstacle_speeds``: obstacle speeds (m/s, each in (0, MAX_OBSTACLE_SPEED_MPS = 10]) to run every variant (and
    horizon, range, speed) at, each cell with ``obstacle_speed`` set (:class:`VariantSpec`: the moving obstacles
    at that speed, crossing where and when they did; cells named ``...@v<v>@o<speed>``, before ``@P<plant>``).
    None (the default): the layouts' own speeds, and the hash is the one it had before this field existed.
    """

    name: Name
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    families: tuple[LayoutFamilySpec, ...] = ()
    layout_file: Annotated[str | None, BeforeValidator(_relative_file)] = None
    variants: tuple[VariantSpec, ...] = (
        VariantSpec(name="kernel", terminal="kernel"),
        VariantSpec(name="equilibrium", terminal="equilibrium"),
        VariantSpec(name="none", terminal="none"),
    )
    mpc: str = "paper"
    model: str | None = None
    platform: PlatformRef = PlatformConfig()
    duration: PosReal = 5.0
    box: BoxConfig = BoxConfig()
    success: SuccessConfig = SuccessConfig()
    margin: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] = 0.1
    workers: PosInt | None = None
    inflight_per_worker: Annotated[int, Field(strict=True, ge=1, le=16)] = 2
    root: str = "results/eval"
    mlflow: MlflowConfig = MlflowConfig(experiment="vk-eval")
    horizons: tuple[Annotated[int, Field(strict=True)], ...] | None = None
    sensing_ranges: tuple[Annotated[float, Field(strict=True, allow_inf_nan=False)], ...] | None = None
    speeds: tuple[Annotated[float, Field(strict=True, allow_inf_nan=False)], ...] | None = None
    oracle: bool = False
    stop_settled: Annotated[float | None, Field(strict=True, gt=0, le=60, allow_inf_nan=False)] = None
    plants: tuple[Annotated[str, Field(strict=True)], ...] | None = None
    obstacle_speeds: tuple[Annotated[float, Field(strict=True, allow_inf_nan=False)], ...] | None = None

    @field_validator("obstacle_speeds")
    @classmethod
    def _obstacle_speeds(cls, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if value is None:
            return value
        bad = [v for v in value if not 0 < v <= MAX_OBSTACLE_SPEED_MPS]
        if not value or bad:
            raise ValueError(
                f"every obstacle speed must be a number in (0, {MAX_OBSTACLE_SPEED_MPS:g}] (m/s, "
                f"MAX_OBSTACLE_SPEED_MPS), got {bad or '[]'}"
            )
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate obstacle speeds in {list(value)}")
        return value

    @field_validator("plants")
    @classmethod
    def _plants(cls, value: tuple[str, ...] | None) -> tuple[str, ...] | None:
        if value is None:
            return value
        blank = [p for p in value if not p.strip() or p != p.strip()]
        if not value or blank:
            raise ValueError(f"every plant must be a non-empty name without surrounding spaces, got {blank or '[]'}")
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate plants in {list(value)}")
        labels = [plant_label(p) for p in value]
        if len(set(labels)) != len(labels):
            raise ValueError(f"plants {list(value)} give the same cell names {labels} (characters other than "
                             "letters, digits and _.+=- become _)")  # fmt: skip
        return value

    @field_validator("speeds")
    @classmethod
    def _speeds(cls, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if value is None:
            return value
        bad = [v for v in value if not 0 < v <= SPEED_MAX]
        if not value or bad:
            raise ValueError(f"every speed must be a number in (0, {SPEED_MAX:g}] (m/s), got {bad or '[]'}")
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate speeds in {list(value)}")
        return value

    @field_validator("sensing_ranges")
    @classmethod
    def _ranges(cls, value: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if value is None:
            return value
        bad = [r for r in value if not r > 0]
        if not value or bad:
            raise ValueError(f"every sensing range must be a number > 0 (m), got {bad or '[]'}")
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate sensing ranges in {list(value)}")
        return value

    @field_validator("horizons")
    @classmethod
    def _horizons(cls, value: tuple[int, ...] | None) -> tuple[int, ...] | None:
        if value is None:
            return value
        low, top = horizon_range()
        bad = [n for n in value if not low <= n <= top]
        if not value or bad:
            raise ValueError(f"every N must be an integer in [{low}, {top}] (the MPC's range), got {bad or '[]'}")
        if len(set(value)) != len(value):
            raise ValueError(f"duplicate horizons in {list(value)}")
        return value

    @model_validator(mode="after")
    def _sources(self) -> EvalConfig:
        """Rules between fields; each problem is reported at the field it concerns (so a ``--set`` or an option
        that changed it is named)."""
        problems: list[tuple[tuple, str, Any]] = []
        if not self.families and not self.layout_file:
            problems.append((("families",), "give layouts: families (generated) and/or layout_file", self.families))
        names = [v.name for v in self.variants]
        if not names or len(set(names)) != len(names):
            problems.append((("variants",), f"names must be unique and at least one given, got {names}", names))
        for r in self.sensing_ranges or ():
            why = sensing_problem(r, self.box.half_width, "sensing_ranges")
            if why:
                problems.append((("sensing_ranges",), why, list(self.sensing_ranges)))
        for i, v in enumerate(self.variants):
            why = v.sensing is not None and sensing_problem(v.sensing.range, self.box.half_width,
                                                            f"variants.{i}.sensing.range")  # fmt: skip
            if why:
                problems.append((("variants", i, "sensing", "range"), why, v.sensing.range))
        if self.speeds or any(v.speed is not None for v in self.variants):
            unguided = [v.name for v in self.variants if v.guidance != "route"]
            if unguided:
                why = (f"speeds need route guidance (the reference moves along a route); variants {unguided} "
                       "have guidance: none")  # fmt: skip
                at = ("speeds",) if self.speeds else ("variants",)
                problems.append((at, why, list(self.speeds) if self.speeds else unguided))
        if problems:
            field_errors(type(self).__name__, problems)
        return self
