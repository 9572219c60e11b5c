"""The kernel network's activations, one table for numpy, CasADi and torch.

For each name, the elementwise activation a(z) and its derivative a'(z):

    gelu      a = z Phi(z),  Phi(z) = (1 + erf(z / sqrt 2)) / 2     a' = Phi(z) + z exp(-z^2 / 2) / sqrt(2 pi)
    relu      a = max(z, 0)                                          a' = [z > 0]
    tanh      a = tanh z                                             a' = 1 - tanh^2 z
    silu      a = z s(z),    s(z) = 1 / (1 + exp(-z))                a' = s (1 + z (1 - s))
    softplus  a = log(1 + exp z)  (z for z > 20, torch's threshold)  a' = s(z)  (1 for z > 20)

as numpy functions (:attr:`Activation.value`, :attr:`Activation.value_and_derivative`, used by
:mod:`vk.viability.network`), CasADi expressions (:attr:`Activation.casadi`,
:attr:`Activation.casadi_derivative`, used by :mod:`vk.viability.casadi_twin`) and torch
(:meth:`Activation.torch_module`, :meth:`Activation.torch_function`, used by
:mod:`vk.viability.training`; exact GELU, torch's defaults otherwise).  numpy's sigmoid is
written (1 + tanh(z / 2)) / 2, CasADi's 1 / (1 + exp(-z)).  softplus is also the output
transform of ``output: softplus`` kernels.  torch is imported on first use only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.special import erf

__all__ = ["ACTIVATIONS", "Activation", "activation", "activation_casadi"]

_SQRT1_2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


# --- numpy ----------------------------------------------------------------------------


def _sigmoid(t: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * t))


def _softplus(t: np.ndarray) -> np.ndarray:
    # torch.nn.functional.softplus (beta 1, threshold 20): t above 20 passes through
    return np.where(t > 20.0, t, np.log1p(np.exp(np.minimum(t, 20.0))))


def _softplus_derivative(t: np.ndarray) -> np.ndarray:
    return np.where(t > 20.0, 1.0, _sigmoid(t))


def _gelu(z: np.ndarray) -> np.ndarray:
    return 0.5 * z * (1.0 + erf(z * _SQRT1_2))


def _gelu_vd(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cdf = 0.5 * (1.0 + erf(z * _SQRT1_2))
    return z * cdf, cdf + z * _INV_SQRT_2PI * np.exp(-0.5 * z * z)


def _relu_vd(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.maximum(z, 0.0), (z > 0).astype(z.dtype)


def _tanh_vd(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.tanh(z)
    return h, 1.0 - h * h


def _silu_vd(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = _sigmoid(z)
    return z * s, s * (1.0 + z * (1.0 - s))


def _softplus_vd(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return _softplus(z), _softplus_derivative(z)


# --- CasADi (SX or MX) ----------------------------------------------------------------


def _ca_sigmoid(z):
    return 1 / (1 + ca.exp(-z))


def _ca_softplus(z):
    return ca.if_else(z > 20, z, ca.log1p(ca.exp(ca.fmin(z, 20))))


def _ca_softplus_derivative(z):
    return ca.if_else(z > 20, 1, _ca_sigmoid(z))


def _ca_silu_derivative(z):
    s = _ca_sigmoid(z)
    return s * (1 + z * (1 - s))


# --- torch (imported on first use) ----------------------------------------------------


def _torch():
    import torch

    return torch


@dataclass(frozen=True)
class Activation:
    """One activation in every backend (see the module docstring for the formulas)."""

    name: str
    value: Callable[[np.ndarray], np.ndarray]  # numpy a(z)
    value_and_derivative: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # numpy (a(z), a'(z))
    casadi: Callable[[Any], Any]  # CasADi a(z), elementwise
    casadi_derivative: Callable[[Any], Any]  # CasADi a'(z), elementwise
    _torch_module: Callable[[Any], Any]  # torch -> a fresh module
    _torch_function: Callable[[Any], Callable]  # torch -> the functional form

    def torch_module(self):
        """A fresh ``torch.nn`` module computing a(z)."""
        return self._torch_module(_torch())

    def torch_function(self) -> Callable:
        """The functional form (``torch.nn.functional.softplus`` and the like)."""
        return self._torch_function(_torch())


ACTIVATIONS: dict[str, Activation] = {
    a.name: a
    for a in (
        Activation(
            "gelu",
            _gelu,
            _gelu_vd,
            lambda z: 0.5 * z * (1 + ca.erf(z * _SQRT1_2)),
            lambda z: 0.5 * (1 + ca.erf(z * _SQRT1_2)) + z * _INV_SQRT_2PI * ca.exp(-0.5 * z * z),
            lambda t: t.nn.GELU(approximate="none"),
            lambda t: lambda z: t.nn.functional.gelu(z, approximate="none"),
        ),
        Activation(
            "relu",
            lambda z: np.maximum(z, 0.0),
            _relu_vd,
            lambda z: ca.fmax(z, 0),
            lambda z: z > 0,
            lambda t: t.nn.ReLU(),
            lambda t: t.relu,
        ),
        Activation(
            "tanh",
            np.tanh,
            _tanh_vd,
            ca.tanh,
            lambda z: 1 - ca.tanh(z) ** 2,
            lambda t: t.nn.Tanh(),
            lambda t: t.tanh,
        ),
        Activation(
            "silu",
            lambda z: z * _sigmoid(z),
            _silu_vd,
            lambda z: z / (1 + ca.exp(-z)),
            _ca_silu_derivative,
            lambda t: t.nn.SiLU(),
            lambda t: t.nn.functional.silu,
        ),
        Activation(
            "softplus",
            _softplus,
            _softplus_vd,
            _ca_softplus,
            _ca_softplus_derivative,
            lambda t: t.nn.Softplus(),
            lambda t: t.nn.functional.softplus,
        ),
    )
}


def activation(name: str) -> Activation:
    """The table entry for ``name``; ValueError for an unknown name."""
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"unknown activation {name!r}") from None


def activation_casadi(name: str, z):
    """The activation as a CasADi expression (SX or MX), elementwise."""
    return activation(name).casadi(z)
