"""`vk kernel uncertain`: the margin for an uncertain model, and its refusals of bad input."""

import json

import pytest

from vk.cli import main


def test_bad_input_is_refused_naming_the_argument(tmp_path, capsys):
    assert main(["kernel", "uncertain", "--plant", "nominal", "--problems", "1"]) == 2
    err = capsys.readouterr().err
    assert "--plant" in err and "no model mismatch" in err
    assert main(["kernel", "uncertain", "--plant", "no-such-plant", "--problems", "1"]) == 2
    assert "no-such-plant" in capsys.readouterr().err
    assert main(["kernel", "uncertain", "--alpha", "1.5", "--problems", "1"]) == 2
    assert "--alpha" in capsys.readouterr().err
    taken = tmp_path / "k.parquet"
    taken.write_text("keep me")
    assert main(["kernel", "uncertain", "--problems", "1", "--out", str(taken)]) == 1
    assert taken.read_text() == "keep me" and "never overwritten" in capsys.readouterr().err


@pytest.mark.slow
def test_a_short_run_reports_kappa_and_the_margin(tmp_path, capsys):
    out = tmp_path / "kappa.parquet"
    args = ["kernel", "uncertain", "--plant", "mass_scale=1.1", "--vboc", "quick", "--problems", "2", "--seed", "1"]
    assert main([*args, "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["vertices"] == ["mass_scale=1.1"] and summary["labelled"] >= 1
    assert 0.5 < summary["kappa"]["q0"] <= 1.0 + 1e-9
    assert summary["alpha_u"]["q0"] == pytest.approx(1 - 0.95 * min(summary["kappa"]["q0"], 1.0))
    assert out.is_file()
