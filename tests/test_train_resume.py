"""Killed training runs resume without losing work (updates, Monitor rows, evaluations, best)."""

import json
import os
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from helpers import tiny_hyperparams

from flexarm_gym.agents.experiments.outputs import read_manifest
from flexarm_gym.agents.experiments.train import cli, latest_checkpoint, train

TOTAL = 160
CHECKPOINT_FREQ = 32


def monitor_rows(folder):
    """Episode rows of every SB3 Monitor file in ``folder`` (a JSON line, a header, rows)."""
    rows = []
    for path in sorted(folder.glob("*.monitor.csv")):
        lines = path.read_text().splitlines()
        assert lines[0].startswith("#") and lines[1].startswith("r,l,t")
        rows += [(path.name, line) for line in lines[2:]]
    return rows


def hyperparams(tmp_path, algo):
    path = tiny_hyperparams(tmp_path, algo)
    text = path.read_text().replace("checkpoint_freq: 20", f"checkpoint_freq: {CHECKPOINT_FREQ}")
    path.write_text(text)
    return path


def run_until_killed(run_dir, params, algo, vector, kill):
    """Train in a child process that SIGKILLs itself as ``kill`` says; its return code."""
    child = textwrap.dedent(
        f"""
        import io, os, re, signal
        import flexarm_gym.agents.experiments.train as t

        kill = {kill!r}
        saves = {{"n": 0}}
        original_save = t.ResumableCheckpoint.save
        original_write = t.atomic_write

        def save(self):
            path = original_save(self)
            saves["n"] += 1
            if kill == ("after", saves["n"]):
                os.kill(os.getpid(), signal.SIGKILL)
            return path

        def atomic_write(path, write):
            # Die half-way through writing the model file of checkpoint number kill[1].
            if kill[0] == "during" and re.fullmatch(r"model_\\d+_steps\\.zip", path.name):
                if saves["n"] + 1 == kill[1]:
                    data = io.BytesIO()
                    write(data)
                    tmp = path.with_name("." + path.name + ".tmp")
                    tmp.write_bytes(data.getvalue()[: len(data.getvalue()) // 2])
                    os.kill(os.getpid(), signal.SIGKILL)
            original_write(path, write)

        t.ResumableCheckpoint.save = save
        t.atomic_write = atomic_write
        t.train({algo!r}, "fault_aware", seed=1, timesteps={TOTAL}, out={str(run_dir)!r},
                hyperparams={str(params)!r}, progress_bar=False, vector={vector!r})
        """
    )
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    return done.returncode


@pytest.mark.parametrize(
    ("algo", "vector", "kill"),
    [
        ("ppo", False, ("after", 2)),
        ("ppo", True, ("during", 3)),
        ("sac", False, ("after", 2)),
        ("sac", False, ("during", 2)),
    ],
)
def test_killed_run_resumes_to_the_uninterrupted_counts(tmp_path, algo, vector, kill):
    params = hyperparams(tmp_path, algo)
    whole = train(algo, "fault_aware", seed=1, timesteps=TOTAL, out=tmp_path / "whole",
                  hyperparams=params, progress_bar=False, vector=vector)  # fmt: skip

    run_dir = tmp_path / "killed"
    assert run_until_killed(run_dir, params, algo, vector, kill) == -9
    checkpoint = latest_checkpoint(run_dir, needs_buffer=algo == "sac")
    assert checkpoint is not None
    # A kill during a write leaves its temporary file, never a truncated checkpoint.
    finished = sorted(p.name for p in (run_dir / "checkpoints").glob("model_*_steps.zip"))
    assert len(finished) == (kill[1] if kill[0] == "after" else kill[1] - 1)
    rows_before = monitor_rows(run_dir / "monitor")
    with np.load(run_dir / "eval" / "evaluations.npz") as ev:
        evals_before = ev["timesteps"].copy()
    best_before = json.loads((run_dir / "best_model.json").read_text())["mean_reward"]
    killed = read_manifest(run_dir)
    assert killed["finished"] is False and not (run_dir / "training.json").exists()

    resumed = train(algo, "fault_aware", seed=1, timesteps=TOTAL, out=run_dir,
                    hyperparams=params, resume=True, progress_bar=False, vector=vector)  # fmt: skip

    assert resumed["resumed_from"] == checkpoint[1]
    assert resumed["timesteps"] == whole["timesteps"]
    assert resumed["n_updates"] == whole["n_updates"] > 0
    assert resumed["segments"] == 2
    manifest = read_manifest(run_dir)
    assert manifest["finished"] is True and manifest["record"]["timesteps"] == TOTAL
    assert manifest["seeds"]["algorithm"] == 1 and len(manifest["git"]["commit"]) == 40
    assert [m["started_utc"] for m in manifest["history"]] == [killed["started_utc"]]
    assert {"training.json", "final_model.zip", "checkpoints"} <= set(manifest["files"])
    # Nothing logged before the kill is lost: Monitor rows and evaluations are appended.
    rows_after = monitor_rows(run_dir / "monitor")
    assert rows_before and set(rows_before) < set(rows_after)
    with np.load(run_dir / "eval" / "evaluations.npz") as ev:
        assert np.array_equal(ev["timesteps"][: len(evals_before)], evals_before)
        assert len(ev["timesteps"]) > len(evals_before)
        assert set(ev["segments"].tolist()) == {0, 1}
        means = ev["results"].mean(axis=1)
    best = json.loads((run_dir / "best_model.json").read_text())["mean_reward"]
    assert best >= best_before and best == pytest.approx(means.max())
    assert zipfile.is_zipfile(run_dir / "best_model.zip")
    # The wall time adds up both segments: at least the first segment's checkpointed time.
    state = json.loads(checkpoint[0].with_name(checkpoint[0].stem + ".json").read_text())
    assert resumed["wall_time_s"] >= round(state["wall_time_s"], 1)


