"""The learned viability kernel phi(eta, d, b) -> largest viable twist norm (paper Sec. III, V-A).

A :class:`Kernel` is the trained network as plain data: the architecture
(:class:`vk.config.KernelArchConfig`), its weight matrices, the input
normalisation and the output transform, plus metadata (the dataset it was
trained on, the OCP horizon and time step of its labels, test metrics).  It
evaluates itself in numpy (value and input gradient, batched), exports an exact
CasADi twin for the MPC, and is stored as ``kernel.json`` + ``weights.safetensors``:
loading never unpickles anything.  Training (torch) lives in :mod:`vk.viability.training`.

The maths, for x = [eta, d, b] (15 inputs, :data:`vk.viability.vboc.INPUT_COLUMNS`)::

    f   = x                      (features: raw, the paper)
        | [x, physics(x)]        (features: physics, 27 values; see :func:`physics_features`)
    h_0 = (f - mean) / std
    h_l = act(W_l h_{l-1} + c_l),     l = 1 .. depth
    t   = (w_out . h_depth + c_out) * out_scale + out_shift
    phi = exp(t)  |  softplus(t)
"""

from __future__ import annotations

import functools
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import erf

from vk.config import KernelArchConfig, validate
from vk.files import atomic_write_text, json_default, sha256_file
from vk.viability.vboc import INPUT_COLUMNS

__all__ = ["FORMAT", "Kernel", "KernelFormatError", "activation_casadi", "feature_params", "physics_features"]

FORMAT = "vk-kernel/1"
N_INPUTS = len(INPUT_COLUMNS)
_SQRT1_2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


class KernelFormatError(ValueError):
    """A kernel folder is missing, corrupt or of an unknown format; the message names the file."""


# --- activations: value and derivative in numpy, value in CasADi (same formulas as torch) ---


def _softplus(t: np.ndarray) -> np.ndarray:
    # torch.nn.functional.softplus (beta 1, threshold 20): t above 20 passes through
    return np.where(t > 20.0, t, np.log1p(np.exp(np.minimum(t, 20.0))))


def _sigmoid(t: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * t))


