"""Terminal constraints of the MPC (paper eq. 10): the learned kernel, rest, or none.

The kernel constraint on the terminal state x_N = [p, eta, v, omega] with twist nu = [v; omega] is

    h(x_N) = (1 - alpha) phi(eta, d, b(p)) - ||nu|| >= 0,    d = nu / ||nu||,

where b(p) = [lo - p, hi - p] (per axis, order of :data:`vk.geometry.boxes.FACES`) re-expresses the
greedy box [lo, hi] from the terminal position: the kernel was learned with the box measured
from the state's own position.  Faces farther than the kernel's sampling range b_max are
clipped to it (a smaller box is a subset, so clipping is conservative).  Inside the solver the
norm is smoothed, ||nu||_eps = sqrt(||nu||^2 + eps^2), so h is differentiable at rest;
:meth:`KernelTerminal.margin` evaluates the exact constraint for the feasibility check.

``equilibrium`` asks nu_N = 0 (the classical terminal set of the paper's baseline) and
``none`` imposes nothing; both are expressed as bounds by the OCP, not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from vk.viability.kernel import Kernel

__all__ = ["KernelTerminal", "kernel_inputs"]


def kernel_inputs(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, b_max: float, eps: float = 0.0) -> np.ndarray:
    """The kernel's 15 inputs [eta, d, b] at state x in the box [lo, hi] (eps: smooth norm)."""
    nu = x[6:12]
    s = np.sqrt(nu @ nu + eps * eps)
    d = nu / s if s > 0 else np.zeros(6)
    b = np.empty(6)
    b[0::2] = np.maximum(lo - x[0:3], -b_max)
    b[1::2] = np.minimum(hi - x[0:3], b_max)
    return np.concatenate([x[3:6], d, b])


@dataclass(frozen=True, eq=False)
class KernelTerminal:
    """h(x_N) = (1 - alpha) phi(eta, d, b(p)) - ||nu||_eps for one kernel (see the module docstring)."""

    kernel: Kernel
    alpha: float = 0.05
    eps: float = 1e-3
    b_max: float = 2.0

    @classmethod
    def from_kernel(cls, kernel: Kernel, alpha: float, eps: float) -> KernelTerminal:
        """The kernel's own sampling range b_max (from its dataset record) bounds the face distances."""
        b_max = float((kernel.meta.get("dataset") or {}).get("b_max", 2.0))
        return cls(kernel, alpha, eps, b_max)

    def value_and_grad(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, np.ndarray]:
        """h and dh/dx (12,) at x with the smooth norm (the solver's linearisation)."""
        if hasattr(self.kernel, "terminal"):  # the compiled evaluator: the whole chain in one C call
            return self.kernel.terminal(x, lo, hi, self.alpha, self.eps, self.b_max, 1)
        nu = x[6:12]
        s = float(np.sqrt(nu @ nu + self.eps * self.eps))
        z = kernel_inputs(x, lo, hi, self.b_max, self.eps)
        phi, g = self.kernel.value_and_grad(z)
        k = 1.0 - self.alpha
        grad = np.zeros(12)
        grad[3:6] = k * g[0:3]
        gd = g[3:9]
        grad[6:12] = k * (gd / s - nu * (nu @ gd) / s**3) - nu / s
        # b_lo = lo - p (unless clipped), b_hi = hi - p: d b / d p = -1 on the unclipped faces
        p = x[0:3]
        grad[0:3] = -k * (g[9::2] * (lo - p > -self.b_max) + g[10::2] * (hi - p < self.b_max))
        return k * phi - s, grad

    def value(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        """h at x with the smooth norm (the constraint the solver enforces)."""
        if hasattr(self.kernel, "terminal"):
            return self.kernel.terminal(x, lo, hi, self.alpha, self.eps, self.b_max, 0)[0]
        s = float(np.sqrt(x[6:12] @ x[6:12] + self.eps * self.eps))
        return (1.0 - self.alpha) * self.kernel(kernel_inputs(x, lo, hi, self.b_max, self.eps)) - s

    def margin(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        """The exact constraint value (1 - alpha) phi(eta, nu/||nu||, b) - ||nu|| (>= 0: satisfied)."""
        if hasattr(self.kernel, "terminal"):
            return self.kernel.terminal(x, lo, hi, self.alpha, self.eps, self.b_max, 2)[0]
        nu = x[6:12]
        speed = float(np.linalg.norm(nu))
        if speed == 0.0:
            return float("inf")
        return (1.0 - self.alpha) * self.kernel(kernel_inputs(x, lo, hi, self.b_max)) - speed

    def casadi(self, x, lo, hi):
        """h as a CasADi MX expression of x (12), lo (3), hi (3): the same maths, for IPOPT."""
        phi = self.kernel.casadi(explicit_jacobian=False)
        nu = x[6:12]
        s = ca.sqrt(ca.sumsqr(nu) + self.eps**2)
        b = []
        for a in range(3):
            b += [ca.fmax(lo[a] - x[a], -self.b_max), ca.fmin(hi[a] - x[a], self.b_max)]
        z = ca.vertcat(x[3:6], nu / s, *b)
        return (1.0 - self.alpha) * phi(z) - s
