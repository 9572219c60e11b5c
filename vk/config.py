"""Typed, frozen, validated configuration loaded from YAML.

Every problem in vk is described as data: a frozen pydantic model that rejects
unknown keys, wrong types and out-of-range values when it is loaded.  Errors
are raised as :class:`ConfigError`, which names the file, the dotted path of the
offending field and the reason.

Presets are YAML files under ``experiments/<kind>/<name>.yaml``; a reference to a
config is either such a preset name (``"paper"``) or a path to a YAML file.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = [
    "AbortConfig",
    "BoxConfig",
    "ConfigError",
    "EvalConfig",
    "FeasibilityConfig",
    "KernelArchConfig",
    "KernelOptimConfig",
    "KernelSplitConfig",
    "LayoutFamilySpec",
    "MlflowConfig",
    "MpcConfig",
    "ObstacleSpec",
    "PlantConfig",
    "PlatformConfig",
    "ScenarioConfig",
    "SelectionConfig",
    "SolverConfig",
    "SuccessConfig",
    "TerminalConfig",
    "TrainConfig",
    "TrialConfig",
    "TrialSpec",
    "VariantSpec",
    "VbocDatasetConfig",
    "VbocOcpConfig",
    "VbocSamplingConfig",
    "load_config",
    "load_eval",
    "load_mpc",
    "load_plant",
    "load_platform",
    "load_scenario",
    "load_train",
    "load_vboc",
    "preset_path",
    "presets",
]

Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]
PosReal = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
Vec3 = tuple[Real, Real, Real]
PosVec3 = tuple[PosReal, PosReal, PosReal]


class ConfigError(ValueError):
    """A configuration could not be loaded.

    ``errors`` is a list of ``(field_path, reason)`` pairs; the message lists
    them all, prefixed by the source (file path or object name).
    """

    def __init__(self, source: str, errors: list[tuple[str, str]]):
        self.source = source
        self.errors = errors
        lines = [f"invalid configuration {source}:"]
        lines += [f"  {path or '<root>'}: {reason}" for path, reason in errors]
        super().__init__("\n".join(lines))


class Frozen(BaseModel):
    """Base of every config: immutable, unknown keys rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


class PlatformConfig(Frozen):
    """A star-shaped tilted multirotor (defaults: the paper's alpha-Ted6R).

    Units: kg, kg m^2, m, Hz^2 (squared spin rates), N/Hz^2, N m/Hz^2, deg, m/s^2.
    A platform *file* (or a ``platform:`` mapping in another config) gives every field, or
    names the platform it changes with ``extends: <preset or file>`` and gives only what
    differs; ``extends`` is kept for display and is not part of any config hash.  Loading
    also checks the physics (:func:`vk.model.hexarotor.platform_problems`).
    """

    name: str = "alpha-ted6r"
    extends: str | None = Field(default=None, exclude=True)
    mass: PosReal = 3.5
    inertia: PosVec3 = (0.155, 0.147, 0.251)
    arm_length: PosReal = 0.385
    propeller_radius: PosReal = 0.172
    safety_radius: PosReal = 0.557
    n_rotors: Annotated[int, Field(strict=True, ge=4, le=12)] = 6
    u_max: PosReal = 108.0**2
    thrust_coefficient: PosReal = 1.5e-3
    torque_coefficient: PosReal = 4.59e-5
    tilt_deg: Annotated[float, Field(strict=True, ge=0, lt=90)] = 20.0
    gravity: PosReal = 9.81
    attitude_max_deg: Annotated[float, Field(strict=True, gt=0, lt=90)] = 60.0

    @field_validator("n_rotors")
    @classmethod
    def _even(cls, n: int) -> int:
        if n % 2:
            raise ValueError("must be even (adjacent rotors tilt and spin in opposite directions)")
        return n

    @property
    def tilt(self) -> float:
        """Tilt angle alpha in radians."""
        return math.radians(self.tilt_deg)

    @property
    def attitude_max(self) -> float:
        """Roll/pitch bound in radians."""
        return math.radians(self.attitude_max_deg)


