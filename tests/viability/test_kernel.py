"""The kernel as data: numpy evaluation, the CasADi twin against torch, storage without pickle."""

import json
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch
from helpers import absolute_paths

from vk.config import KernelArchConfig
from vk.viability.kernel import Kernel, KernelFormatError, feature_params
from vk.viability.training import KernelNet

ARCHS = [
    KernelArchConfig(width=48, depth=2, activation="gelu", output="exp"),
    KernelArchConfig(width=32, depth=3, activation="silu", output="softplus"),
    KernelArchConfig(width=16, depth=1, activation="tanh", output="exp"),
    KernelArchConfig(width=24, depth=2, activation="softplus", output="softplus"),
    KernelArchConfig(width=24, depth=2, activation="relu", output="exp"),
    KernelArchConfig(width=40, depth=2, activation="gelu", output="exp", features="physics"),
    KernelArchConfig(width=20, depth=1, activation="silu", output="softplus", features="physics"),
    KernelArchConfig(width=32, depth=2, activation="gelu", output="exp", features="physics-frames"),
]
FEATURES = {
    kind: feature_params(kind, r=0.557, dt=0.04, horizon=25, att_max=np.radians(60))
    for kind in ("physics", "physics-frames")
}
PHYSICS = FEATURES["physics"]


def random_net(arch: KernelArchConfig, seed: int = 0) -> KernelNet:
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    features = FEATURES.get(arch.features)
    nf = {"raw": 15, "physics": 27, "physics-frames": 42}[arch.features]
    net = KernelNet(arch, rng.normal(size=nf) * 0.1, rng.uniform(0.3, 2.0, nf), 1.2, 0.7, features)
    return net.double().eval()


def inputs(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 6))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = np.column_stack([rng.uniform(-2, -0.56, n) if i % 2 == 0 else rng.uniform(0.56, 2, n) for i in range(6)])
    return np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-np.pi, np.pi, n), d, b])


def torch_value_and_grad(net: KernelNet, X: np.ndarray):
    x = torch.tensor(X, dtype=torch.float64, requires_grad=True)
    y = net(x)
    y.sum().backward()
    return y.detach().numpy(), x.grad.numpy()


