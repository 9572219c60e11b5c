"""The shipped kernel and `vk kernel predict/info` without a model reference."""

import json

import numpy as np
import pandas as pd
import pytest

from vk.cli import main
from vk.service.models import SHIPPED, load_kernel
from vk.viability.vboc import INPUT_COLUMNS


def test_the_shipped_kernel_loads_and_describes_its_training(capsys):
    kernel = load_kernel()
    assert (SHIPPED / "kernel.json").is_file()
    assert kernel.arch.width == 512 and kernel.arch.depth == 2 and kernel.arch.activation == "gelu"
    assert kernel.horizon == 25 and kernel.dt == 0.04
    assert main(["kernel", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["model"] == "shipped" and info["horizon"] == 25 and info["dt"] == 0.04
    test = info["metrics"]["test"]
    assert test["n"] > 10000 and 0 <= test["overest_5"] <= test["overest_0"] <= 1
    assert main(["kernel", "info"]) == 0
    assert "over-estimation" in capsys.readouterr().out


def test_the_shipped_kernel_is_a_viability_kernel_not_noise():
    """Physical sanity: more room ahead allows more speed; moving into a face at the eroded wall allows little."""
    kernel = load_kernel()
    r = 0.557
    d = np.array([1.0, 0, 0, 0, 0, 0])
    near = np.concatenate([np.zeros(3), d, [-2.0, r + 0.05, -2.0, 2.0, -2.0, 2.0]])
    far = np.concatenate([np.zeros(3), d, [-2.0, 2.0, -2.0, 2.0, -2.0, 2.0]])
    away = np.concatenate([np.zeros(3), -d, [-2.0, r + 0.05, -2.0, 2.0, -2.0, 2.0]])
    assert kernel(near) < 0.5 * kernel(far)
    assert kernel(away) > 2 * kernel(near)


def test_predict_adds_phi_to_any_parquet_with_the_input_columns(tmp_path, capsys):
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (50, 15))
    df = pd.DataFrame(X, columns=INPUT_COLUMNS)
    df["note"] = "kept"
    df.to_parquet(tmp_path / "in.parquet")
    assert (
        main(["kernel", "predict", "--input", str(tmp_path / "in.parquet"), "--output", str(tmp_path / "out.parquet")])
        == 0
    )
    out = pd.read_parquet(tmp_path / "out.parquet")
    assert list(out.columns) == [*INPUT_COLUMNS, "note", "phi"]
    unit = X.copy()
    unit[:, 3:9] /= np.linalg.norm(unit[:, 3:9], axis=1, keepdims=True)  # d is normalised, as in `vk vboc solve`
    np.testing.assert_allclose(out["phi"], load_kernel()(unit))
    np.testing.assert_array_equal(out[INPUT_COLUMNS].to_numpy(), X)  # the input columns are kept as given
    assert json.loads(capsys.readouterr().out)["rows"] == 50
    # never overwrites: exit code 1, as for every existing output; bad input is exit code 2 with the reason
    assert (
        main(["kernel", "predict", "--input", str(tmp_path / "in.parquet"), "--output", str(tmp_path / "out.parquet")])
        == 1
    )
    assert "never overwritten" in capsys.readouterr().err
    df.drop(columns=["d_3"]).to_parquet(tmp_path / "bad.parquet")
    assert (
        main(["kernel", "predict", "--input", str(tmp_path / "bad.parquet"), "--output", str(tmp_path / "o2.parquet")])
        == 2
    )
    assert "d_3" in capsys.readouterr().err
    df.assign(b_0=np.nan).to_parquet(tmp_path / "nan.parquet")
    assert (
        main(["kernel", "predict", "--input", str(tmp_path / "nan.parquet"), "--output", str(tmp_path / "o3.parquet")])
        == 2
    )
    assert "non-finite" in capsys.readouterr().err
    (tmp_path / "junk.parquet").write_text("not parquet")
    assert (
        main(["kernel", "predict", "--input", str(tmp_path / "junk.parquet"), "--output", str(tmp_path / "o4.parquet")])
        == 2
    )
    assert not (tmp_path / "o2.parquet").exists() and not (tmp_path / "o3.parquet").exists()


@pytest.mark.parametrize("ref", ["no/such/folder", "runs:/", "models:/vk-kernel"])
def test_bad_model_references_are_usage_errors(ref, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["kernel", "info", "--model", ref, "--tracking-uri", f"sqlite:///{tmp_path}/m.db"]) == 2
    assert "model" in capsys.readouterr().err


def test_predict_does_not_depend_on_the_length_of_d(tmp_path, capsys):
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (20, 15))
    scaled = X.copy()
    scaled[:, 3:9] *= rng.uniform(0.1, 10, (20, 1))
    for name, data in (("unit", X), ("scaled", scaled)):
        pd.DataFrame(data, columns=INPUT_COLUMNS).to_parquet(tmp_path / f"{name}.parquet")
        assert main(["kernel", "predict", "--input", str(tmp_path / f"{name}.parquet"),
                     "--out", str(tmp_path / f"{name}-phi.parquet")]) == 0  # fmt: skip
    a, b = (pd.read_parquet(tmp_path / f"{n}-phi.parquet")["phi"] for n in ("unit", "scaled"))
    np.testing.assert_allclose(a, b, rtol=1e-9)
    capsys.readouterr()
    zero = X.copy()
    zero[3, 3:9] = 0
    pd.DataFrame(zero, columns=INPUT_COLUMNS).to_parquet(tmp_path / "zero.parquet")
    args = ["kernel", "predict", "--input", str(tmp_path / "zero.parquet"), "--out", str(tmp_path / "z.parquet")]
    assert main(args) == 2
    assert "d = 0" in capsys.readouterr().err and not (tmp_path / "z.parquet").exists()
