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
    "BoxConfig",
    "ConfigError",
    "KernelArchConfig",
    "KernelOptimConfig",
    "KernelSplitConfig",
    "MlflowConfig",
    "ObstacleSpec",
    "PlatformConfig",
    "ScenarioConfig",
    "SelectionConfig",
    "TrainConfig",
    "TrialConfig",
    "TrialSpec",
    "VbocDatasetConfig",
    "VbocOcpConfig",
    "VbocSamplingConfig",
    "load_config",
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
    """

    name: str = "alpha-ted6r"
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


class ScenarioConfig(Frozen):
    """A flight scenario: start at rest at ``start``, reach pose ``target``.

    ``target`` is the pose xi_r = (p, eta) with eta in radians; ``duration`` in s.
    ``obstacles`` is a list of obstacles or the path of an obstacles JSON file
    (relative to the YAML file that names it).
    """

    name: str
    platform: PlatformRef = PlatformConfig()
    start: Vec3 = (0.0, 0.0, 0.0)
    target: tuple[Real, Real, Real, Real, Real, Real]
    duration: PosReal = 5.0
    obstacles: tuple[ObstacleSpec, ...] = ()
    box: BoxConfig = BoxConfig()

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
    :mod:`vk.kernel`), computed inside the model.  Input normalisation (dataset mean and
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


ModelT = TypeVar("ModelT", bound=BaseModel)

_KINDS: dict[type[BaseModel], str] = {
    PlatformConfig: "platform",
    ScenarioConfig: "scenario",
    VbocDatasetConfig: "vboc",
    TrainConfig: "train",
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


def _resolve_files(data: Any, base: Path) -> Any:
    """Inline an obstacles file named by path inside a scenario mapping."""
    if isinstance(data, dict) and isinstance(data.get("obstacles"), str):
        from vk.layouts import read_obstacles_json  # local: layouts imports this module

        data = dict(data)
        data["obstacles"] = read_obstacles_json(base / data["obstacles"])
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
    return validate(cls, data, str(path))


def load_platform(ref: str | os.PathLike = "alpha-ted6r") -> PlatformConfig:
    """Load a platform preset (default: the paper's alpha-Ted6R) or YAML file."""
    return load_config(PlatformConfig, ref)


def load_vboc(ref: str | os.PathLike = "quick") -> VbocDatasetConfig:
    """Load a VBOC dataset preset (``quick``, ``paper``) or YAML file."""
    return load_config(VbocDatasetConfig, ref)


def load_train(ref: str | os.PathLike = "quick") -> TrainConfig:
    """Load a training sweep preset (``quick``, ``paper``) or YAML file."""
    return load_config(TrainConfig, ref)


def load_scenario(ref: str | os.PathLike = "paper") -> ScenarioConfig:
    """Load a scenario preset (default: the paper's flight) or YAML file."""
    return load_config(ScenarioConfig, ref)
