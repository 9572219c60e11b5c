"""The star-shaped, alternately tilted hexarotor (alpha-Ted6R) and its allocation.

Rotor i = 1..n sits at p_i = l a_i on arm a_i = [cos g_i, sin g_i, 0], g_i = (i-1) 2pi/n.
Its thrust axis is tilted by alpha about the arm, alternating in sign,
z_i = cos(alpha) e3 + s_i sin(alpha) (e3 x a_i), s_i = (-1)^(i-1), and the spin
direction alternates too, so (docs/platform.md)

    F_i = c_f z_i,        M_i = c_f (p_i x z_i) + s_i c_t z_i.
"""

from __future__ import annotations

import numpy as np

from vk.config import PlatformConfig, register_check
from vk.model.dynamics import RigidBodyModel
from vk.model.equilibria import hover_feasible

__all__ = ["allocation", "allocation_closed_form", "hexarotor_model", "platform_problems"]


def allocation(cfg: PlatformConfig) -> tuple[np.ndarray, np.ndarray]:
    """F, M (each 3 x n) built from the rotor geometry."""
    n = cfg.n_rotors
    e3 = np.array([0.0, 0.0, 1.0])
    F = np.zeros((3, n))
    M = np.zeros((3, n))
    for i in range(n):
        g = 2 * np.pi * i / n
        a = np.array([np.cos(g), np.sin(g), 0.0])
        s = (-1.0) ** i
        z = np.cos(cfg.tilt) * e3 + s * np.sin(cfg.tilt) * np.cross(e3, a)
        p = cfg.arm_length * a
        F[:, i] = cfg.thrust_coefficient * z
        M[:, i] = cfg.thrust_coefficient * np.cross(p, z) + s * cfg.torque_coefficient * z
    return F, M


def allocation_closed_form(cfg: PlatformConfig) -> tuple[np.ndarray, np.ndarray]:
    """F, M for the six-rotor case, written out in closed form (docs/platform.md)."""
    if cfg.n_rotors != 6:
        raise ValueError(f"closed form exists for 6 rotors, platform has {cfg.n_rotors}")
    s, c = np.sin(cfg.tilt), np.cos(cfg.tilt)
    r3 = np.sqrt(3) / 2
    rho = cfg.thrust_coefficient * cfg.arm_length / cfg.torque_coefficient
    k = rho * c - s
    q = rho * s + c
    F = cfg.thrust_coefficient * np.array(
        [
            [0, r3 * s, -r3 * s, 0, r3 * s, -r3 * s],
            [s, -s / 2, -s / 2, s, -s / 2, -s / 2],
            [c, c, c, c, c, c],
        ]
    )
    M = cfg.torque_coefficient * np.array(
        [
            [0, r3 * k, r3 * k, 0, -r3 * k, -r3 * k],
            [-k, -k / 2, k / 2, k, k / 2, -k / 2],
            [q, -q, q, -q, q, -q],
        ]
    )
    return F, M


def hexarotor_model(cfg: PlatformConfig | None = None) -> RigidBodyModel:
    """The rigid-body model of a platform config (default: the paper's alpha-Ted6R)."""
    cfg = cfg or PlatformConfig()
    F, M = allocation(cfg)
    return RigidBodyModel(
        mass=cfg.mass,
        inertia=np.diag(cfg.inertia),
        F=F,
        M=M,
        u_max=cfg.u_max,
        gravity=cfg.gravity,
        attitude_max=cfg.attitude_max,
    )


def platform_problems(cfg: PlatformConfig) -> list[tuple[str, str]]:
    """Why a platform cannot fly the paper's scheme, as ``(field, reason)`` pairs (empty: it can).

    * the safety sphere must contain the vehicle: r >= l + r_p (arm plus propeller);
    * full actuation: rank [F; M] = 6 (the MPC commands all six wrench components);
    * some attitude with |roll|, |pitch| <= attitude_max must be hover-feasible
      (F u = m g R(eta)^T e3, M u = 0, 0 <= u <= u_max): VBOC's equilibria need one.
    """
    problems = []
    reach = cfg.arm_length + cfg.propeller_radius
    if cfg.safety_radius < reach - 1e-9:
        problems.append(
            (
                "safety_radius",
                f"{cfg.safety_radius} m is smaller than arm_length + propeller_radius = {reach:.6g} m: "
                "the safety sphere must contain the whole vehicle",
            )
        )
    model = hexarotor_model(cfg)
    if not model.is_fully_actuated():
        rank = int(np.linalg.matrix_rank(model.wrench_map))
        problems.append(
            ("tilt_deg", f"not fully actuated: rank [F; M] = {rank} < 6 with tilt_deg = {cfg.tilt_deg} (needs > 0)")
        )
        return problems
    if not hover_feasible(model, (0.0, 0.0, 0.0)):
        grid = np.linspace(-cfg.attitude_max, cfg.attitude_max, 9)
        if not any(hover_feasible(model, (a, b, 0.0)) for a in grid for b in grid):
            need = cfg.mass * cfg.gravity / (cfg.n_rotors * cfg.thrust_coefficient * np.cos(cfg.tilt))
            problems.append(
                (
                    "u_max",
                    f"no hover-feasible attitude: no input 0 <= u <= u_max = {cfg.u_max:g} Hz^2 holds the vehicle "
                    f"at rest (level hover needs about {need:.0f} Hz^2 per rotor)",
                )
            )
    return problems


# Loading a platform (a file, or a platform inside another config) runs these checks; vk.config
# cannot import the model, so the model registers them.  vk/__init__.py imports this module, and
# Python runs vk/__init__.py before any vk.config module, so they are registered before any load.
register_check(PlatformConfig, platform_problems)
