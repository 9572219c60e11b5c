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

:class:`NetworkMixin` holds these methods of :class:`vk.viability.kernel.Kernel`.
"""

from __future__ import annotations

import numpy as np

from vk.viability.activations import activation
from vk.viability.features import N_INPUTS, casadi_features, feature_matrix, n_features
from vk.viability.vboc import INPUT_COLUMNS

__all__ = ["NetworkMixin"]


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
