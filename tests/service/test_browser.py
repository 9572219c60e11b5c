"""What a reader sees in a real browser: a small evaluation's ``report.html`` and MLflow's UI.

Headless Chromium from the distribution's packages (Debian: ``apt-get install -y chromium``; CI's
``.ci/run`` installs it when missing): without it these tests fail, they are not skipped.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from browser import chromium, file_url, open_page
from helpers import tiny_eval

from vk.service.evaluate import evaluate

IMAGES = "Array.from(document.images).map(i => [i.getAttribute('src'), i.complete && i.naturalWidth > 0])"
TABLES = "Array.from(document.querySelectorAll('table')).map(t => t.querySelectorAll('tbody tr, tr').length)"


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory, ray_session):
    assert chromium(), "no Chromium on PATH: apt-get install -y chromium (.ci/run installs it)"
    tmp = tmp_path_factory.mktemp("browser")
    cfg = tiny_eval(tmp, "browser")
    summary = evaluate(cfg, progress=lambda _: None)
    return cfg, tmp / "eval" / Path(summary["out_dir"]).name, summary


def _markdown_parts(report_md: str) -> tuple[list[str], int]:
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report_md)
    tables = len(re.findall(r"^\|\s*:?-{3,}", report_md, flags=re.MULTILINE))
    return images, tables


def test_the_html_report_loads_in_chromium_with_every_image_and_table(evaluation):
    _, out, _ = evaluation
    images, tables = _markdown_parts((out / "report.md").read_text())
    assert images and tables, "the small evaluation's report has figures and tables"
    visit = open_page(file_url(out / "report.html"), [IMAGES, TABLES, "document.title"])
    assert visit.loaded and visit.errors == []
    seen = visit.values[IMAGES]
    assert len(seen) == len(images)  # every figure of the Markdown report (embedded or linked)
    assert all(ok for _, ok in seen), [src for src, ok in seen if not ok]
    rows = visit.values[TABLES]
    assert len(rows) == tables and all(n >= 2 for n in rows)  # a header and at least one row each


def test_the_browser_check_sees_a_broken_report(evaluation, tmp_path):
    _, out, _ = evaluation
    broken = tmp_path / "broken"
    shutil.copytree(out, broken, ignore=shutil.ignore_patterns("steps", "episodes"))
    html = (broken / "report.html").read_text()
    html = re.sub(r'<img([^>]*?) src="[^"]*"', r'<img\1 src="missing-figure.png"', html, count=1)
    (broken / "report.html").write_text(html.replace("</body>", "<script>no_such_function()</script></body>"))
    visit = open_page(file_url(broken / "report.html"), [IMAGES])
    assert visit.values[IMAGES][0] == ["missing-figure.png", False] and all(ok for _, ok in visit.values[IMAGES][1:])
    assert any("no_such_function" in e for e in visit.errors) and any("ERR_FILE_NOT_FOUND" in e for e in visit.errors)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_mlflow_ui_lists_the_evaluations_run(evaluation):
    from mlflow.tracking import MlflowClient

    cfg, _, summary = evaluation
    client = MlflowClient(cfg.mlflow.tracking_uri)
    experiment = client.get_experiment_by_name(cfg.mlflow.experiment)
    run = client.get_run(summary["mlflow_run_id"])
    port = _free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    server = subprocess.Popen(
        [str(mlflow), "server", "--backend-store-uri", cfg.mlflow.tracking_uri, "--host", "127.0.0.1",
         "--port", str(port), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        for _ in range(240):  # the server's start (a cold one takes ~15 s here)
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=1)
                break
            except OSError:
                assert server.poll() is None, "mlflow server exited"
                time.sleep(0.5)
        name = run.info.run_name
        visit = open_page(
            f"http://127.0.0.1:{port}/#/experiments/{experiment.experiment_id}/runs",
            ["document.body.innerText"],
            wait_for=f"document.body.innerText.includes({name!r})",
            patience_s=120,
        )
        assert visit.loaded
        text = visit.values["document.body.innerText"]
        assert cfg.mlflow.experiment in text and name in text
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
