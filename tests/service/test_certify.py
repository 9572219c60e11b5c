"""`vk kernel certify` and the counterexample datasets (`vk generate --from-certify`) on a local Ray."""

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from test_falsesafe import evaluation, steps_frame  # noqa: F401  (the synthetic evaluation folder)

from vk.cli import main
from vk.config import VbocDatasetConfig
from vk.service.certification import certify, certify_metrics
from vk.service.datasets import SourceError, load_dataset, read_manifest
from vk.service.generate import generate
from vk.service.models import load_kernel
from vk.service.sweeps import load_training_data
from vk.viability.certify import clearance
from vk.viability.vboc import INPUT_COLUMNS

OCP = {"horizon": 8, "dt": 0.04, "substeps": 2, "jit": False}


def test_metrics_count_the_false_safe_problems_with_a_wilson_interval():
    phi = np.array([1.0, 2.0, 3.0, 1.0, 5.0])
    gamma = np.array([1.1, 1.9, 2.0, np.nan, 5.0])
    near = np.array([True, True, False, False, False])
    m = certify_metrics(phi, gamma, near, (0.0, 0.05))
    a = m["all"]
    assert (a["problems"], a["solved"], a["failed"]) == (5, 4, 1)
    assert a["falsesafe_0_count"] == 2 and a["falsesafe_0"] == pytest.approx(0.5)  # 2.0 > 1.9, 3.0 > 2.0
    assert a["falsesafe_5_count"] == 1  # 0.95 * 2.0 = 1.9 is not above 1.9
    assert a["falsesafe_0_ci_lo"] < 0.5 < a["falsesafe_0_ci_hi"]
    assert m["near_wall"]["solved"] == 2 and m["near_wall"]["falsesafe_0_count"] == 1
    rel = np.abs(np.array([*phi[:3].tolist(), 5.0]) - np.array([1.1, 1.9, 2.0, 5.0])) / np.array([1.1, 1.9, 2.0, 5.0])
    assert a["rel_err_median"] == pytest.approx(np.median(rel))


@pytest.fixture(scope="module")
def certified(small_dataset, tmp_path_factory, ray_session):
    out = tmp_path_factory.mktemp("certify") / "run"
    return certify("shipped", out, dataset=small_dataset, alphas=(0.0, 0.05), progress=lambda _: None), out


def test_certify_on_a_dataset_counts_what_the_kernel_over_estimates(certified, small_dataset):
    result, out = certified
    df = load_dataset(small_dataset, labelled_only=False)
    kernel = load_kernel("shipped")
    phi = kernel(df[INPUT_COLUMNS].to_numpy())
    gamma = np.where(df["success"], df["gamma"], np.nan)
    ok = np.isfinite(gamma)
    expected = int(np.sum(phi[ok] > gamma[ok]))
    m = result["metrics"]["all"]
    assert m["solved"] == int(ok.sum()) and m["falsesafe_0_count"] == expected
    assert m["falsesafe_5_count"] == int(np.sum(0.95 * phi[ok] > gamma[ok]))
    near = clearance(df[INPUT_COLUMNS].to_numpy()[:, 9:15], 0.557) < 0.1
    assert result["metrics"]["near_wall"]["problems"] == int(near.sum())
    bad = pd.read_parquet(out / "counterexamples.parquet")
    assert len(bad) == expected == result["counterexamples"]
    assert set(INPUT_COLUMNS) <= set(bad.columns) and bool((bad["phi"] > bad["gamma"]).all())
    saved = json.loads((out / "certify.json").read_text())
    assert saved["metrics"]["all"]["falsesafe_0_count"] == expected and saved["ocp"]["horizon"] == 8
    assert "false-safe @ alpha = 0.05" in (out / "certify.md").read_text()
    assert any("M = 8" in n for n in saved["notes"])  # the shipped kernel's labels are M = 25


def test_certify_refuses_a_folder_of_another_run(certified, small_dataset):
    _, out = certified
    with pytest.raises(FileExistsError, match="another certify run"):
        certify("shipped", out, dataset=small_dataset, alphas=(0.0, 0.1), progress=lambda _: None)
    # the same run again: its own folder, the same result
    again = certify("shipped", out, dataset=small_dataset, alphas=(0.0, 0.05), progress=lambda _: None)
    assert again["counterexamples"] == certified[0]["counterexamples"]


