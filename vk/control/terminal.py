"""Terminal constraints of the MPC (paper eq. 9): the learned kernel, rest, or none, and two variants.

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

The two baselines of the safe-MPC lab (Lunardi et al., "Receding-Constraint MPC using a Learned
Approximate Control-Invariant Set", ICRA 2024) use the same h: ``soft`` (:class:`SoftTerminal`)
penalises its violation at x_N instead of imposing it, ``receding`` (:class:`RecedingConstraint`)
imposes it at one stage r <= N that moves along the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from vk.viability.kernel import Kernel, kernel_b_max, kernel_inputs

__all__ = ["KERNEL_KINDS", "KernelTerminal", "RecedingConstraint", "SoftTerminal", "kernel_inputs", "uses_kernel"]

#: the terminal kinds whose constraint is the kernel row h (they need a kernel)
KERNEL_KINDS = frozenset({"kernel", "soft", "receding"})


def uses_kernel(kind: str) -> bool:
    """Whether ``terminal.kind`` ``kind`` needs a kernel (kernel, soft, receding)."""
    return kind in KERNEL_KINDS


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
        return cls(kernel, alpha, eps, kernel_b_max(kernel))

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


@dataclass(frozen=True)
class SoftTerminal:
    """The kernel terminal constraint as an exact penalty (the lab's soft-terminal MPC, "st"):

        min  J(x, u) + w1 s + w2 s^2     s.t.  h(x_N) >= -s,  s >= 0,

    i.e. J + w1 max(0, -h(x_N)) + w2 max(0, -h(x_N))^2 with w1 = ``l1`` and w2 = ``l2`` (cost units
    per m/s and per (m/s)^2).  With w1 above the hard problem's multiplier of h the penalty is exact:
    the plan satisfies h wherever the hard problem is feasible, and violates it, at a price growing
    with the violation, where the hard one is not.  The plan is never rejected for its value of h,
    so its terminal state is *not* guaranteed viable: the safe abort still starts from x_N, which
    may then not be stoppable in the box (the baseline's weakness, kept visible, not hidden).
    """

    l1: float = 1e4
    l2: float = 1e2

    def slack(self, h: float) -> float:
        """The optimal slack s for the value h: max(0, -h)."""
        return max(0.0, -float(h))

    def penalty(self, h: float) -> float:
        """w1 s + w2 s^2 at the optimal slack for h."""
        v = self.slack(h)
        return self.l1 * v + self.l2 * v * v

    def penalty_slope(self, h: float) -> float:
        """d penalty / d h (<= 0; 0 where h >= 0)."""
        v = self.slack(h)
        return -(self.l1 + 2.0 * self.l2 * v) if v > 0.0 else 0.0


@dataclass(frozen=True)
class RecedingConstraint:
    """The receding constraint of RC-MPC (Lunardi et al., ICRA 2024; the lab's ``RecedingController``).

    The kernel row is imposed at one stage r in 1..N instead of at N:

        h(x_r) >= 0,   x_r = the r-th state of the plan,

    and r moves after every solve.  A solved plan's safe stage s is the last stage of its rollout that
    passes the kernel check (margin >= -tol), searched over r < i <= N, else r itself (its row was
    imposed): s = max({r} u {i in (r, N] : h(x_i) >= -tol}).  The next solve, one step later on the
    shifted horizon, imposes the row at s - 1; after an infeasible solve the previous plan, which the
    vehicle keeps flying, reaches its own safe state one step sooner: r <- r - 1.  When r would reach
    0 the vehicle is at that safe state, where the abort starts (the supervisor counts the backup
    down to the stored plan's safe stage), and the row goes back to N (the lab's reset after its
    abort; without a supervisor the search starts over).  r never leaves [1, N].
    """

    horizon: int

    def safe_stage(self, r: int, safe) -> int:
        """s for a plan solved with the row at r; ``safe(i)``: whether stage i passes the kernel check."""
        for i in range(self.horizon, r, -1):  # from the end: the first safe one is the last
            if safe(i):
                return i
        return r

    def next_stage(self, s: int, shifted: bool = True) -> int:
        """The stage of the next solve after a feasible plan with safe stage s (``shifted``: one step later)."""
        return min(max(s - (1 if shifted else 0), 1), self.horizon)

    def after_infeasible(self, r: int) -> int:
        """The stage of the next solve after an infeasible one at r: the stored plan's safe state is one step
        nearer (r - 1), or reached (r = 1: back to N)."""
        return r - 1 if r > 1 else self.horizon
