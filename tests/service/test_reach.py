"""An unreachable Ray cluster or MLflow server fails a command in seconds, with a message that says which."""

from __future__ import annotations

import http.server
import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from vk.service.reach import Unreachable, check_ray_address, check_tracking_uri

VK = str(Path(sys.executable).with_name("vk"))


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens once the socket is closed


@pytest.fixture
def health_server():
    """A loopback HTTP server whose /health answers with the status in ``state['code']``."""
    state = {"code": 200}

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            code = state["code"] if self.path == "/health" else 404
            self.send_response(code)
            self.end_headers()
            self.wfile.write(b"OK")

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}", state
    server.shutdown()


def test_ray_address_checks():
    port = closed_port()
    with pytest.raises(Unreachable, match=rf"Ray cluster at 127.0.0.1:{port} \(RAY_ADDRESS\) is unreachable"):
        check_ray_address(f"127.0.0.1:{port}", "RAY_ADDRESS")
    with pytest.raises(Unreachable, match="ray start --head"):
        check_ray_address(f"ray://127.0.0.1:{port}")
    with pytest.raises(Unreachable, match="dashboard / job-submission URL"):
        check_ray_address("http://127.0.0.1:8265")
    with pytest.raises(ValueError, match="expected host:port"):
        check_ray_address("my-head")
    with socket.socket() as listener:  # something listens: the check passes
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        check_ray_address(f"127.0.0.1:{listener.getsockname()[1]}")
    check_ray_address("auto")  # left to Ray


def test_tracking_uri_checks(health_server, tmp_path, monkeypatch):
    url, state = health_server
    check_tracking_uri(url)
    check_tracking_uri(url + "/")
    state["code"] = 503
    with pytest.raises(Unreachable, match="HTTP 503"):
        check_tracking_uri(url, "MLFLOW_TRACKING_URI")
    port = closed_port()
    with pytest.raises(Unreachable, match=rf"MLflow tracking server http://127.0.0.1:{port} \(x\) is unreachable"):
        check_tracking_uri(f"http://127.0.0.1:{port}", "x")
    with pytest.raises(Unreachable, match="does not exist"):
        check_tracking_uri(f"sqlite:///{tmp_path}/nope/mlflow.db")
    check_tracking_uri(f"sqlite:///{tmp_path}/mlflow.db")
    monkeypatch.setenv("VK_CONNECT_TIMEOUT_S", "soon")
    with pytest.raises(ValueError, match="VK_CONNECT_TIMEOUT_S"):
        check_tracking_uri(url)


def run_vk(*args, cwd, env=None):
    import os

    full = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "MLFLOW_TRACKING_URI")} | (env or {})
    return subprocess.run([VK, *args], cwd=cwd, env=full, capture_output=True, text=True, timeout=120)


def test_commands_fail_with_exit_code_3_and_write_no_results(tmp_path):
    dead = f"127.0.0.1:{closed_port()}"
    cfg = tmp_path / "gen.json"
    cfg.write_text(json.dumps({"name": "g", "problems": 10, "shard_size": 5, "root": str(tmp_path / "data")}))
    res = run_vk("generate", "--config", str(cfg), "--address", dead, cwd=tmp_path)
    assert res.returncode == 3 and f"Ray cluster at {dead} (--address) is unreachable" in res.stderr
    assert "Traceback" not in res.stderr and not list((tmp_path / "data").rglob("shard-*.parquet"))
    res = run_vk("generate", "--config", str(cfg), cwd=tmp_path, env={"RAY_ADDRESS": dead})
    assert res.returncode == 3 and "(RAY_ADDRESS)" in res.stderr

    res = run_vk("train", "--config", "quick", cwd=tmp_path, env={"MLFLOW_TRACKING_URI": f"http://{dead}"})
    assert res.returncode == 3 and f"MLflow tracking server http://{dead} (MLFLOW_TRACKING_URI)" in res.stderr

    ev = ["evaluate", "--config", "quick", "--terminal", "none", "--out", str(tmp_path / "eval")]
    res = run_vk(*ev, "--tracking-uri", f"http://{dead}", cwd=tmp_path)
    assert res.returncode == 3 and "unreachable" in res.stderr
    assert not (tmp_path / "eval").exists()  # checked before the first episode, before any folder
    # a registry model is looked up on the server even when the evaluation itself is not tracked
    res = run_vk("evaluate", "--config", "quick", "--model", "models:/vk-kernel@champion", "--no-mlflow",
                 "--tracking-uri", f"http://{dead}", "--out", str(tmp_path / "eval2"), cwd=tmp_path)  # fmt: skip
    assert res.returncode == 3 and "looking up models:/vk-kernel@champion" in res.stderr
    assert not list((tmp_path / "eval2").glob("episodes/*.json"))