def test_a_fresh_test_set_is_generated_from_a_preset_with_a_new_seed_and_near_walls(tmp_path, ray_session):
    file = tmp_path / "fresh.yaml"
    cfg = {"name": "fresh", "seed": 1, "problems": 30, "shard_size": 15, "root": str(tmp_path / "data"),
           "workers": 2, "ocp": OCP}  # fmt: skip
    file.write_text(yaml.safe_dump(cfg))
    res = certify("shipped", tmp_path / "c", dataset=str(file), seed=99, near_wall_share=1.0, progress=lambda _: None)
    assert res["dataset"]["seed"] == 99 and res["metrics"]["all"]["problems"] == 30
    assert res["metrics"]["near_wall"]["problems"] == 30  # every problem moved next to a wall
    df = load_dataset(next((tmp_path / "data").glob("fresh-*")), labelled_only=False)
    assert set(df["provenance"]) == {"near_wall"}


@pytest.fixture(scope="module")
def counterexamples(certified, small_dataset, ray_session):
    _, out = certified
    base = VbocDatasetConfig.model_validate(read_manifest(small_dataset)["config"])
    data = base.model_dump(mode="json") | {
        "name": "small-cex",
        "problems": 1,
        "source": {"certify": str(out), "boundary": 6, "near_walls": 4, "model": "shipped"},
    }
    return generate(VbocDatasetConfig.model_validate(data), progress=lambda _: None), out, base


def test_a_counterexample_dataset_holds_the_counterexamples_and_records_its_source(counterexamples):
    manifest, out, _ = counterexamples
    bad = pd.read_parquet(out / "counterexamples.parquet")
    df = load_dataset(manifest["path"], labelled_only=False)
    n = len(bad)
    assert len(df) == n + 10 and manifest["totals"]["problems"] == n + 10
    assert (df["provenance"].iloc[:n] == "counterexample").all()
    assert list(df["provenance"].iloc[n:]) == ["boundary"] * 6 + ["near_wall"] * 4
    np.testing.assert_allclose(df[INPUT_COLUMNS].iloc[:n].to_numpy(), bad[INPUT_COLUMNS].to_numpy())
    src = manifest["source"]
    assert src["model"]["ref"] == "shipped" and src["counterexamples"] == n and src["certify"] == out.name
    assert clearance(df[INPUT_COLUMNS].iloc[n + 6 :].to_numpy()[:, 9:15], 0.557).max() < 0.1


def test_a_counterexample_dataset_resumes_and_refuses_another_ocp_or_model(counterexamples):
    manifest, out, base = counterexamples
    data = base.model_dump(mode="json") | {"name": "small-cex", "problems": 1,
                                           "source": {"certify": str(out), "boundary": 6, "near_walls": 4}}  # fmt: skip
    logs = []
    again = generate(VbocDatasetConfig.model_validate(data), progress=logs.append)
    assert again["path"] == manifest["path"] and any("0 to solve" in m for m in logs)
    other = data | {"ocp": OCP | {"horizon": 9}}
    with pytest.raises(SourceError, match="another OCP"):
        generate(VbocDatasetConfig.model_validate(other), progress=lambda _: None)
    with pytest.raises(SourceError, match=r"source\.model"):
        generate(VbocDatasetConfig.model_validate(data | {"source": data["source"] | {"model": "runs:/x"}}))


def test_training_on_the_union_adds_the_counterexamples_to_the_training_split_only(counterexamples, small_dataset):
    from vk.config import KernelSplitConfig

    manifest, _, _ = counterexamples
    split = KernelSplitConfig()
    alone, _ = load_training_data(small_dataset, split)
    union, info = load_training_data([small_dataset, manifest["path"]], split)
    extra = manifest["totals"]["labelled"]
    assert len(union["train"][1]) == len(alone["train"][1]) + extra
    for name in ("val", "test"):
        np.testing.assert_array_equal(union[name][0], alone[name][0])
    assert [p["name"] for p in info.parts] == ["small", "small-cex"] and info.labelled == sum(
        p["labelled"] for p in info.parts
    )


