"""Helpers shared by several test modules (on the path via pytest's ``pythonpath``)."""

import re
from dataclasses import replace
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


class InfeasibleSteps:
    """The MPC with chosen steps reported infeasible: ``infeasible(k)`` for its k-th solve since the last
    reset (retries of a step keep k; the cold start before the loop is k = -1).  Everything else is the MPC's."""

    def __init__(self, mpc, infeasible):
        self._mpc, self._infeasible = mpc, infeasible

    def __getattr__(self, name):
        return getattr(self._mpc, name)

    def _verdict(self, plan):
        if self._infeasible(self._mpc.steps - 1):
            return self._mpc.move_stage(replace(plan, feasible=False, reason="forced infeasible (test double)"))
        return plan

    def solve(self, *args, **kwargs):
        return self._verdict(self._mpc.solve(*args, **kwargs))

    def prepare(self, *args, **kwargs):
        return self._verdict(self._mpc.prepare(*args, **kwargs))

    def step(self, state, obstacles):
        plan = self.solve(state, obstacles)
        return plan.U[0], plan.step_info()


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of ``vk ARGS`` (argparse's own errors raise SystemExit)."""
    from vk.cli import main

    try:
        code = main(list(args))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err