@pytest.mark.parametrize("arch", ARCHS, ids=lambda a: f"{a.depth}x{a.width}-{a.activation}-{a.output}")
def test_numpy_matches_torch_values_and_gradients(arch):
    net = random_net(arch)
    kernel = net.to_kernel()
    X = inputs(64)
    phi_t, grad_t = torch_value_and_grad(net, X)
    phi, grad = kernel.value_and_grad(X)
    np.testing.assert_allclose(phi, phi_t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(kernel(X), phi_t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(grad, grad_t, rtol=1e-9, atol=1e-12)
    assert kernel(X[0]) == pytest.approx(phi_t[0], rel=1e-12)


@pytest.mark.parametrize("arch", ARCHS, ids=lambda a: f"{a.depth}x{a.width}-{a.activation}-{a.output}")
@pytest.mark.parametrize("explicit", [True, False], ids=["hand-jacobian", "casadi-ad"])
def test_casadi_twin_matches_torch_to_1e6_with_gradients(arch, explicit):
    net = random_net(arch, seed=3)
    kernel = net.to_kernel()
    X = inputs(40, seed=4)
    phi_t, grad_t = torch_value_and_grad(net, X)
    f = kernel.casadi(explicit_jacobian=explicit)
    x = ca.MX.sym("x", 15)
    jac = ca.Function("J", [x], [ca.jacobian(f(x), x)])
    phi_c = np.array([float(f(v)) for v in X])
    grad_c = np.array([np.asarray(jac(v)).ravel() for v in X])
    np.testing.assert_allclose(phi_c, phi_t, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(grad_c, grad_t, rtol=1e-6, atol=1e-9)
    # inside a symbolic graph too (as the MPC uses it): a function of a function of x
    y = ca.MX.sym("y", 15)
    g = ca.Function("g", [y], [ca.gradient(f(2 * y) ** 2, y)])
    v = X[0] / 2
    expected = 2 * phi_t[0] * 2 * grad_t[0]
    np.testing.assert_allclose(np.asarray(g(v)).ravel(), expected, rtol=1e-6, atol=1e-9)


def test_the_hand_jacobian_is_what_casadi_differentiates():
    """Corrupting the hand-written Jacobian changes CasADi's derivative: it is really used."""
    net = random_net(ARCHS[0])
    kernel = net.to_kernel()
    f = kernel.casadi(explicit_jacobian=True)
    x = ca.MX.sym("x", 15)
    fake = ca.Function("jac_phi", [x, ca.MX.sym("o")], [ca.DM.ones(1, 15) * 7.0])
    f_fake = ca.Function("phi", [x], [f(x)], {"custom_jacobian": fake, "jac_penalty": 0})
    y = ca.MX.sym("y", 15)
    v = inputs(1)[0] / 2
    for fn, expected in ((f, None), (f_fake, 7.0)):
        J = ca.Function("J", [y], [ca.jacobian(fn(2 * y), y)])  # a composition, as in the MPC's constraint
        if expected is None:  # the true hand Jacobian agrees with numpy
            np.testing.assert_allclose(np.asarray(J(v)).ravel(), 2 * kernel.value_and_grad(2 * v)[1], rtol=1e-9)
        else:
            np.testing.assert_allclose(np.asarray(J(v)).ravel(), 2 * expected)


def test_save_load_roundtrip_is_exact_and_pickle_free(tmp_path):
    net = random_net(ARCHS[1]).float()
    meta = {"dataset": {"horizon": 25, "dt": 0.04, "name": "x"}, "metrics": {"test": {"rmse": 0.1}}}
    kernel = net.to_kernel(meta)
    folder = kernel.save(tmp_path / "k")
    assert sorted(p.name for p in folder.iterdir()) == ["kernel.json", "weights.safetensors"]
    back = Kernel.load(folder)
    X = inputs(30)
    np.testing.assert_array_equal(back(X), kernel(X))  # float32 weights: the round trip is exact
    assert back.horizon == 25 and back.dt == 0.04 and back.arch == kernel.arch
    assert back.meta["metrics"]["test"]["rmse"] == 0.1
    doc = json.loads((folder / "kernel.json").read_text())
    assert doc["format"] == "vk-kernel/1" and doc["inputs"][0] == "eta_0" and len(doc["inputs"]) == 15
    torch_back = KernelNet.from_kernel(back).double()
    np.testing.assert_allclose(torch_back.predict(X), kernel(X), rtol=1e-12)
    with pytest.raises(FileExistsError, match="never overwritten"):
        kernel.save(folder)


def test_corrupt_or_foreign_kernel_folders_are_rejected(tmp_path):
    kernel = random_net(ARCHS[2]).to_kernel()
    folder = kernel.save(tmp_path / "k")
    with pytest.raises(KernelFormatError, match=r"no kernel\.json"):
        Kernel.load(tmp_path)
    weights = folder / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(KernelFormatError, match="checksum mismatch"):
        Kernel.load(folder)
    doc = json.loads((folder / "kernel.json").read_text())
    (folder / "kernel.json").write_text(json.dumps(doc | {"format": "pickle"}))
    with pytest.raises(KernelFormatError, match="format must be"):
        Kernel.load(folder)
    (folder / "kernel.json").write_text(json.dumps(doc | {"architecture": {"width": -1, "depth": 2}}))
    with pytest.raises(Exception, match="width"):
        Kernel.load(folder)


@pytest.mark.parametrize("arch", [ARCHS[5], ARCHS[7]], ids=["physics", "physics-frames"])
def test_physics_features_are_smooth_and_finite_outside_the_sampled_range(arch):
    kernel = random_net(arch).to_kernel()
    X = inputs(200, seed=9)
    X[:50, 9:15] *= 0.2  # boxes smaller than the safety radius: the position is outside the eroded box
    X[50:100, 3:9] = 0.0  # zero direction
    X[100:150, 0:2] = 1.3  # beyond the attitude bound
    phi, grad = kernel.value_and_grad(X)
    assert np.all(np.isfinite(phi)) and np.all(np.isfinite(grad))
    # the gradient is the derivative: central differences along a random direction
    rng = np.random.default_rng(0)
    for x in X[::20]:
        u = rng.normal(size=15)
        h = 1e-6
        fd = (kernel(x + h * u) - kernel(x - h * u)) / (2 * h)
        assert fd == pytest.approx(kernel.value_and_grad(x)[1] @ u, rel=1e-4, abs=1e-7)


def test_wrong_input_width_is_a_clear_error():
    kernel = random_net(ARCHS[2]).to_kernel()
    with pytest.raises(ValueError, match="15 columns"):
        kernel(np.zeros((3, 14)))


def test_frame_features_are_the_dynamics_rotation_and_euler_rates():
    """frames(x) = [R(eta) row-major, R^T d_v, T(eta) d_omega] of vk.model.dynamics, in numpy, torch and CasADi."""
    from vk.model.dynamics import euler_rate_matrix, rotation
    from vk.viability.features import N_FRAMES, feature_matrix, frame_features, n_features

    X = inputs(20, seed=11)
    F = feature_matrix(X, FEATURES["physics-frames"])
    assert F.shape == (20, n_features(FEATURES["physics-frames"])) == (20, 15 + 12 + N_FRAMES)
    np.testing.assert_array_equal(F[:, :27], feature_matrix(X, PHYSICS))  # physics' 27 columns first, unchanged
    for x, f in zip(X, F[:, 27:], strict=True):
        R, T = rotation(x[:3]), euler_rate_matrix(x[:3])
        np.testing.assert_allclose(f, np.concatenate([R.ravel(), R.T @ x[3:6], T @ x[6:9]]), rtol=1e-12, atol=1e-14)
    t = torch.stack(frame_features(list(torch.tensor(X).unbind(1)), torch), dim=1).numpy()
    np.testing.assert_allclose(t, F[:, 27:], rtol=1e-12, atol=1e-14)
    x = ca.SX.sym("x", 15)
    fun = ca.Function("f", [x], [ca.vertcat(*frame_features([x[i] for i in range(15)], ca))])
    np.testing.assert_allclose(np.asarray(fun(X[3])).ravel(), F[3, 27:], rtol=1e-12, atol=1e-14)


def test_an_unknown_feature_kind_is_a_clear_error():
    from vk.viability.features import n_features

    with pytest.raises(ValueError, match="physics-frames"):
        feature_params("frames", r=0.557, dt=0.04, horizon=25, att_max=1.0)
    with pytest.raises(ValueError, match=r"features\.kind: 'body'"):
        n_features({"kind": "body"})
    with pytest.raises(ValueError, match="features"):
        KernelArchConfig(features="body")


@pytest.mark.parametrize("arch", [ARCHS[0], ARCHS[5], ARCHS[7]], ids=["raw", "physics", "physics-frames"])
def test_the_numpy_backed_casadi_function_matches_torch(arch):
    net = random_net(arch, seed=5)
    kernel = net.to_kernel()
    X = inputs(10, seed=6)
    phi_t, grad_t = torch_value_and_grad(net, X)
    f = kernel.casadi_callback()
    y = ca.MX.sym("y", 15)
    J = ca.Function("J", [y], [f(2 * y), ca.jacobian(f(2 * y), y)])
    for v, p, g in zip(X, phi_t, grad_t, strict=True):
        value, jac = J(v / 2)
        assert float(value) == pytest.approx(p, rel=1e-9)
        np.testing.assert_allclose(np.asarray(jac).ravel(), 2 * g, rtol=1e-8, atol=1e-12)


def test_the_absolute_path_scan_finds_what_it_should():
    assert absolute_paths({"a": "/data/x", "b": ["sqlite:////srv/m.db"], "c": {"d": "see /etc/x"}}) == [
        "/data/x",
        "sqlite:////srv/m.db",
        "see /etc/x",
    ]
    assert absolute_paths({"e": "file:///srv/mlruns", "f": f"{Path.home()}x", "/g": 1, "h": "~/k"}) == [
        "file:///srv/mlruns",
        f"{Path.home()}x",
        "/g",
        "~/k",
    ]
    fine = {"path": "paper-1fd572141ada", "uri": "sqlite:///mlflow.db", "f": "experiments/train/paper.yaml"}
    assert absolute_paths(fine | {"o": "phi: norm ||[v; omega]|| along d", "s": "http://127.0.0.1:5000"}) == []


def test_the_shipped_kernel_names_no_absolute_path_and_a_clean_commit():
    import subprocess

    from vk.service.models import SHIPPED, load_kernel

    doc = json.loads((SHIPPED / "kernel.json").read_text())
    assert absolute_paths(doc) == []
    kernel = load_kernel()  # the weights' checksum verifies
    assert kernel.arch.features == "physics-frames" and kernel.meta["mlflow"]["tracking_uri"] == "sqlite:///mlflow.db"
    # every dataset by name and hash (the folder is <name>-<hash>), a counterexample part by the model it came from
    parts = kernel.meta["dataset"]["parts"]
    assert [p["name"] for p in parts] == ["fatrop60k", "fatrop150k-nw", "fatrop60k-cex"]
    assert all(p["path"] == f"{p['name']}-{p['config_hash']}" and len(p["manifest_sha256"]) == 64 for p in parts)
    assert sum(p["labelled"] for p in parts) == kernel.meta["dataset"]["labelled"]
    assert parts[2]["source_model"] == "models:/vk-kernel/3"
    # trained at a clean commit of this repository
    code = kernel.meta["code"]
    assert (
        code["dirty"] is False
        and code["changed"] == []
        and kernel.meta["code_version"] == f"0.1.0+g{code['commit'][:12]}"
    )
    root = Path(__file__).resolve().parents[2]
    if (root / ".git").exists():
        res = subprocess.run(["git", "cat-file", "-t", code["commit"]], cwd=root, capture_output=True, text=True)
        assert res.stdout.strip() == "commit", res.stderr


def test_the_previous_kernel_stays_loadable_with_its_history():
    from vk.service.models import SHIPPED_KERNELS, load_kernel

    doc = json.loads((SHIPPED_KERNELS["shipped-ipopt"] / "kernel.json").read_text())
    assert absolute_paths(doc) == []
    kernel = load_kernel("shipped-ipopt")
    assert kernel.arch.features == "physics" and kernel.meta["dataset"]["path"] == "paper-1fd572141ada"
    # the commit it was trained at, and honestly that the tree had local changes then
    assert kernel.meta["code_version"] == "0.1.0+g5b212818cd81"
    assert kernel.meta["code"]["commit"].startswith("5b212818cd81") and kernel.meta["code"]["dirty"] is True
    restamped = kernel.meta["restamped"]
    assert re.fullmatch(r"[0-9a-f]{40}", restamped["on_commit"]) and "without retraining" in restamped["note"]


def test_float32_network_agrees_with_float64():
    """The MPC's one-point float32 evaluator: phi within 1e-5 relative, the gradient within 1e-4 of float64."""
    from vk.service.models import load_kernel

    kernel = load_kernel("shipped")
    net = kernel.float32()
    assert kernel.float32() is net
    rng = np.random.default_rng(7)
    for _ in range(300):
        d = rng.normal(size=6)
        b = np.empty(6)
        b[0::2], b[1::2] = -rng.uniform(0.05, 2.0, 3), rng.uniform(0.05, 2.0, 3)
        x = np.concatenate([rng.uniform(-0.6, 0.6, 3), d / np.linalg.norm(d), b])
        phi, grad = kernel.value_and_grad(x)
        phi32, grad32 = net.value_and_grad(x)
        assert phi32 == pytest.approx(phi, rel=1e-5)
        assert net(x) == pytest.approx(phi32, rel=1e-12)
        np.testing.assert_allclose(grad32, grad, rtol=0, atol=1e-4 * np.abs(grad).max())
    with pytest.raises(ValueError, match="15"):
        net(np.zeros(14))


@pytest.mark.parametrize("arch", range(len(ARCHS)))
def test_float32_network_every_architecture(arch):
    kernel = random_net(ARCHS[arch]).to_kernel()
    X = np.random.default_rng(arch).normal(size=(20, 15))
    phi, grad = kernel.value_and_grad(X)
    net = kernel.float32()
    for i, x in enumerate(X):
        p32, g32 = net.value_and_grad(x)
        assert p32 == pytest.approx(phi[i], rel=1e-5)
        np.testing.assert_allclose(g32, grad[i], rtol=0, atol=1e-4 * max(np.abs(grad[i]).max(), 1e-9))
