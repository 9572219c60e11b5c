"""The kernel checked on visited states: VBOC verdicts, the sample, the false-safe check on Ray."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from vk.cli import main
from vk.config import EvalConfig, VbocOcpConfig, load_plant
from vk.control.terminal import KernelTerminal, kernel_inputs
from vk.service.falsesafe import CheckInputError, check_evaluation
from vk.service.models import load_kernel
from vk.simulation.metrics import wilson
from vk.simulation.plant import STATE_COLUMNS, replace_platform
from vk.viability.certify import (
    BOX_COLUMNS,
    STATE_NAMES,
    kernel_margins,
    sample_visited,
    state_problem,
    viability_gap,
)
from vk.viability.vboc import VbocSolver

# a short, uncompiled VBOC (solves in ~0.1 s, no C compile): conservative against the kernel's M = 25 labels
OCP = {"horizon": 8, "dt": 0.04, "substeps": 2, "jit": False, "retries": 0}
LO, HI = -np.ones(3), np.ones(3)


@pytest.fixture(scope="module")
def kernel():
    return load_kernel()


@pytest.fixture(scope="module")
def solvers(platform):
    ocp = VbocOcpConfig.model_validate(OCP)
    return VbocSolver(platform, ocp), VbocSolver(replace_platform(platform, load_plant("mismatch")), ocp)


def state(p=(0, 0, 0), nu=(0, 0, 0, 0, 0, 0), eta=(0, 0, 0)) -> np.ndarray:
    return np.r_[p, eta, nu].astype(float)


def test_the_problem_and_margin_are_the_kernels_own(kernel):
    assert STATE_NAMES == STATE_COLUMNS
    rng = np.random.default_rng(0)
    term = KernelTerminal.from_kernel(kernel, 0.05, 1e-3)
    X = np.c_[rng.uniform(-0.5, 0.5, (40, 3)), rng.uniform(-0.3, 0.3, (40, 3)), rng.normal(0, 1, (40, 6))]
    lo, hi = X[:, :3] - rng.uniform(0.6, 3.0, (40, 3)), X[:, :3] + rng.uniform(0.6, 3.0, (40, 3))  # some past b_max
    h, _ = kernel_margins(kernel, 0.05, X, lo, hi)
    for i in range(len(X)):
        assert state_problem(X[i], lo[i], hi[i], term.b_max).vector == pytest.approx(
            kernel_inputs(X[i], lo[i], hi[i], term.b_max)
        )
        assert h[i] == pytest.approx(term.margin(X[i], lo[i], hi[i]), abs=1e-4)
    assert kernel_margins(kernel, 0.05, state(), LO, HI)[0][0] == np.inf  # at rest: viable by definition
    assert state_problem(state(p=(1.2, 0, 0)), LO, HI) is None  # outside its box: no VBOC problem


def test_at_rest_is_viable_and_fast_at_a_near_face_is_not(solvers):
    nominal, _ = solvers
    rest = viability_gap(nominal, state(), LO, HI)
    assert rest.verdict == "viable" and rest.viable and rest.gamma > 0 == rest.speed and rest.solves == 1
    fast = viability_gap(nominal, state(p=(0.3, 0, 0), nu=(4, 0, 0, 0, 0, 0)), LO, HI)
    assert fast.verdict == "not_viable" and fast.viable is False
    assert fast.speed == 4.0 > fast.gamma and fast.gap < 0 and fast.witness is False and fast.solves == 2
    out = viability_gap(nominal, state(p=(0, 0, 1.5)), LO, HI)
    assert out.verdict == "outside" and out.viable is None and out.solves == 0


def test_the_heavier_weaker_vehicle_has_a_smaller_kernel(solvers):
    nominal, mismatch = solvers
    for x, lo, hi in [
        (state(nu=(0.5, 0, 0, 0, 0, 0)), LO, HI),
        (state(nu=(0, 0, -1, 0, 0, 0)), LO, HI),  # falling: the weaker rotors brake less
        (state(p=(0.2, -0.1, 0), nu=(0, 0.6, 0.3, 0, 0, 0.2)), -1.5 * np.ones(3), 1.2 * np.ones(3)),
    ]:
        a, b = viability_gap(nominal, x, lo, hi), viability_gap(mismatch, x, lo, hi)
        assert a.status == b.status == "Solve_Succeeded"
        assert b.gamma <= a.gamma + 1e-6


def steps_frame(rng, n: int, episode: str) -> pd.DataFrame:
    """A synthetic per-step table: states in their boxes at various speeds, some in abort, one without a box."""
    P = rng.uniform(-0.3, 0.3, (n, 3))
    nu = rng.normal(size=(n, 6))
    nu *= (rng.choice([0.0, 0.3, 1.0, 2.0, 8.0], n) / np.linalg.norm(nu, axis=1))[:, None]
    X = np.c_[P, rng.uniform(-0.2, 0.2, (n, 3)), nu]
    df = pd.DataFrame(X, columns=STATE_NAMES)
    half = rng.uniform(0.8, 1.5, (n, 3))
    df[BOX_COLUMNS] = np.c_[P - half, P + half]
    df.insert(0, "step", np.arange(n))
    df["mode"] = np.where(np.arange(n) % 7 == 6, "abort", "nominal")
    df.loc[3, BOX_COLUMNS] = np.nan
    df.insert(0, "episode_id", episode)
    return df


def test_the_sample_holds_only_kernel_viable_nominal_steps_and_is_seeded(kernel):
    rng = np.random.default_rng(1)
    frames = [steps_frame(rng, 60, f"e{i}") for i in range(3)]
    s = sample_visited(frames, kernel, 0.05, 20, seed=[0, 7])
    assert len(s) == 20 and s.attrs["steps"] == 180 and 20 < s.attrs["eligible"] < 150
    assert (s["margin"] >= 0).all() and (s["mode"] == "nominal").all() and s[BOX_COLUMNS].notna().all().all()
    X, B = s[STATE_NAMES].to_numpy(), s[BOX_COLUMNS].to_numpy()
    assert kernel_margins(kernel, 0.05, X, B[:, :3], B[:, 3:])[0] == pytest.approx(s["margin"].to_numpy())
    again = sample_visited(frames, kernel, 0.05, 20, seed=[0, 7])
    pd.testing.assert_frame_equal(s, again)
    other = sample_visited(frames, kernel, 0.05, 20, seed=[1, 7])
    assert list(other["step"]) != list(s["step"]) or list(other["episode_id"]) != list(s["episode_id"])
    every = sample_visited(frames, kernel, 0.05, 1000, seed=0)  # fewer than asked: all of them
    assert len(every) == every.attrs["eligible"] == s.attrs["eligible"]
    steps = pd.concat(frames)
    steps = steps[(steps["mode"] == "nominal") & steps[BOX_COLUMNS].notna().all(axis=1)]
    B = steps[BOX_COLUMNS].to_numpy()
    h = kernel_margins(kernel, 0.05, steps[STATE_NAMES].to_numpy(), B[:, :3], B[:, 3:])[0]
    assert (h >= 0).sum() == len(every) and (h < 0).sum() > 10  # the kernel says no to some (8 m/s in ~1 m)
    with_abort = sample_visited(frames, kernel, 0.05, 1000, seed=0, modes=None)
    assert len(with_abort) > len(every) and set(with_abort["mode"]) == {"nominal", "abort"}


def test_the_boundary_sample_takes_the_states_nearest_the_kernels_boundary(kernel):
    rng = np.random.default_rng(2)
    frames = [steps_frame(rng, 60, f"e{i}") for i in range(3)]
    every = sample_visited(frames, kernel, 0.05, 1000, seed=0)
    near = sample_visited(frames, kernel, 0.05, 10, seed=0, strategy="boundary")
    rel = (every["margin"] / every["phi"]).sort_values()
    assert len(near) == 10 and (near["margin"] >= 0).all()
    assert sorted(near["margin"] / near["phi"]) == pytest.approx(list(rel.iloc[:10]))
    assert (near["margin"] / near["phi"]).max() <= (every["margin"] / every["phi"]).median()
    with pytest.raises(ValueError, match="strategy"):
        sample_visited(frames, kernel, 0.05, 10, seed=0, strategy="worst")


def test_wilson_interval_of_known_cases():
    lo, hi = wilson(5, 100)
    assert lo == pytest.approx(0.02154, abs=5e-5) and hi == pytest.approx(0.11175, abs=5e-5)
    assert wilson(0, 34) == pytest.approx((0.0, 0.10153), abs=5e-5)
    assert wilson(0, 0) == (0.0, 1.0)


# --- the check on Ray, on a synthetic evaluation folder ------------------------------------------------------


@pytest.fixture
def evaluation(tmp_path):
    """An evaluation folder with two cells (the kernel on the nominal and on the mismatched plant), 2 episodes each."""
    folder = tmp_path / "eval"
    (folder / "steps").mkdir(parents=True)
    cfg = EvalConfig.model_validate(
        {
            "name": "syn",
            "families": [{"family": "clutter", "count": 2}],
            "variants": [
                {"name": "kernel", "terminal": "kernel"},
                {"name": "kernel-mismatch", "terminal": "kernel", "plant": "mismatch"},
            ],
        }
    )
    (folder / "config.json").write_text(cfg.model_dump_json(indent=2))
    rng = np.random.default_rng(2)
    rows = []
    for variant, plant in (("kernel", "nominal"), ("kernel-mismatch", "mismatch")):
        for k in range(2):
            eid = f"clutter-{k}-000__{variant}"
            steps_frame(rng, 30, eid).to_parquet(folder / "steps" / f"{eid}.parquet", index=False)
            rows.append({"episode_id": eid, "variant": variant, "plant": plant, "layout": f"clutter-{k}-000"})
    pd.DataFrame(rows).to_parquet(folder / "episodes.parquet", index=False)
    vboc = tmp_path / "vboc.yaml"
    vboc.write_text("name: falsesafe-test\nproblems: 1\nocp: " + json.dumps(OCP) + "\n")
    return folder, str(vboc)


def counts(result: dict) -> list[tuple]:
    """The integer columns of a check's table (a re-solve may move gamma* by the solver's tolerance)."""
    keys = ("variant", "plant", "model", "checked", "viable", "false_safe", "failed", "outside")
    return [tuple(c[k] for k in keys) for c in result["cells"]]


@pytest.mark.slow
def test_the_check_reports_resumes_and_refuses_another(evaluation, ray_session, capsys):
    folder, vboc = evaluation
    out = folder / "fs"
    run = dict(samples_per_cell=6, models=("nominal", "mismatch"), seed=0, out=out, vboc=vboc, shard_size=4)
    r = check_evaluation(folder, **run, progress=lambda _: None)
    shards = sorted(p.name for p in (out / "shards").glob("*.parquet"))
    assert shards == sorted(f"{c}-{m}-{i:03d}.parquet" for c in ("kernel", "kernel-mismatch")
                            for m in ("nominal", "mismatch") for i in (0, 1))  # fmt: skip
    assert r["states"] == 24 and r["run"]["states_solved"] == 24
    rows = pd.read_parquet(out / "falsesafe.parquet")
    assert len(rows) == 24 and set(rows["verdict"]) <= {"viable", "not_viable", "failed", "outside"}
    assert (rows["margin"] >= 0).all() and (rows.groupby("model").size() == 12).all()
    # every model re-solves the same states
    key = ["variant", "episode_id", "step"]
    assert (
        rows[rows["model"] == "nominal"][key].values.tolist() == rows[rows["model"] == "mismatch"][key].values.tolist()
    )
    decided = rows[rows["verdict"].isin(["viable", "not_viable"])]
    assert (
        (decided["verdict"] == "viable") == ((decided["speed"] <= decided["gamma"]) | decided["witness"].fillna(False))
    ).all()
    text = (out / "falsesafe.json").read_text()
    assert "NaN" not in text  # strict JSON: an undefined rate is null
    summary = json.loads(text)
    assert [(c["variant"], c["plant"], c["model"]) for c in summary["cells"]] == [
        ("kernel", "nominal", "nominal"), ("kernel", "nominal", "mismatch"),
        ("kernel-mismatch", "mismatch", "nominal"), ("kernel-mismatch", "mismatch", "mismatch"),
    ]  # fmt: skip
    for c in summary["cells"]:
        g = rows[(rows["variant"] == c["variant"]) & (rows["model"] == c["model"])]
        assert c["checked"] == 6 and c["false_safe"] == (g["verdict"] == "not_viable").sum()
        n = c["checked"] - c["failed"] - c["outside"]
        assert (c["ci_lo"], c["ci_hi"]) == pytest.approx(wilson(c["false_safe"], n))
    assert "| kernel-mismatch | mismatch | mismatch |" in (out / "falsesafe.md").read_text()
    # the short horizon (M = 8) is conservative against the kernel's M = 25 labels: some false-safe states
    assert sum(c["false_safe"] for c in summary["cells"]) > 0

    # a re-run solves nothing and leaves the shards as they were
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "shards").glob("*.parquet")}
    again = check_evaluation(folder, **run, progress=lambda _: None)
    assert again["run"]["states_solved"] == 0 and counts(again) == counts(r)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "shards").glob("*.parquet")} == mtimes
    # an interrupted run (a shard lost) solves that shard only
    (out / "shards" / "kernel-mismatch-001.parquet").unlink()
    third = check_evaluation(folder, **run, progress=lambda _: None)
    assert third["run"]["states_solved"] == 2 and counts(third) == counts(r)

    # another check into the same folder is refused; so is a folder holding something else
    with pytest.raises(FileExistsError, match="another check"):
        check_evaluation(folder, **(run | {"seed": 1}), progress=lambda _: None)
    (folder / "other").mkdir()
    (folder / "other" / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="something else"):
        check_evaluation(folder, **(run | {"out": folder / "other"}), progress=lambda _: None)

    # the CLI on the finished check: the table, no solve (the same check: it resumes)
    assert main(["kernel", "falsesafe", str(folder), "--samples", "6", "--out", str(out), "--vboc", vboc,
                 "--shard-size", "4"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "| kernel | nominal | mismatch |" in printed and "(0 solved in this run" in printed


def test_cli_bad_input_exits_2_naming_the_argument(evaluation, tmp_path, capsys):
    folder, _ = evaluation
    assert main(["kernel", "falsesafe", str(tmp_path / "nope")]) == 2
    assert "EVAL_DIR" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["kernel", "falsesafe", str(tmp_path / "empty")]) == 2
    assert "not an evaluation folder" in capsys.readouterr().err
    assert main(["kernel", "falsesafe", str(folder), "--models", "nominal,no-such-plant"]) == 2
    assert "--models" in capsys.readouterr().err
    assert main(["kernel", "falsesafe", str(folder), "--variants", "kernel,ghost"]) == 2
    assert "--variants" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # argparse: --samples must be >= 1
        main(["kernel", "falsesafe", str(folder), "--samples", "0"])
    assert exit_.value.code == 2 and "--samples" in capsys.readouterr().err
    # the evaluation flew another kernel than its reference now resolves to (a moved alias)
    (folder / "summary.json").write_text(json.dumps({"model_info": {"name": "other", "label": "other (x)"}}))
    with pytest.raises(CheckInputError, match="flew kernel"):
        check_evaluation(folder, progress=lambda _: None)
    assert not (folder / "falsesafe").exists()  # refused before anything is written