def _act(name: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(act(z), act'(z))."""
    if name == "gelu":  # exact (erf) GELU, torch's default
        cdf = 0.5 * (1.0 + erf(z * _SQRT1_2))
        return z * cdf, cdf + z * _INV_SQRT_2PI * np.exp(-0.5 * z * z)
    if name == "relu":
        return np.maximum(z, 0.0), (z > 0).astype(z.dtype)
    if name == "tanh":
        h = np.tanh(z)
        return h, 1.0 - h * h
    if name == "silu":
        s = _sigmoid(z)
        return z * s, s * (1.0 + z * (1.0 - s))
    if name == "softplus":
        return _softplus(z), np.where(z > 20.0, 1.0, _sigmoid(z))
    raise ValueError(f"unknown activation {name!r}")


def _act_value(name: str, z: np.ndarray) -> np.ndarray:
    if name == "gelu":
        return 0.5 * z * (1.0 + erf(z * _SQRT1_2))
    return _act(name, z)[0]


def activation_casadi(name: str, z):
    """The activation as a CasADi expression (SX or MX), elementwise."""
    import casadi as ca

    if name == "gelu":
        return 0.5 * z * (1 + ca.erf(z * _SQRT1_2))
    if name == "relu":
        return ca.fmax(z, 0)
    if name == "tanh":
        return ca.tanh(z)
    if name == "silu":
        return z / (1 + ca.exp(-z))
    if name == "softplus":
        return ca.if_else(z > 20, z, ca.log1p(ca.exp(ca.fmin(z, 20))))
    raise ValueError(f"unknown activation {name!r}")


# --- physics features: smooth functions of x that carry the shape of the viability bound ---

# Constants of the physics features that are not properties of the platform or the OCP: a rough
# linear and angular deceleration (m/s^2, rad/s^2) and the sharpness of the direction switch.
PHYSICS_DEFAULTS = {"accel": 4.0, "ang_accel": 20.0, "sharpness": 50.0}
N_PHYSICS = 12


def physics_features(c: list, ops, p: dict) -> list:
    """12 features from the 15 input columns ``c`` (numpy/torch arrays or CasADi scalars).

    ``ops`` supplies ``exp``, ``log``, ``sqrt`` (numpy, torch or casadi).  ``p`` holds the safety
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


def feature_params(kind: str, r: float, dt: float, horizon: int, att_max: float) -> dict:
    """The stored feature description of a kernel (``kind`` raw or physics) for an OCP (dt, horizon M)."""
    if kind == "raw":
        return {"kind": "raw"}
    consts = {"r": float(r), "dt": float(dt), "T": float(dt * horizon), "att_max": float(att_max)}
    return {"kind": "physics", **consts, **PHYSICS_DEFAULTS}


def n_features(params: dict) -> int:
    return N_INPUTS + (N_PHYSICS if params["kind"] == "physics" else 0)


@dataclass(frozen=True, eq=False)
class Kernel:
    """A trained viability kernel (see the module docstring for the maths)."""

    arch: KernelArchConfig
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]  # (W, c) per layer, the last one the 1-unit output
    in_mean: np.ndarray
    in_std: np.ndarray
    out_shift: float
    out_scale: float
    meta: dict[str, Any] = field(default_factory=dict)
    features: dict[str, Any] = field(default_factory=lambda: {"kind": "raw"})

    def __post_init__(self) -> None:
        if self.features.get("kind") != self.arch.features:
            raise KernelFormatError(
                f"features {self.features.get('kind')!r} do not match the architecture's {self.arch.features!r}"
            )
        nf = n_features(self.features)
        layers = tuple(
            (np.ascontiguousarray(W, float), np.ascontiguousarray(c, float).reshape(-1)) for W, c in self.layers
        )
        if len(layers) != self.arch.depth + 1:
            raise KernelFormatError(
                f"expected {self.arch.depth + 1} layers for depth {self.arch.depth}, got {len(layers)}"
            )
        n_in = nf
        for i, (W, c) in enumerate(layers):
            n_out = 1 if i == self.arch.depth else self.arch.width
            if W.shape != (n_out, n_in) or c.shape != (n_out,):
                raise KernelFormatError(
                    f"layer {i}: expected W {(n_out, n_in)} and c ({n_out},), got {W.shape} {c.shape}"
                )
            if not (np.all(np.isfinite(W)) and np.all(np.isfinite(c))):
                raise KernelFormatError(f"layer {i}: non-finite weights")
            n_in = n_out
        mean, std = np.asarray(self.in_mean, float).reshape(-1), np.asarray(self.in_std, float).reshape(-1)
        if mean.shape != (nf,) or std.shape != (nf,) or np.any(std <= 0):
            raise KernelFormatError(f"normalisation must be {nf} means and {nf} positive standard deviations")
        object.__setattr__(self, "layers", layers)
        object.__setattr__(self, "in_mean", mean)
        object.__setattr__(self, "in_std", std)
        object.__setattr__(self, "out_shift", float(self.out_shift))
        object.__setattr__(self, "out_scale", float(self.out_scale))
        # pre-scaled first layer: W0 ((x - mean) / std) + c0 = (W0 / std) x + (c0 - W0 (mean / std))
        W0, c0 = layers[0]
        object.__setattr__(self, "_W0s", np.ascontiguousarray(W0 / std))
        object.__setattr__(self, "_c0s", c0 - W0 @ (mean / std))

    # --- metadata ---------------------------------------------------------------------

    @property
    def horizon(self) -> int | None:
        return self.meta.get("dataset", {}).get("horizon")

    @property
    def dt(self) -> float | None:
        return self.meta.get("dataset", {}).get("dt")

    @property
    def n_params(self) -> int:
        return int(sum(W.size + c.size for W, c in self.layers))

    # --- numpy evaluation ---------------------------------------------------------------

    def _out(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(phi, dphi/dt) of the output transform."""
        if self.arch.output == "exp":
            phi = np.exp(t)
            return phi, phi
        return _softplus(t), np.where(t > 20.0, 1.0, _sigmoid(t))

    def __call__(self, x) -> np.ndarray:
        """phi for inputs of shape (15,) or (n, 15); returns a float or an (n,) array."""
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        if X.shape[1] != N_INPUTS:
            raise ValueError(f"kernel inputs must have {N_INPUTS} columns ({', '.join(INPUT_COLUMNS)}), got {X.shape}")
        h = self.feature_values(X) @ self._W0s.T + self._c0s
        for W, c in self.layers[1:]:
            h = _act_value(self.arch.activation, h) @ W.T + c
        phi = self._out(h[:, 0] * self.out_scale + self.out_shift)[0]
        return float(phi[0]) if single else phi

    def value_and_grad(self, x) -> tuple[np.ndarray, np.ndarray]:
        """phi and dphi/dx for inputs (n, 15) (or (15,)): returns (n,) and (n, 15) (or a float and (15,))."""
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        F, J = self._features_and_jacobian(X)
        z = F @ self._W0s.T + self._c0s
        derivs = []
        for W, c in self.layers[1:]:
            h, dh = _act(self.arch.activation, z)
            derivs.append(dh)
            z = h @ W.T + c
        phi, dphi = self._out(z[:, 0] * self.out_scale + self.out_shift)
        g = (dphi * self.out_scale)[:, None] * self.layers[-1][0]  # (n, width): d phi / d h_depth
        for k in range(len(derivs) - 1, -1, -1):
            g = g * derivs[k]
            g = g @ (self.layers[k][0] if k else self._W0s)
        if J is not None:  # chain through the features: (n, nf) x (n, nf, 15)
            g = np.einsum("nf,nfi->ni", g, J)
        return (float(phi[0]), g[0]) if single else (phi, g)

    def feature_values(self, X: np.ndarray) -> np.ndarray:
        """The network's input features for rows of x, (n, 15) -> (n, 15 or 27)."""
        if self.features["kind"] == "raw":
            return X
        if len(X) <= 16:  # a few points: the compiled CasADi function beats ~150 numpy calls on tiny arrays
            return self._features_and_jacobian(X)[0]
        return np.column_stack([X, *physics_features(list(X.T), np, self.features)])

    def _features_and_jacobian(self, X: np.ndarray):
        if self.features["kind"] == "raw":
            return X, None
        fun = self.__dict__.get("_feat_jac")
        nf = n_features(self.features)
        if fun is None:
            import casadi as ca

            x = ca.SX.sym("x", N_INPUTS)
            F = self._casadi_features(x)
            fun = ca.Function("features", [x], [F, ca.densify(ca.jacobian(F, x))])
            # one point per call (the MPC's use): CasADi's buffer interface on preallocated arrays
            # avoids the numpy <-> DM conversions (~50 us per call against ~3 us)
            xin, fout, jout = np.zeros(N_INPUTS), np.zeros(nf), np.zeros(nf * N_INPUTS)
            buf, trigger = fun.buffer()
            buf.set_arg(0, memoryview(xin))
            buf.set_res(0, memoryview(fout))
            buf.set_res(1, memoryview(jout))
            object.__setattr__(self, "_feat_jac", fun)
            object.__setattr__(self, "_feat_buf", (buf, trigger, xin, fout, jout))
        n = len(X)
        if n == 1:
            _, trigger, xin, fout, jout = self._feat_buf
            xin[:] = X[0]
            trigger()
            return fout[None].copy(), jout.reshape(N_INPUTS, nf).T[None].copy()  # column-major J
        F, J = fun.map(n, "serial")(X.T)
        F = np.asarray(F).T.reshape(n, nf)
        J = np.asarray(J).reshape(nf, n, N_INPUTS).transpose(1, 0, 2)
        return F, J

    # --- CasADi twin --------------------------------------------------------------------

    def casadi(self, name: str = "phi", *, explicit_jacobian: bool = True):
        """``phi(x)`` as a CasADi Function of a 15-vector (MX graph, dense matrix products).

        With ``explicit_jacobian`` the Function carries a hand-written reverse-mode
        Jacobian (weights stored pre-transposed), used by CasADi's AD in place of its
        own, which re-transposes the weight matrices on every call.
        """
        import casadi as ca

        x = ca.MX.sym("x", N_INPUTS)
        F = self._casadi_features(x)
        z = ca.mtimes(ca.DM(self._W0s), F) + ca.DM(self._c0s)
        pre = [z]
        for W, c in self.layers[1:]:
            z = ca.mtimes(ca.DM(W), activation_casadi(self.arch.activation, z)) + ca.DM(c)
            pre.append(z)
        t = z * self.out_scale + self.out_shift
        phi = ca.exp(t) if self.arch.output == "exp" else activation_casadi("softplus", t)
        if not explicit_jacobian:
            return ca.Function(name, [x], [phi], ["x"], ["phi"])
        grad = self._casadi_grad(pre, phi)
        if self.features["kind"] != "raw":
            grad = ca.mtimes(ca.jacobian(F, x).T, grad)
        jac = ca.Function(f"jac_{name}", [x, ca.MX.sym("out", 1)], [grad.T], ["x", "out"], ["jac"])
        opts = {"custom_jacobian": jac, "jac_penalty": 0}
        return ca.Function(name, [x], [phi], ["x"], ["phi"], opts)

    def casadi_callback(self, name: str = "phi"):
        """``phi(x)`` as a CasADi Function evaluated by numpy, with a numpy Jacobian.

        The fast twin for a real-time MPC: value ~0.15 ms and Jacobian ~0.37 ms per call at
        2 x 512 here (``vk bench kernel``), against ~0.9 ms and ~2.9 ms for the symbolic graph
        of :meth:`casadi` (CasADi's dense products are not BLAS).  First derivatives only: use
        :meth:`casadi` where second derivatives are needed (an exact-Hessian IPOPT).
        Keep a reference to the returned object while CasADi uses it.  Like the numpy
        single-point path, not thread-safe (one preallocated feature buffer per kernel).
        """
        return _callback_classes()(name, self)

    def _casadi_features(self, x):
        """The network's input features of a CasADi column x (SX or MX)."""
        import casadi as ca

        if self.features["kind"] == "raw":
            return x
        cols = [x[i] for i in range(N_INPUTS)]
        return ca.vertcat(x, *physics_features(cols, ca, self.features))

    def _casadi_grad(self, pre, phi):
        import casadi as ca

        if self.arch.output == "exp":
            g = phi * self.out_scale
        else:
            t = pre[-1] * self.out_scale + self.out_shift
            g = ca.if_else(t > 20, 1, 1 / (1 + ca.exp(-t))) * self.out_scale
        g = ca.DM(self.layers[-1][0].T) * g  # (width, 1)
        for k in range(len(pre) - 2, -1, -1):
            g = g * _dact_casadi(self.arch.activation, pre[k])
            WT = self.layers[k][0].T if k else self._W0s.T
            g = ca.mtimes(ca.DM(np.ascontiguousarray(WT)), g)
        return g

    # --- storage ------------------------------------------------------------------------

    def tensors(self) -> dict[str, np.ndarray]:
        out = {"in_mean": self.in_mean, "in_std": self.in_std}
        for i, (W, c) in enumerate(self.layers):
            out[f"layers.{i}.weight"], out[f"layers.{i}.bias"] = W, c
        return out

    def save(self, directory: str | os.PathLike, *, dtype=np.float32) -> Path:
        """Write ``kernel.json`` and ``weights.safetensors`` into a new or empty folder (never overwrites)."""
        from safetensors.numpy import save_file

        out = Path(directory)
        if out.exists() and any(out.iterdir()):
            raise FileExistsError(f"{out} is not empty; choose another folder (kernels are never overwritten)")
        out.mkdir(parents=True, exist_ok=True)
        tensors = {k: np.ascontiguousarray(v, dtype=dtype) for k, v in self.tensors().items()}
        tmp = tempfile.NamedTemporaryFile(dir=out, prefix=".weights-", delete=False)
        tmp.close()
        save_file(tensors, tmp.name, metadata={"format": FORMAT})
        digest = sha256_file(Path(tmp.name))
        os.chmod(tmp.name, 0o644)  # NamedTemporaryFile creates 0600
        os.replace(tmp.name, out / "weights.safetensors")
        doc = {
            "format": FORMAT,
            "inputs": INPUT_COLUMNS,
            "output": "phi: largest viable twist norm ||[v; omega]|| along d",
            "architecture": self.arch.model_dump(mode="json"),
            "features": self.features,
            "out_shift": self.out_shift,
            "out_scale": self.out_scale,
            "weights": {"file": "weights.safetensors", "sha256": digest, "dtype": np.dtype(dtype).name},
            "n_params": self.n_params,
            **self.meta,
        }
        atomic_write_text(out / "kernel.json", json.dumps(doc, indent=2, default=json_default) + "\n")
        return out

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Kernel:
        """Read a kernel folder written by :meth:`save` (checks format and weights checksum)."""
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        d = Path(directory)
        meta_path = d / "kernel.json"
        if not meta_path.is_file():
            raise KernelFormatError(f"{d}: no kernel.json (not a kernel folder)")
        try:
            doc = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise KernelFormatError(f"{meta_path}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise KernelFormatError(f"{meta_path}: format must be {FORMAT!r}, got {doc.get('format')!r}")
        try:
            arch = validate(KernelArchConfig, doc.get("architecture"), f"{meta_path} (architecture)")
            wfile = d / doc["weights"]["file"]
            expected = doc["weights"]["sha256"]
        except (KeyError, TypeError) as exc:
            raise KernelFormatError(f"{meta_path}: missing field {exc}") from None
        if not wfile.is_file():
            raise KernelFormatError(f"{wfile}: weights file missing")
        if sha256_file(wfile) != expected:
            raise KernelFormatError(f"{wfile}: checksum mismatch (file corrupt or replaced)")
        try:
            t = load_file(str(wfile))
        except SafetensorError as exc:
            raise KernelFormatError(f"{wfile}: not a safetensors file ({exc})") from None
        try:
            layers = tuple((t[f"layers.{i}.weight"], t[f"layers.{i}.bias"]) for i in range(arch.depth + 1))
            mean, std = t["in_mean"], t["in_std"]
        except KeyError as exc:
            raise KernelFormatError(f"{wfile}: missing tensor {exc}") from None
        skip = {
            "format",
            "inputs",
            "output",
            "architecture",
            "features",
            "out_shift",
            "out_scale",
            "weights",
            "n_params",
        }
        meta = {k: v for k, v in doc.items() if k not in skip}
        features = doc.get("features", {"kind": "raw"})
        return cls(arch, layers, mean, std, doc["out_shift"], doc["out_scale"], meta, features)

    def info(self) -> dict[str, Any]:
        """A JSON-ready summary: architecture, data (with horizon and dt), metrics."""
        return {
            "architecture": self.arch.model_dump(mode="json"),
            "features": self.features,
            "n_params": self.n_params,
            "horizon": self.horizon,
            "dt": self.dt,
            **self.meta,
        }


@functools.cache
def _callback_classes():
    """The Callback classes, defined on first use (casadi is imported lazily)."""
    import casadi as ca

    class KernelCallback(ca.Callback):
        def __init__(self, name: str, kernel: Kernel, opts: dict | None = None):
            ca.Callback.__init__(self)
            self.kernel = kernel
            self._jac = None
            self.construct(name, opts or {})

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(N_INPUTS, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(1, 1)

        def eval(self, args):
            return [self.kernel(np.asarray(args[0]).ravel())]

        def has_jacobian(self):
            return True

        def get_jacobian(self, name, inames, onames, opts):
            self._jac = KernelJacobianCallback(name, self.kernel, opts)
            return self._jac

    class KernelJacobianCallback(ca.Callback):
        def __init__(self, name: str, kernel: Kernel, opts: dict | None = None):
            ca.Callback.__init__(self)
            self.kernel = kernel
            self.construct(name, opts or {})

        def get_n_in(self):
            return 2  # x and the (unused) nominal output

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(N_INPUTS, 1) if i == 0 else ca.Sparsity.dense(1, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(1, N_INPUTS)

        def eval(self, args):
            return [self.kernel.value_and_grad(np.asarray(args[0]).ravel())[1].reshape(1, -1)]

    return KernelCallback


def _dact_casadi(name: str, z):
    import casadi as ca

    if name == "gelu":
        return 0.5 * (1 + ca.erf(z * _SQRT1_2)) + z * _INV_SQRT_2PI * ca.exp(-0.5 * z * z)
    if name == "relu":
        return z > 0
    if name == "tanh":
        return 1 - ca.tanh(z) ** 2
    s = 1 / (1 + ca.exp(-z))
    if name == "silu":
        return s * (1 + z * (1 - s))
    if name == "softplus":
        return ca.if_else(z > 20, 1, s)
    raise ValueError(f"unknown activation {name!r}")
