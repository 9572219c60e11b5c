"""No Docker daemon runs here: check what can be checked of docker/ without one."""

import re
import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_dockerfile_copies_existing_paths_and_pins_the_same_torch():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    for line in re.findall(r"^COPY (.+)$", text, flags=re.M):
        *sources, _dest = line.split()
        for src in sources:
            assert (ROOT / src).exists(), f"Dockerfile copies missing {src}"
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    torch_pin = next(d for d in deps if d.startswith("torch=="))
    assert torch_pin in text


def test_compose_services_are_consistent():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert {"mlflow", "ray-head", "ray-worker"} <= set(services)
    assert services["ray-worker"]["command"].split()[:3] == ["ray", "start", "--address"]
    head_addr = services["ray-worker"]["command"].split()[3]
    assert head_addr.split(":")[0] == "ray-head" and head_addr.split(":")[1] in services["ray-head"]["command"]
    assert services["ray-head"]["environment"]["MLFLOW_TRACKING_URI"] == "http://mlflow:5000"
    for svc in services.values():
        assert svc["build"]["dockerfile"] == "docker/Dockerfile"
        assert (ROOT / "docker" / svc["build"]["context"] / svc["build"]["dockerfile"]).is_file()
