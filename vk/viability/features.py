"""The kernel network's input features f(x) for x = [eta, d, b] (paper Sec. V-A).

    f(x) = x                          (features: raw, the paper's 15 inputs)
         | [x, physics(x)]            (features: physics, 15 + 12 values)

For each axis i, with the box face distances lo_i = -b_lo,i - r, hi_i = b_hi,i - r and a
smooth switch sw_i = 1 / (1 + exp(-k d_i)) between them,

    s_i   = pos(sw_i hi_i + (1 - sw_i) lo_i),          pos(z) = (z + sqrt(z^2 + 1e-6)) / 2
    v_i   = a (sqrt(dt^2 + 2 s_i / a) - dt)            (stoppable speed after one step of dt)

and the same for roll and pitch against the attitude bound (a -> a_w); the 12 physics
features are d_i^2 / (s_i + 1e-3) (3), -log of the combined speed bounds (linear; linear and
angular) (2), log(v_i + 1e-3) (3), omega_j^2 (3), and -log of the bound that also counts
stopping within the horizon T (1).

         | [x, physics(x), frames(x)]  (features: physics-frames, 15 + 12 + 15 values)

frames(x) are the attitude's frames, which the thrust and attitude limits live in: the nine entries of
R(eta) (body to world, ZYX; row-major), the linear direction in the body frame R(eta)^T d_v (3), and the
Euler-angle rates of the angular direction T(eta) d_omega (3), with d_omega body rates (the roll / pitch
bound is on the angles).  On the fatrop data they took the fresh test set's median error from 6.73 to 5.78 %
at the same data and budget (docs/kernel.md).  :func:`physics_features` is written once over an ``ops``
namespace (numpy, torch or casadi), so every backend computes the same expressions.
"""

from __future__ import annotations

import numpy as np

from vk.viability.vboc import INPUT_COLUMNS

__all__ = [
    "FEATURE_KINDS",
    "N_FRAMES",
    "N_INPUTS",
    "N_PHYSICS",
    "PHYSICS_DEFAULTS",
    "casadi_features",
    "feature_matrix",
    "feature_params",
    "n_features",
    "physics_features",
]

N_INPUTS = len(INPUT_COLUMNS)

# Constants of the physics features that are not properties of the platform or the OCP: a rough
# linear and angular deceleration (m/s^2, rad/s^2) and the sharpness of the direction switch.
PHYSICS_DEFAULTS = {"accel": 4.0, "ang_accel": 20.0, "sharpness": 50.0}
N_PHYSICS = 12
N_FRAMES = 15
FEATURE_KINDS = ("raw", "physics", "physics-frames")  # the values of KernelArchConfig.features


def physics_features(c: list, ops, p: dict) -> list:
    """12 features from the 15 input columns ``c`` (numpy/torch arrays or CasADi scalars), 27 when ``p["kind"]`` is
    ``physics-frames`` (then the 15 of :func:`frame_features` follow).

    ``ops`` supplies ``exp``, ``log``, ``sqrt``, ``sin``, ``cos`` (numpy, torch or casadi).  ``p`` holds the safety
    radius ``r``, the OCP step ``dt`` and horizon time ``T``, the attitude bound ``att_max`` (rad), and ``accel``,
    ``ang_accel``, ``sharpness``.  For each axis i the distance s_i from the eroded box face
    that the linear direction d_i points to (a smooth switch between the two faces), and the
    largest speed v_i = a (sqrt(dt^2 + 2 s_i / a) - dt) that a body decelerating at a after one
    step of dt can have and still stop within s_i; the same for roll and pitch against the
    attitude bound; and the speeds a T, aw T that can be stopped within the horizon.  Features:
    d_i^2 / s_i (3), -log of the combined speed bound along d, linear only and linear + angular
    (2), log v_i (3), the squared angular components (3), and -log of the bound that also
    counts stopping within the horizon (1).  All smooth; exact in every backend.
    """
    feats = _physics(c, ops, p)
    return [*feats, *frame_features(c, ops)] if p.get("kind") == "physics-frames" else feats


