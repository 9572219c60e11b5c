"""The kernel network in numpy: phi(x) and its input gradient, batched (paper Sec. V-A).

For x = [eta, d, b] (15 inputs), features f = f(x) (:mod:`vk.viability.features`)::

    h_0 = (f - mean) / std
    z_l = W_l h_{l-1} + c_l,   h_l = a(z_l),      l = 1 .. depth     (a: :mod:`vk.viability.activations`)
    t   = (w_out . h_depth + c_out) * out_scale + out_shift
    phi = exp(t)  |  softplus(t)

with the first layer pre-scaled, W_1 h_0 + c_1 = (W_1 / std) f + (c_1 - W_1 (mean / std)), and the
gradient by reverse mode::

    dphi/dh_depth = phi'(t) out_scale w_out
    dphi/dh_{l-1} = W_l^T (a'(z_l) * dphi/dh_l)
    dphi/dx       = (df/dx)^T dphi/df                    (df/dx = I for raw features)

:class:`NetworkMixin` holds these methods of :class:`vk.viability.kernel.Kernel` (float64,
batched: training, tests, the CasADi twin's callback).  :class:`Float32Network`
(``Kernel.float32()``) is the MPC's evaluator for one point at a time: the hidden-to-hidden
weights in float32 (the 512 x 512 matrix is ~90 % of the work), the first and the output
layer in float64, one forward pass that keeps the activations' derivatives and one backward
matrix-vector pass per layer, every array preallocated.  Its phi agrees with the float64
path to ~1e-6 relative (float32 rounding over 512-term sums; ``tests/viability``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erf

from vk.viability.activations import _INV_SQRT_2PI, _SQRT1_2, activation
from vk.viability.features import N_INPUTS, casadi_features, feature_matrix, n_features
from vk.viability.vboc import INPUT_COLUMNS

__all__ = ["Float32Network", "NetworkMixin"]


class NetworkMixin:
    """numpy evaluation of a kernel (the fields and the pre-scaled first layer ``_W0s``, ``_c0s``)."""

    def _out(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(phi, dphi/dt) of the output transform."""
        if self.arch.output == "exp":
            phi = np.exp(t)
            return phi, phi
        return activation("softplus").value_and_derivative(t)

    def __call__(self, x) -> np.ndarray:
        """phi for inputs of shape (15,) or (n, 15); returns a float or an (n,) array."""
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        if X.shape[1] != N_INPUTS:
            raise ValueError(f"kernel inputs must have {N_INPUTS} columns ({', '.join(INPUT_COLUMNS)}), got {X.shape}")
        act = activation(self.arch.activation).value
        h = self.feature_values(X) @ self._W0s.T + self._c0s
        for W, c in self.layers[1:]:
            h = act(h) @ W.T + c
        phi = self._out(h[:, 0] * self.out_scale + self.out_shift)[0]
        return float(phi[0]) if single else phi

    def value_and_grad(self, x) -> tuple[np.ndarray, np.ndarray]:
        """phi and dphi/dx for inputs (n, 15) (or (15,)): returns (n,) and (n, 15) (or a float and (15,))."""
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        act = activation(self.arch.activation).value_and_derivative
        F, J = self._features_and_jacobian(X)
        z = F @ self._W0s.T + self._c0s
        derivs = []
        for W, c in self.layers[1:]:
            h, dh = act(z)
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
        return feature_matrix(X, self.features)

    def _features_and_jacobian(self, X: np.ndarray):
        if self.features["kind"] == "raw":
            return X, None
        fun = self.__dict__.get("_feat_jac")
        nf = n_features(self.features)
        if fun is None:
            import casadi as ca

            x = ca.SX.sym("x", N_INPUTS)
            F = casadi_features(x, self.features)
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


def _gelu_into(z: np.ndarray, h: np.ndarray, d: np.ndarray | None, tmp: np.ndarray) -> None:
    """h = gelu(z), d = gelu'(z) (when given) in place: a = z Phi(z), a' = Phi(z) + z exp(-z^2/2) / sqrt(2 pi)."""
    np.multiply(z, _SQRT1_2, out=tmp)
    erf(tmp, out=tmp)
    tmp += 1.0
    tmp *= 0.5  # Phi(z)
    np.multiply(z, tmp, out=h)
    if d is not None:
        np.multiply(z, z, out=d)
        d *= -0.5
        np.exp(d, out=d)
        d *= z
        d *= _INV_SQRT_2PI
        d += tmp


