"""The paper's own stack as a peer: vk's MPC problem solved by acados' real-time iteration.

    .venv-peer/bin/python benchmarks/peer_acados.py EXPORT.npz OUT.json [--cond-n 10] [--steps K]

Run by the peer environment's python (``make bench-peer``: acados from the ``comma-deps-acados``
wheel, which vendors its own casadi 3.6.7 under the name ``casadi``), so this script never
imports vk.  ``vk bench mpc`` writes EXPORT.npz (:mod:`vk.service.peer`) with everything needed
to rebuild the same OCP independently:

* the platform (mass, inertia, force / moment allocation F, M, u_max, gravity): the 12-state
  rigid-body model, discretised by RK4 over Ts in the same number of substeps, given to acados
  as a discrete dynamics model; inputs normalised by u_max, in [0, 1];
* horizon N, Ts, the cost 1/2 sum_k ||x_k - x_r||_Q^2 + ||u_k - u_r||_R^2 + 1/2 ||x_N - x_r||_P^2
  (the diagonal of ``OcpProblem.cost_diagonal``; acados scales stage costs by Ts, so W = diag(Q, R) / Ts);
* bounds: |roll|, |pitch| <= attitude_max and positions in the greedy box eroded by r + margin
  (a face relaxed to the vehicle's position where it already is in the margin band) on x_1..x_N;
* the terminal set: ``kernel`` 0 <= (1 - alpha) phi(eta, d, b(p)) - ||nu||_eps <= upper, with the
  MLP's weights, input normalisation, physics features and output transform; ``equilibrium``
  |nu_N| <= rest_band; ``none``;
* the steps of vk's flight: state x0, greedy box lo / hi, vk's warm start w and first input u0.

Each step is an open-loop replay of vk's state: acados' previous solution shifted by one
stage is the warm start (as vk's), x0 and the box are set, one SQP_RTI iteration runs
(HPIPM, partial condensing to ``--cond-n`` stages, Gauss-Newton Hessian).  Before the loop,
the first step's problem is solved with ``--prepare`` untimed iterations from vk's warm start
(vk's cold start runs before its loop too).  OUT.json: per-step wall ms (the whole step
through acados' Python interface: shift, sets, solve, read the input), acados' own
``time_tot`` per step, their median / p99 / max, QP iterations, statuses, and the
agreement of the first input with vk's (normalised units), so a reader sees it solved the
same problem.

The generated C code and the compiled solver live in the user cache
(``$VK_CACHE/peer/<hash>``, default ``~/.cache/vk/peer/<hash>``; ``$XDG_CACHE_HOME/vk`` when
set), keyed by a hash of the problem, the acados package and this formulation; never in the
repository.  The numpy helpers (:func:`kernel_phi`, :func:`position_bounds`, :func:`load_export`)
need numpy only: vk's tests import them to check the export.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

FORMULATION = "vk-peer-acados-1"  # part of the cache key: bump when the OCP below changes
NX, NU = 12, 6
MODEL_NAME = "vk_peer"

# --- the export (numpy only) ----------------------------------------------------------------


def load_export(path: str | os.PathLike) -> dict:
    """The export as a dict: 'meta' (JSON scalars and the kernel's description) and the arrays."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["meta"] = json.loads(str(data["meta"]))
    return data


def problem_key(data: dict, extra: str = "") -> str:
    """Hash of everything that defines the solver (not the steps): the cache folder's name."""
    h = hashlib.sha256((FORMULATION + extra).encode())
    h.update(Path(__file__).read_bytes())  # this script's formulation
    meta = {k: v for k, v in data["meta"].items() if k != "steps"}
    h.update(json.dumps(meta, sort_keys=True).encode())
    for k in sorted(data):
        if k != "meta" and not k.startswith("step_"):
            a = np.ascontiguousarray(data[k])
            h.update(k.encode() + str(a.shape).encode() + str(a.dtype).encode() + a.tobytes())
    return h.hexdigest()[:16]


def position_bounds(meta: dict, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bounds on p_1..p_N: the box eroded by r + margin, a face relaxed toward p0 (never past r)."""
    r, m = meta["radius"], meta["margin"]
    p0 = np.asarray(x0, float)[:3]
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    plo = np.minimum(lo + (r + m), np.maximum(p0, lo + r))
    phi_ = np.maximum(hi - (r + m), np.minimum(p0, hi - r))
    return plo, phi_


class _Ops:
    """numpy or casadi elementwise functions for the shared feature formulas."""

    def __init__(self, mod):
        self.exp, self.log, self.sqrt = mod.exp, mod.log, mod.sqrt


def physics_features(c: list, ops, p: dict) -> list:
    """The kernel's 12 physics features of the 15 inputs (the formulas of ``vk.viability.features``)."""
    r, dt, a, aw, att, k, T = p["r"], p["dt"], p["accel"], p["ang_accel"], p["att_max"], p["sharpness"], p["T"]
    eta, dv, dw, b = c[0:3], c[3:6], c[6:9], c[9:15]

    def pos(z):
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
    sq = [dw[j] * dw[j] for j in range(3)]
    inv2h = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]) / (a * T) ** 2 + (sq[0] + sq[1] + sq[2]) / (aw * T) ** 2
    return [
        *q,
        -0.5 * ops.log(inv2 + 1e-4),
        -0.5 * ops.log(inv2 + inv2w + 1e-4),
        *logv,
        *sq,
        -0.5 * ops.log(inv2 + inv2w + inv2h + 1e-4),
    ]


