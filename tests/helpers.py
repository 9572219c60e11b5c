"""Helpers shared by several test modules (on the path via pytest's ``pythonpath``)."""

import re
from pathlib import Path


def absolute_paths(doc, *extra: str) -> list[str]:
    """Every string (key or value) in a JSON document that holds an absolute path: one starting with / or ~,
    an absolute path in a URI (sqlite:////..., file:///...) or in prose, /work/, the home folder, ``extra``."""
    home = str(Path.home())
    needles = ["/work/", *([home] if home not in ("", "/") else []), *extra]
    found = []

    def walk(v) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(k)
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)
        elif isinstance(v, str):
            if (
                v.startswith(("/", "~"))
                or re.search(r"^[a-z][a-z0-9+.-]*:////|file:///|(?:^|[\s(=\"'])/\w", v)
                or any(n in v for n in needles)
            ):
                found.append(v)

    walk(doc)
    return found


def tiny_eval(tmp_path, name: str, **over):
    """A one-layout, one-variant evaluation config (kernel, no guidance, 0.3 s) with its root and MLflow in tmp_path."""
    from vk.config import EvalConfig

    data = {
        "name": name,
        "seed": 1,
        "families": [{"family": "clutter", "count": 1}],
        "variants": [{"name": "kernel", "terminal": "kernel", "guidance": "none"}],
        "duration": 0.3,
        "workers": 2,
        "root": str(tmp_path / "eval"),
        "mlflow": {"tracking_uri": f"sqlite:///{tmp_path}/mlflow.db", "experiment": "vk-eval-test"},
    }
    return EvalConfig.model_validate(data | over)
