"""The compiled one-point kernel evaluator: the same phi, gradient and terminal constraint as numpy."""

from __future__ import annotations

import numpy as np
import pytest

from vk.config import PlatformConfig, VbocSamplingConfig
from vk.control.terminal import KernelTerminal
from vk.service.models import load_kernel
from vk.viability import compiled_network
from vk.viability.compiled_network import CompiledNetwork
from vk.viability.vboc import roll_pitch_range, sample_problem


@pytest.fixture(scope="module")
def kernel():
    return load_kernel("shipped")


@pytest.fixture(scope="module")
def points():
    rng = np.random.default_rng(3)
    platform, sampling = PlatformConfig(), VbocSamplingConfig()
    tilt = roll_pitch_range(platform, sampling)
    return np.array([sample_problem(rng, sampling, platform.safety_radius, tilt).vector for _ in range(60)])


def test_phi_and_gradient_match_the_float64_kernel(kernel, points):
    net = CompiledNetwork(kernel)
    phi64, g64 = kernel.value_and_grad(points)
    for x, p, g in zip(points, phi64, g64, strict=True):
        v, grad = net.value_and_grad(x)
        assert abs(v - p) <= 1e-5 * p
        assert abs(net(x) - v) <= 1e-12 * v
        assert np.abs(grad - g).max() <= 1e-4 * max(1.0, np.abs(g).max())


def test_the_terminal_chain_matches_the_numpy_chain(kernel):
    net, term = CompiledNetwork(kernel), KernelTerminal.from_kernel(kernel, 0.05, 1e-3)
    numpy_term = KernelTerminal(kernel.float32(), term.alpha, term.eps, term.b_max)
    rng = np.random.default_rng(4)
    lo, hi = np.array([-1.0, -3.0, -0.5]), np.array([1.0, 0.8, 3.0])  # faces beyond b_max = 2 are clipped
    for _ in range(40):
        x = rng.normal(size=12) * np.r_[np.full(3, 0.5), np.full(3, 0.2), np.full(6, 1.0)]
        h, g = net.terminal(x, lo, hi, term.alpha, term.eps, term.b_max, 1)
        h0, g0 = numpy_term.value_and_grad(x, lo, hi)
        assert abs(h - h0) < 1e-5 * max(1.0, abs(h0))
        assert np.abs(g - g0).max() < 1e-4 * max(1.0, np.abs(g0).max())
        assert abs(net.terminal(x, lo, hi, term.alpha, term.eps, term.b_max, 0)[0] - numpy_term.value(x, lo, hi)) < 1e-5
        assert (
            abs(net.terminal(x, lo, hi, term.alpha, term.eps, term.b_max, 2)[0] - numpy_term.margin(x, lo, hi)) < 1e-5
        )
    # the finite difference of h agrees with the compiled gradient
    x = rng.normal(size=12) * 0.3
    _, g = net.terminal(x, lo, hi, term.alpha, term.eps, term.b_max, 1)
    fd = [
        (net.terminal(x + e, lo, hi, term.alpha, term.eps, term.b_max, 0)[0]
         - net.terminal(x - e, lo, hi, term.alpha, term.eps, term.b_max, 0)[0]) / 2e-5
        for e in np.eye(12) * 1e-5
    ]  # fmt: skip
    assert np.abs(np.array(fd) - g).max() < 2e-2 * max(1.0, np.abs(g).max())
    assert net.terminal(np.zeros(12), lo, hi, term.alpha, term.eps, term.b_max, 2)[0] == np.inf  # at rest


def test_a_kernel_that_cannot_be_compiled_falls_back_to_numpy_with_a_warning(kernel, monkeypatch):
    def refuse(_kernel):
        raise OSError("no compiler (test)")

    monkeypatch.setattr(compiled_network, "CompiledNetwork", refuse)
    fresh = load_kernel("shipped")
    fresh.__dict__.pop("_compiled", None)
    with pytest.warns(UserWarning, match="no compiled kernel evaluator"):
        net = fresh.compiled()
    assert net is fresh.float32()


def test_bad_inputs_are_refused(kernel):
    with pytest.raises(ValueError, match="15 entries"):
        CompiledNetwork(kernel)(np.zeros(14))


# the blocked AVX2 products need width % 8 == 0 (12: the scalar loops); depth 2 (one hidden matrix) takes the fused
# forward-and-backward pass, depth 3 the two passes
@pytest.mark.parametrize("depth", [2, 3])
@pytest.mark.parametrize("width", [12, 24, 40])
def test_widths_off_the_blocked_path_and_the_scalar_build_give_the_same_phi(width, depth, points, monkeypatch):
    from vk.config import KernelArchConfig
    from vk.viability.kernel import Kernel

    rng = np.random.default_rng(width)
    layers = [(rng.normal(size=(width, 15)) / 4, rng.normal(size=width) / 4)]
    layers += [(rng.normal(size=(width, width)) / np.sqrt(width), rng.normal(size=width) / 4) for _ in range(depth - 1)]
    layers += [(rng.normal(size=(1, width)) / np.sqrt(width), np.zeros(1))]
    arch = KernelArchConfig(width=width, depth=depth, activation="gelu", output="exp", features="raw")
    k = Kernel(arch, tuple(layers), np.zeros(15), np.ones(15), 0.5, 0.3)
    phi64, g64 = k.value_and_grad(points)
    fast = CompiledNetwork(k)
    monkeypatch.setattr(compiled_network, "cpu_has_avx2", lambda: False)  # no AVX2 code, no libmvec
    scalar = CompiledNetwork(k)
    for x, p, g in zip(points, phi64, g64, strict=True):
        for net in (fast, scalar):
            v, grad = net.value_and_grad(x)
            assert abs(v - p) <= 1e-5 * p
            assert np.abs(grad - g).max() <= 1e-4 * max(1.0, np.abs(g).max())


@pytest.mark.parametrize("kind", ["physics", "physics-frames"])
def test_a_kernel_with_other_features_compiles_to_the_same_values(kind, points):
    """The compiled path takes its feature count from the kernel: 27 or 42 inputs to the first layer."""
    import torch

    from vk.config import KernelArchConfig
    from vk.viability.features import feature_params, n_features
    from vk.viability.training import KernelNet

    feats = feature_params(kind, r=0.557, dt=0.04, horizon=25, att_max=np.radians(60))
    nf = n_features(feats)
    rng = np.random.default_rng(7)
    torch.manual_seed(7)
    arch = KernelArchConfig(width=64, depth=2, activation="gelu", output="exp", features=kind)
    kernel = KernelNet(arch, rng.normal(size=nf) * 0.1, rng.uniform(0.3, 2.0, nf), 1.2, 0.7, feats).to_kernel()
    net = CompiledNetwork(kernel)
    phi64, g64 = kernel.value_and_grad(points)
    for x, p, g in zip(points, phi64, g64, strict=True):
        v, grad = net.value_and_grad(x)
        assert abs(v - p) <= 1e-5 * p
        assert np.abs(grad - g).max() <= 1e-4 * max(1.0, np.abs(g).max())
