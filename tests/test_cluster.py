"""The scale-out topology with real processes: a Ray head and a second Ray node from ``ray start``,
an MLflow server on loopback (SQLite store, proxied artifacts), and the three jobs submitted with
``ray job submit``. Also: a worker node killed mid-job loses no data, a stopped job resumes when
resubmitted, and an unreachable tracking server fails a job in seconds.

Every process started here is stopped again (process groups), also when a test fails.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pandas as pd
import pytest

pytestmark = [pytest.mark.cluster, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
RAY = str(BIN / "ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_BANDS = itertools.count(random.randrange(45))  # worker-port bands of 200 in 20000-28999, below the ephemeral range


def node_ports() -> list[str]:
    """Every port a Ray node opens, free ones: two nodes on one machine must not share any."""
    band = 20000 + 200 * (next(_BANDS) % 45)
    return [
        f"--node-manager-port={free_port()}",
        f"--object-manager-port={free_port()}",
        f"--dashboard-agent-listen-port={free_port()}",
        f"--dashboard-agent-grpc-port={free_port()}",
        f"--metrics-export-port={free_port()}",
        f"--runtime-env-agent-port={free_port()}",
        f"--min-worker-port={band}",
        f"--max-worker-port={band + 199}",
    ]


def descendants(root: int) -> list[tuple[int, str]]:
    """(pid, command name) of every process below ``root``, from /proc."""
    children: dict[int, list[tuple[int, str]]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        name = text[text.index("(") + 1 : text.rindex(")")]
        ppid = int(text[text.rindex(")") + 2 :].split()[1])
        children.setdefault(ppid, []).append((int(stat.parent.name), name))
    found, todo = [], [root]
    while todo:
        for pid, name in children.get(todo.pop(), []):
            found.append((pid, name))
            todo.append(pid)
    return found


class Cluster:
    """A two-node Ray cluster and an MLflow server on this machine, as real processes."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.gcs, self.dash, self.mlflow_port = free_port(), free_port(), free_port()
        self.procs: dict[str, subprocess.Popen] = {}
        env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "MLFLOW_TRACKING_URI")}
        env |= {
            "RAY_USAGE_STATS_ENABLED": "0",
            "PATH": f"{BIN}{os.pathsep}{env.get('PATH', '')}",  # the job's `python`: this venv
            # notice a lost node in ~3 s instead of ~30 s (the GCS health check of raylets)
            "RAY_health_check_period_ms": "1000",
            "RAY_health_check_timeout_ms": "1000",
            "RAY_health_check_failure_threshold": "3",
        }
        self.env = env
        self.tracking_uri = f"http://127.0.0.1:{self.mlflow_port}"
        self.address = f"http://127.0.0.1:{self.dash}"

    def _spawn(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = (self.tmp / f"{name}.log").open("a")
        proc = subprocess.Popen(
            cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=self.tmp
        )
        self.procs[name] = proc
        return proc

    def start(self) -> None:
        common = ["--block", "--num-cpus=1", "--object-store-memory=200000000", "--disable-usage-stats"]
        self._spawn(
            "head",
            [RAY, "start", "--head", f"--port={self.gcs}", f"--dashboard-port={self.dash}",
             "--dashboard-host=127.0.0.1", f"--ray-client-server-port={free_port()}", *node_ports(), *common],
        )  # fmt: skip
        self._spawn(
            "mlflow",
            [str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port", str(self.mlflow_port),
             "--backend-store-uri", f"sqlite:///{self.tmp / 'mlflow.db'}",
             "--artifacts-destination", str(self.tmp / "mlartifacts"), "--workers", "1"],
        )  # fmt: skip
        self.wait_for(lambda: len(self.alive_nodes()) == 1, 90, "the Ray head")
        self.start_worker()
        self.wait_for(self._mlflow_healthy, 90, "the MLflow server")

    def start_worker(self) -> None:
        self._spawn("worker", [RAY, "start", f"--address=127.0.0.1:{self.gcs}", *node_ports(),
                               "--block", "--num-cpus=1", "--object-store-memory=200000000"])  # fmt: skip
        self.wait_for(lambda: len(self.alive_nodes()) == 2, 90, "the second Ray node")

    def ensure_worker(self) -> None:
        """A live second node (a new one after a kill)."""
        if self.procs["worker"].poll() is not None or len(self.alive_nodes()) < 2:
            self._kill("worker")
            del self.procs["worker"]
            self.start_worker()

    def _mlflow_healthy(self) -> bool:
        try:
            with urllib.request.urlopen(f"{self.tracking_uri}/health", timeout=2) as r:
                return r.status == 200
        except OSError:
            return False

    def wait_for(self, cond, timeout: float, what: str) -> None:
        deadline = time.time() + timeout
        while not cond():
            for name, p in self.procs.items():
                if p.poll() is not None:
                    log = (self.tmp / f"{name}.log").read_text()[-3000:]
                    raise RuntimeError(f"{name} exited ({p.returncode}) while waiting for {what}:\n{log}")
            if time.time() > deadline:
                raise TimeoutError(f"{what} not up after {timeout} s")
            time.sleep(1)

    def nodes(self) -> list[dict]:
        res = subprocess.run(
            [RAY, "list", "nodes", f"--address={self.address}", "--format=json", "--detail"],
            env=self.env, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        if res.returncode != 0:
            return []
        try:
            return json.loads(res.stdout)
        except json.JSONDecodeError:
            return []

    def alive_nodes(self) -> dict[str, bool]:
        """node id -> is head, of the nodes alive now."""
        return {n["node_id"]: bool(n["is_head_node"]) for n in self.nodes() if n["state"] == "ALIVE"}

    def kill_worker_raylet(self) -> int:
        """SIGKILL the second node's raylet (its workers die with it); returns the raylet's pid."""
        raylet = next(pid for pid, name in descendants(self.procs["worker"].pid) if name == "raylet")
        os.kill(raylet, signal.SIGKILL)
        return raylet

    def submit(self, *args: str, env_vars: dict | None = None, wait: bool = True, sid: str | None = None, timeout=600):
        """``ray job submit`` of ``python jobs/<args>`` with this repo as working dir."""
        cmd = [RAY, "job", "submit", f"--address={self.address}", f"--working-dir={ROOT}"]
        if sid:
            cmd.append(f"--submission-id={sid}")
        if env_vars:
            cmd.append(f"--runtime-env-json={json.dumps({'env_vars': env_vars})}")
        cmd += ["--", "python", *args]
        if not wait:
            return subprocess.Popen(cmd, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        return subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=timeout)

    def job_status(self, sid: str) -> str:
        res = subprocess.run(
            [RAY, "job", "status", f"--address={self.address}", sid],
            env=self.env, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        return res.stdout + res.stderr

    def _kill(self, name: str) -> None:
        """SIGTERM (``ray start --block`` then stops its node's processes), SIGKILL after 10 s; then SIGKILL
        whatever is left of the process group and below it."""
        proc = self.procs.get(name)
        if proc is None:
            return
        below = [pid for pid, _ in descendants(proc.pid)]
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            pass
        for kill in (
            lambda: os.killpg(proc.pid, signal.SIGKILL),
            *(lambda p=p: os.kill(p, signal.SIGKILL) for p in below),
        ):
            try:
                kill()
            except ProcessLookupError:
                pass
        proc.wait(timeout=30)

    def stop(self) -> None:
        for name in ("worker", "head", "mlflow"):
            self._kill(name)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    try:
        c.start()
        yield c
    finally:
        c.stop()


def log_of(res) -> str:
    text = res.stdout + (res.stderr or "") if hasattr(res, "stderr") else res
    return "\n".join(line for line in text.splitlines() if " INFO " not in line)[-4000:]


def write(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data))
    return path


def vboc_config(tmp: Path, name: str, problems: int, shard: int = 10) -> Path:
    return write(
        tmp / f"{name}-vboc.json",
        {"name": name, "problems": problems, "shard_size": shard, "workers": 2, "root": str(tmp / "data"),
         "ocp": {"horizon": 8, "jit": False}},
    )  # fmt: skip


def eval_config(tmp: Path, name: str, families: list[dict], variants: list[dict], uri: str, **extra) -> Path:
    return write(
        tmp / f"{name}-eval.json",
        {"name": name, "seed": 1, "families": families, "variants": variants, "duration": 1.0, "workers": 2,
         "root": str(tmp / "eval"), "mlflow": {"tracking_uri": uri, "experiment": "vk-eval-cluster"}, **extra},
    )  # fmt: skip


def only_dir(pattern: Path) -> Path:
    found = sorted(pattern.parent.glob(pattern.name))
    assert len(found) == 1, found
    return found[0]


def test_the_three_jobs_run_on_both_nodes_and_track_to_the_mlflow_server(cluster, tmp_path):
    from mlflow.tracking import MlflowClient

    nodes = cluster.alive_nodes()
    assert len(nodes) == 2 and sorted(nodes.values()) == [False, True]

    # 1. the dataset: shards solved by actors on both nodes
    res = cluster.submit("jobs/generate.py", "--config", str(vboc_config(tmp_path, "two", 200)), "--json")
    assert res.returncode == 0, log_of(res)
    folder = only_dir(tmp_path / "data" / "two-*")
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["complete"] and manifest["totals"]["problems"] == 200
    assert [s["index"] for s in manifest["shards"]] == list(range(20))
    assert set(manifest["run_nodes"]) == set(nodes)
    assert {s["node"] for s in manifest["shards"]} == set(nodes)

    # 2. the training sweep: two trials (one per node), tracked on the server, champion registered
    train = write(
        tmp_path / "train.json",
        {"name": "two", "dataset": str(folder), "model": {"width": 16}, "optim": {"epochs": 3},
         "trials": [{"name": "a"}, {"name": "b", "model": {"width": 8}}], "slice_points": 0,
         "selection": {"max_overestimation": 1.0}, "mlflow": {"tracking_uri": cluster.tracking_uri}},
    )  # fmt: skip
    res = cluster.submit("jobs/train.py", "--config", str(train))
    assert res.returncode == 0, log_of(res)
    client = MlflowClient(tracking_uri=cluster.tracking_uri, registry_uri=cluster.tracking_uri)
    version = client.get_model_version_by_alias("vk-kernel", "champion")
    assert version.tags["dataset"] == "two" and version.tags["horizon"] == "8"
    exp = client.get_experiment_by_name("vk-kernel")
    trials = client.search_runs([exp.experiment_id], filter_string="tags.`vk.role` = 'trial'")
    assert sorted(r.data.tags["vk.trial"] for r in trials) == ["a", "b"]
    assert all(r.info.status == "FINISHED" for r in trials)
    assert {r.data.tags["vk.ray_node"] for r in trials} <= set(nodes)
    # the champion's artifacts went through the server's proxied artifact store
    assert (cluster.tmp / "mlartifacts").is_dir() and any((cluster.tmp / "mlartifacts").rglob("kernel.json"))

    # 3. the evaluation, with the registered champion fetched from the server
    cfg = eval_config(
        tmp_path, "two", [{"family": "clutter", "count": 2}, {"family": "ceiling", "count": 1}],
        [{"name": "kernel", "terminal": "kernel"}, {"name": "none", "terminal": "none"}], cluster.tracking_uri,
        model="models:/vk-kernel@champion",
    )  # fmt: skip
    res = cluster.submit("jobs/evaluate.py", "--config", str(cfg), "--json")
    assert res.returncode == 0, log_of(res)
    out = only_dir(tmp_path / "eval" / "two-*")
    summary = json.loads((out / "summary.json").read_text())
    eps = pd.read_parquet(out / "episodes.parquet")
    assert len(eps) == 6 == eps["episode_id"].nunique() and summary["episodes"] == 6
    assert set(eps["node"]) == set(nodes) and set(summary["run_nodes"]) == set(nodes)
    assert "models:/vk-kernel@champion" in summary["model"]
    run = client.get_run(summary["mlflow_run_id"])
    assert run.info.status == "FINISHED" and "kernel.collision_rate" in run.data.metrics
    assert {a.path for a in client.list_artifacts(run.info.run_id)} >= {"report.md", "episodes.parquet"}


def kill_second_node_once(cluster: Cluster, proc: subprocess.Popen, ready) -> str:
    """Once ``ready()`` (the second node has done some work), SIGKILL its raylet; the job's output when it
    has succeeded anyway."""
    deadline = time.time() + 300
    while not ready():
        assert proc.poll() is None, f"the job ended before the kill:\n{log_of(proc.stdout.read())}"
        assert time.time() < deadline, "the second node did no work in 300 s"
        time.sleep(0.5)
    cluster.kill_worker_raylet()
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, log_of(out)
    return out


def test_a_killed_worker_node_loses_no_data(cluster, tmp_path):
    cluster.ensure_worker()
    worker = next(n for n, head in cluster.alive_nodes().items() if not head)

    # the dataset job: kill the second node's raylet once it has solved a shard
    proc = cluster.submit("jobs/generate.py", "--config", str(vboc_config(tmp_path, "kill", 160)), wait=False)

    def solved_by_worker() -> bool:
        manifests = list((tmp_path / "data").glob("kill-*/manifest.json"))
        return manifests and any(s["node"] == worker for s in json.loads(manifests[0].read_text())["shards"])

    out = kill_second_node_once(cluster, proc, solved_by_worker)
    manifests = list((tmp_path / "data").glob("kill-*/manifest.json"))
    assert "a worker died" in out
    manifest = json.loads(manifests[0].read_text())
    assert manifest["complete"] and manifest["worker_deaths"] >= 1
    assert [s["index"] for s in manifest["shards"]] == list(range(16))
    from vk.service.datasets import load_dataset

    df = load_dataset(manifests[0].parent, labelled_only=False)
    assert sorted(df["problem_id"]) == list(range(160))  # no gaps, no duplicates
    assert list(cluster.alive_nodes().values()) == [True]  # the second node is gone: only the head is left

    # the evaluation job: same, with a fresh second node
    cluster.ensure_worker()
    worker = next(n for n, head in cluster.alive_nodes().items() if not head)
    cfg = eval_config(
        tmp_path, "kill", [{"family": "clutter", "count": 6}], [{"name": "none", "terminal": "none"}],
        cluster.tracking_uri, duration=2.0,
    )  # fmt: skip
    proc = cluster.submit("jobs/evaluate.py", "--config", str(cfg), wait=False)

    def flown_by_worker() -> bool:
        rows = [json.loads(p.read_text()) for p in (tmp_path / "eval").glob("kill-*/episodes/*.json")]
        return any(r.get("node") == worker for r in rows)

    kill_second_node_once(cluster, proc, flown_by_worker)
    folder = only_dir(tmp_path / "eval" / "kill-*")
    eps = pd.read_parquet(folder / "episodes.parquet")
    expected = sorted(f"{lay['name']}__none" for lay in json.loads((folder / "layouts.json").read_text()))
    assert len(expected) == 6
    assert sorted(eps["episode_id"]) == expected  # no gaps, no duplicates
    assert sorted(p.stem for p in (folder / "steps").glob("*.parquet")) == expected
    assert not eps["reason"].fillna("").str.contains("worker died").any()  # retried, not given up
    assert json.loads((folder / "summary.json").read_text())["worker_deaths"] >= 1


def test_a_failed_job_resumes_when_resubmitted(cluster, tmp_path):
    cluster.ensure_worker()
    # a dataset job whose driver fails after 3 shards: the resubmitted job solves only the others
    cfg = vboc_config(tmp_path, "fail", 100)
    res = cluster.submit("jobs/generate.py", "--config", str(cfg), env_vars={"VK_TEST_FAIL_AFTER": "3"})
    assert res.returncode != 0 and "injected driver failure" in res.stdout + res.stderr
    folder = only_dir(tmp_path / "data" / "fail-*")
    before = {p.name: p.stat().st_mtime_ns for p in folder.glob("shard-*.parquet")}
    assert 3 <= len(before) < 10
    res = cluster.submit("jobs/generate.py", "--config", str(cfg))
    assert res.returncode == 0, log_of(res)
    assert f"{len(before)} complete, {10 - len(before)} to solve" in res.stdout + res.stderr
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["complete"] and [s["index"] for s in manifest["shards"]] == list(range(10))
    kept = {s["file"] for s in manifest["shards"] if s["seconds"] is None}  # taken over, not solved again
    assert kept == set(before)
    assert {p.name: p.stat().st_mtime_ns for p in folder.glob("shard-*.parquet") if p.name in before} == before

    # an evaluation whose driver fails after 2 episodes: the resubmitted job flies only the others
    cfg = eval_config(tmp_path, "fail", [{"family": "clutter", "count": 4}], [{"name": "none", "terminal": "none"}],
                      cluster.tracking_uri)  # fmt: skip
    res = cluster.submit("jobs/evaluate.py", "--config", str(cfg), env_vars={"VK_TEST_FAIL_AFTER": "2"})
    assert res.returncode != 0 and "injected driver failure" in res.stdout + res.stderr
    folder = only_dir(tmp_path / "eval" / "fail-*")
    before = {p.name: p.stat().st_mtime_ns for p in (folder / "episodes").glob("*.json")}
    assert len(before) >= 2 and not (folder / "episodes.parquet").exists()
    res = cluster.submit("jobs/evaluate.py", "--config", str(cfg), "--json")
    assert res.returncode == 0, log_of(res)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["episodes"] == 4 and summary["run_episodes"] == 4 - len(before)
    assert {p.name: p.stat().st_mtime_ns for p in (folder / "episodes").glob("*.json") if p.name in before} == before
    assert pd.read_parquet(folder / "episodes.parquet")["episode_id"].nunique() == 4


def test_an_unreachable_tracking_server_fails_the_job_in_seconds(cluster, tmp_path):
    dead = f"http://127.0.0.1:{free_port()}"
    cfg = eval_config(tmp_path, "dead", [{"family": "clutter", "count": 1}], [{"name": "none", "terminal": "none"}],
                      dead)  # fmt: skip
    res = cluster.submit("jobs/evaluate.py", "--config", str(cfg), timeout=180)  # MLflow alone retries for minutes
    assert res.returncode != 0
    assert f"MLflow tracking server {dead}" in res.stdout + res.stderr and "unreachable" in res.stdout + res.stderr
    assert not list((tmp_path / "eval").glob("dead-*/episodes/*.json"))  # failed before any episode