def _platform_ref(value: Any) -> Any:
    """A platform given by preset name or path is loaded; a mapping is validated in place."""
    return load_platform(value) if isinstance(value, str) else value


PlatformRef = Annotated[PlatformConfig, BeforeValidator(_platform_ref)]


class ObstacleSpec(Frozen):
    """An axis-aligned box obstacle: centre and full side lengths, metres."""

    center: Vec3
    size: PosVec3


class BoxConfig(Frozen):
    """Greedy obstacle-free box settings.

    ``half_width``: the initial box is p0 +- half_width (scalar or per axis), m.
    ``method``: ``robust`` (default, vk's fixes) or ``paper`` (Sec. IV-A as written).
    """

    half_width: PosReal | PosVec3 = 2.0
    method: Literal["robust", "paper"] = "robust"


class SuccessConfig(Frozen):
    """The one definition of success, for flights and evaluations (:func:`vk.simulation.metrics.at_goal` applies it).

    A flight or episode succeeds when its final state is within ``position`` m of the goal
    position and its twist norm ``||[v; omega]||`` is at most ``speed`` (m/s and rad/s mixed).
    The defaults are what the evaluations were measured with; the paper's flight ends far
    inside them (final error ~2e-5 m, at rest).
    """

    position: PosReal = 0.2
    speed: PosReal = 0.5


class ScenarioConfig(Frozen):
    """A flight scenario: start at rest at ``start``, reach pose ``target``.

    ``target`` is the pose xi_r = (p, eta) with eta in radians; ``duration`` in s.
    ``obstacles`` is a list of obstacles or the path of an obstacles JSON file
    (relative to the YAML file that names it).  ``success``: when the flight counts as
    having reached the target (:class:`SuccessConfig`, the same default as evaluations).
    """

    name: str
    platform: PlatformRef = PlatformConfig()
    start: Vec3 = (0.0, 0.0, 0.0)
    target: tuple[Real, Real, Real, Real, Real, Real]
    duration: PosReal = 5.0
    obstacles: tuple[ObstacleSpec, ...] = ()
    box: BoxConfig = BoxConfig()
    success: SuccessConfig = SuccessConfig()

    @model_validator(mode="after")
    def _start_free(self) -> ScenarioConfig:
        for i, ob in enumerate(self.obstacles):
            inside = all(abs(s - c) <= h / 2 for s, c, h in zip(self.start, ob.center, ob.size, strict=True))
            if inside:
                raise ValueError(f"start {list(self.start)} lies inside obstacles[{i}]")
        return self


class VbocOcpConfig(Frozen):
    """The VBOC optimal control problem (paper eq. 6-7) and its solver.

    ``horizon`` M steps of ``dt`` seconds, each integrated by ``substeps`` RK4
    steps, inputs held over each step.  Default: dt = 40 ms = 2 Ts with two
    20 ms RK4 substeps, so every OCP trajectory is exactly one the MPC's 20 ms
    prediction model can follow (each input held for two samples), and
    M = 25 (1.0 s to come to rest), where gamma has converged with the horizon.
    ``jit``: generate the NLP's functions as C, compile them once into the user cache
    (``VK_CACHE``, default ``~/.cache/vk``; keyed by the source) and load them from there.
    """

    horizon: Annotated[int, Field(strict=True, ge=2, le=500)] = 25
    dt: Annotated[float, Field(strict=True, gt=0, le=1.0)] = 0.04
    substeps: Annotated[int, Field(strict=True, ge=1, le=100)] = 2
    solver: Literal["ipopt"] = "ipopt"
    tol: Annotated[float, Field(strict=True, gt=0, lt=1)] = 1e-6
    max_iter: Annotated[int, Field(strict=True, ge=1)] = 500
    retries: Annotated[int, Field(strict=True, ge=0, le=10)] = 2
    gamma_max: PosReal = 60.0
    jit: bool = True
    mu_strategy: Literal["monotone", "adaptive"] = "adaptive"


