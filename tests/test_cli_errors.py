"""Command-line programs: bad input ends in one error line and exit status 2, before work."""

import json
import sys

import pytest

from flexarm_gym.scripts import calibrate_thresholds, compare


def run_cli(module, argv, monkeypatch, capsys, name):
    monkeypatch.setattr(sys, "argv", [name, *argv])
    try:
        status = module.cli()
    except SystemExit as exit_:  # argparse's own refusals
        status = exit_.code
    err = capsys.readouterr().err.strip().splitlines()
    return status, err


def test_an_output_folder_that_cannot_be_made_is_one_line(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    argv = ["--out", str(blocker / "sub"), "--random", "0", "--policies", "pd",
            "--scenarios", "fault_free", "--duration", "0.1", "--no-progress"]  # fmt: skip
    status, err = run_cli(compare, argv, monkeypatch, capsys, "flexarm-compare")
    assert status == 2
    assert len(err) == 1 and err[0].startswith("flexarm-compare: error:"), err
    assert "Traceback" not in "\n".join(err)


@pytest.mark.parametrize(
    ("module", "argv"),
    [
        (compare, ["--duration", "-1"]),
        (compare, ["--jobs", "0"]),
        (compare, ["--random", "abc"]),
        (calibrate_thresholds, ["--episodes", "0"]),
        (calibrate_thresholds, ["--duration", "nan"]),
    ],
)
def test_bad_arguments_are_refused_by_the_parser(module, argv, monkeypatch, capsys):
    status, err = run_cli(module, argv, monkeypatch, capsys, "prog")
    assert status == 2 and err and "error" in err[-1]
    assert "Traceback" not in "\n".join(err)


def test_a_short_comparison_runs(tmp_path, monkeypatch, capsys):
    """--duration 1 used to fail: random onsets were drawn from 1 s on whatever the length."""
    argv = ["--out", str(tmp_path), "--random", "2", "--policies", "pd", "--duration", "1",
            "--jobs", "1", "--reps", "20", "--no-progress"]  # fmt: skip
    status, _ = run_cli(compare, argv, monkeypatch, capsys, "flexarm-compare")
    assert status == 0
    rows = json.loads((tmp_path / "results.json").read_text())
    randoms = [r for r in rows if r["scenario"].startswith("random_")]
    assert len(randoms) == 2 and all(0 <= r["onset_time"] <= 0.8 for r in randoms)
