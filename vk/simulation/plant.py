"""The simulated plant (paper Sec. V-A).

The plant integrates the true vehicle (optionally mismatched against the controller's model:
mass, inertia, rotor coefficients) by RK4 at ``dt`` = 0.1 ms with the input held over each
control sample (zero-order hold), optionally with Gaussian input noise, an input delay of one
or two samples and a constant wind force (:class:`vk.config.PlantConfig`).  It returns the
state at the end of the sample and the positions at every substep, so a collision between
two samples is not missed: :func:`path_clearance` compares each substep's position with the obstacles where they
are at that substep's time (moving obstacles, :meth:`vk.geometry.boxes.ObstacleSet.at`).

Delay and wind live in the plant only: the controller's model and its compiled functions are
never touched.  The wind is an extra world-frame force in the plant's own integrator
(:class:`WindyModel`, the same RK4 built by :func:`vk.model.dynamics.discretize`); without wind
the integrator is the controller model's own RK4, so a nominal plant flies bit for bit as the model
predicts.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from vk.config import PlantConfig, PlatformConfig
from vk.geometry.boxes import ObstacleSet
from vk.model.dynamics import STATE_COLUMNS, RigidBodyModel, discretize
from vk.model.hexarotor import hexarotor_model

__all__ = ["STATE_COLUMNS", "Plant", "WindyModel", "path_clearance", "replace_platform", "substep_clearances"]


@dataclass(frozen=True, eq=False)
class WindyModel(RigidBodyModel):
    """A rigid-body model with a constant external force ``wind`` (N, world frame) added to its translational
    dynamics, v_dot += wind / m: the simulated vehicle of a windy plant (the controller never sees it)."""

    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def of(cls, model: RigidBodyModel, wind: Sequence[float]) -> WindyModel:
        """``model`` with the force ``wind`` on it."""
        fields = {k: getattr(model, k) for k in ("mass", "inertia", "F", "M", "u_max", "gravity", "attitude_max")}
        return cls(**fields, wind=tuple(float(w) for w in wind))

    def _acceleration(self) -> np.ndarray:
        return np.r_[np.zeros(6), np.asarray(self.wind, dtype=float) / self.mass, np.zeros(3)]

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return super().f(x, u) + self._acceleration()

    def f_casadi(self, x: Any, u: Any) -> Any:
        return super().f_casadi(x, u) + ca.DM(self._acceleration())


class Plant:
    """The true vehicle: ``step(u)`` advances one control sample of ``ts`` seconds.

    ``u_applied``: the input the vehicle flew during the last sample (delayed, noisy, clipped), Hz^2.
    """

    def __init__(self, platform: PlatformConfig, cfg: PlantConfig, ts: float, x0: np.ndarray):
        true = replace_platform(platform, cfg)
        self.platform = platform  # the vehicle's platform, as the controller knows it (its safety radius r)
        self.model = hexarotor_model(true)
        if any(cfg.wind):  # the wind is the plant's alone: its own integrator, the model of the controller unchanged
            self.model = WindyModel.of(self.model, cfg.wind)
        self.cfg, self.ts = cfg, ts
        self.substeps = max(1, round(ts / cfg.dt))
        self._f = discretize(self.model, ts, self.substeps, trajectory=True, name="plant")  # states at every substep
        self.reset(x0, cfg.seed)

    def reset(self, x0: np.ndarray, seed: int | Sequence[int] | None = None) -> None:
        """Start again at ``x0`` (the noise stream restarts from ``seed``, default the config's; the delay line
        empties)."""
        self._rng = np.random.default_rng(self.cfg.seed if seed is None else seed)
        self.x = np.asarray(x0, dtype=float).copy()
        self.t = 0.0
        self.path = self.x[None, :3].copy()  # positions at every substep of the last sample
        self._pending: deque[np.ndarray] = deque()  # commands not yet applied (input delay)
        self.u_applied = np.zeros(self.model.nu)

    def _delayed(self, u: np.ndarray) -> np.ndarray:
        """The command to apply now: the one given ``input_delay`` samples ago (the first one until then)."""
        k = self.cfg.input_delay
        if k == 0:
            return u
        if not self._pending:  # the first command stands in for the ones before the episode
            self._pending.extend(u.copy() for _ in range(k))
        self._pending.append(u.copy())
        return self._pending.popleft()

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply u (Hz^2; delayed by ``input_delay`` samples, plus noise, clipped to [0, u_max]) for one sample;
        returns the new state."""
        u = self._delayed(np.asarray(u, dtype=float))
        if self.cfg.input_noise > 0:
            u = u + self._rng.normal(0.0, self.cfg.input_noise * self.model.u_max, u.shape)
        u = np.clip(u, 0.0, self.model.u_max)
        traj = np.asarray(self._f(self.x, u))  # (12, substeps)
        self.path = np.vstack([self.x[None, :3], traj[:3].T])
        self.x = traj[:, -1].copy()
        self.t += self.ts
        self.u_applied = u
        return self.x.copy()


def replace_platform(platform: PlatformConfig, cfg: PlantConfig) -> PlatformConfig:
    """The true vehicle's parameters: the platform scaled by the plant's mismatch factors
    (:meth:`vk.config.PlantConfig.true_platform`)."""
    return cfg.true_platform(platform)


def path_clearance(
    path: np.ndarray, obstacles: ObstacleSet, r: float, t0: float = 0.0, dt: float | None = None
) -> float:
    """Smallest clearance of the r-sphere centred at any point of ``path`` (n, 3) to any obstacle.

    Clearance is the Euclidean distance to the box minus r, and minus the depth when the
    centre is inside a box; negative means the sphere overlaps an obstacle.
    Moving obstacles (:meth:`ObstacleSet.at`): point j of ``path`` is compared with the obstacles where they are at
    ``t0 + j * dt`` s after the set's origin (the plant's substeps: ``t0`` the sample's start, ``dt`` = ts /
    substeps); ``dt`` is required then.  A static set takes the code path it always had (``t0``, ``dt`` unused).
    """
    if not len(obstacles):
        return float("inf")
    return float(substep_clearances(path, obstacles, r, t0, dt).min())


def substep_clearances(
    path: np.ndarray, obstacles: ObstacleSet, r: float, t0: float = 0.0, dt: float | None = None
) -> np.ndarray:
    """The clearance of the r-sphere at every point of ``path`` (n,) to the nearest obstacle, point j against the
    obstacles at ``t0 + j * dt`` when they move (:func:`path_clearance`, point by point: where in a sample a
    collision happens); inf without obstacles."""
    P = np.asarray(path, dtype=float)[:, None, :]  # (n, 1, 3)
    if not len(obstacles):
        return np.full(P.shape[0], np.inf)
    if obstacles.moving:
        if dt is None:
            raise ValueError("path_clearance among moving obstacles needs dt, the time between path points")
        lo, hi = obstacles.corners_at(t0 + dt * np.arange(P.shape[0]))  # (n, m, 3): where they are at each point
    else:
        lo, hi = obstacles.lo[None], obstacles.hi[None]  # (1, m, 3)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - P, P - hi), 0.0), axis=2)
    depth = np.minimum(P - lo, hi - P).min(axis=2)
    return (np.where(depth > 0, -depth, outside) - r).min(axis=1)