class VbocSamplingConfig(Frozen):
    """Random VBOC problems (paper Sec. III).

    Box faces: lo in [-b_max, -r], hi in [r, b_max]; roll and pitch uniform in
    +-``roll_pitch_max_deg`` (default: the largest square range where hover is
    feasible, computed from the platform), yaw uniform on the circle; d uniform
    on the unit sphere in R^6.
    """

    b_max: PosReal = 2.0
    roll_pitch_max_deg: Annotated[float, Field(strict=True, gt=0, lt=90)] | None = None


class VbocDatasetConfig(Frozen):
    """A VBOC dataset: ``problems`` random problems from ``seed``, in shards of ``shard_size``."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    problems: Annotated[int, Field(strict=True, ge=1)]
    shard_size: Annotated[int, Field(strict=True, ge=1)] = 500
    root: str = "data/vboc"
    workers: Annotated[int, Field(strict=True, ge=1)] | None = None
    platform: PlatformRef = PlatformConfig()
    ocp: VbocOcpConfig = VbocOcpConfig()
    sampling: VbocSamplingConfig = VbocSamplingConfig()

    @model_validator(mode="after")
    def _box_room(self) -> VbocDatasetConfig:
        if self.sampling.b_max <= self.platform.safety_radius:
            raise ValueError(
                f"sampling.b_max ({self.sampling.b_max}) must exceed the safety radius "
                f"({self.platform.safety_radius}): the eroded box would be empty"
            )
        return self


# --- the learned kernel: architecture, training, sweeps -------------------------------------

PosInt = Annotated[int, Field(strict=True, ge=1)]
Fraction = Annotated[float, Field(strict=True, ge=0, lt=1)]


class KernelArchConfig(Frozen):
    """phi(eta, d, b): ``depth`` hidden layers of ``width`` units, then a positive output transform.

    ``output: exp`` predicts log gamma (errors are relative); ``softplus`` predicts gamma.
    ``features: raw`` feeds the 15 inputs to the network (the paper); ``physics`` appends 12
    smooth functions of them (distance to the wall ahead, stopping-speed bounds; see
    :mod:`vk.viability.kernel`), computed inside the model.  Input normalisation (dataset mean and
    std) is part of the model and is not configured here.
    """

    width: Annotated[int, Field(strict=True, ge=1, le=4096)] = 512
    depth: Annotated[int, Field(strict=True, ge=1, le=8)] = 2
    activation: Literal["gelu", "relu", "tanh", "silu", "softplus"] = "gelu"
    output: Literal["exp", "softplus"] = "exp"
    features: Literal["raw", "physics"] = "raw"


class KernelOptimConfig(Frozen):
    """Adam on mini-batches; ``loss`` compares phi with gamma in log space, relatively, or in m/s.

    ``overestimate_weight`` (>= 1) multiplies the loss of samples where phi > gamma: the
    MPC's safety depends on the kernel not over-estimating.  ``calibrate`` (a rate, e.g.
    0.008) scales the trained network down by the smallest factor that brings its
    over-estimation rate at margin ``calibrate_alpha`` on the *validation* split to that rate
    (needs ``output: exp``, where the factor is a shift of log phi); test metrics are then an
    honest check of the calibration.
    """

    epochs: Annotated[int, Field(strict=True, ge=1, le=10000)] = 60
    batch_size: Annotated[int, Field(strict=True, ge=1)] = 1024
    lr: PosReal = 1e-3
    lr_schedule: Literal["cosine", "constant"] = "cosine"
    weight_decay: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] = 0.0
    loss: Literal["log", "relative", "mse"] = "log"
    overestimate_weight: Annotated[float, Field(strict=True, ge=1, allow_inf_nan=False)] = 1.0
    patience: PosInt | None = None
    calibrate: Annotated[float, Field(strict=True, gt=0, lt=1)] | None = None
    calibrate_alpha: Fraction = 0.05


class KernelSplitConfig(Frozen):
    """Fractions of problem ids held out for validation and test; the rest trains."""

    val: Fraction = 0.1
    test: Fraction = 0.1
    seed: Annotated[int, Field(strict=True, ge=0)] = 0

    @model_validator(mode="after")
    def _room(self) -> KernelSplitConfig:
        if self.val <= 0 or self.test <= 0 or self.val + self.test >= 0.9:
            raise ValueError(f"val and test must be > 0 with val + test < 0.9, got {self.val} + {self.test}")
        return self


class TrialConfig(Frozen):
    """One training run: the full architecture and optimiser settings and the torch seed."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    model: KernelArchConfig = KernelArchConfig()
    optim: KernelOptimConfig = KernelOptimConfig()
    seed: Annotated[int, Field(strict=True, ge=0)] = 0

    @model_validator(mode="after")
    def _calibration(self) -> TrialConfig:
        if self.optim.calibrate is not None and self.model.output != "exp":
            raise ValueError("optim.calibrate needs model.output: exp (the calibration is a shift of log phi)")
        return self