def frame_features(c: list, ops) -> list:
    """R(eta) row-major (9), R(eta)^T d_v (3), T(eta) d_omega (3); the maths of vk.model.dynamics.rotation and
    euler_rate_matrix, written over ``ops`` (``sin``, ``cos``) so that torch computes it too."""
    cf, sf, ct, st = ops.cos(c[0]), ops.sin(c[0]), ops.cos(c[1]), ops.sin(c[1])
    cp, sp = ops.cos(c[2]), ops.sin(c[2])
    R = [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]
    dv, dw = c[3:6], c[6:9]
    body = [R[0][j] * dv[0] + R[1][j] * dv[1] + R[2][j] * dv[2] for j in range(3)]
    yz = sf * dw[1] + cf * dw[2]  # T(eta)'s rows 1 and 3 share it
    return [*R[0], *R[1], *R[2], *body, dw[0] + yz * st / ct, cf * dw[1] - sf * dw[2], yz / ct]


def _physics(c: list, ops, p: dict) -> list:
    r, dt, a, aw, att, k = p["r"], p["dt"], p["accel"], p["ang_accel"], p["att_max"], p["sharpness"]
    T = p["T"]
    eta, dv, dw, b = c[0:3], c[3:6], c[6:9], c[9:15]

    def pos(z):  # smooth max(z, 0)
        return 0.5 * (z + ops.sqrt(z * z + 1e-6))

    def speed(dist, acc):
        return acc * (ops.sqrt(dt * dt + 2.0 * dist / acc) - dt)

    q, logv, inv2 = [], [], 0.0
    for i in range(3):
        lo, hi = -b[2 * i] - r, b[2 * i + 1] - r
        sw = 1.0 / (1.0 + ops.exp(-k * dv[i]))
        dist = pos(sw * hi + (1.0 - sw) * lo)
        v = speed(dist, a)
        q.append(dv[i] * dv[i] / (dist + 1e-3))
        logv.append(ops.log(v + 1e-3))
        inv2 = inv2 + dv[i] * dv[i] / (v * v + 1e-6)
    inv2w = 0.0
    for j in range(2):
        sw = 1.0 / (1.0 + ops.exp(-k * dw[j]))
        rem = pos(sw * (att - eta[j]) + (1.0 - sw) * (att + eta[j]))
        vw = speed(rem, aw)
        inv2w = inv2w + dw[j] * dw[j] / (vw * vw + 1e-6)
    sq_w = [dw[j] * dw[j] for j in range(3)]
    inv2h = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]) / (a * T) ** 2 + (sq_w[0] + sq_w[1] + sq_w[2]) / (
        aw * T
    ) ** 2
    return [
        *q,
        -0.5 * ops.log(inv2 + 1e-4),
        -0.5 * ops.log(inv2 + inv2w + 1e-4),
        *logv,
        *sq_w,
        -0.5 * ops.log(inv2 + inv2w + inv2h + 1e-4),
    ]


def _check_kind(kind: str, field: str) -> str:
    if kind not in FEATURE_KINDS:
        raise ValueError(f"{field}: {kind!r} is not one of {', '.join(FEATURE_KINDS)}")
    return kind


def feature_params(kind: str, r: float, dt: float, horizon: int, att_max: float) -> dict:
    """The stored feature description of a kernel (``kind`` one of FEATURE_KINDS) for an OCP (dt, horizon M)."""
    if _check_kind(kind, "features") == "raw":
        return {"kind": "raw"}
    consts = {"r": float(r), "dt": float(dt), "T": float(dt * horizon), "att_max": float(att_max)}
    return {"kind": kind, **consts, **PHYSICS_DEFAULTS}


def n_features(params: dict) -> int:
    kind = _check_kind(params["kind"], "features.kind")
    return N_INPUTS + (N_PHYSICS if kind != "raw" else 0) + (N_FRAMES if kind == "physics-frames" else 0)


def feature_matrix(X: np.ndarray, params: dict) -> np.ndarray:
    """f(x) for rows of x in numpy, (n, 15) -> (n, n_features(params))."""
    if params["kind"] == "raw":
        return X
    return np.column_stack([X, *physics_features(list(X.T), np, params)])


def casadi_features(x, params: dict):
    """f(x) of a CasADi column x (SX or MX)."""
    import casadi as ca

    if params["kind"] == "raw":
        return x
    cols = [x[i] for i in range(N_INPUTS)]
    return ca.vertcat(x, *physics_features(cols, ca, params))
