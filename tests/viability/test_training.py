"""Training in torch: the split by problem id, the metrics, the loop (loss falls, divergence detected)."""

import numpy as np
import pytest
import torch

from vk.config import ConfigError, TrainConfig, TrialConfig, validate
from vk.viability.training import TEST, TRAIN, VAL, DivergedError, KernelNet, fit, kernel_metrics, split_ids


def test_split_is_by_id_seeded_disjoint_and_stable_when_the_dataset_grows():
    ids = np.arange(20000)
    s = split_ids(ids, 0, 0.1, 0.15)
    assert set(np.unique(s)) == {TRAIN, VAL, TEST}
    assert abs(np.mean(s == VAL) - 0.10) < 0.01 and abs(np.mean(s == TEST) - 0.15) < 0.01
    np.testing.assert_array_equal(split_ids(ids[:5000], 0, 0.1, 0.15), s[:5000])  # prefix: same assignment
    shuffled = np.random.default_rng(0).permutation(ids)
    np.testing.assert_array_equal(split_ids(shuffled, 0, 0.1, 0.15), s[shuffled])  # depends on the id only
    other = split_ids(ids, 1, 0.1, 0.15)
    assert np.mean(other != s) > 0.2  # another seed, another split


def test_metrics_on_hand_made_predictions():
    gamma = np.array([1.0, 2.0, 4.0, 10.0])
    phi = np.array([1.0, 2.1, 3.0, 10.5])  # +0 %, +5 %, -25 %, +5 %
    m = kernel_metrics(phi, gamma)
    assert m["n"] == 4
    assert m["mae"] == pytest.approx((0 + 0.1 + 1.0 + 0.5) / 4)
    assert m["rmse"] == pytest.approx(np.sqrt((0 + 0.01 + 1.0 + 0.25) / 4))
    assert m["rel_err_median"] == pytest.approx(0.05)
    assert m["rel_err_max"] == pytest.approx(0.25)
    # over-estimation: (1 - alpha) phi > gamma
    assert m["overest_0"] == pytest.approx(0.5)  # 2.1 > 2 and 10.5 > 10
    assert m["overest_2"] == pytest.approx(0.5)  # 0.98 * 2.1 = 2.058 > 2, 0.98 * 10.5 = 10.29 > 10
    assert m["overest_5"] == pytest.approx(0.0)  # 0.95 * 2.1 = 1.995 < 2, 0.95 * 10.5 = 9.975 < 10
    assert m["overest_10"] == 0.0
    ss_tot = np.sum((gamma - gamma.mean()) ** 2)
    assert m["r2"] == pytest.approx(1 - (0.01 + 1.0 + 0.25) / ss_tot)


def synthetic(n: int, seed: int):
    """A smooth positive function of 15 inputs standing in for gamma."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 15))
    gamma = np.exp(0.5 * np.sin(2 * X[:, 0]) + 0.3 * X[:, 3] * X[:, 9] - 0.2 * X[:, 12] ** 2) + 0.1
    return X, gamma


def test_fit_lowers_the_validation_loss_and_is_deterministic():
    torch.set_num_threads(1)
    X, g = synthetic(3000, 0)
    Xv, gv = synthetic(600, 1)
    trial = TrialConfig(name="t", model={"width": 32, "depth": 2}, optim={"epochs": 12, "batch_size": 128, "lr": 3e-3})
    res = fit(trial, X, g, Xv, gv)
    losses = [h["val_loss"] for h in res.history]
    assert len(losses) == 12
    assert min(losses) < 0.3 * losses[0]
    assert res.best_epoch == int(np.argmin(losses)) + 1
    phi = res.net.predict(Xv)
    assert np.mean((np.log(phi) - np.log(gv)) ** 2) == pytest.approx(min(losses), rel=1e-4)  # best weights kept
    again = fit(trial, X, g, Xv, gv)
    np.testing.assert_allclose(again.net.predict(Xv), phi, rtol=1e-6)


def test_normalisation_travels_with_the_model():
    X, g = synthetic(500, 0)
    X = X * 50 + 300  # far from unit scale
    net = KernelNet.for_data(TrialConfig(name="t").model, X, g)
    np.testing.assert_allclose(net.in_mean.numpy(), X.mean(axis=0), rtol=1e-5)
    kernel = net.to_kernel()
    np.testing.assert_allclose(kernel.in_std, X.std(axis=0), rtol=1e-5)
    assert float(net.out_shift) == pytest.approx(np.log(g).mean(), rel=1e-5)


def test_divergence_is_detected():
    X, g = synthetic(400, 0)
    trial = TrialConfig(name="boom", model={"width": 16}, optim={"epochs": 5, "lr": 1e12, "batch_size": 64})
    with pytest.raises(DivergedError, match="boom"):
        fit(trial, X, g, X[:50], g[:50])


def test_sweep_entries_merge_into_validated_trials():
    cfg = TrainConfig(
        name="s",
        dataset="quick",
        model={"width": 64},
        optim={"epochs": 3},
        trials=[{"name": "a"}, {"name": "b", "model": {"depth": 3}, "optim": {"lr": 0.01}, "seed": 4}],
    )
    a, b = cfg.trial_configs()
    assert (a.model.width, a.model.depth, a.optim.epochs, a.seed) == (64, 2, 3, 0)
    assert (b.model.width, b.model.depth, b.optim.lr, b.optim.epochs, b.seed) == (64, 3, 0.01, 3, 4)


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"trials": [{"name": "a", "model": {"widht": 3}}]}, "model.widht"),
        ({"trials": [{"name": "a", "optim": {"lr": -1.0}}]}, "optim.lr"),
        ({"trials": [{"name": "a"}, {"name": "a"}]}, "unique"),
        ({"split": {"val": 0.5, "test": 0.5}}, "val + test"),
        ({"model": {"activation": "sigmoid"}}, "model.activation"),
        ({"optim": {"epochs": "10"}}, "optim.epochs"),
    ],
)
def test_bad_training_configs_name_the_field(data, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.").replace("+", r"\+")):
        validate(TrainConfig, {"name": "s", "dataset": "quick"} | data, "test.yaml")


def test_calibration_brings_the_validation_overestimation_to_the_rate():
    torch.set_num_threads(1)
    X, g = synthetic(2000, 0)
    Xv, gv = synthetic(1000, 1)
    base = {"name": "c", "model": {"width": 16}, "optim": {"epochs": 3, "batch_size": 128}}
    raw = fit(TrialConfig.model_validate(base), X, g, Xv, gv)
    before = kernel_metrics(raw.net.predict(Xv), gv)["overest_5"]
    assert before > 0.05  # 3 epochs: far from accurate
    cal = TrialConfig.model_validate(base | {"optim": base["optim"] | {"calibrate": 0.01}})
    res = fit(cal, X, g, Xv, gv)
    assert res.calibration_shift > 0
    after = kernel_metrics(res.net.to_kernel()(Xv), gv)["overest_5"]
    assert 0.005 <= after <= 0.01
    np.testing.assert_allclose(res.net.predict(Xv), raw.net.predict(Xv) * np.exp(-res.calibration_shift), rtol=1e-5)


def test_calibration_needs_the_exp_output():
    with pytest.raises(ValueError, match="output: exp"):
        TrialConfig.model_validate({"name": "c", "model": {"output": "softplus"}, "optim": {"calibrate": 0.01}})
