"""The paper's flight end to end (MPC + safe abort + plant), its files, and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from vk.cli import main
from vk.config import SuccessConfig, load_mpc, load_plant, load_scenario
from vk.service.flight import FLIGHT_FILES, format_flight, run_flight

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight")
    summary = run_flight(load_scenario("paper"), load_mpc("paper"), load_plant("nominal"), out, progress=False)
    return out, summary


def test_paper_flight_reaches_the_target_without_collision(paper_flight):
    s = paper_flight[1]
    assert s["reached_target"]
    # by the default criterion, stated in the summary; and far inside it, at rest
    assert s["success_criterion"] == SuccessConfig().model_dump() == {"position": 0.2, "speed": 0.5}
    assert "reached the target (success: within 0.2 m of the goal with twist norm <= 0.5" in format_flight(s)
    assert s["final_position_error_m"] <= 0.05 and s["final_speed"] <= 0.05
    assert s["collisions"] == 0 and s["min_clearance_m"] > 0
    assert not s["abort_triggered"]
    st = s["solve_time_ms"]
    assert st["n"] == s["steps"] and s["prepare_ms"] > 0 and st["min"] <= st["median"] <= st["p99"] <= st["max"]


def test_paper_flight_files(paper_flight):
    out, s = paper_flight
    for name in FLIGHT_FILES:
        assert (out / name).stat().st_size > 0, name
    df = pd.read_parquet(out / "trajectory.parquet")
    assert len(df) == s["steps"] == 250
    np.testing.assert_allclose(df["t"].to_numpy(), np.arange(250) * 0.02)
    for col in ["p_x", "eta_psi", "omega_z", "u_5", "box_lo_x", "box_hi_z", "status", "mode", "counter", "solve_ms"]:
        assert col in df.columns
    # every position flown lies in the box its step used, eroded by r
    r = load_scenario("paper").platform.safety_radius
    for ax in "xyz":
        assert (df[f"p_{ax}"] >= df[f"box_lo_{ax}"] + r - 1e-6).all()
        assert (df[f"p_{ax}"] <= df[f"box_hi_{ax}"] - r + 1e-6).all()
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["min_clearance_m"] == pytest.approx(df["clearance"].min())
    assert on_disk["success_criterion"] == s["success_criterion"] and on_disk["reached_target"] is True
    # deadline misses: steps whose solve took longer than Ts = 20 ms, and the longest overrun
    over = df["solve_ms"].fillna(0.0) - 20.0
    assert on_disk["deadline_misses"] == int((over > 0).sum()) and on_disk["max_overrun_ms"] >= 0.0
    assert on_disk["max_overrun_ms"] == pytest.approx(max(float(over.max()), 0.0))
    assert (out / "snapshots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_flight_never_overwrites(paper_flight):
    out, _ = paper_flight
    before = (out / "summary.json").read_text()
    with pytest.raises(FileExistsError):
        run_flight(load_scenario("paper"), load_mpc("paper"), load_plant("nominal"), out, progress=False)
    assert (out / "summary.json").read_text() == before


def test_simulate_cli_short_flight_and_bad_arguments(tmp_path, capsys):
    scen = tmp_path / "short.yaml"
    scen.write_text(
        "name: short\ntarget: [0.5, 0.0, 0.5, 0.0, 0.0, 0.0]\nduration: 0.4\n"
        "obstacles:\n  - {center: [2.0, 0.0, 0.5], size: [0.5, 2.0, 2.0]}\n"
    )
    out = tmp_path / "o"
    assert main(["simulate", "--scenario", str(scen), "--terminal", "equilibrium", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["terminal"] == "equilibrium" and s["steps"] == 20 and s["collisions"] == 0
    assert not s["reached_target"] and s["success_criterion"] == {"position": 0.2, "speed": 0.5}
    # the scenario's success criterion decides: 0.4 s cannot reach the target, but it is within 1 m of it
    loose = tmp_path / "loose.yaml"
    loose.write_text(scen.read_text() + "success: {position: 1.0, speed: 5.0}\n")
    assert main(["simulate", "--scenario", str(loose), "--terminal", "none", "--out", str(tmp_path / "l")]) == 0
    printed = capsys.readouterr().out
    assert "reached the target (success: within 1 m of the goal with twist norm <= 5" in printed
    on_disk = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert on_disk["reached_target"] and on_disk["final_position_error_m"] > 0.2
    assert on_disk["success_criterion"] == {"position": 1.0, "speed": 5.0}
    assert main(["simulate", "--scenario", str(scen), "--out", str(out)]) == 1  # never overwrites
    assert main(["simulate", "--mpc", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "no mpc preset" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(SystemExit):
        main(["simulate", "--terminal", "viable"])