def test_resume_falls_back_past_a_corrupt_checkpoint(tmp_path):
    params = hyperparams(tmp_path, "ppo")
    run_dir = tmp_path / "run"
    train("ppo", "blind", seed=0, timesteps=96, out=run_dir, hyperparams=params,
          progress_bar=False, vector=False)  # fmt: skip
    newest, steps = latest_checkpoint(run_dir)
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 3])  # e.g. a disk that lost the file's tail
    with pytest.warns(UserWarning, match="skipping checkpoint"):
        older = latest_checkpoint(run_dir)
    assert older is not None and older[1] < steps
    with pytest.warns(UserWarning, match="skipping checkpoint"):
        record = train("ppo", "blind", seed=0, timesteps=128, out=run_dir, hyperparams=params,
                       resume=True, progress_bar=False, vector=False)  # fmt: skip
    assert record["resumed_from"] == older[1] and record["timesteps"] >= 128


def test_resume_with_nothing_to_resume_is_an_error(tmp_path, capsys, monkeypatch):
    params = hyperparams(tmp_path, "ppo")
    with pytest.raises(ValueError, match="no valid checkpoint"):
        train("ppo", "blind", out=tmp_path / "empty", hyperparams=params, resume=True,
              progress_bar=False)  # fmt: skip
    assert not (tmp_path / "empty").exists()  # refused before anything was created
    argv = ["flexarm-train", "--algo", "ppo", "--flavour", "blind", "--resume",
            "--out", str(tmp_path / "empty"), "--hyperparams", str(params), "--no-progress"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    assert cli() == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no valid checkpoint" in err[0]
    assert os.path.basename(argv[0]) == "flexarm-train"


def test_a_fresh_run_in_a_used_folder_moves_the_earlier_run_aside(tmp_path):
    """Its evaluations and best model must not mix with the earlier run's."""
    params = hyperparams(tmp_path, "ppo")
    run_dir = tmp_path / "run"
    train("ppo", "blind", seed=0, timesteps=64, out=run_dir, hyperparams=params,
          progress_bar=False, vector=False)  # fmt: skip
    earlier = read_manifest(run_dir)
    record = train("ppo", "blind", seed=1, timesteps=32, out=run_dir, hyperparams=params,
                   progress_bar=False, vector=False)  # fmt: skip
    assert record["segments"] == 1 and record["resumed_from"] == 0
    assert read_manifest(run_dir / "previous") == earlier
    assert json.loads((run_dir / "previous" / "training.json").read_text())["seed"] == 0
    assert latest_checkpoint(run_dir)[1] == record["timesteps"]  # only this run's
    manifest = read_manifest(run_dir)
    assert manifest["finished"] is True and "history" not in manifest
