"""The learned viability kernel phi(eta, d, b) -> largest viable twist norm (paper Sec. III, V-A).

A :class:`Kernel` is the trained network as plain data: the architecture
(:class:`vk.config.KernelArchConfig`), its weight matrices, the input
normalisation and the output transform, plus metadata (the dataset it was
trained on, the OCP horizon and time step of its labels, test metrics).  It
evaluates itself in numpy (value and input gradient, batched:
:mod:`vk.viability.network`), exports an exact CasADi twin for the MPC
(:mod:`vk.viability.casadi_twin`), and is stored as ``kernel.json`` +
``weights.safetensors`` (:mod:`vk.viability.storage`): loading never unpickles anything.
Input features are in :mod:`vk.viability.features`, the activations of every backend in
:mod:`vk.viability.activations`; training (torch) lives in :mod:`vk.viability.training`.

The maths, for x = [eta, d, b] (15 inputs, :data:`vk.viability.vboc.INPUT_COLUMNS`)::

    f   = x                      (features: raw, the paper)
        | [x, physics(x)]        (features: physics, 27 values; see :func:`physics_features`)
    h_0 = (f - mean) / std
    h_l = act(W_l h_{l-1} + c_l),     l = 1 .. depth
    t   = (w_out . h_depth + c_out) * out_scale + out_shift
    phi = exp(t)  |  softplus(t)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vk.config import KernelArchConfig
from vk.viability.activations import activation_casadi
from vk.viability.casadi_twin import CasadiTwinMixin
from vk.viability.features import (
    N_INPUTS,
    N_PHYSICS,
    PHYSICS_DEFAULTS,
    feature_params,
    n_features,
    physics_features,
)
from vk.viability.network import Float32Network, NetworkMixin
from vk.viability.storage import FORMAT, KernelFormatError, StorageMixin

# Kernel, and the names this module offered before its split (features, activations, storage)
__all__ = [
    "FORMAT",
    "N_INPUTS",
    "N_PHYSICS",
    "PHYSICS_DEFAULTS",
    "Kernel",
    "KernelFormatError",
    "activation_casadi",
    "feature_params",
    "kernel_b_max",
    "kernel_inputs",
    "n_features",
    "physics_features",
]


@dataclass(frozen=True, eq=False)
class Kernel(NetworkMixin, CasadiTwinMixin, StorageMixin):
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

    def float32(self) -> Float32Network:
        """The MPC's one-point evaluator (float32 hidden layers, preallocated; built once per kernel)."""
        net = self.__dict__.get("_float32")
        if net is None:
            net = Float32Network(self)
            object.__setattr__(self, "_float32", net)
        return net

    def compiled(self):
        """The MPC's fastest one-point evaluator: :class:`vk.viability.compiled_network.CompiledNetwork` (one C
        call for phi, its gradient and the terminal chain), or, with a warning when it cannot be built, the
        numpy :meth:`float32` evaluator.  Built once per kernel."""
        net = self.__dict__.get("_compiled")
        if net is None:
            import subprocess
            import warnings

            from vk.viability.compiled_network import CompiledNetwork

            try:
                net = CompiledNetwork(self)
            except (OSError, ValueError, subprocess.CalledProcessError) as exc:
                detail = exc.stderr.decode(errors="replace")[:300] if getattr(exc, "stderr", None) else exc
                warnings.warn(f"no compiled kernel evaluator ({detail}); using the numpy one (slower)", stacklevel=2)
                net = self.float32()
            object.__setattr__(self, "_compiled", net)
        return net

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


def kernel_b_max(kernel) -> float:
    """The kernel's sampling range b_max (its dataset record; 2 m when it has none): the face distances its inputs
    are clipped to."""
    return float((kernel.meta.get("dataset") or {}).get("b_max", 2.0))


def kernel_inputs(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, b_max: float, eps: float = 0.0) -> np.ndarray:
    """The kernel's 15 inputs [eta, d, b] at state x in the box [lo, hi] (eps: smooth norm; d = 0 at rest), the
    face distances clipped to ``b_max``.  x (12,) with lo, hi (3,), or a batch: x (n, 12) with lo, hi (n, 3)."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        nu = x[6:12]
        s = np.sqrt(nu @ nu + eps * eps)
        d = nu / s if s > 0 else np.zeros(6)
        b = np.empty(6)
        b[0::2] = np.maximum(lo - x[0:3], -b_max)
        b[1::2] = np.minimum(hi - x[0:3], b_max)
        return np.concatenate([x[3:6], d, b])
    nu = x[:, 6:12]
    s = np.sqrt(np.sum(nu * nu, axis=1) + eps * eps)
    d = np.divide(nu, s[:, None], out=np.zeros_like(nu), where=s[:, None] > 0)
    b = np.empty((len(x), 6))
    b[:, 0::2] = np.maximum(lo - x[:, 0:3], -b_max)
    b[:, 1::2] = np.minimum(hi - x[:, 0:3], b_max)
    return np.concatenate([x[:, 3:6], d, b], axis=1)
