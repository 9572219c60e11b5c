"""VBOC dataset generation on a local Ray: shards, manifest, determinism, resume, loading."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from vk.config import ConfigError, VbocDatasetConfig, load_vboc
from vk.service.datasets import INPUT_COLUMNS, SCHEMA, dataset_dir, load_dataset, read_manifest
from vk.service.generate import generate

ROOT = Path(__file__).resolve().parents[2]


def tiny(root, **kw) -> VbocDatasetConfig:
    data = {
        "name": "tiny",
        "seed": 7,
        "problems": 10,
        "shard_size": 4,
        "root": str(root),
        "workers": 2,
        "ocp": {"horizon": 8, "dt": 0.04, "substeps": 2, "jit": False},
    } | kw
    return VbocDatasetConfig.model_validate(data)


def contents(folder: Path) -> dict[str, str]:
    return {s["file"]: s["content_sha256"] for s in read_manifest(folder)["shards"]}


@pytest.fixture(scope="module")
def first(tmp_path_factory, ray_session):
    cfg = tiny(tmp_path_factory.mktemp("a"))
    messages = []
    manifest = generate(cfg, progress=messages.append)
    return cfg, manifest, messages


def test_generation_writes_shards_and_manifest(first):
    cfg, manifest, messages = first
    folder = dataset_dir(cfg)
    assert folder.name.startswith("tiny-") and manifest["complete"]
    assert sorted(p.name for p in folder.glob("shard-*.parquet")) == [f"shard-0000{i}.parquet" for i in range(3)]
    assert [s["rows"] for s in manifest["shards"]] == [4, 4, 2]
    t = manifest["totals"]
    assert t["problems"] == 10 and t["labelled"] + t["failed"] == 10 and t["success_rate"] > 0.5
    assert manifest["horizon"] == 8 and manifest["dt"] == 0.04 and manifest["seed"] == 7
    assert manifest["code_version"].startswith("0.1.0")
    assert any("OCP/s" in m and "ETA" in m for m in messages)
    assert (folder / "report.png").read_bytes()[:4] == b"\x89PNG"
    table = pq.read_table(folder / "shard-00000.parquet")
    assert table.schema.remove_metadata().equals(SCHEMA.remove_metadata())
    assert "units" in json.loads(json.dumps({k.decode(): v.decode() for k, v in table.schema.metadata.items()}))
    df = table.to_pandas()
    assert df["problem_id"].tolist() == [0, 1, 2, 3]
    assert set(df["provenance"]) == {"ocp"}
    assert (df.loc[df.success, "gamma"] > 0).all() and df.loc[~df.success, "gamma"].isna().all()


def test_same_seed_same_dataset_and_resume(first, tmp_path):
    cfg, _, _ = first
    again = tiny(tmp_path)
    generate(again, progress=lambda m: None)
    assert contents(dataset_dir(again)) == contents(dataset_dir(cfg))

    folder = dataset_dir(again)
    before = contents(folder)
    (folder / "shard-00001.parquet").unlink()
    (folder / "shard-00002.parquet").write_bytes(b"not parquet")
    messages = []
    resumed = generate(again, progress=messages.append)
    assert any("shard 2: corrupt" in m for m in messages)
    assert resumed["throughput"]["run_problems"] == 6  # only the two broken shards were solved again
    assert contents(folder) == before
    # A complete dataset is not solved again.
    assert generate(again, progress=lambda m: None)["throughput"]["run_problems"] == 0


def test_a_killed_worker_is_replaced_and_nothing_is_lost(first, tmp_path):
    cfg, _, _ = first

    def kill_at_shard_1_once(index: int, out_dir: Path) -> None:  # runs in the worker
        marker = out_dir / f".killed-{index}"
        if index == 1 and not marker.exists():
            marker.touch()
            os._exit(1)

    killed = tiny(tmp_path)
    messages = []
    manifest = generate(killed, progress=messages.append, before_shard=kill_at_shard_1_once)
    assert any("worker died" in m for m in messages)
    assert manifest["complete"] and contents(dataset_dir(killed)) == contents(dataset_dir(cfg))


def test_loader_returns_labels_and_checks_checksums(first, tmp_path):
    cfg, manifest, _ = first
    df = load_dataset(dataset_dir(cfg))
    assert len(df) == manifest["totals"]["labelled"] and df["success"].all()
    assert list(df.columns[2:17]) == INPUT_COLUMNS
    assert np.allclose(np.linalg.norm(df[[f"d_{i}" for i in range(6)]].to_numpy(), axis=1), 1.0)
    assert len(load_dataset(dataset_dir(cfg), labelled_only=False)) == 10
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in dataset_dir(cfg).iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    table = pq.read_table(copy / "shard-00000.parquet")
    pq.write_table(table.slice(0, 3), copy / "shard-00000.parquet")
    with pytest.raises(ValueError, match="checksum"):
        load_dataset(copy)


def test_another_config_never_overwrites_a_folder(first):
    cfg, _, _ = first
    folder = dataset_dir(cfg)
    stored = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(stored | {"seed": 99}))
    try:
        with pytest.raises(FileExistsError, match="another config"):  # exit 1, as every existing output
            generate(cfg, progress=lambda m: None)
    finally:
        (folder / "config.json").write_text(json.dumps(stored))


@pytest.mark.parametrize(
    ("update", "field"),
    [
        ({"ocp": {"horizon": -3}}, "ocp.horizon"),
        ({"ocp": {"dt": 0}}, "ocp.dt"),
        ({"sampling": {"b_max": 0.4}}, "sampling.b_max"),
        ({"shard_size": 0}, "shard_size"),
        ({"name": "a/b"}, "name"),
        ({"ocp": {"solver": "magic"}}, "ocp.solver"),
    ],
)
def test_bad_vboc_config_is_rejected_with_the_field(tmp_path, update, field):
    base = {"name": "x", "problems": 10}
    path = tmp_path / "v.yaml"
    path.write_text(json.dumps(base | update))
    with pytest.raises(ConfigError) as info:
        load_vboc(path)
    assert any(field in p or field in reason for p, reason in info.value.errors), info.value.errors


def test_presets_load():
    quick, paper = load_vboc("quick"), load_vboc("paper")
    assert quick.ocp == paper.ocp and quick.ocp.horizon == 25 and quick.ocp.dt == 0.04
    assert paper.problems >= 200_000 and quick.problems <= 5000


def test_job_entrypoint_and_cli_against_the_running_cluster(first, tmp_path):
    import ray

    cfg_path = tmp_path / "v.yaml"
    cfg_path.write_text(json.dumps(tiny(tmp_path / "data").model_dump(mode="json") | {"problems": 4}))
    env = os.environ | {"RAY_ADDRESS": ray.get_runtime_context().gcs_address}
    res = subprocess.run(
        [sys.executable, str(ROOT / "jobs" / "generate.py"), "--config", str(cfg_path), "--json"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout[res.stdout.index("{") :])
    assert out["totals"]["problems"] == 4 and out["horizon"] == 8


@pytest.mark.slow
def test_killing_the_whole_job_and_rerunning_gives_the_same_dataset(ray_session, tmp_path):
    import signal
    import time

    base = {"problems": 24, "shard_size": 1, "ocp": {"horizon": 25, "dt": 0.04, "substeps": 2, "jit": False}}
    cfg_path = tmp_path / "k.yaml"
    killed_cfg = tiny(tmp_path / "killed", **base)
    cfg_path.write_text(json.dumps(killed_cfg.model_dump(mode="json")))
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "jobs" / "generate.py"), "--config", str(cfg_path)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    folder = dataset_dir(killed_cfg)
    deadline = time.time() + 240
    while len(list(folder.glob("shard-*.parquet"))) < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    written = len(list(folder.glob("shard-*.parquet")))
    assert 3 <= written < 24, f"the job was not interrupted mid-way ({written} shards)"
    assert not read_manifest(folder)["complete"]

    messages = []
    resumed = generate(killed_cfg, progress=messages.append)
    assert resumed["complete"] and resumed["throughput"]["run_problems"] < 24
    reference = tiny(tmp_path / "reference", **base)
    generate(reference, progress=lambda m: None)
    assert contents(folder) == contents(dataset_dir(reference))
    assert not list(folder.glob(".shard-*.tmp"))