class TrialSpec(Frozen):
    """A sweep entry: a name and the fields that differ from the sweep's base model/optim/seed."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    model: dict[str, Any] = {}
    optim: dict[str, Any] = {}
    seed: Annotated[int, Field(strict=True, ge=0)] | None = None


class SelectionConfig(Frozen):
    """Champion: lowest validation error among trials whose over-estimation rate at ``alpha`` is small."""

    alpha: Fraction = 0.05
    max_overestimation: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.01


class MlflowConfig(Frozen):
    """Tracking: None means $MLFLOW_TRACKING_URI, else the embedded SQLite store ``mlflow.db`` in the cwd."""

    tracking_uri: str | None = None
    experiment: str = "vk-kernel"
    registered_model: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] = "vk-kernel"
    alias: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_-]*$")] = "champion"


class TrainConfig(Frozen):
    """A training sweep on one dataset: a base trial, the sweep entries, selection and tracking.

    ``dataset`` names a VBOC dataset preset or YAML file (its folder follows from the config
    hash) or a dataset folder holding ``manifest.json``.  With no ``trials`` the sweep is the
    base trial alone.
    """

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    dataset: str
    split: KernelSplitConfig = KernelSplitConfig()
    model: KernelArchConfig = KernelArchConfig()
    optim: KernelOptimConfig = KernelOptimConfig()
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    trials: tuple[TrialSpec, ...] = ()
    threads_per_trial: Annotated[int, Field(strict=True, ge=1, le=64)] = 1
    slice_points: Annotated[int, Field(strict=True, ge=0, le=400)] = 21  # Fig. 2 OCP points (0: no figure)
    selection: SelectionConfig = SelectionConfig()
    mlflow: MlflowConfig = MlflowConfig()

    @model_validator(mode="after")
    def _trials_valid(self) -> TrainConfig:
        names = [t.name for t in self.trials]
        if len(set(names)) != len(names):
            raise ValueError(f"trials: names must be unique, got {names}")
        self.trial_configs()  # every merged trial must validate
        return self

    def trial_configs(self) -> list[TrialConfig]:
        """The sweep's trials, each the base settings with its overrides applied and validated."""
        if not self.trials:
            return [TrialConfig(name="base", model=self.model, optim=self.optim, seed=self.seed)]
        out = []
        for i, spec in enumerate(self.trials):
            data = {
                "name": spec.name,
                "model": {**self.model.model_dump(), **spec.model},
                "optim": {**self.optim.model_dump(), **spec.optim},
                "seed": self.seed if spec.seed is None else spec.seed,
            }
            try:
                out.append(TrialConfig.model_validate(data))
            except ValidationError as exc:
                err = exc.errors()[0]
                path = ".".join(str(p) for p in err["loc"])
                msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
                raise ValueError(f"trials.{i} ({spec.name}): {path}: {msg}") from None
        return out


# --- the safe MPC, the abort procedure and the simulated plant --------------------------------

Vec6 = tuple[Real, Real, Real, Real, Real, Real]
NonNegReal = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
Weights12 = tuple[
    NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal,
    NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal, NonNegReal,
]  # fmt: skip


