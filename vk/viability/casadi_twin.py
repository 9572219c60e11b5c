"""The kernel's exact CasADi twin, for the MPC's terminal constraint (paper eq. 9, Sec. V-A).

:meth:`CasadiTwinMixin.casadi` builds phi(x) as an MX graph of the same maths as
:mod:`vk.viability.network` (dense matrix products on the stored weights)::

    z_1 = (W_1 / std) f(x) + (c_1 - W_1 (mean / std)),   z_{l+1} = W_{l+1} a(z_l) + c_{l+1}
    t   = z_out * out_scale + out_shift,                 phi = exp(t) | softplus(t)

with, by default, a hand-written reverse-mode Jacobian as CasADi's ``custom_jacobian``::

    g_depth = W_out^T phi'(t) out_scale,   g_{l-1} = W_l^T (a'(z_l) * g_l),   dphi/dx = (df/dx)^T g_0

:meth:`CasadiTwinMixin.casadi_callback` is the same function evaluated by numpy (a
``casadi.Callback`` with a numpy Jacobian), the real-time MPC's fast path.
"""

from __future__ import annotations

import functools

import numpy as np

from vk.viability.activations import activation
from vk.viability.features import N_INPUTS, casadi_features

__all__ = ["CasadiTwinMixin"]


class CasadiTwinMixin:
    """CasADi forms of a kernel (methods of :class:`vk.viability.kernel.Kernel`)."""

    def casadi(self, name: str = "phi", *, explicit_jacobian: bool = True):
        """``phi(x)`` as a CasADi Function of a 15-vector (MX graph, dense matrix products).

        With ``explicit_jacobian`` the Function carries a hand-written reverse-mode
        Jacobian (weights stored pre-transposed), used by CasADi's AD in place of its
        own, which re-transposes the weight matrices on every call.
        """
        import casadi as ca

        x = ca.MX.sym("x", N_INPUTS)
        F = casadi_features(x, self.features)
        z = ca.mtimes(ca.DM(self._W0s), F) + ca.DM(self._c0s)
        pre = [z]
        act = activation(self.arch.activation).casadi
        for W, c in self.layers[1:]:
            z = ca.mtimes(ca.DM(W), act(z)) + ca.DM(c)
            pre.append(z)
        t = z * self.out_scale + self.out_shift
        phi = ca.exp(t) if self.arch.output == "exp" else activation("softplus").casadi(t)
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
        return casadi_features(x, self.features)

    def _casadi_grad(self, pre, phi):
        import casadi as ca

        if self.arch.output == "exp":
            g = phi * self.out_scale
        else:
            t = pre[-1] * self.out_scale + self.out_shift
            g = activation("softplus").casadi_derivative(t) * self.out_scale
        g = ca.DM(self.layers[-1][0].T) * g  # (width, 1)
        dact = activation(self.arch.activation).casadi_derivative
        for k in range(len(pre) - 2, -1, -1):
            g = g * dact(pre[k])
            WT = self.layers[k][0].T if k else self._W0s.T
            g = ca.mtimes(ca.DM(np.ascontiguousarray(WT)), g)
        return g


@functools.cache
def _callback_classes():
    """The Callback classes, defined on first use (casadi is imported lazily)."""
    import casadi as ca

    class KernelCallback(ca.Callback):
        def __init__(self, name: str, kernel, opts: dict | None = None):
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
        def __init__(self, name: str, kernel, opts: dict | None = None):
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
