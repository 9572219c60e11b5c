"""The VBOC dataset (``experiments/vboc/``): the viability-boundary optimal control problem
(paper eq. 5-6) and its solver, the random problems (paper Sec. III) and the dataset itself.

:class:`VbocDatasetConfig`'s JSON dump (less ``root`` and ``workers``) is the dataset's config
hash (:func:`vk.service.datasets.config_hash`): its field names and order are part of that hash.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from vk.config.base import Frozen, PosReal
from vk.config.platform import PlatformConfig, PlatformRef

__all__ = ["VbocDatasetConfig", "VbocOcpConfig", "VbocSamplingConfig", "VbocSourceConfig"]


class VbocOcpConfig(Frozen):
    """The VBOC optimal control problem (paper eq. 5-6) and its solver.

    ``horizon`` M steps of ``dt`` seconds, each integrated by ``substeps`` RK4
    steps, inputs held over each step.  Default: dt = 40 ms = 2 Ts with two
    20 ms RK4 substeps, so every OCP trajectory is exactly one the MPC's 20 ms
    prediction model can follow (each input held for two samples), and
    M = 25 (1.0 s to come to rest), where gamma has converged with the horizon.
    ``jit``: generate the NLP's functions as C, compile them once into the user cache
    (``VK_CACHE``, default ``~/.cache/vk``; keyed by the source) and load them from there.
    ``solver``: the NLP solver, ``fatrop`` (default: the same NLP laid out stage-wise for
    its Riccati recursion, 1.5x the labels per core-second of IPOPT compiled, the same
    gammas; README "VBOC datasets") or ``ipopt`` (MUMPS; the solver of the datasets before
    it, e.g. the shipped kernel's).  It is part of the dataset's config hash, so a dataset
    records the solver that made it.
    ``mu_strategy`` is IPOPT's only.
    """

    horizon: Annotated[int, Field(strict=True, ge=2, le=500)] = 25
    dt: Annotated[float, Field(strict=True, gt=0, le=1.0)] = 0.04
    substeps: Annotated[int, Field(strict=True, ge=1, le=100)] = 2
    solver: Literal["ipopt", "fatrop"] = "fatrop"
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

    Near-wall problems (the counterexample loop, ``docs/kernel.md``): with probability
    ``near_wall_share`` a problem drawn so is moved next to a wall: one face, drawn at random,
    gets the clearance |b_face| - r uniform in [0, ``near_wall_gap``) m, and the direction's
    component along that axis is turned to point into it.  A problem is *near a wall* when its
    smallest clearance min_j |b_j| - r is below the gap.  ``near_wall_share: 0`` (default) draws
    exactly the paper's problems: a dataset's config hash leaves both fields out then.
    """

    b_max: PosReal = 2.0
    roll_pitch_max_deg: Annotated[float, Field(strict=True, gt=0, lt=90)] | None = None
    near_wall_share: Annotated[float, Field(strict=True, ge=0, le=1)] = 0.0
    near_wall_gap: Annotated[float, Field(strict=True, gt=0, le=1.0)] = 0.1


class VbocSourceConfig(Frozen):
    """A counterexample dataset's problems (``vk generate --from-certify``): instead of random problems,
    the counterexamples of the certify run ``certify`` (a ``vk kernel certify`` folder: the problems where
    (1 - alpha) phi > gamma*), then ``boundary`` perturbations of them (eta by up to ``perturbation`` rad,
    d by ``perturbation`` in norm then normalised, each face by up to ``perturbation`` m, kept valid) and
    ``near_walls`` random problems next to a wall (near-wall sampling with share 1).  ``problems`` is
    then their count, and ``counterexamples_sha256`` the checksum of the certify run's
    ``counterexamples.parquet``: both are filled in by :func:`vk.service.datasets.resolve_source`.
    ``model``: when given, the certify run's model must be this reference (else refused)."""

    certify: str
    boundary: Annotated[int, Field(strict=True, ge=0)] = 0
    near_walls: Annotated[int, Field(strict=True, ge=0)] = 0
    perturbation: Annotated[float, Field(strict=True, gt=0, le=0.5)] = 0.05
    model: str | None = None
    counterexamples_sha256: str | None = None


class VbocDatasetConfig(Frozen):
    """A VBOC dataset: ``problems`` random problems from ``seed``, in shards of ``shard_size``; with a
    ``source``, the problems of a certify run's counterexamples (:class:`VbocSourceConfig`)."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    problems: Annotated[int, Field(strict=True, ge=1)]
    shard_size: Annotated[int, Field(strict=True, ge=1)] = 500
    root: str = "data/vboc"
    workers: Annotated[int, Field(strict=True, ge=1)] | None = None
    platform: PlatformRef = PlatformConfig()
    ocp: VbocOcpConfig = VbocOcpConfig()
    sampling: VbocSamplingConfig = VbocSamplingConfig()
    source: VbocSourceConfig | None = None

    @model_validator(mode="after")
    def _box_room(self) -> VbocDatasetConfig:
        if self.sampling.b_max <= self.platform.safety_radius:
            raise ValueError(
                f"sampling.b_max ({self.sampling.b_max}) must exceed the safety radius "
                f"({self.platform.safety_radius}): the eroded box would be empty"
            )
        return self
