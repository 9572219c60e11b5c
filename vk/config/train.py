"""The learned kernel's training sweep (``experiments/train/``): the network phi(eta, d, b)
approximating the VBOC speed gamma (paper Sec. III), its optimiser, the data split, the trials
of a sweep, champion selection and MLflow tracking.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator

from vk.config.base import Fraction, Frozen, PosInt, PosReal

__all__ = [
    "GateConfig",
    "KernelArchConfig",
    "KernelOptimConfig",
    "KernelSplitConfig",
    "LoopConfig",
    "MlflowConfig",
    "SelectionConfig",
    "TrainConfig",
    "TrialConfig",
    "TrialSpec",
]


class KernelArchConfig(Frozen):
    """phi(eta, d, b): ``depth`` hidden layers of ``width`` units, then a positive output transform.

    ``output: exp`` predicts log gamma (errors are relative); ``softplus`` predicts gamma.
    ``features: raw`` feeds the 15 inputs to the network (the paper); ``physics`` appends 12
    smooth functions of them (distance to the wall ahead, stopping-speed bounds; see
    :mod:`vk.viability.kernel`), computed inside the model; ``physics-frames`` also the attitude's
    frames (R(eta), the linear direction in the body frame, the Euler rates of the angular direction;
    :mod:`vk.viability.features`).  Input normalisation (dataset mean and
    std) is part of the model and is not configured here.
    """

    width: Annotated[int, Field(strict=True, ge=1, le=4096)] = 512
    depth: Annotated[int, Field(strict=True, ge=1, le=8)] = 2
    activation: Literal["gelu", "relu", "tanh", "silu", "softplus"] = "gelu"
    output: Literal["exp", "softplus"] = "exp"
    features: Literal["raw", "physics", "physics-frames"] = "raw"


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
    model: dict[str, Any] = {}  # noqa: RUF012 (a pydantic field: copied per instance)
    optim: dict[str, Any] = {}  # noqa: RUF012
    seed: Annotated[int, Field(strict=True, ge=0)] | None = None


class SelectionConfig(Frozen):
    """Champion: lowest validation error among trials whose over-estimation rate at ``alpha`` is small."""

    alpha: Fraction = 0.05
    max_overestimation: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.01


class GateConfig(Frozen):
    """The promotion gate (``docs/kernel.md``): the sweep's champion becomes ``@alias`` only if it passes.

    ``max_heldout_overestimation``: the test split's over-estimation rate at margin ``alpha``;
    ``max_median_rel_error``: the median relative error |phi - gamma| / gamma (of the certify run
    when there is one, else of the test split); ``max_falsesafe``: the certify run's false-safe
    rate at ``alpha`` (the problems where (1 - alpha) phi > gamma*), checked only when ``certify``
    names a dataset (a VBOC preset, YAML file or folder: a fresh test set the sweep never saw; it is
    generated when missing).  A threshold of None is not checked.  Every threshold and value is a tag
    of the registered version (``gate.*``), with ``gate.passed`` and ``gate.reason``.
    """

    alpha: Literal[0.0, 0.02, 0.05, 0.1] = 0.05  # a margin of the training's over-estimation metrics
    max_heldout_overestimation: Annotated[float, Field(strict=True, ge=0, le=1)] | None = None
    max_falsesafe: Annotated[float, Field(strict=True, ge=0, le=1)] | None = None
    max_median_rel_error: Annotated[float, Field(strict=True, ge=0, le=10)] | None = None
    certify: str | None = None


class LoopConfig(Frozen):
    """The counterexample loop of ``vk pipeline``: ``rounds`` times, certify the round's model on the
    ``probe`` dataset (a VBOC preset/file/folder: problems drawn for finding counterexamples, never the
    gate's test set), generate a counterexample dataset from it (its counterexamples, ``boundary``
    perturbations of them, ``near_walls`` near-wall problems) and train again on the union."""

    rounds: Annotated[int, Field(strict=True, ge=0, le=20)] = 1
    probe: str | None = None
    boundary: Annotated[int, Field(strict=True, ge=0)] = 0
    near_walls: Annotated[int, Field(strict=True, ge=0)] = 0


class MlflowConfig(Frozen):
    """Tracking: None means $MLFLOW_TRACKING_URI, else the embedded SQLite store ``mlflow.db`` in the cwd."""

    tracking_uri: str | None = None
    experiment: str = "vk-kernel"
    registered_model: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] = "vk-kernel"
    alias: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_-]*$")] = "champion"


class TrainConfig(Frozen):
    """A training sweep on one dataset or a union: a base trial, the sweep entries, selection and tracking.

    ``dataset`` names a VBOC dataset preset or YAML file (its folder follows from the config
    hash) or a dataset folder holding ``manifest.json``, or a list of them: the union (the same
    platform and OCP; the first is the base, split by problem id as alone; counterexample datasets,
    those with a ``source``, go to the training split whole, so the held-out splits stay the base's).
    With no ``trials`` the sweep is the base trial alone.  ``gate``: the promotion gate (None: the
    champion is aliased as before); ``loop``: the counterexample rounds of ``vk pipeline``.
    """

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    dataset: str | tuple[str, ...]
    split: KernelSplitConfig = KernelSplitConfig()
    model: KernelArchConfig = KernelArchConfig()
    optim: KernelOptimConfig = KernelOptimConfig()
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    trials: tuple[TrialSpec, ...] = ()
    threads_per_trial: Annotated[int, Field(strict=True, ge=1, le=64)] = 1
    slice_points: Annotated[int, Field(strict=True, ge=0, le=400)] = 21  # Fig. 2 OCP points (0: no figure)
    selection: SelectionConfig = SelectionConfig()
    mlflow: MlflowConfig = MlflowConfig()
    gate: GateConfig | None = None
    loop: LoopConfig | None = None

    @property
    def datasets(self) -> tuple[str, ...]:
        """``dataset`` as a tuple (one ref or the union's)."""
        return (self.dataset,) if isinstance(self.dataset, str) else tuple(self.dataset)

    @model_validator(mode="after")
    def _datasets_valid(self) -> TrainConfig:
        if not self.datasets:
            raise ValueError("dataset: give a dataset or a non-empty list of them")
        if len(set(self.datasets)) != len(self.datasets):
            raise ValueError(f"dataset: a dataset is listed twice in {list(self.datasets)}")
        return self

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