class Float32Network:
    """phi and dphi/dx of one kernel at one point (15,), float32 hidden layers, preallocated (module docstring).

    Same interface as the kernel for one point: ``net(x) -> float``, ``net.value_and_grad(x) -> (float,
    (15,))``; ``meta``, ``arch``, ``features`` are the kernel's.  Not thread-safe (shared buffers).
    """

    def __init__(self, kernel):
        self.kernel = kernel
        self.arch, self.meta, self.features = kernel.arch, kernel.meta, kernel.features
        width = kernel.arch.width
        self._W0, self._c0 = kernel._W0s, kernel._c0s  # float64, (width, nf)
        self._hidden = [
            (np.ascontiguousarray(W, np.float32), np.ascontiguousarray(c, np.float64)) for W, c in kernel.layers[1:-1]
        ]
        w_out, c_out = kernel.layers[-1]
        self._w_out, self._c_out = np.ascontiguousarray(w_out[0], np.float64), float(c_out[0])
        self._scale, self._shift = kernel.out_scale, kernel.out_shift
        self._exp = kernel.arch.output == "exp"
        self._gelu = kernel.arch.activation == "gelu"
        self._act = activation(kernel.arch.activation)
        n = len(self._hidden) + 1  # hidden activations
        self._z = [np.zeros(width) for _ in range(n)]
        self._h = [np.zeros(width) for _ in range(n)]
        self._d = [np.zeros(width) for _ in range(n)]
        self._tmp = np.zeros(width)
        self._h32 = np.zeros(width, np.float32)
        self._z32 = np.zeros(width, np.float32)
        self._g = np.zeros(width)
        self._f = np.zeros(kernel._W0s.shape[1])
        self._g0 = np.zeros(kernel._W0s.shape[1])
        self._grad = np.zeros(N_INPUTS)
        self._raw = kernel.features["kind"] == "raw"

    def _features(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(f (nf,), df/dx (nf, 15) or None for raw features), views on buffers."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (N_INPUTS,):
            raise ValueError(f"kernel inputs must have {N_INPUTS} entries ({', '.join(INPUT_COLUMNS)}), got {x.shape}")
        if self._raw:
            self._f[:] = x
            return self._f, None
        k = self.kernel
        if k.__dict__.get("_feat_buf") is None:
            k._features_and_jacobian(x[None])  # builds the compiled function and its buffers
        _, trigger, xin, fout, jout = k._feat_buf
        xin[:] = x
        trigger()
        return fout, jout.reshape(N_INPUTS, -1).T  # column-major J

    def _forward(self, x: np.ndarray, derivs: bool) -> tuple[float, float]:
        """t, fill the activations (and their derivatives); returns (phi, dphi/dt)."""
        f, J = self._features(x)
        self._J = J
        z, h, d = self._z, self._h, self._d
        np.matmul(self._W0, f, out=z[0])
        z[0] += self._c0
        for i in range(len(z)):
            if self._gelu:
                _gelu_into(z[i], h[i], d[i] if derivs else None, self._tmp)
            elif derivs:
                h[i][:], d[i][:] = self._act.value_and_derivative(z[i])
            else:
                h[i][:] = self._act.value(z[i])
            if i + 1 < len(z):
                W, c = self._hidden[i]
                self._h32[:] = h[i]
                np.matmul(W, self._h32, out=self._z32)
                np.add(self._z32, c, out=z[i + 1])
        t = (float(self._w_out @ h[-1]) + self._c_out) * self._scale + self._shift
        if self._exp:
            phi = math.exp(t)
            return phi, phi
        phi, dphi = activation("softplus").value_and_derivative(np.array([t]))
        return float(phi[0]), float(dphi[0])

    def __call__(self, x) -> float:
        """phi at one point x (15,)."""
        return self._forward(x, False)[0]

    def value_and_grad(self, x) -> tuple[float, np.ndarray]:
        """phi and dphi/dx (15,) at one point x (15,); the gradient is a fresh array."""
        phi, dphi = self._forward(x, True)
        g, d = self._g, self._d
        np.multiply(self._w_out, dphi * self._scale, out=g)  # d phi / d h_last
        for i in range(len(d) - 1, 0, -1):
            g *= d[i]
            self._z32[:] = g
            np.matmul(self._z32, self._hidden[i - 1][0], out=self._h32)
            g[:] = self._h32
        g *= d[0]
        np.matmul(g, self._W0, out=self._g0)
        if self._J is None:
            return phi, self._g0.copy()
        return phi, self._g0 @ self._J
