"""Command-line programs: bad input ends in one error line and exit status 2, before work."""

import importlib.util
import json
import types

import pytest
from helpers import load_script, run_cli

from flexarm_gym.agents.experiments import train
from flexarm_gym.scripts import calibrate_thresholds, compare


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


# Every flag of the comparison and the calibration, and the other programs' checked flags:
# a bad value is one line naming it, exit status 2, and no run started (no manifest).
# (module, program name, argv, text the error line must contain)
COMPARE = [
    *(["--random", v] for v in ("-1", "nan", "abc", "", "1e300", "2.5")),
    *(["--seed", v] for v in ("-1", "abc", "1e300")),
    *(["--duration", v] for v in ("-1", "0", "nan", "inf", "abc", "", "0.001", "1e300")),
    *(["--jobs", v] for v in ("0", "-1", "abc")),
    ["--policies", "nope"],
    ["--policies", ""],
    ["--scenarios", "nope"],
    ["--policy-dirs", "/nonexistent"],
    ["--out", ""],
]
CALIBRATE = [
    *(["--episodes", v] for v in ("0", "-1", "abc")),
    *(["--model-error", v] for v in ("-0.1", "nan", "inf", "0.4", "abc")),
    *(["--duration", v] for v in ("0", "nan", "0.001", "1e300")),
    ["--seed", "-1"],
    *(["--false-alarm-rate", v] for v in ("0", "1", "-0.5", "nan", "abc")),
    *(["--margin", v] for v in ("0", "-1", "inf")),
    *(["--random", v] for v in ("0", "-1", "abc")),
    *(["--paper-draws", v] for v in ("0", "abc")),
    ["--jobs", "0"],
    ["--workers", "-1"],
    *(["--noise", v] for v in ("-1", "nan", "inf", "abc")),
    *(["--rate-noise", v] for v in ("-1", "inf")),
    ["--state-source", "camera"],
    *(["--disturbance-std", v] for v in ("0", "-1", "nan")),
    *(["--gain", v] for v in ("0", "-1", "nan", "inf")),
    *(["--blanking", v] for v in ("-1", "nan", "20")),
    *(["--uncertainty", v] for v in ("-1", "nan", "2")),
    *(["--scale", v] for v in ("-1", "inf")),
    *(["--roc-model-errors", v] for v in ("abc", "0,,0.01", "-1", "0.5", "nan")),
    ["--preset", "quiet"],
    ["--out", ""],
]
TRAIN = [
    ["--algo", "ppo", "--flavour", "blind", "--timesteps", "0"],
    ["--algo", "ppo", "--flavour", "blind", "--seed", "-1"],
    ["--flavour", "blind", "--algo", "dqn"],
    ["--algo", "ppo", "--flavour", "blind", "--vector", "maybe"],
    *(["--algo", "ppo", "--flavour", "blind", "--ship", v] for v in ("", "../x", "a/b", ".x")),
    ["--algo", "ppo", "--flavour", "blind", "--hyperparams", "/nonexistent.yml"],
]
OTHERS = [
    ("case_studies", "flexarm-case-studies", ["--cases", "5"]),
    ("case_studies", "flexarm-case-studies", ["--threshold", "nan"]),
    ("case_studies", "flexarm-case-studies", ["--gain", "0"]),
    ("case_studies", "flexarm-case-studies", ["--duration", "1e300"]),
    ("benchmark", "flexarm-benchmark", ["--steps", "0"]),
    ("benchmark", "flexarm-benchmark", ["--threads", "0"]),
    ("benchmark", "flexarm-benchmark", ["--sizes", "0"]),
    ("benchmark", "flexarm-benchmark", ["--sizes", "64", "1000000000"]),
    ("benchmark", "flexarm-benchmark", ["--out", ""]),
    ("demo", "flexarm-demo", ["--case", "0"]),
    ("demo", "flexarm-demo", ["--duration", "nan"]),
    ("demo", "flexarm-demo", ["--seed", "-1"]),
    ("record_video", "flexarm-video", ["--case", "5"]),
    ("record_video", "flexarm-video", ["--duration", "0.001"]),
    ("record_dataset", "flexarm-dataset", ["--policy", "nope"]),
    ("record_dataset", "flexarm-dataset", ["--episodes", "0"]),
    ("record_dataset", "flexarm-dataset", ["--scenarios", "random"]),
    ("record_dataset", "flexarm-dataset", ["--path", ""]),
    ("terminations", "flexarm-terminations", ["--torques", "nan"]),
    ("terminations", "flexarm-terminations", ["--torques", "abc"]),
    ("terminations", "flexarm-terminations", ["--jobs", "0"]),
    ("terminations", "flexarm-terminations", ["--compare", "/nonexistent"]),
]
if importlib.util.find_spec("minari") is not None:
    OTHERS.append(("record_dataset", "flexarm-dataset", ["--dataset-id", "no version"]))


def assert_refused_in_one_line(status, err, name, argv, out):
    assert status == 2, (argv, err)
    assert len(err) == 1 and err[0].startswith(f"{name}: error:"), (argv, err)
    value = argv[-1]
    if value:
        assert value in err[0], (argv, err)  # the message names the bad value
    assert not any(out.rglob("*manifest.json")), argv  # refused before any run started