class TerminalConfig(Frozen):
    """The terminal set X_N (paper eq. 10).

    ``kernel``: (1 - alpha) phi(eta_N, d_N, b*(p_N)) >= ||nu_N|| with the learned kernel
    (``model``: a kernel reference, see ``vk kernel info``; None = the shipped kernel);
    ``equilibrium``: nu_N = 0; ``none``.  ``norm_eps`` smooths ||nu|| inside the solver;
    ``upper`` is the finite upper bound given to the QP for the one-sided kernel row.
    """

    kind: Literal["kernel", "equilibrium", "none"] = "kernel"
    alpha: Fraction = 0.05
    model: str | None = None
    norm_eps: PosReal = 1e-3
    upper: PosReal = 100.0


class SolverConfig(Frozen):
    """Sequential quadratic programming over compiled CasADi functions and HPIPM.

    ``iterations`` Gauss-Newton SQP steps per control step (1: a real-time iteration),
    warm-started by shifting the previous plan; ``init_iterations`` for the cold start (from
    hover, before the loop), stopping early once the largest step is below ``step_tol``.
    ``qp_max_iter`` caps HPIPM's interior-point iterations; a QP whose returned point violates
    the QP's own constraints by more than ``qp_feasibility_tol`` makes the step infeasible.
    Each step is shortened by backtracking (at most ``line_search_steps`` halvings) until an
    l1 merit function decreases.  ``compile``: generate and compile the stage functions with
    the system C compiler (falls back to CasADi's virtual machine, with a warning, when none
    works).
    """

    iterations: PosInt = 1
    init_iterations: PosInt = 30
    step_tol: PosReal = 1e-6
    line_search_steps: Annotated[int, Field(strict=True, ge=0, le=30)] = 6
    qp_max_iter: PosInt = 30
    qp_feasibility_tol: PosReal = 1e-6
    hpipm_mode: Literal["speed_abs", "speed", "balance", "robust"] = "speed_abs"
    compile: bool = True


class FeasibilityConfig(Frozen):
    """How far the plan, rolled out on the prediction model, may violate a constraint and still count as feasible.

    Position in m (beyond the box eroded by r: 0 means the r-sphere may touch a face, never
    cross it), attitude in rad, terminal constraint in m/s (kernel margin, or ||nu_N|| for
    ``equilibrium``).
    """

    position_tol: NonNegReal = 0.0
    attitude_tol: PosReal = 0.01
    terminal_tol: PosReal = 0.02


class AbortConfig(Frozen):
    """The safe-abort procedure (paper Sec. IV-B): after N infeasible steps, stop within the last box.

    The abort OCP has ``horizon`` M steps of the MPC's sample time, starts at the last
    feasible plan's terminal state, stays in that plan's box and ends at rest (x_M = x_{M-1});
    its cost tracks rest at the starting position, level attitude, same yaw.  Solved by IPOPT
    from the first infeasible step on (on a ``background`` thread, beside the control loop),
    so it is ready long before the N-th infeasible step needs it.  ``backup``: ``open_loop``
    replays the stored inputs (the paper); ``feedback`` adds time-varying LQR feedback
    (the MPC's Q and R, along the plan's linearisation) toward the stored states, for the
    backup plan, the abort plan and the hold (our extension, for model mismatch).
    """

    enabled: bool = True
    background: bool = True
    backup: Literal["open_loop", "feedback"] = "open_loop"
    horizon: Annotated[int, Field(strict=True, ge=2, le=1000)] = 50
    tol: Annotated[float, Field(strict=True, gt=0, lt=1)] = 1e-6
    max_iter: PosInt = 500