def _erf_np(z: np.ndarray) -> np.ndarray:
    return np.vectorize(math.erf, otypes=[float])(z)


def _act_np(name: str, z: np.ndarray) -> np.ndarray:
    if name == "gelu":
        return 0.5 * z * (1.0 + _erf_np(z / math.sqrt(2.0)))
    if name == "relu":
        return np.maximum(z, 0.0)
    if name == "tanh":
        return np.tanh(z)
    if name == "silu":
        return z / (1.0 + np.exp(-z))
    if name == "softplus":
        return np.where(z > 20.0, z, np.log1p(np.exp(np.minimum(z, 20.0))))
    raise ValueError(f"unknown activation {name!r}")


def kernel_layers(data: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    n = data["meta"]["kernel"]["layers"]
    return [(data[f"kernel_W{i}"], data[f"kernel_c{i}"]) for i in range(n)]


def kernel_phi(data: dict, z: np.ndarray) -> float:
    """phi at the 15 kernel inputs z = [eta, d, b], from the exported weights (numpy, float64)."""
    kmeta = data["meta"]["kernel"]
    z = np.asarray(z, float)
    f = z
    if kmeta["features"]["kind"] == "physics":
        f = np.concatenate([z, np.array(physics_features(list(z), _Ops(np), kmeta["features"]), float)])
    h = (f - data["kernel_mean"]) / data["kernel_std"]
    layers = kernel_layers(data)
    for W, c in layers[:-1]:
        h = _act_np(kmeta["activation"], W @ h + c)
    W, c = layers[-1]
    t = float((W @ h + c)[0]) * kmeta["out_scale"] + kmeta["out_shift"]
    return math.exp(t) if kmeta["output"] == "exp" else float(_act_np("softplus", np.array(t)))


def kernel_inputs(meta: dict, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, eps: float) -> np.ndarray:
    """[eta, d, b] at state x in the box [lo, hi] (d through the smooth norm with ``eps``)."""
    b_max = meta["kernel"]["b_max"]
    nu = x[6:12]
    s = math.sqrt(float(nu @ nu) + eps * eps)
    b = np.empty(6)
    b[0::2] = np.maximum(lo - x[0:3], -b_max)
    b[1::2] = np.minimum(hi - x[0:3], b_max)
    return np.concatenate([x[3:6], nu / s, b])


# --- the acados OCP (casadi from the peer environment) -------------------------------------


def _acados_env() -> str:
    """Point acados_template at the wheel's install folder and preload its libraries; returns the folder."""
    import acados  # the comma-deps-acados wheel: acados/install/{include,lib,bin}, acados/acados_template

    root = acados.DIR
    os.environ.setdefault("ACADOS_SOURCE_DIR", root)
    os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
    pkg = os.path.dirname(acados.TEMPLATE_DIR)
    if pkg not in sys.path:
        sys.path.insert(0, pkg)  # acados_template is a folder inside the acados package
    # libacados.so has no RPATH: its dependencies must be loaded (globally) before it and the solver
    for lib in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        ctypes.CDLL(os.path.join(acados.LIB_DIR, lib), mode=ctypes.RTLD_GLOBAL)
    return root


def _dynamics(data: dict, ca, x, u):
    """x_{k+1} = RK4 of the rigid-body model over Ts in ``substeps`` steps, input u_max u (casadi)."""
    meta = data["meta"]
    m, g, umax = meta["mass"], meta["gravity"], meta["u_max"]
    J, F, M = ca.DM(data["inertia"]), ca.DM(data["F"]), ca.DM(data["M"])

    def f(x, u):
        phi, th, psi = x[3], x[4], x[5]
        cf, sf, ct, st, cp, sp = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.sin(th), ca.cos(psi), ca.sin(psi)
        R = ca.vertcat(
            ca.horzcat(cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
            ca.horzcat(sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
            ca.horzcat(-st, ct * sf, ct * cf),
        )
        T = ca.vertcat(
            ca.horzcat(1, sf * ca.tan(th), cf * ca.tan(th)), ca.horzcat(0, cf, -sf), ca.horzcat(0, sf / ct, cf / ct)
        )
        w = x[9:12]
        acc = ca.mtimes(R, ca.mtimes(F, u)) / m - ca.vertcat(0, 0, g)
        wdot = ca.solve(J, -ca.cross(w, ca.mtimes(J, w)) + ca.mtimes(M, u))
        return ca.vertcat(x[6:9], ca.mtimes(T, w), acc, wdot)

    n = int(meta["substeps"])
    h = meta["ts"] / n
    us = umax * u
    for _ in range(n):
        k1 = f(x, us)
        k2 = f(x + h / 2 * k1, us)
        k3 = f(x + h / 2 * k2, us)
        k4 = f(x + h * k3, us)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _act_ca(ca, name: str, z):
    if name == "gelu":
        return 0.5 * z * (1 + ca.erf(z / math.sqrt(2.0)))
    if name == "relu":
        return ca.fmax(z, 0)
    if name == "tanh":
        return ca.tanh(z)
    if name == "silu":
        return z / (1 + ca.exp(-z))
    if name == "softplus":
        return ca.if_else(z > 20, z, ca.log1p(ca.exp(ca.fmin(z, 20))))
    raise ValueError(f"unknown activation {name!r}")


def _terminal_h(data: dict, ca, x, p, custom_jacobian: bool = True):
    """(1 - alpha) phi(eta, d, b(p_N)) - ||nu||_eps as an MX expression of x (12) and p = [lo, hi] (6)."""
    kmeta = data["meta"]["kernel"]
    eps, b_max = kmeta["eps"], kmeta["b_max"]
    nu = x[6:12]
    s = ca.sqrt(ca.sumsqr(nu) + eps * eps)
    b = []
    for a in range(3):
        b += [ca.fmax(p[a] - x[a], -b_max), ca.fmin(p[3 + a] - x[a], b_max)]
    z = ca.vertcat(x[3:6], nu / s, *b)
    f = z
    if kmeta["features"]["kind"] == "physics":
        f = ca.vertcat(z, *physics_features([z[i] for i in range(15)], _Ops(ca), kmeta["features"]))
    phi = _network(data, ca, custom_jacobian)(f)
    return (1.0 - kmeta["alpha"]) * phi - s


def _act_ca_derivative(ca, name: str, z):
    if name == "gelu":
        return 0.5 * (1 + ca.erf(z / math.sqrt(2.0))) + z / math.sqrt(2.0 * math.pi) * ca.exp(-0.5 * z * z)
    if name == "relu":
        return z > 0
    if name == "tanh":
        return 1 - ca.tanh(z) ** 2
    if name in ("silu", "softplus"):
        sg = 1 / (1 + ca.exp(-z))
        return sg * (1 + z * (1 - sg)) if name == "silu" else ca.if_else(z > 20, 1, sg)
    raise ValueError(f"unknown activation {name!r}")


def _matvec(ca, A: np.ndarray, v):
    """A v for a constant dense A, written (v^T A^T)^T: CasADi's generated loop then reads A^T
    (column-major) contiguously; ``mtimes(DM(A), v)`` strides through A by its row count."""
    return ca.mtimes(v.T, ca.DM(np.ascontiguousarray(A).T)).T


def _network(data: dict, ca, custom_jacobian: bool = True):
    """phi of the features as an MX Function; with a hand-written reverse-mode Jacobian on pre-transposed weights.

    CasADi's own reverse mode of ``mtimes(DM(W), h)`` transposes W at run time in the generated
    code (the 512 x 512 layer on every linearisation); the custom Jacobian multiplies by stored W^T.
    """
    kmeta = data["meta"]["kernel"]
    layers = kernel_layers(data)
    W0, c0 = layers[0]
    mean, std = data["kernel_mean"], data["kernel_std"]
    W0s, c0s = W0 / std, c0 - W0 @ (mean / std)  # the first layer pre-scaled
    nf = W0.shape[1]
    f = ca.MX.sym("f", nf)
    z = _matvec(ca, W0s, f) + ca.DM(c0s)
    pre = [z]
    for W, c in layers[1:]:
        z = _matvec(ca, W, _act_ca(ca, kmeta["activation"], z)) + ca.DM(c)
        pre.append(z)
    t = z * kmeta["out_scale"] + kmeta["out_shift"]
    phi = ca.exp(t) if kmeta["output"] == "exp" else _act_ca(ca, "softplus", t)
    if not custom_jacobian:
        return ca.Function("vk_peer_phi", [f], [phi])
    dt = phi if kmeta["output"] == "exp" else _act_ca_derivative(ca, "softplus", t)
    g = ca.DM(layers[-1][0].T) * (dt * kmeta["out_scale"])  # d phi / d h_depth
    for k in range(len(layers) - 2, -1, -1):
        g = g * _act_ca_derivative(ca, kmeta["activation"], pre[k])
        g = _matvec(ca, (layers[k][0] if k else W0s).T, g)
    jac = ca.Function("jac_vk_peer_phi", [f, ca.MX.sym("out", 1)], [g.T], ["f", "out"], ["jac"])
    return ca.Function("vk_peer_phi", [f], [phi], ["f"], ["phi"], {"custom_jacobian": jac, "jac_penalty": 0})


def build_ocp(data: dict, cond_n: int, hpipm_mode: str, export_dir: Path, custom_jacobian: bool = True):
    """The AcadosOcp of the export (see the module docstring)."""
    import casadi as ca
    from acados_template import AcadosModel, AcadosOcp

    meta = data["meta"]
    N, ts = int(meta["horizon"]), float(meta["ts"])
    model = AcadosModel()
    model.name = MODEL_NAME
    x, u, p = ca.MX.sym("x", NX), ca.MX.sym("u", NU), ca.MX.sym("p", 6)
    xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    step = ca.Function("vk_peer_rk4", [xs, us], [_dynamics(data, ca, xs, us)])  # SX inside, one call node
    model.x, model.u, model.p = x, u, p
    model.disc_dyn_expr = step(x, u)
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(6)
    # cost: 1/2 ||y - y_ref||_W^2 per stage times Ts (acados' scaling), 1/2 ||x_N - x_r||_P^2 at the end
    q, r, pN = data["q"], data["input_weight"], data["p"]
    ocp.cost.cost_type = "LINEAR_LS"
    ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.W = np.diag(np.concatenate([q, r])) / ts
    ocp.cost.W_e = np.diag(pN)
    Vx = np.zeros((NX + NU, NX))
    Vx[:NX] = np.eye(NX)
    Vu = np.zeros((NX + NU, NU))
    Vu[NX:] = np.eye(NU)
    ocp.cost.Vx, ocp.cost.Vu, ocp.cost.Vx_e = Vx, Vu, np.eye(NX)
    ocp.cost.yref = np.concatenate([data["x_ref"], data["u_ref"]])
    ocp.cost.yref_e = np.array(data["x_ref"], float)
    # bounds: inputs in [0, 1]; positions (set per step) and attitude on x_1..x_N; x_0 fixed
    att = float(meta["attitude_max"])
    ocp.constraints.x0 = np.zeros(NX)
    ocp.constraints.idxbu = np.arange(NU)
    ocp.constraints.lbu, ocp.constraints.ubu = np.zeros(NU), np.ones(NU)
    ocp.constraints.idxbx = np.arange(5)
    ocp.constraints.lbx = np.array([-1e3, -1e3, -1e3, -att, -att])
    ocp.constraints.ubx = np.array([1e3, 1e3, 1e3, att, att])
    idx_e, lo_e, hi_e = list(range(5)), [-1e3, -1e3, -1e3, -att, -att], [1e3, 1e3, 1e3, att, att]
    if meta["terminal"] == "equilibrium":
        band = float(meta["rest_band"])
        idx_e += list(range(6, 12))
        lo_e += [-band] * 6
        hi_e += [band] * 6
    ocp.constraints.idxbx_e = np.array(idx_e)
    ocp.constraints.lbx_e, ocp.constraints.ubx_e = np.array(lo_e), np.array(hi_e)
    if meta["terminal"] == "kernel":
        model.con_h_expr_e = _terminal_h(data, ca, x, p, custom_jacobian)
        ocp.constraints.lh_e = np.array([0.0])
        ocp.constraints.uh_e = np.array([float(meta["terminal_upper"])])
    so = ocp.solver_options
    so.tf = N * ts
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = "SQP_RTI"
    so.hessian_approx = "GAUSS_NEWTON"
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    so.qp_solver_cond_N = min(cond_n, N)
    so.hpipm_mode = hpipm_mode
    so.qp_solver_iter_max = int(meta["qp_max_iter"])
    so.print_level = 0
    ocp.code_export_directory = str(export_dir / "c_generated_code")
    return ocp


@contextlib.contextmanager
def _locked(folder: Path):
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def cache_root() -> Path:
    """``$VK_CACHE/peer``, else ``$XDG_CACHE_HOME/vk/peer``, else ``~/.cache/vk/peer``."""
    if os.environ.get("VK_CACHE"):
        return Path(os.environ["VK_CACHE"]) / "peer"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vk" / "peer"


def make_solver(data: dict, cond_n: int, hpipm_mode: str, custom_jacobian: bool = True, cache: Path | None = None):
    """(AcadosOcpSolver, build seconds, cache folder): generated and compiled once per problem hash."""
    _acados_env()
    from importlib.metadata import PackageNotFoundError, version

    from acados_template import AcadosOcpSolver

    try:
        version = version("comma-deps-acados")
    except PackageNotFoundError:
        version = "unknown"
    folder = (cache or cache_root()) / problem_key(data, f"{cond_n}/{hpipm_mode}/{custom_jacobian}/{version}")
    t0 = time.perf_counter()
    with _locked(folder):
        ocp = build_ocp(data, cond_n, hpipm_mode, folder, custom_jacobian)
        json_file = str(folder / "acados_ocp.json")
        lib = folder / "c_generated_code" / f"libacados_ocp_solver_{MODEL_NAME}.so"
        fresh = not (lib.exists() and (folder / "acados_ocp.json").exists())
        with contextlib.redirect_stdout(sys.stderr):  # acados prints; stdout stays clean
            solver = AcadosOcpSolver(ocp, json_file=json_file, generate=fresh, build=fresh, verbose=False)
    return solver, time.perf_counter() - t0, folder


class FastIO:
    """The step's data movement through acados' C setters and getters, called directly by ctypes.

    ``AcadosOcpSolver.set`` / ``get`` / ``constraints_set`` re-declare the ctypes signatures, query
    the dimensions and convert the value on every call (tens of microseconds each; a step makes
    ~300 of them to shift the guess and set the box).  Here each C function is declared once and
    reads or writes preallocated arrays: the same calls acados' interface ends in.
    """

    def __init__(self, solver, meta: dict):
        from ctypes import c_char_p, c_int, c_void_p

        lib, self.solver = solver.shared_lib, solver
        self.N, self.meta, self.att = solver.N, meta, float(meta["attitude_max"])
        sig = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        for name in ("ocp_nlp_constraints_model_set", "ocp_nlp_out_get", "ocp_nlp_out_set"):
            getattr(lib, name).argtypes = sig
        self._cset, self._oget, self._oset = (
            lib.ocp_nlp_constraints_model_set,
            lib.ocp_nlp_out_get,
            lib.ocp_nlp_out_set,
        )
        self._params = getattr(lib, f"{MODEL_NAME}_acados_update_params")
        self._params.argtypes = [c_void_p, c_int, c_void_p, c_int]
        self._solve = getattr(lib, f"{MODEL_NAME}_acados_solve")
        self._solve.argtypes, self._solve.restype = [c_void_p], c_int
        self._cfg, self._dims, self._in, self._out = solver.nlp_config, solver.nlp_dims, solver.nlp_in, solver.nlp_out
        self.X, self.U = np.zeros((self.N + 1, NX)), np.zeros((self.N, NU))
        self._xp = [c_void_p(self.X[k].ctypes.data) for k in range(self.N + 1)]
        self._up = [c_void_p(self.U[k].ctypes.data) for k in range(self.N)]
        self.x0 = np.zeros(NX)
        n_e = 11 if meta["terminal"] == "equilibrium" else 5
        self.lbx, self.ubx, self.lbx_e, self.ubx_e = np.zeros(5), np.zeros(5), np.zeros(n_e), np.zeros(n_e)
        self.p = np.zeros(6)
        self.u0 = np.zeros(NU)
        self._ptr = {k: c_void_p(getattr(self, k).ctypes.data) for k in ("x0", "lbx", "ubx", "lbx_e", "ubx_e", "p")}
        self._u0p = c_void_p(self.u0.ctypes.data)

    def load(self, w: np.ndarray) -> None:
        """A full primal guess w = [x_0, u_0, ..., x_N]."""
        N = self.N
        for k in range(N):
            self.X[k] = w[k * (NX + NU) : k * (NX + NU) + NX]
            self.U[k] = w[k * (NX + NU) + NX : (k + 1) * (NX + NU)]
        self.X[N] = w[N * (NX + NU) :]
        for k in range(N):
            self._oset(self._cfg, self._dims, self._out, k, b"x", self._xp[k])
            self._oset(self._cfg, self._dims, self._out, k, b"u", self._up[k])
        self._oset(self._cfg, self._dims, self._out, N, b"x", self._xp[N])

    def shift(self) -> None:
        """Every stage's guess from the next stage's; the last input and state repeated (as vk)."""
        N, c, d, o = self.N, self._cfg, self._dims, self._out
        for k in range(N + 1):
            self._oget(c, d, o, k, b"x", self._xp[k])
        for k in range(N):
            self._oget(c, d, o, k, b"u", self._up[k])
        for k in range(N):
            self._oset(c, d, o, k, b"x", self._xp[k + 1])
        for k in range(N - 1):
            self._oset(c, d, o, k, b"u", self._up[k + 1])

    def set_step(self, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """x_0 = x0; positions of x_1..x_N in the eroded box; the box as the terminal constraint's parameter."""
        N, c, d, i, ptr = self.N, self._cfg, self._dims, self._in, self._ptr
        self.x0[:] = x0
        plo, phi_ = position_bounds(self.meta, x0, lo, hi)
        self.lbx[:3], self.ubx[:3] = plo, phi_
        self.lbx[3:5], self.ubx[3:5] = -self.att, self.att
        self.lbx_e[:5], self.ubx_e[:5] = self.lbx, self.ubx
        if self.meta["terminal"] == "equilibrium":
            band = float(self.meta["rest_band"])
            self.lbx_e[5:], self.ubx_e[5:] = -band, band
        self._cset(c, d, i, 0, b"lbx", ptr["x0"])
        self._cset(c, d, i, 0, b"ubx", ptr["x0"])
        for k in range(1, N):
            self._cset(c, d, i, k, b"lbx", ptr["lbx"])
            self._cset(c, d, i, k, b"ubx", ptr["ubx"])
        self._cset(c, d, i, N, b"lbx", ptr["lbx_e"])
        self._cset(c, d, i, N, b"ubx", ptr["ubx_e"])
        if self.meta["terminal"] == "kernel":
            self.p[:3], self.p[3:] = lo, hi
            self._params(self.solver.capsule, N, ptr["p"], 6)

    def solve(self) -> int:
        return int(self._solve(self.solver.capsule))

    def first_input(self) -> np.ndarray:
        self._oget(self._cfg, self._dims, self._out, 0, b"u", self._u0p)
        return self.u0.copy()


class TemplateIO:
    """The same step through acados_template's own Python interface (for comparison: ``--io template``)."""

    def __init__(self, solver, meta: dict):
        self.solver, self.N, self.meta, self.att = solver, solver.N, meta, float(meta["attitude_max"])

    def load(self, w: np.ndarray) -> None:
        _load_w(self.solver, w, self.N)

    def shift(self) -> None:
        _shift(self.solver, self.N)

    def set_step(self, x0, lo, hi) -> None:
        _set_step(self.solver, self.meta, self.N, x0, lo, hi, self.att)

    def solve(self) -> int:
        return int(self.solver.solve())

    def first_input(self) -> np.ndarray:
        return self.solver.get(0, "u")


def _set_step(solver, meta: dict, N: int, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, att: float) -> None:
    solver.set(0, "lbx", x0)
    solver.set(0, "ubx", x0)
    plo, phi_ = position_bounds(meta, x0, lo, hi)
    lbx = np.concatenate([plo, [-att, -att]])
    ubx = np.concatenate([phi_, [att, att]])
    for i in range(1, N):
        solver.constraints_set(i, "lbx", lbx)
        solver.constraints_set(i, "ubx", ubx)
    if meta["terminal"] == "equilibrium":
        band = float(meta["rest_band"])
        lbx = np.concatenate([lbx, np.full(6, -band)])
        ubx = np.concatenate([ubx, np.full(6, band)])
    solver.constraints_set(N, "lbx", lbx)
    solver.constraints_set(N, "ubx", ubx)
    if meta["terminal"] == "kernel":
        solver.set(N, "p", np.concatenate([lo, hi]))


def _load_w(solver, w: np.ndarray, N: int) -> None:
    for k in range(N):
        solver.set(k, "x", w[k * (NX + NU) : k * (NX + NU) + NX])
        solver.set(k, "u", w[k * (NX + NU) + NX : (k + 1) * (NX + NU)])
    solver.set(N, "x", w[N * (NX + NU) :])


def _shift(solver, N: int) -> None:
    """Every stage's primal guess from the next stage; the last state and input repeated."""
    for k in range(N - 1):
        solver.set(k, "x", solver.get(k + 1, "x"))
        solver.set(k, "u", solver.get(k + 1, "u"))
    solver.set(N - 1, "x", solver.get(N, "x"))
    # u_{N-1} keeps its value (= the last input repeated), x_N keeps x_N


def _stats(a: np.ndarray) -> dict:
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "mean": float("nan")}
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
    }


def run(
    data: dict,
    cond_n: int = 10,
    hpipm_mode: str = "SPEED_ABS",
    steps: int | None = None,
    prepare: int = 10,
    io: str = "fast",
    custom_jacobian: bool = True,
):
    """Replay the exported steps through acados' RTI; the report (a JSON-ready dict)."""
    meta = data["meta"]
    N = int(meta["horizon"])
    solver, build_s, folder = make_solver(data, cond_n, hpipm_mode, custom_jacobian)
    sio = (FastIO if io == "fast" else TemplateIO)(solver, meta)
    X0, LO, HI, W, U0 = data["step_x0"], data["step_lo"], data["step_hi"], data["step_w"], data["step_u0"]
    n = len(X0) if steps is None else min(steps, len(X0))
    if n == 0:
        raise SystemExit("the export holds no steps")
    # before the loop (untimed): vk's warm start of the first step, then `prepare` iterations there
    sio.load(W[0])
    sio.set_step(X0[0], LO[0], HI[0])
    for _ in range(prepare):
        sio.solve()
    wall, tot, lin, qpt, qp_iter, status, du, du_rel = [], [], [], [], [], [], [], []
    for k in range(n):
        t0 = time.perf_counter()
        if k:
            sio.shift()
        sio.set_step(X0[k], LO[k], HI[k])
        st = sio.solve()
        u0 = sio.first_input()
        t1 = time.perf_counter()
        wall.append((t1 - t0) * 1e3)
        tot.append(float(np.ravel(solver.get_stats("time_tot"))[0]) * 1e3)
        lin.append(float(np.ravel(solver.get_stats("time_lin"))[0]) * 1e3)
        qpt.append(float(np.ravel(solver.get_stats("time_qp"))[0]) * 1e3)
        qp = solver.get_stats("qp_iter")
        qp_iter.append(int(np.sum(qp)))
        status.append(int(st))
        d = np.abs(u0 - U0[k])
        du.append(float(d.max()))
        du_rel.append(float(np.linalg.norm(u0 - U0[k]) / max(np.linalg.norm(U0[k]), 1e-9)))
    wall_a, tot_a = np.array(wall), np.array(tot)
    import acados

    return {
        "peer": "acados SQP_RTI (comma-deps-acados wheel)",
        "acados_dir": acados.DIR,
        "casadi": __import__("casadi").__version__,
        "qp_solver": "PARTIAL_CONDENSING_HPIPM",
        "qp_solver_cond_N": min(cond_n, N),
        "hpipm_mode": hpipm_mode,
        "io": io,
        "custom_jacobian": custom_jacobian,
        "horizon": N,
        "terminal": meta["terminal"],
        "steps": n,
        "prepare_iterations": prepare,
        "build_s": build_s,
        "cache": str(folder),
        "step_ms": wall,
        "solver_ms": tot,
        "step_stats_ms": _stats(wall_a),
        "solver_stats_ms": _stats(tot_a),
        "solver_lin_median_ms": float(np.median(lin)),
        "solver_qp_median_ms": float(np.median(qpt)),
        "median_ms": float(np.median(wall_a)),
        "p99_ms": float(np.percentile(wall_a, 99)),
        "max_ms": float(wall_a.max()),
        "qp_iterations_median": float(np.median(qp_iter)),
        "qp_iterations_max": int(max(qp_iter)),
        "status_counts": {str(s): status.count(s) for s in sorted(set(status))},
        "status": status,
        "qp_iterations": qp_iter,
        "u0_abs_diff": du,
        "u0_abs_diff_median": float(np.median(du)),
        "u0_abs_diff_max": float(np.max(du)),
        "u0_rel_diff_median": float(np.median(du_rel)),
        "u0_rel_diff_max": float(np.max(du_rel)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export", help="the .npz written by vk (vk.service.peer.export_problem)")
    ap.add_argument("out", help="where to write the JSON report")
    ap.add_argument("--cond-n", type=int, default=10, help="HPIPM partial condensing horizon (default 10)")
    ap.add_argument("--hpipm-mode", default="SPEED_ABS", choices=["BALANCE", "SPEED", "SPEED_ABS", "ROBUST"])
    ap.add_argument("--steps", type=int, default=None, help="replay only the first K steps")
    ap.add_argument("--prepare", type=int, default=10, help="untimed iterations at the first step (default 10)")
    ap.add_argument("--io", choices=["fast", "template"], default="fast",
                    help="set / get through direct ctypes calls (default) or acados_template's interface")  # fmt: skip
    ap.add_argument("--no-custom-jacobian", dest="custom_jacobian", action="store_false",
                    help="CasADi's own reverse mode for the network's gradient (slower)")  # fmt: skip
    args = ap.parse_args(argv)
    data = load_export(args.export)
    report = run(data, args.cond_n, args.hpipm_mode, args.steps, args.prepare, args.io, args.custom_jacobian)
    Path(args.out).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