@pytest.mark.parametrize("argv", COMPARE, ids=" ".join)
def test_every_bad_compare_argument_is_one_line(argv, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    full = ["--out", str(out), "--random", "0", "--policies", "pd", "--no-progress", *argv]
    status, err = run_cli(compare, full, monkeypatch, capsys, "flexarm-compare")
    assert_refused_in_one_line(status, err, "flexarm-compare", argv, tmp_path)


@pytest.mark.parametrize("argv", CALIBRATE, ids=" ".join)
def test_every_bad_calibrate_argument_is_one_line(argv, tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    status, err = run_cli(
        calibrate_thresholds, ["--out", str(out), *argv], monkeypatch, capsys, "flexarm-calibrate"
    )
    assert_refused_in_one_line(status, err, "flexarm-calibrate", argv, tmp_path)


def test_noise_minus_one_is_refused_not_run_noise_free(monkeypatch, capsys):
    """It used to run without noise while printing "noise -1 rad"."""
    with pytest.raises(SystemExit):
        calibrate_thresholds.parse_args(["--noise", "-1"])
    assert "--noise: must be a finite number >= 0, got '-1'" in capsys.readouterr().err


@pytest.mark.parametrize("argv", TRAIN, ids=" ".join)
def test_bad_train_arguments_are_one_line(argv, tmp_path, monkeypatch, capsys):
    status, err = run_cli(
        train, ["--out", str(tmp_path / "o"), *argv], monkeypatch, capsys, "flexarm-train"
    )
    assert_refused_in_one_line(status, err, "flexarm-train", argv, tmp_path)


def test_a_broken_hyperparameter_file_is_one_line(tmp_path, monkeypatch, capsys):
    broken = tmp_path / "broken.yml"
    broken.write_text("Flexarm-v0-blind: [1\n")
    argv = ["--algo", "ppo", "--flavour", "blind", "--out", str(tmp_path / "o"),
            "--hyperparams", str(broken)]  # fmt: skip
    status, err = run_cli(train, argv, monkeypatch, capsys, "flexarm-train")
    assert status == 2 and len(err) == 1 and "not valid YAML" in err[0], err
    not_a_table = tmp_path / "list.yml"
    not_a_table.write_text("- 1\n")
    status, err = run_cli(train, [*argv[:-1], str(not_a_table)], monkeypatch, capsys, "x")
    assert status == 2 and len(err) == 1 and "has no entry" in err[0], err


@pytest.mark.parametrize(("script", "name", "argv"), OTHERS, ids=lambda x: " ".join(x)
                         if isinstance(x, list) else x)  # fmt: skip
def test_bad_arguments_of_the_other_programs_are_one_line(
    script, name, argv, tmp_path, monkeypatch, capsys
):
    module = load_script(script)
    full = list(argv)
    if script in ("case_studies", "benchmark", "record_video", "terminations") and (
        "--out" not in argv
    ):
        full = ["--out", str(tmp_path / "o"), *argv]
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    status, err = run_cli(module, full, monkeypatch, capsys, name)
    assert_refused_in_one_line(status, err, name, argv, tmp_path)


SWEEP = [["--seeds", "-1"], ["--seeds", "0", "0"], ["--timesteps", "0"], ["--jobs", "0"],
         ["--vector", "maybe"], ["--ship", "../x"], ["--hyperparams", "/nonexistent.yml"]]  # fmt: skip


@pytest.mark.parametrize("argv", SWEEP, ids=" ".join)
def test_bad_training_sweep_arguments_are_one_line(argv, tmp_path, monkeypatch, capsys):
    sweep = types.SimpleNamespace(cli=train.sweep_cli)
    full = ["--algo", "ppo", "--flavour", "blind", "--seeds", "0", "--out", str(tmp_path / "o"),
            "--no-progress", *argv]  # fmt: skip
    status, err = run_cli(sweep, full, monkeypatch, capsys, "flexarm-train-sweep")
    assert_refused_in_one_line(status, err, "flexarm-train-sweep", argv, tmp_path)


REMAINING = [
    ("sensor_diagnosis", ["--per-group", "0"]), ("sensor_diagnosis", ["--setting", "nope"]),
    ("sensor_diagnosis", ["--duration", "nan"]), ("train_benchmark", ["--timesteps", "0"]),
    ("train_benchmark", ["--rounds", "x"]), ("list_policies", ["--bogus"]),
]  # fmt: skip


@pytest.mark.parametrize(("script", "argv"), REMAINING, ids=lambda x: " ".join(x)
                         if isinstance(x, list) else x)  # fmt: skip
def test_bad_arguments_of_the_remaining_programs_are_one_line(
    script, argv, tmp_path, monkeypatch, capsys
):
    out = [] if script == "list_policies" else ["--out", str(tmp_path / "o")]
    status, err = run_cli(load_script(script), [*out, *argv], monkeypatch, capsys, script)
    assert_refused_in_one_line(status, err, script, argv, tmp_path)