class MpcConfig(Frozen):
    """The terminal-constraint MPC (paper eq. 9-10) and its solver.

    Stage cost ||x_k - x_r||_Q^2 + ||u_k - u_r||_R^2 on the input normalised by u_max (u_r = 0
    as in the paper, or ``input_reference: hover``); terminal cost with P (None: P = Q).
    ``horizon`` N steps of ``ts`` seconds, each integrated by ``substeps`` RK4 steps.
    The solver keeps positions in the greedy box eroded by r + ``box_margin`` (m), so that the
    rollout of a real-time iteration, which differs slightly from the QP's linear prediction,
    stays within the box eroded by r, where it is checked.
    """

    name: str = "paper"
    horizon: Annotated[int, Field(strict=True, ge=2, le=500)] = 60
    ts: Annotated[float, Field(strict=True, gt=0, le=1.0)] = 0.02
    substeps: Annotated[int, Field(strict=True, ge=1, le=100)] = 1
    q: Weights12 = (100.0,) * 6 + (10.0,) * 3 + (50.0,) * 3
    r: PosReal = 1.0
    p: Weights12 | None = None
    input_reference: Literal["zero", "hover"] = "zero"
    box_margin: NonNegReal = 0.01
    terminal: TerminalConfig = TerminalConfig()
    solver: SolverConfig = SolverConfig()
    feasibility: FeasibilityConfig = FeasibilityConfig()
    abort: AbortConfig = AbortConfig()


class PlantConfig(Frozen):
    """The simulated vehicle: RK4 at ``dt`` with the input held over each control sample.

    Model mismatch scales the true mass, inertia and rotor coefficients (thrust and drag
    torque together) against the platform the controller knows; ``input_noise`` adds Gaussian
    noise of that standard deviation (fraction of u_max) to every applied input, clipped to the
    admissible range, drawn from ``seed``.  Defaults: the nominal plant.
    """

    name: str = "nominal"
    dt: Annotated[float, Field(strict=True, gt=0, le=0.1)] = 1e-4
    mass_scale: PosReal = 1.0
    inertia_scale: PosReal = 1.0
    thrust_scale: PosReal = 1.0
    input_noise: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.0
    seed: Annotated[int, Field(strict=True, ge=0)] = 0


# --- evaluation: closed-loop batches over layouts ----------------------------------------------

Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]


class LayoutFamilySpec(Frozen):
    """``count`` layouts of a generator family (``vk.geometry.generators``), with its keyword ``params``."""

    family: Literal["paper-like", "clutter", "gap", "ceiling"]
    count: Annotated[int, Field(strict=True, ge=0, le=100000)]
    params: dict[str, Any] = {}


class VariantSpec(Frozen):
    """A controller to evaluate: terminal constraint, abort supervisor on/off, plant (preset or YAML).

    ``mpc``: an MPC preset or YAML for this variant (default: the evaluation's ``mpc``).
    """

    name: Name
    terminal: Literal["kernel", "equilibrium", "none"]
    abort: bool = True
    plant: str = "nominal"
    mpc: str | None = None


class EvalConfig(Frozen):
    """An evaluation: layouts (generated families and/or a layout file) x variants, as Ray work.

    ``layout_file`` is relative to the YAML file that names it.  ``model`` is the kernel
    reference of the ``kernel`` variants (None: the shipped kernel).  ``margin``: the
    clearance start and goal keep from every obstacle in generated layouts.  ``success``: the
    success criterion (:class:`SuccessConfig`, the same definition and default as a flight's).
    Results go to ``<root>/<name>-<config hash>``; re-running the same config resumes there.
    """

    name: Name
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    families: tuple[LayoutFamilySpec, ...] = ()
    layout_file: str | None = None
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

    @model_validator(mode="after")
    def _sources(self) -> EvalConfig:
        if not self.families and not self.layout_file:
            raise ValueError("give layouts: families (generated) and/or layout_file")
        names = [v.name for v in self.variants]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"variants: names must be unique and at least one given, got {names}")
        return self


ModelT = TypeVar("ModelT", bound=BaseModel)

_KINDS: dict[type[BaseModel], str] = {
    PlatformConfig: "platform",
    ScenarioConfig: "scenario",
    VbocDatasetConfig: "vboc",
    TrainConfig: "train",
    MpcConfig: "mpc",
    PlantConfig: "plant",
    EvalConfig: "eval",
}