def code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        return exc.code


def test_cli_certify_and_generate_refuse_bad_input(tmp_path, capsys, small_dataset):
    assert code(["kernel", "certify", "shipped", "--dataset", small_dataset, "--out", str(tmp_path / "a"),
                 "--alphas", "0,1.5"]) == 2  # fmt: skip
    assert "--alphas" in capsys.readouterr().err
    assert code(["kernel", "certify", "shipped", "--dataset", small_dataset, "--out", str(tmp_path / "b"),
                 "--seed", "3"]) == 2  # fmt: skip
    assert "--dataset" in capsys.readouterr().err
    (tmp_path / "notcert").mkdir()
    assert code(["generate", "--config", "quick", "--from-certify", str(tmp_path / "notcert"),
                 "--root", str(tmp_path / "d")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "--from-certify" in err and "not a certify run" in err
    assert code(["generate", "--config", "quick", "--boundary", "5", "--root", str(tmp_path / "d")]) == 2
    assert "only with --from-certify" in capsys.readouterr().err


@pytest.mark.slow
def test_certify_on_episodes_re_solves_the_kernel_viable_visited_states(evaluation, tmp_path, ray_session):  # noqa: F811
    folder, vboc = evaluation
    res = certify("shipped", tmp_path / "ep", episodes=folder, problems=5, seed=0, vboc=vboc,
                  progress=lambda _: None)  # fmt: skip
    rows = pd.read_parquet(tmp_path / "ep" / "falsesafe" / "falsesafe.parquet")
    assert len(rows) == 10 and set(rows["model"]) == {"nominal"}  # 5 states per cell, the nominal model
    gamma = np.where(rows["verdict"] == "failed", np.nan, rows["gamma"])
    phi = load_kernel("shipped")(rows[INPUT_COLUMNS].to_numpy())
    ok = np.isfinite(gamma)
    assert res["metrics"]["all"]["solved"] == int(ok.sum())
    assert res["metrics"]["all"]["falsesafe_0_count"] == int(np.sum(phi[ok] > gamma[ok]))
    assert res["episodes"]["states"] == 10 and res["ocp"]["horizon"] == 8


def test_certifications_on_two_sets_keep_their_numbers_apart_on_the_version(tmp_path):
    """A version certified on a probe set and then on the gate's test set keeps both sets' metrics and tags
    (one set's numbers once overwrote the other's under the same keys)."""
    from mlflow.tracking import MlflowClient

    from vk.service.certification import COUNTEREXAMPLES, _log_to_mlflow, metric_label

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    exp = client.create_experiment("k", artifact_location=(tmp_path / "art").as_uri())
    run = client.create_run(exp)
    client.create_registered_model("vk-kernel")
    version = client.create_model_version("vk-kernel", (tmp_path / "art").as_uri(), run.info.run_id)
    near = np.array([True, False, False, True])
    gamma = np.array([1.0, 2.0, 3.0, 4.0])
    for label, phi in (("paper-probe-4cead8eb53cf", gamma * 1.1), ("gate", gamma * 0.9)):
        out = tmp_path / label
        out.mkdir()
        for name in ("certify.json", "certify.md", COUNTEREXAMPLES):
            (out / name).write_text("x")
        metrics = certify_metrics(phi, gamma, near, (0.0, 0.05))
        result = {"metrics": metrics, "alphas": [0.0, 0.05], "counterexamples": 1, "near_wall_gap": 0.1}
        _log_to_mlflow(version, uri, result, out, label)
    tags = client.get_model_version("vk-kernel", version.version).tags
    assert tags["certify.last"] == "gate"
    assert tags["certify.paper-probe-4cead8eb53cf.all.falsesafe_0"] == "1"  # 1.1 gamma: every problem
    assert tags["certify.gate.all.falsesafe_0"] == "0"
    logged = client.get_run(run.info.run_id).data.metrics
    assert logged["certify_paper-probe-4cead8eb53cf_all_falsesafe_0"] == 1.0
    assert logged["certify_gate_all_falsesafe_0"] == 0.0 and "certify_all_falsesafe_0" not in logged
    assert metric_label("episodes-my eval/1") == "episodes-my_eval_1"
