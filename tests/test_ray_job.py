"""The generation and training entrypoints under ``ray job submit``, against a head node from ``ray start``."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RAY = str(Path(sys.executable).with_name("ray"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_generate_and_train_under_ray_job_submit(tmp_path):
    gcs, dash, agent = free_port(), free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"RAY_USAGE_STATS_ENABLED": "0"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # the job's `python`: this venv
    log = (tmp_path / "head.log").open("w")
    head = subprocess.Popen(
        [RAY, "start", "--head", "--block", f"--port={gcs}", f"--dashboard-port={dash}",
         f"--dashboard-agent-listen-port={agent}", "--dashboard-host=127.0.0.1", "--num-cpus=1"],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        json.dumps(
            {"name": "job", "problems": 40, "shard_size": 20, "workers": 1, "root": str(tmp_path / "data"),
             "ocp": {"horizon": 8, "jit": False}}
        )
    )  # fmt: skip
    try:
        base = [RAY, "job", "submit", f"--address=http://127.0.0.1:{dash}", f"--working-dir={ROOT}", "--"]
        submit = [*base, "python", "jobs/generate.py", "--config", str(cfg), "--json"]
        deadline = time.time() + 120
        not_ready = ("No available agent", "Connection refused", "Failed to connect")
        while True:  # the dashboard and its job agent need some seconds after the head starts
            res = subprocess.run(submit, env=env, capture_output=True, text=True, timeout=300)
            starting = any(m in res.stderr + res.stdout for m in not_ready)
            if res.returncode == 0 or time.time() > deadline or not starting:
                break
            time.sleep(3)
        job_log = "\n".join(line for line in (res.stdout + res.stderr).splitlines() if "INFO" not in line)
        assert res.returncode == 0, job_log[-3000:]
        assert "succeeded" in res.stdout + res.stderr
        manifests = list((tmp_path / "data").glob("job-*/manifest.json"))
        assert len(manifests) == 1
        manifest = json.loads(manifests[0].read_text())
        assert manifest["complete"] and manifest["totals"]["problems"] == 40

        uri = f"sqlite:///{tmp_path}/mlflow.db"
        train = tmp_path / "train.yaml"
        train.write_text(
            json.dumps(
                {"name": "job", "dataset": str(manifests[0].parent), "model": {"width": 16}, "optim": {"epochs": 3},
                 "slice_points": 0, "selection": {"max_overestimation": 1.0}, "mlflow": {"tracking_uri": uri}}
            )
        )  # fmt: skip
        res = subprocess.run(
            [*base, "python", "jobs/train.py", "--config", str(train)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
        from mlflow.tracking import MlflowClient

        version = MlflowClient(tracking_uri=uri).get_model_version_by_alias("vk-kernel", "champion")
        assert version.tags["dataset"] == "job" and version.tags["horizon"] == "8"
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
