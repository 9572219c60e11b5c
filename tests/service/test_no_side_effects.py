"""A command that fails on bad input writes nothing: no mlflow.db, no output folder, no config in it."""

from __future__ import annotations

import pytest

from vk.cli import main
from vk.service.models import ModelRefError, load_kernel, local_store_path, recorded_tracking_uri

BAD_MODELS = ["models:/no-such-model@champion", "models:/no-such-model/3", "runs:/0123456789abcdef", "no/such/folder"]


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    """An empty working folder, with no tracking URI from the environment."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return tmp_path


def listing(folder) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("ref", BAD_MODELS[:3])
def test_a_failed_lookup_creates_no_tracking_store(ref, cwd):
    with pytest.raises(ModelRefError, match="no MLflow store"):
        load_kernel(ref)  # the embedded default: sqlite:///<cwd>/mlflow.db
    with pytest.raises(ModelRefError, match="no MLflow store"):
        load_kernel(ref, f"sqlite:///{cwd}/elsewhere.db")
    with pytest.raises(ModelRefError, match="no MLflow store"):
        load_kernel(ref, f"file://{cwd}/mlruns")
    assert listing(cwd) == []


@pytest.mark.parametrize("ref", BAD_MODELS)
def test_kernel_info_with_a_bad_model_is_exit_2_and_writes_nothing(ref, cwd, capsys):
    assert main(["kernel", "info", "--model", ref]) == 2
    assert "model" in capsys.readouterr().err
    assert listing(cwd) == []


@pytest.mark.parametrize("command", ["run", "simulate"])
@pytest.mark.parametrize("ref", [BAD_MODELS[0], BAD_MODELS[3]])
def test_a_flight_with_a_bad_model_leaves_no_output_folder(command, ref, cwd, capsys):
    assert main([command, "--model", ref, "--out", "flight"]) == 2
    assert "model" in capsys.readouterr().err
    assert main([command, "--model", ref]) == 2  # the default folder results/<name>-<stamp> is not created either
    assert listing(cwd) == []
    (cwd / "given").mkdir()  # a folder given by the user stays empty
    assert main([command, "--model", ref, "--out", "given"]) == 2
    assert listing(cwd) == ["given"]


@pytest.mark.parametrize("ref", BAD_MODELS)
def test_an_evaluation_with_a_bad_model_writes_nothing(ref, cwd, capsys):
    for tracking in ([], ["--no-mlflow"]):
        assert main(["evaluate", "--model", ref, "--out", "ev", *tracking]) == 2
        assert "model" in capsys.readouterr().err
        assert main(["evaluate", "--model", ref, *tracking]) == 2  # nor results/eval/<name>-<hash>
    assert listing(cwd) == []


def test_an_evaluation_with_a_bad_variant_writes_nothing(cwd, capsys):
    (cwd / "plant.yaml").write_text(
        "name: e\nfamilies: [{family: clutter, count: 1}]\nvariants: [{name: a, terminal: none, plant: nope}]\n"
    )
    (cwd / "mpc.yaml").write_text(
        "name: e\nfamilies: [{family: clutter, count: 1}]\nvariants: [{name: a, terminal: none, mpc: nope}]\n"
    )
    for config in ("plant.yaml", "mpc.yaml"):
        assert main(["evaluate", "--config", config, "--out", "ev"]) == 2
        assert "nope" in capsys.readouterr().err
    assert listing(cwd) == ["mpc.yaml", "plant.yaml"]


def test_an_evaluation_into_a_folder_of_another_config_is_refused_untouched(cwd, capsys):
    (cwd / "ev").mkdir()
    (cwd / "ev" / "config.json").write_text('{"name": "other"}\n')
    assert main(["evaluate", "--out", "ev", "--terminal", "none", "--no-mlflow"]) == 1  # an existing output
    assert "another config" in capsys.readouterr().err
    assert listing(cwd) == ["ev", "ev/config.json"]
    assert (cwd / "ev" / "config.json").read_text() == '{"name": "other"}\n'


def test_local_stores_and_recorded_tracking_uris():
    assert str(local_store_path("sqlite:////data/x/mlflow.db")) == "/data/x/mlflow.db"
    assert str(local_store_path("sqlite:///mlflow.db")) == "mlflow.db"
    assert str(local_store_path("file:///data/mlruns")) == "/data/mlruns"
    assert str(local_store_path("./mlruns")) == "mlruns"
    for server in ("http://127.0.0.1:5000", "https://mlflow.example.org", "databricks", "postgresql://h/db"):
        assert local_store_path(server) is None, server
    # what a kernel records: no path of the training machine, no credentials
    assert recorded_tracking_uri("sqlite:////home/me/vk/mlflow.db") == "sqlite:///mlflow.db"
    assert recorded_tracking_uri("file:///home/me/vk/mlruns") == "mlruns"
    assert recorded_tracking_uri("http://127.0.0.1:5000") == "http://127.0.0.1:5000"
    assert recorded_tracking_uri("https://me:s3cret@mlflow.example.org/x?token=t#f") == "https://mlflow.example.org/x"
