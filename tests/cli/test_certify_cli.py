"""Bad input to `vk kernel certify`, `vk generate --from-certify` and the gate exits 2 naming the field."""

import pytest

from vk.cli import main


def code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        return exc.code


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--dataset", "quick", "--near-walls", "1.5"], "--near-walls"),
        (["--dataset", "quick", "--near-wall-gap", "0"], "--near-wall-gap"),
        (["--dataset", "quick", "--counterexample-alpha", "1"], "--counterexample-alpha"),
        (["--dataset", "quick", "--alphas", "0,x"], "--alphas"),
        (["--dataset", "no-such-preset"], "--dataset"),
    ],
)
def test_certify_bad_arguments(tmp_path, capsys, argv, field):
    assert code(["kernel", "certify", "shipped", *argv, "--out", str(tmp_path / "c")]) == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "c" / "certify.json").exists()


def test_certify_needs_one_source(tmp_path, capsys):
    assert code(["kernel", "certify", "shipped", "--out", str(tmp_path / "c")]) == 2
    assert "--dataset" in capsys.readouterr().err


def test_generate_from_a_folder_that_is_not_a_certify_run(tmp_path, capsys):
    (tmp_path / "x").mkdir()
    assert code(["generate", "--config", "quick", "--from-certify", str(tmp_path / "x"), "--root", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--from-certify" in err and "not a certify run" in err


@pytest.mark.parametrize(
    ("setting", "field"),
    [
        ("gate.max_falsesafe=1.5", "gate.max_falsesafe"),
        ("gate.max_median_rel_error=-1", "gate.max_median_rel_error"),
        ("gate.alpha=0.07", "gate.alpha"),
        ("loop.rounds=-1", "loop.rounds"),
        ("dataset=[]", "dataset"),
    ],
)
def test_train_gate_thresholds_out_of_range(tmp_path, capsys, setting, field):
    assert code(["train", "--config", "quick", "--set", setting]) == 2
    assert field in capsys.readouterr().err
