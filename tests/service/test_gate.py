"""The promotion gate: a sweep's champion becomes @champion only if it passes; the reason is tagged."""

import pytest
from mlflow.tracking import MlflowClient
from pydantic import ValidationError

from vk.cli import main
from vk.config import TrainConfig, load_train
from vk.service.sweeps import gate_checks, run_sweep


def config(dataset, uri, gate) -> TrainConfig:
    return TrainConfig.model_validate(
        {
            "name": "g",
            "dataset": str(dataset),
            "model": {"width": 16, "depth": 1},
            "optim": {"epochs": 3, "batch_size": 32},
            "slice_points": 0,
            "selection": {"max_overestimation": 1.0},
            "gate": gate,
            "mlflow": {"tracking_uri": uri, "experiment": "test-gate"},
        }
    )


def test_gate_checks_compare_each_set_threshold():
    cfg = config("x", "sqlite:///x.db", {"alpha": 0.05, "max_heldout_overestimation": 0.1, "max_median_rel_error": 0.2,
                                         "max_falsesafe": 0.01, "certify": "quick-test"})  # fmt: skip
    certified = {"all": {"rel_err_median": 0.15, "falsesafe_5": 0.02}}
    checks = {c["name"]: c for c in gate_checks(cfg, {"overest_5": 0.05, "rel_err_median": 0.5}, certified)}
    assert checks["heldout_overestimation"]["passed"] and checks["median_rel_error"]["passed"]
    assert checks["median_rel_error"]["value"] == 0.15  # the certify run's, not the test split's
    assert not checks["falsesafe"]["passed"] and checks["falsesafe"]["value"] == 0.02
    none = {c["name"]: c for c in gate_checks(cfg, {"overest_5": 0.05, "rel_err_median": 0.5}, None)}
    assert not none["falsesafe"]["passed"]  # no certify result: not passed
    assert not none["median_rel_error"]["passed"]  # the test split's 0.5 > 0.2


def test_a_model_that_fails_the_gate_is_registered_not_promoted_and_the_reason_is_tagged(small_dataset, tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    failing = config(small_dataset, uri, {"max_median_rel_error": 0.0, "max_heldout_overestimation": 1.0})
    res = run_sweep(failing, log=lambda _: None)
    client = MlflowClient(tracking_uri=uri)
    v = client.get_model_version("vk-kernel", res.champion["version"])
    assert res.champion["alias"] is None and v.tags["gate.passed"] == "false"
    assert "median_rel_error" in v.tags["gate.reason"] and v.tags["gate.median_rel_error.threshold"] == "0"
    assert float(v.tags["gate.median_rel_error.value"]) == pytest.approx(res.champion["test"]["rel_err_median"], 1e-5)
    assert v.tags["gate.heldout_overestimation.passed"] == "true"
    assert not client.get_registered_model("vk-kernel").aliases  # nothing is @champion
    passing = config(small_dataset, uri, {"max_median_rel_error": 10.0, "max_heldout_overestimation": 1.0})
    res2 = run_sweep(passing, log=lambda _: None)  # the same trials (resumed): the same version, now gated to pass
    assert res2.champion["alias"] == "champion"
    v2 = client.get_model_version_by_alias("vk-kernel", "champion")
    assert v2.tags["gate.passed"] == "true" and v2.tags["gate.reason"] == "all checks passed"


def test_gate_thresholds_out_of_range_are_refused_naming_the_field(tmp_path, monkeypatch, capsys):
    with pytest.raises(ValidationError, match="max_falsesafe"):
        TrainConfig.model_validate(load_train("quick").model_dump() | {"gate": {"max_falsesafe": 1.5}})
    assert main(["train", "--config", "quick", "--set", "gate.max_falsesafe=1.5"]) == 2
    assert "gate.max_falsesafe" in capsys.readouterr().err
