"""The simulated plant (paper Sec. V-A).

The plant integrates the true vehicle (optionally mismatched against the controller's model:
mass, inertia, rotor coefficients) by RK4 at ``dt`` = 0.1 ms with the input held over each
control sample (zero-order hold), optionally with Gaussian input noise.  It returns the
state at the end of the sample and the positions at every substep, so a collision between
two samples is not missed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vk.config import PlantConfig, PlatformConfig
from vk.geometry.boxes import ObstacleSet
from vk.model.dynamics import discretize
from vk.model.hexarotor import hexarotor_model

__all__ = ["STATE_COLUMNS", "Plant", "path_clearance", "replace_platform"]

#: Names of the 12 state components in tables (trajectories, episodes): x = [p, eta, v, omega].
STATE_COLUMNS = [
    "p_x", "p_y", "p_z", "eta_phi", "eta_theta", "eta_psi", "v_x", "v_y", "v_z", "omega_x", "omega_y", "omega_z",
]  # fmt: skip


class Plant:
    """The true vehicle: ``step(u)`` advances one control sample of ``ts`` seconds."""

    def __init__(self, platform: PlatformConfig, cfg: PlantConfig, ts: float, x0: np.ndarray):
        true = replace_platform(platform, cfg)
        self.model = hexarotor_model(true)
        self.cfg, self.ts = cfg, ts
        self.substeps = max(1, round(ts / cfg.dt))
        self._f = discretize(self.model, ts, self.substeps, trajectory=True, name="plant")  # states at every substep
        self.reset(x0, cfg.seed)

    def reset(self, x0: np.ndarray, seed: int | Sequence[int] | None = None) -> None:
        """Start again at ``x0`` (the noise stream restarts from ``seed``, default the config's)."""
        self._rng = np.random.default_rng(self.cfg.seed if seed is None else seed)
        self.x = np.asarray(x0, dtype=float).copy()
        self.t = 0.0
        self.path = self.x[None, :3].copy()  # positions at every substep of the last sample

    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply u (Hz^2; clipped to [0, u_max], plus noise) for one sample; returns the new state."""
        u = np.asarray(u, dtype=float)
        if self.cfg.input_noise > 0:
            u = u + self._rng.normal(0.0, self.cfg.input_noise * self.model.u_max, u.shape)
        u = np.clip(u, 0.0, self.model.u_max)
        traj = np.asarray(self._f(self.x, u))  # (12, substeps)
        self.path = np.vstack([self.x[None, :3], traj[:3].T])
        self.x = traj[:, -1].copy()
        self.t += self.ts
        return self.x.copy()


def replace_platform(platform: PlatformConfig, cfg: PlantConfig) -> PlatformConfig:
    """The true vehicle's parameters: the platform scaled by the plant's mismatch factors."""
    if (cfg.mass_scale, cfg.inertia_scale, cfg.thrust_scale) == (1.0, 1.0, 1.0):
        return platform
    return platform.model_copy(
        update={
            "mass": platform.mass * cfg.mass_scale,
            "inertia": tuple(j * cfg.inertia_scale for j in platform.inertia),
            "thrust_coefficient": platform.thrust_coefficient * cfg.thrust_scale,
            "torque_coefficient": platform.torque_coefficient * cfg.thrust_scale,
        }
    )


def path_clearance(path: np.ndarray, obstacles: ObstacleSet, r: float) -> float:
    """Smallest clearance of the r-sphere centred at any point of ``path`` (n, 3) to any obstacle.

    Clearance is the Euclidean distance to the box minus r, and minus the depth when the
    centre is inside a box; negative means the sphere overlaps an obstacle.
    """
    if not len(obstacles):
        return float("inf")
    P = np.asarray(path, dtype=float)[:, None, :]  # (n, 1, 3)
    lo, hi = obstacles.lo[None], obstacles.hi[None]  # (1, m, 3)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - P, P - hi), 0.0), axis=2)
    depth = np.minimum(P - lo, hi - P).min(axis=2)
    return float((np.where(depth > 0, -depth, outside) - r).min())
