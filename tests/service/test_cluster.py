"""The scale-out topology with real processes: a Ray head and a second Ray node from ``ray start`` with
token authentication (a token made here, handed to every process through ``RAY_AUTH_TOKEN_PATH``), an
MLflow server on loopback backed by a throwaway PostgreSQL server (as in docker/compose.yaml: proxied
artifacts, several server workers), and the three jobs submitted with ``ray job submit``. Also: a worker
node killed mid-job loses no data, a stopped job resumes when resubmitted, and an unreachable tracking
server fails a job in seconds.

Nothing here reads or writes the home folder (no ``~/.ray``): ``HOME=$(mktemp -d) pytest -m cluster``
passes. PostgreSQL's server programs must be installed (Debian: ``apt-get install -y postgresql``; CI's
.ci/run does it): without them these tests fail, they are not skipped.

Every process started here is stopped again (process groups), also when a test fails.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import os
import pwd
import random
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import pandas as pd
import pytest

pytestmark = [pytest.mark.cluster, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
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


class Processes:
    """Long-running processes of the tests, each in its own process group, its log in ``tmp/<name>.log``."""

    def __init__(self, tmp: Path, env: dict[str, str]):
        self.tmp = tmp
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}

    def _spawn(self, name: str, cmd: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        log = (self.tmp / f"{name}.log").open("a")
        proc = subprocess.Popen(
            cmd, env=env or self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, cwd=self.tmp
        )
        self.procs[name] = proc
        return proc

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


PG_USER = "postgres"  # the OS user PostgreSQL runs as when the tests run as root (initdb and postgres refuse root)


def postgres_bin() -> Path:
    """The folder of PostgreSQL's server programs: that of ``initdb`` on PATH, else Debian's
    /usr/lib/postgresql/<version>/bin (the newest; Debian puts none of them on PATH)."""
    on_path = shutil.which("initdb")
    if on_path:
        return Path(on_path).resolve().parent
    found = sorted(
        Path("/usr/lib/postgresql").glob("*/bin/initdb"),
        key=lambda p: int(p.parts[-3]) if p.parts[-3].isdigit() else -1,
    )
    if not found:
        pytest.fail(
            "PostgreSQL's server programs (initdb, postgres) are neither on PATH nor under "
            "/usr/lib/postgresql/<version>/bin: the cluster tests run MLflow on PostgreSQL as docker/compose.yaml "
            "does. Install them (Debian/Ubuntu: apt-get install -y postgresql; .ci/run does this).",
            pytrace=False,
        )
    return found[-1].parent


class Postgres(Processes):
    """A throwaway PostgreSQL server on a free loopback port: password (SCRAM) authentication over TCP as in
    docker/compose.yaml, user and database ``mlflow``. Its data folder is a private temp folder outside
    pytest's (which is the test user's alone), owned by ``PG_USER`` when the tests run as root."""

    def __init__(self, tmp: Path):
        super().__init__(tmp, {k: v for k, v in os.environ.items() if not k.startswith("PG")})
        self.bin = postgres_bin()
        self.tools = {name: self._tool(name) for name in ("initdb", "postgres", "pg_ctl", "pg_isready", "createdb")}
        self.as_root = os.geteuid() == 0
        if self.as_root:
            try:
                pwd.getpwnam(PG_USER)
            except KeyError:
                pytest.fail(f"running as root, but there is no OS user {PG_USER!r} to run PostgreSQL as", pytrace=False)
        self.port = free_port()
        self.password = secrets.token_hex(16)
        self.home = Path(tempfile.mkdtemp(prefix="vk-postgres-"))  # mode 700
        self.data = self.home / "data"
        quoted = urllib.parse.quote(self.password, safe="")
        self.dsn = f"postgresql://mlflow:{quoted}@127.0.0.1:{self.port}/mlflow"  # libpq's form (psql, psycopg2)
        # MLflow's (SQLAlchemy's) form, the driver named: SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3,
        # which is not installed; psycopg2 is (pyproject's dev extra, as in docker/mlflow.Dockerfile)
        self.uri = self.dsn.replace("postgresql://", "postgresql+psycopg2://", 1)

    def _tool(self, name: str) -> str:
        path = self.bin / name
        found = str(path) if path.is_file() else shutil.which(name)
        if not found:
            pytest.fail(f"PostgreSQL's {name} is neither in {self.bin} nor on PATH", pytrace=False)
        return found

    def _as_pg_user(self, cmd: list[str]) -> list[str]:
        return ["runuser", "-u", PG_USER, "--", *cmd] if self.as_root else cmd

    def _client_env(self) -> dict[str, str]:
        return self.env | {"PGPASSWORD": self.password, "PGCONNECT_TIMEOUT": "5"}

    def start(self) -> None:
        if self.as_root:
            shutil.chown(self.home, PG_USER, PG_USER)
        pwfile = self.home / "pwfile"
        pwfile.write_text(self.password + "\n")
        if self.as_root:
            shutil.chown(pwfile, PG_USER, PG_USER)
        pwfile.chmod(0o600)
        res = subprocess.run(
            self._as_pg_user([self.tools["initdb"], "-D", str(self.data), "--username=mlflow",
                              "--auth=scram-sha-256", f"--pwfile={pwfile}", "--encoding=UTF8", "--no-locale"]),
            env=self.env, capture_output=True, text=True, timeout=120, cwd=self.home,
        )  # fmt: skip
        pwfile.unlink()
        assert res.returncode == 0, f"initdb failed:\n{res.stdout}{res.stderr}"
        # TCP on loopback only; the Unix socket in the private folder (the default /var/run/postgresql may not
        # exist or not be writable); fsync off: the data is thrown away
        self._spawn(
            "postgres",
            self._as_pg_user([self.tools["postgres"], "-D", str(self.data), "-h", "127.0.0.1", "-p", str(self.port),
                              "-k", str(self.home), "-c", "fsync=off"]),
        )  # fmt: skip
        self.wait_for(self._ready, 60, "PostgreSQL")
        res = subprocess.run(
            [self.tools["createdb"], "-h", "127.0.0.1", "-p", str(self.port), "-U", "mlflow", "mlflow"],
            env=self._client_env(), capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert res.returncode == 0, f"createdb failed:\n{res.stdout}{res.stderr}"

    def _ready(self) -> bool:
        cmd = [self.tools["pg_isready"], "-q", "-h", "127.0.0.1", "-p", str(self.port), "-U", "mlflow"]
        cmd += ["-d", "postgres"]  # the database that exists before createdb
        return subprocess.run(cmd, env=self._client_env(), timeout=30).returncode == 0

    def stop(self) -> None:
        """A fast shutdown (``pg_ctl stop -m fast``; the process-group kill after it is a backstop for a
        server that does not stop), then the data folder goes."""
        try:
            if self.procs.get("postgres") is not None and self.procs["postgres"].poll() is None:
                subprocess.run(
                    self._as_pg_user([self.tools["pg_ctl"], "stop", "-D", str(self.data), "-m", "fast", "-w",
                                      "-t", "30"]),
                    env=self.env, capture_output=True, timeout=60,
                )  # fmt: skip
        finally:
            self._kill("postgres")
            shutil.rmtree(self.home, ignore_errors=True)

    def query(self, sql: str) -> list[tuple]:
        """Rows of ``sql`` on the ``mlflow`` database, read directly (not through MLflow)."""
        import psycopg2

        with psycopg2.connect(self.dsn, connect_timeout=10) as conn, conn.cursor() as cur:
            cur.execute(sql)
            rows = cur.fetchall()
        conn.close()
        return rows


class Cluster(Processes):
    """A two-node Ray cluster with token authentication and an MLflow server (backend store ``store_uri``) on
    this machine, as real processes."""

    def __init__(self, tmp: Path, store_uri: str):
        self.gcs, self.dash, self.mlflow_port = free_port(), free_port(), free_port()
        self.store_uri = store_uri
        # The cluster's token, made here: `ray start --head` makes none (Ray 2.61 has token auth on by default
        # and a head with no token aborts), and ~/.ray/auth_token is never looked at. Every Ray process
        # started here reads it from RAY_AUTH_TOKEN_PATH: both nodes (and through them the job drivers and
        # workers), `ray job submit`, `ray job status` and `ray list`. RAY_AUTH_TOKEN would win over the file.
        self.token_path = tmp / "ray_auth_token"
        self.token_path.write_text(secrets.token_hex(32))
        self.token_path.chmod(0o600)
        drop = ("RAY_ADDRESS", "MLFLOW_TRACKING_URI", "RAY_AUTH_TOKEN", "MLFLOW_BACKEND_STORE_URI")
        env = {k: v for k, v in os.environ.items() if k not in drop}
        env |= {
            "RAY_USAGE_STATS_ENABLED": "0",
            "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN_PATH": str(self.token_path),
            "PATH": f"{BIN}{os.pathsep}{env.get('PATH', '')}",  # the job's `python`: this venv
            # notice a lost node in ~3 s instead of ~30 s (the GCS health check of raylets)
            "RAY_health_check_period_ms": "1000",
            "RAY_health_check_timeout_ms": "1000",
            "RAY_health_check_failure_threshold": "3",
        }
        super().__init__(tmp, env)
        self.tracking_uri = f"http://127.0.0.1:{self.mlflow_port}"
        self.address = f"http://127.0.0.1:{self.dash}"

    def start(self) -> None:
        if importlib.util.find_spec("psycopg2") is None:
            pytest.fail("psycopg2 is not installed: MLflow needs it for PostgreSQL (pip install -e '.[dev]')")
        common = ["--block", "--num-cpus=1", "--object-store-memory=200000000", "--disable-usage-stats"]
        self._spawn(
            "head",
            [RAY, "start", "--head", f"--port={self.gcs}", f"--dashboard-port={self.dash}",
             "--dashboard-host=127.0.0.1", f"--ray-client-server-port={free_port()}", *node_ports(), *common],
        )  # fmt: skip
        # As docker/compose.yaml: the store URI (with its password) in MLFLOW_BACKEND_STORE_URI, the variable of
        # --backend-store-uri, so that it shows in no process list; proxied artifacts; no job execution; and
        # several server processes on one database (a SQLite store had to make do with one)
        self._spawn(
            "mlflow",
            [str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port", str(self.mlflow_port),
             "--artifacts-destination", str(self.tmp / "mlartifacts"), "--workers", "2"],
            env=self.env | {"MLFLOW_BACKEND_STORE_URI": self.store_uri, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"},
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

    def nodes(self, env: dict[str, str] | None = None) -> list[dict]:
        res = self.list_nodes(env)
        if res.returncode != 0:
            return []
        try:
            return json.loads(res.stdout)
        except json.JSONDecodeError:
            return []

    def list_nodes(self, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            [RAY, "list", "nodes", f"--address={self.address}", "--format=json", "--detail"],
            env=env or self.env, capture_output=True, text=True, timeout=60,
        )  # fmt: skip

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

    def stop(self) -> None:
        for name in ("worker", "head", "mlflow"):
            self._kill(name)


@pytest.fixture(scope="module")
def postgres(tmp_path_factory):
    pg = Postgres(tmp_path_factory.mktemp("postgres"))
    try:
        pg.start()
        yield pg
    finally:
        pg.stop()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, postgres):
    c = Cluster(tmp_path_factory.mktemp("cluster"), postgres.uri)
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


def test_the_cluster_admits_only_clients_with_its_token(cluster, tmp_path):
    """Token auth is on and the token made here is what lets clients in: a client with another token, or
    with none (an empty home, no RAY_AUTH_TOKEN_PATH), is refused by the GCS and by the job API."""
    assert cluster.list_nodes().returncode == 0
    (tmp_path / "home").mkdir()
    no_token = {k: v for k, v in cluster.env.items() if k != "RAY_AUTH_TOKEN_PATH"} | {"HOME": str(tmp_path / "home")}
    for env in (cluster.env | {"RAY_AUTH_TOKEN": secrets.token_hex(32)}, no_token):  # RAY_AUTH_TOKEN wins
        res = cluster.list_nodes(env)
        assert res.returncode != 0 and "token" in (res.stdout + res.stderr).lower(), res.stdout + res.stderr
    jobs = f"{cluster.address}/api/jobs/"
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(jobs, timeout=10)
    assert refused.value.code in (401, 403)
    bearer = {"Authorization": f"Bearer {cluster.token_path.read_text().strip()}"}
    with urllib.request.urlopen(urllib.request.Request(jobs, headers=bearer), timeout=10) as r:
        assert r.status == 200


def test_the_three_jobs_run_on_both_nodes_and_track_to_the_mlflow_server(cluster, postgres, tmp_path):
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
    # one trial per node (1 CPU each), both open on the server at once: workers on the two nodes logged to
    # one PostgreSQL-backed server concurrently
    assert {r.data.tags["vk.ray_node"] for r in trials} == set(nodes)
    assert max(r.info.start_time for r in trials) < min(r.info.end_time for r in trials)
    # and it is all in PostgreSQL, read there directly: the runs, their epoch metrics, the registry's alias
    stored = postgres.query(
        "SELECT t.value, r.status, (SELECT count(*) FROM metrics m WHERE m.run_uuid = r.run_uuid "
        "AND m.key = 'val_loss') FROM runs r JOIN experiments e ON e.experiment_id = r.experiment_id "
        "JOIN tags t ON t.run_uuid = r.run_uuid AND t.key = 'vk.trial' WHERE e.name = 'vk-kernel' ORDER BY 1"
    )
    assert stored == [("a", "FINISHED", 3), ("b", "FINISHED", 3)]
    aliases = postgres.query("SELECT name, alias, version FROM registered_model_aliases")
    assert aliases == [("vk-kernel", "champion", int(version.version))]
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
    # 10 episodes: more than the 2 x 2 in flight, so that at the kill the second node still has work queued
    # for it (with 6, a node that raced through its last short episodes sometimes died with none in flight)
    cfg = eval_config(
        tmp_path, "kill", [{"family": "clutter", "count": 10}], [{"name": "none", "terminal": "none"}],
        cluster.tracking_uri, duration=2.0,
    )  # fmt: skip
    proc = cluster.submit("jobs/evaluate.py", "--config", str(cfg), wait=False)

    def flown_by_worker() -> bool:
        rows = [json.loads(p.read_text()) for p in (tmp_path / "eval").glob("kill-*/episodes/*.json")]
        return any(r.get("node") == worker for r in rows)

    out = kill_second_node_once(cluster, proc, flown_by_worker)
    folder = only_dir(tmp_path / "eval" / "kill-*")
    eps = pd.read_parquet(folder / "episodes.parquet")
    expected = sorted(f"{lay['name']}__none" for lay in json.loads((folder / "layouts.json").read_text()))
    assert len(expected) == 10
    assert sorted(eps["episode_id"]) == expected  # no gaps, no duplicates
    assert sorted(p.stem for p in (folder / "steps").glob("*.parquet")) == expected
    assert not eps["reason"].fillna("").str.contains("worker died").any()  # retried, not given up
    assert json.loads((folder / "summary.json").read_text())["worker_deaths"] >= 1, log_of(out)


def stop_job_once(cluster: Cluster, sid: str, proc: subprocess.Popen, count, n: int) -> None:
    """Once ``count()`` >= n (what the job has stored), ``ray job stop`` it and wait until it has ended."""
    deadline = time.time() + 300
    while count() < n:
        assert proc.poll() is None, f"the job ended before it was stopped:\n{log_of(proc.stdout.read())}"
        assert time.time() < deadline, f"the job stored fewer than {n} items in 300 s"
        time.sleep(0.2)
    subprocess.run([RAY, "job", "stop", f"--address={cluster.address}", sid], env=cluster.env, capture_output=True,
                   text=True, timeout=120, check=True)  # fmt: skip
    proc.communicate(timeout=120)
    assert "was stopped" in cluster.job_status(sid)
    time.sleep(2)  # the job's workers are gone with it: nothing is written after this


def test_a_stopped_job_resumes_when_resubmitted(cluster, tmp_path):
    """A real interruption (``ray job stop`` once N items are stored) lands anywhere after N: the
    resubmitted job takes over what is there (>= N) and does only the rest."""
    cluster.ensure_worker()
    # a dataset job stopped after >= 3 shards: the resubmitted job solves only the others
    shards = 20
    cfg = vboc_config(tmp_path, "fail", 10 * shards)
    proc = cluster.submit("jobs/generate.py", "--config", str(cfg), wait=False, sid="vk-resume-generate")
    stop_job_once(
        cluster, "vk-resume-generate", proc, lambda: len(list((tmp_path / "data").glob("fail-*/shard-*.parquet"))), 3
    )
    folder = only_dir(tmp_path / "data" / "fail-*")
    before = {p.name: p.stat().st_mtime_ns for p in folder.glob("shard-*.parquet")}
    assert 3 <= len(before) < shards
    res = cluster.submit("jobs/generate.py", "--config", str(cfg))
    assert res.returncode == 0, log_of(res)
    assert f"{len(before)} complete, {shards - len(before)} to solve" in res.stdout + res.stderr
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["complete"] and [s["index"] for s in manifest["shards"]] == list(range(shards))
    kept = {s["file"] for s in manifest["shards"] if s["seconds"] is None}  # taken over, not solved again
    assert kept == set(before)
    assert {p.name: p.stat().st_mtime_ns for p in folder.glob("shard-*.parquet") if p.name in before} == before

    # an evaluation stopped after >= 2 episodes: the resubmitted job flies only the others
    episodes = 10
    cfg = eval_config(tmp_path, "fail", [{"family": "clutter", "count": episodes}],
                      [{"name": "none", "terminal": "none"}], cluster.tracking_uri, duration=2.0)  # fmt: skip
    proc = cluster.submit("jobs/evaluate.py", "--config", str(cfg), wait=False, sid="vk-resume-evaluate")
    stop_job_once(
        cluster, "vk-resume-evaluate", proc, lambda: len(list((tmp_path / "eval").glob("fail-*/episodes/*.json"))), 2
    )
    folder = only_dir(tmp_path / "eval" / "fail-*")
    before = {p.name: p.stat().st_mtime_ns for p in (folder / "episodes").glob("*.json")}
    assert 2 <= len(before) < episodes and not (folder / "episodes.parquet").exists()
    res = cluster.submit("jobs/evaluate.py", "--config", str(cfg), "--json")
    assert res.returncode == 0, log_of(res)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["episodes"] == episodes and summary["run_episodes"] == episodes - len(before)
    assert {p.name: p.stat().st_mtime_ns for p in (folder / "episodes").glob("*.json") if p.name in before} == before
    assert pd.read_parquet(folder / "episodes.parquet")["episode_id"].nunique() == episodes


def test_an_unreachable_tracking_server_fails_the_job_in_seconds(cluster, tmp_path):
    dead = f"http://127.0.0.1:{free_port()}"
    cfg = eval_config(tmp_path, "dead", [{"family": "clutter", "count": 1}], [{"name": "none", "terminal": "none"}],
                      dead)  # fmt: skip
    res = cluster.submit("jobs/evaluate.py", "--config", str(cfg), timeout=180)  # MLflow alone retries for minutes
    assert res.returncode != 0
    assert f"MLflow tracking server {dead}" in res.stdout + res.stderr and "unreachable" in res.stdout + res.stderr
    assert not list((tmp_path / "eval").glob("dead-*/episodes/*.json"))  # failed before any episode
