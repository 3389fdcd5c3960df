"""flexarm-fdi-benchmark end to end: a third-party detector scored by the console script."""

import json
import sys

import numpy as np
import pytest

from flexarm_gym.agents.experiments.fdi_benchmark import leaderboard_markdown
from flexarm_gym.fdi import Detection, Detector
from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.data import LabelledData
from flexarm_gym.scripts import fdi_benchmark


class EncoderJump(Detector):
    """A third party's detector in a few lines: a fixed threshold on an encoder's rate.

    A reading that moves faster than the arm can (5 rad/s here, the PD's rates are below 1)
    names that encoder.
    """

    name = "encoder_jump"

    def update(self, readings, commanded_torque, t):
        dt = 1e-3
        rate = np.abs(np.diff(readings.outputs[:, :, :2], axis=1)).max(axis=1) / dt  # (N, 2)
        score = rate.max(axis=1) / 5.0
        alarm = score >= 1.0
        label = np.where(alarm, np.where(rate[:, 0] >= rate[:, 1], L.SENSOR_CODES[0],
                                         L.SENSOR_CODES[1]), L.NONE)  # fmt: skip
        return Detection(alarm, label, score)


def run_cli(argv, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["flexarm-fdi-benchmark", *argv])
    try:
        status = fdi_benchmark.cli()
    except SystemExit as exit_:
        status = exit_.code
    return status, capsys.readouterr()


def test_a_third_party_detector_is_scored_end_to_end(tmp_path, monkeypatch, capsys):
    minari = pytest.importorskip("minari")
    argv = ["--out", str(tmp_path), "--quick", "--detector", "test_fdi_benchmark:EncoderJump",
            "--settings", "ideal", "ood", "--no-progress", "--minari", "--save-data"]  # fmt: skip
    status, captured = run_cli(argv, monkeypatch, capsys)
    assert status == 0, captured.err
    # The splits as Minari datasets, with the per-step labels the protocol scores.
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "data" / "minari"))
    test = minari.load_dataset("flexarm-fdi/ideal-test-v0")
    assert test.total_episodes == 8 and test.storage.metadata["flexarm_labels"] == list(L.LABELS)
    episode = next(test.iterate_episodes())
    data = LabelledData.load(tmp_path / "data" / "ideal_test.npz")
    n, k = int(data.length[0]), data.samples_per_step
    assert episode.infos["samples"].shape == (n + 1, k, 3)
    np.testing.assert_array_equal(episode.observations, data.outputs[0, : n * k + 1 : k])
    np.testing.assert_array_equal(episode.actions, data.u[0, :n])
    np.testing.assert_array_equal(episode.infos["label"][1:], data.labels[0, :n])
    assert set(minari.list_local_datasets()) == {
        f"flexarm-fdi/{s}-{split}-v0" for s in ("ideal", "ood")
        for split in ("train", "validation", "test")
    }  # fmt: skip
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["finished"] is True
    assert {"leaderboard.md", "leaderboard.json", "roc.png", "delays.png",
            "confusion.png"} <= set(manifest["files"])  # fmt: skip
    result = json.loads((tmp_path / "leaderboard.json").read_text())
    rows = {(r["detector"], r["setting"]): r for r in result["results"]}
    assert set(rows) == {("encoder_jump", s) for s in ("ideal", "ood")}
    ideal = rows[("encoder_jump", "ideal")]["summary"]
    # The quick test split: 2 episodes of each group; the jump detector sees the two sensor
    # biases that land on an encoder, never a fault-free episode (noise-free readings).
    assert ideal["episodes"] == 8 and ideal["false_alarms"] == 0
    sensor_row = L.CLASS_NAMES.index("sensor")
    assert ideal["class_confusion"][0][0] == 2
    assert sum(ideal["class_confusion"][sensor_row]) == 2
    assert (tmp_path / "leaderboard.md").read_text() == leaderboard_markdown(result)
    # The caption says which label the class F1 lets a link-1 contact share.
    caption = leaderboard_markdown(result).split("\n\n")[0]
    for event, shared in L.SHARED_LABELS:
        assert f"`{L.LABELS[event]}` event isolated as `{L.LABELS[shared]}`" in caption
    assert "f1_strict" in caption
    assert "encoder_jump | ideal" in captured.out


def test_a_bad_detector_path_is_one_error_line_before_any_file(tmp_path, monkeypatch, capsys):
    status, captured = run_cli(["--out", str(tmp_path / "o"), "--detector", "nope"],
                               monkeypatch, capsys)  # fmt: skip
    err = captured.err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "unknown detector 'nope'" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv", [["--settings", "paper"], ["--detectors", "magic"]])
def test_bad_choices_are_refused_by_the_parser(argv, monkeypatch, capsys):
    status, captured = run_cli(argv, monkeypatch, capsys)
    assert status == 2 and "error" in captured.err