def _experiments_dirs() -> list[Path]:
    dirs = []
    if env := os.environ.get("VK_EXPERIMENTS"):
        dirs.append(Path(env))
    dirs.append(Path.cwd() / "experiments")
    dirs.append(Path(__file__).resolve().parents[1] / "experiments")
    return dirs


def presets(kind: str) -> list[str]:
    """Names of the presets of one kind (``platform``, ``scenario``, ...)."""
    names: set[str] = set()
    for d in _experiments_dirs():
        names.update(p.stem for p in (d / kind).glob("*.yaml"))
    return sorted(names)


def preset_path(kind: str, ref: str | os.PathLike) -> Path:
    """Resolve a preset name or a file path to an existing YAML file."""
    path = Path(ref)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(str(path), [("", "file not found")])
        return path
    for d in _experiments_dirs():
        candidate = d / kind / f"{ref}.yaml"
        if candidate.is_file():
            return candidate
    known = ", ".join(presets(kind)) or "none"
    raise ConfigError(str(ref), [("", f"no {kind} preset or file named {ref!r} (presets: {known})")])


class _Loader(yaml.SafeLoader):
    """YAML 1.2 floats: ``1e-6`` is a number (PyYAML's YAML 1.1 reads it as a string)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _read_yaml(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), [("", f"cannot read file: {exc.strerror}")]) from exc
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(str(path), [("", f"not valid YAML{where}: {getattr(exc, 'problem', exc)}")]) from exc


_PLATFORM_FIELDS = [f for f in PlatformConfig.model_fields if f != "extends"]


def _is_file_ref(ref: str) -> bool:
    return ref.endswith((".yaml", ".yml")) or "/" in ref


def _platform_mapping(data: dict, base: Path, where: str, seen: tuple[Path, ...] = ()) -> tuple[dict, list]:
    """A platform mapping with its ``extends`` base merged in, and the fields it lacks.

    Returns ``(data, errors)``: errors are ``(path, reason)`` pairs for missing fields (a
    mapping without ``extends`` must give them all) or a base that cannot be loaded.
    """
    prefix = f"{where}." if where else ""
    if "extends" not in data:
        missing = [f for f in _PLATFORM_FIELDS if f not in data]
        if not missing:
            return data, []
        reason = (
            f"missing fields {', '.join(missing)}: a platform gives every field, "
            "or names the platform it changes with `extends: alpha-ted6r` (a preset or a YAML file)"
        )
        return data, [(where, reason)]
    ref = data["extends"]
    if not isinstance(ref, str) or not ref:
        return data, [(f"{prefix}extends", f"must be a platform preset name or YAML file, got {ref!r}")]
    path = (base / ref) if _is_file_ref(ref) and not Path(ref).is_absolute() else Path(ref)
    try:
        path = preset_path("platform", path if _is_file_ref(ref) else ref).resolve()
        if path in seen:
            chain = " -> ".join(p.name for p in (*seen, path))
            return data, [(f"{prefix}extends", f"platforms extend each other in a circle: {chain}")]
        raw = _read_yaml(path)
        if not isinstance(raw, dict):
            return data, [(f"{prefix}extends", f"{path}: top level must be a mapping")]
        parent, errors = _platform_mapping(raw, path.parent, "", (*seen, path))
        if errors:
            return data, [(f"{prefix}extends", f"{path}: {p}: {r}") for p, r in errors]
    except ConfigError as exc:
        return data, [(f"{prefix}extends", "; ".join(f"{p or exc.source}: {r}" for p, r in exc.errors))]
    merged = {k: v for k, v in parent.items() if k != "extends"} | data
    return merged, []


def _platform_errors(cfg: PlatformConfig, where: str) -> list[tuple[str, str]]:
    from vk.model.hexarotor import platform_problems  # local: the platform model imports this module

    prefix = f"{where}." if where else ""
    return [(f"{prefix}{field}", reason) for field, reason in platform_problems(cfg)]


def _resolve_files(data: Any, base: Path) -> Any:
    """Inline an obstacles file named by path inside a scenario mapping."""
    if isinstance(data, dict) and isinstance(data.get("obstacles"), str):
        from vk.geometry.layouts import read_obstacles_json  # local: layouts imports this module

        data = dict(data)
        data["obstacles"] = read_obstacles_json(base / data["obstacles"])
    if isinstance(data, dict) and isinstance(data.get("layout_file"), str):
        data = dict(data)
        data["layout_file"] = str((base / data["layout_file"]).resolve())
    if isinstance(data, dict) and isinstance(data.get("platform"), str) and _is_file_ref(data["platform"]):
        data = dict(data)
        data["platform"] = str(base / data["platform"])  # relative to the file that names it
    return data


def validate(cls: type[ModelT], data: Any, source: str) -> ModelT:
    """Validate plain data into ``cls``; failures become :class:`ConfigError`."""
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        errors = []
        for err in exc.errors():
            path = ".".join(str(p) for p in err["loc"])
            reason = err["msg"]
            if err["type"] not in ("missing", "extra_forbidden") and "input" in err:
                reason += f" (got {err['input']!r})"
            if err["type"] == "extra_forbidden":
                reason = "unknown key"
            errors.append((path, reason))
        raise ConfigError(source, errors) from None


def load_config(cls: type[ModelT], ref: str | os.PathLike) -> ModelT:
    """Load a config of type ``cls`` from a preset name or YAML path."""
    path = preset_path(_KINDS.get(cls, cls.__name__.lower()), ref)
    data = _read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), [("", f"top level must be a mapping, got {type(data).__name__}")])
    try:
        data = _resolve_files(data, path.parent)
    except ConfigError as exc:
        raise ConfigError(str(path), [("obstacles", str(exc))]) from None
    where = "" if cls is PlatformConfig else "platform"
    errors: list[tuple[str, str]] = []
    if cls is PlatformConfig:
        data, errors = _platform_mapping(data, path.parent, where, (path.resolve(),))
    elif isinstance(data.get("platform"), dict) and "platform" in getattr(cls, "model_fields", {}):
        platform, errors = _platform_mapping(data["platform"], path.parent, where)
        data = data | {"platform": platform}
    try:
        cfg = validate(cls, data, str(path))
    except ConfigError as exc:
        raise ConfigError(str(path), errors + exc.errors) from None
    if errors:
        raise ConfigError(str(path), errors)
    platform = cfg if cls is PlatformConfig else getattr(cfg, "platform", None)
    if isinstance(platform, PlatformConfig) and (problems := _platform_errors(platform, where)):
        raise ConfigError(str(path), problems)
    return cfg


def load_platform(ref: str | os.PathLike = "alpha-ted6r") -> PlatformConfig:
    """Load a platform preset (default: the paper's alpha-Ted6R) or YAML file."""
    return load_config(PlatformConfig, ref)


def load_vboc(ref: str | os.PathLike = "quick") -> VbocDatasetConfig:
    """Load a VBOC dataset preset (``quick``, ``paper``) or YAML file."""
    return load_config(VbocDatasetConfig, ref)


def load_train(ref: str | os.PathLike = "quick") -> TrainConfig:
    """Load a training sweep preset (``quick``, ``paper``) or YAML file."""
    return load_config(TrainConfig, ref)


def load_mpc(ref: str | os.PathLike = "paper") -> MpcConfig:
    """Load an MPC preset (default: the paper's controller) or YAML file."""
    return load_config(MpcConfig, ref)


def load_plant(ref: str | os.PathLike = "nominal") -> PlantConfig:
    """Load a plant preset (``nominal``, ``mismatch``) or YAML file."""
    return load_config(PlantConfig, ref)


def load_eval(ref: str | os.PathLike = "quick") -> EvalConfig:
    """Load an evaluation preset (``quick``, ``default``) or YAML file."""
    return load_config(EvalConfig, ref)


def load_scenario(ref: str | os.PathLike = "paper") -> ScenarioConfig:
    """Load a scenario preset (default: the paper's flight) or YAML file."""
    return load_config(ScenarioConfig, ref)