@pytest.mark.slow
def test_the_docs_quick_leaderboard_is_the_commands_output(tmp_path, monkeypatch, capsys):
    """docs/guides/fdi_benchmark.md includes docs/results/fdi_quick_leaderboard.md: the
    --quick run's leaderboard.md as refresh_docs copies it (the run is seeded: the same
    table, digit for digit), below the header line refresh_docs writes (the command, the
    commit and the day, which differ from this run's). Minutes of CPU."""
    from pathlib import Path

    from flexarm_gym.scripts.refresh_docs import command_tables

    out = tmp_path / "fdi-quick"  # refresh_docs' folder of the --quick run
    status, captured = run_cli(["--out", str(out), "--quick", "--no-progress"],
                               monkeypatch, capsys)  # fmt: skip
    assert status == 0, captured.err
    copied = command_tables(tmp_path)[0]["fdi_quick_leaderboard"]
    docs = Path(__file__).resolve().parent.parent / "docs" / "results"
    header, _, body = (docs / "fdi_quick_leaderboard.md").read_text().partition("\n")
    assert header.startswith("*Generated by `flexarm-fdi-benchmark --quick")
    assert body == copied.partition("\n")[2]


def test_the_learned_detectors_are_scored_and_a_resumed_run_reuses_them(
    tmp_path, monkeypatch, capsys
):
    """--quick with the learned baselines (the fdi extra) and the third party's detector in
    the realistic setting; then --resume takes every row from jobs/ (no episode is generated
    again) and writes the same leaderboard."""
    pytest.importorskip("torch")
    pytest.importorskip("pyod")
    argv = ["--out", str(tmp_path), "--quick", "--settings", "realistic", "--detectors",
            "pyod_iforest", "cnn_classifier", "hybrid_classifier", "--detector",
            "test_fdi_benchmark:EncoderJump"]  # fmt: skip
    status, captured = run_cli(argv, monkeypatch, capsys)
    assert status == 0, captured.err
    result = json.loads((tmp_path / "leaderboard.json").read_text())
    rows = {r["detector"]: r for r in result["results"]}
    assert set(rows) == {"pyod_iforest", "cnn_classifier", "hybrid_classifier", "encoder_jump"}
    for name in ("pyod_iforest", "cnn_classifier", "hybrid_classifier"):
        summary = rows[name]["summary"]
        assert summary["episodes"] == 8  # the quick run: one training seed
        assert [s["seed"] for s in rows[name]["training_seeds"]] == [0]
        assert 0.0 <= summary["auroc"] <= 1.0
    # The forest alarms without isolating: every detected event is isolated as none.
    forest = np.asarray(rows["pyod_iforest"]["summary"]["class_confusion"])
    assert forest[1:, 1:].sum() == 0
    table = (tmp_path / "leaderboard.md").read_text()
    status, captured = run_cli([*argv, "--resume"], monkeypatch, capsys)
    assert status == 0, captured.err
    assert "episodes in" not in captured.out and captured.out.count("reused from") == 4
    assert (tmp_path / "leaderboard.md").read_text() == table


def test_a_resumed_run_reuses_a_row_only_of_the_same_code_and_ood_trains_without_friction(
    tmp_path, monkeypatch, capsys
):
    """--resume reruns a stored row once the package's code differs (its digest is part of
    the job's fingerprint); ood's train and validation splits run on the realistic plant
    without its joint friction, its test split with it."""
    from flexarm_gym.agents.experiments import fdi_benchmark as benchmark

    argv = ["--out", str(tmp_path), "--quick", "--settings", "ood", "--detector",
            "test_fdi_benchmark:EncoderJump", "--save-data"]  # fmt: skip
    status, captured = run_cli(argv, monkeypatch, capsys)
    assert status == 0, captured.err
    result = json.loads((tmp_path / "leaderboard.json").read_text())
    ood = result["settings"]["ood"]
    assert "joint_friction" in ood["env"] and "joint_friction" not in ood["train_env"]
    assert {k: v for k, v in ood["env"].items() if k != "joint_friction"} == ood["train_env"]
    for split, friction in (("train", False), ("validation", False), ("test", True)):
        meta = LabelledData.load(tmp_path / "data" / f"ood_{split}.npz").meta
        assert ("joint_friction" in meta["env_kwargs"]) is friction, split
    status, captured = run_cli([*argv[:-1], "--resume"], monkeypatch, capsys)
    assert status == 0 and captured.out.count("reused from") == 1, captured.out
    monkeypatch.setattr(benchmark, "_code_digest", lambda: "another revision")
    status, captured = run_cli([*argv[:-1], "--resume"], monkeypatch, capsys)
    assert status == 0 and "reused from" not in captured.out, captured.out
