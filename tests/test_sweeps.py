"""Sweeps: the comparison and the FDI benchmark give the same numbers on any worker count and
on Ray, in fresh processes; a Ray run leaves no process behind; the training sweep skips
finished runs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
from helpers import tiny_hyperparams

pytest.importorskip("ray")

#: Run in a fresh interpreter: a short comparison (the PD baselines and two shipped learned
#: policies, on a paper case and a random scenario) on each backend argv[2:] names, in turn;
#: the rows, but for their wall time, to the JSON file argv[1] (mode -> rows).
_CHILD = textwrap.dedent(
    """
    import json, sys
    from flexarm_gym.agents.experiments import evaluation as ev
    from flexarm_gym.agents.experiments.rollout import job_backend

    out, modes = sys.argv[1], sys.argv[2:]
    methods = ev.available_methods()
    suite = [s for s in ev.build_suite(1, 0, 1.0) if s.name in ("paper_case_3", "random_000")]
    chosen = ("pd", "comp_pd", "ppo_fault_aware", "ppo_compensated")
    jobs = ev.comparison_jobs(suite, {m: methods[m][:1] for m in chosen}, 1.0)
    result = {}
    for mode in modes:
        backend, workers = {"1": ("process", 1), "2": ("process", 2), "ray": ("ray", 2)}[mode]
        with job_backend(backend, num_cpus=2 if backend == "ray" else None):
            rows = ev.run_comparison(jobs, workers)
        result[mode] = [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]
    with open(out, "w") as f:
        json.dump(result, f)
    """
)


def _processes_mentioning(text: str) -> list[str]:
    """Command lines of the live processes that mention ``text`` (this one left out)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            found.append(f"{entry.name}: {cmdline[:200]}")
    return found


def test_the_comparison_gives_the_same_numbers_with_1_and_2_workers_and_on_ray(tmp_path):
    # A short Ray temp dir of its own (Unix socket paths are limited to ~107 characters),
    # so that the processes Ray started can be found afterwards.
    ray_tmp = tempfile.mkdtemp(prefix="fxr", dir="/tmp")
    try:
        env = {**os.environ, "RAY_TMPDIR": ray_tmp}
        # Two fresh interpreters side by side: one runs the episodes in itself, then on a local
        # Ray (whose workers are new processes Ray starts); the other in a pool of 2 processes.
        children = {}
        for modes in (("1", "ray"), ("2",)):
            out = tmp_path / f"rows_{'_'.join(modes)}.json"
            children[out] = subprocess.Popen(
                [sys.executable, "-c", _CHILD, str(out), *modes], env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
        rows = {}
        for out, child in children.items():
            _, stderr = child.communicate(timeout=300)
            assert child.returncode == 0, stderr[-3000:]
            rows.update(json.loads(out.read_text()))
        assert len(rows["1"]) == 8
        assert [(r["policy"], r["scenario"]) for r in rows["1"]][:4] == [
            ("pd", "paper_case_3"), ("comp_pd", "paper_case_3"),
            ("ppo_fault_aware", "paper_case_3"), ("ppo_compensated", "paper_case_3"),
        ]  # fmt: skip
        assert rows["2"] == rows["1"]  # exactly: every float, every detection, every label
        assert rows["ray"] == rows["1"]
        assert _processes_mentioning(ray_tmp) == []
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)  # Ray's sessions: logs, sockets


def test_the_fdi_benchmark_writes_the_same_leaderboard_on_ray_and_resumes_there(tmp_path):
    """flexarm-fdi-benchmark --quick (the ideal setting, two monitors) in this process and on a
    local Ray of 2 CPUs: the same leaderboard.json byte for byte. Then --resume on Ray takes
    both rows from jobs/, generates no episode, moves the first run to previous/ and writes
    the same file again; no Ray process is left."""
    ray_tmp = tempfile.mkdtemp(prefix="fxr", dir="/tmp")
    try:
        env = {**os.environ, "RAY_TMPDIR": ray_tmp}
        base = [sys.executable, "-m", "flexarm_gym.scripts.fdi_benchmark", "--quick",
                "--settings", "ideal", "--detectors", "paper_monitor", "observer_monitor"]  # fmt: skip
        runs = {"local": ["--jobs", "1"], "ray": ["--ray", "--jobs", "2"]}
        children = []  # side by side, as the comparison's test runs them
        for name, flags in runs.items():
            command = [*base, *flags, "--out", str(tmp_path / name)]
            children.append(subprocess.Popen(command, env=env, text=True,
                                             stdout=subprocess.PIPE, stderr=subprocess.PIPE))  # fmt: skip
        for child in children:
            stdout, stderr = child.communicate(timeout=300)
            assert child.returncode == 0, stderr[-3000:]
            assert "ideal: 16 episodes in" in stdout, stdout
        local = (tmp_path / "local" / "leaderboard.json").read_bytes()
        assert (tmp_path / "ray" / "leaderboard.json").read_bytes() == local
        assert len(json.loads(local)["results"]) == 2 and "timings" not in json.loads(local)
        resumed = subprocess.run(
            [*base, *runs["ray"], "--out", str(tmp_path / "ray"), "--resume"], env=env,
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert resumed.returncode == 0, resumed.stderr[-3000:]
        assert "episodes in" not in resumed.stdout
        assert resumed.stdout.count("reused from") == 2, resumed.stdout
        out = tmp_path / "ray"
        assert (out / "leaderboard.json").read_bytes() == local
        assert (out / "previous" / "leaderboard.json").read_bytes() == local
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["finished"] is True and manifest["record"]["backend"] == "Ray (local)"
        # The times of the resumed run: only what it ran (the figures), none of the reused jobs.
        assert set(manifest["record"]["timings"]["phases"]) == {"figures"}
        first = json.loads((out / "previous" / "manifest.json").read_text())["record"]
        assert {"data", "scoring"} <= set(first["timings"]["phases"])
        assert _processes_mentioning(ray_tmp) == []
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_the_cli_flags_choose_the_backend(monkeypatch):
    import argparse

    from flexarm_gym.agents.experiments import cli, rollout

    calls = []
    monkeypatch.setattr(rollout, "job_backend", lambda *a, **k: calls.append((a, k)))
    parser = cli.parser("test")
    cli.add_jobs(parser)
    cli.add_backend(parser)
    for argv in ([], ["--ray", "--jobs", "3", "--oversubscribe"], ["--address", "head:6379"]):
        cli.backend(parser.parse_args(argv))
    assert calls == [
        (("process",), {}),
        (("ray",), {"num_cpus": 3}),
        (("ray",), {"address": "head:6379"}),
    ]
    assert isinstance(parser.parse_args([]), argparse.Namespace)


def test_the_training_sweep_skips_finished_runs(tmp_path, monkeypatch):
    from flexarm_gym.agents.experiments import train as t

    params = tiny_hyperparams(tmp_path, "ppo")
    records = t.train_sweep("ppo", "blind", [0, 1], tmp_path / "sweep", hyperparams=params)
    assert [r["seed"] for r in records] == [0, 1]
    for seed in (0, 1):
        assert (tmp_path / "sweep" / f"ppo_blind_{seed}" / "training.json").is_file()
    trained = []
    monkeypatch.setattr(t, "train", lambda *a, **k: trained.append(k["seed"]) or {"seed": -1})
    again = t.train_sweep("ppo", "blind", [0, 1, 2], tmp_path / "sweep", hyperparams=params)
    assert trained == [2]  # seeds 0 and 1 are not trained again
    assert again[:2] == records and again[2] == {"seed": -1}
    with pytest.raises(ValueError, match="distinct"):
        t.train_sweep("ppo", "blind", [1, 1], tmp_path / "x", hyperparams=params)
    with pytest.raises(ValueError, match="seeds must be ints"):
        t.train_sweep("ppo", "blind", [2**31], tmp_path / "x", hyperparams=params)


def test_the_training_sweep_writes_its_own_manifest(tmp_path):
    """flexarm-train-sweep's folder says finished only when every seed's run is."""
    from flexarm_gym.agents.experiments import train as t
    from flexarm_gym.agents.experiments.outputs import read_manifest

    params = tiny_hyperparams(tmp_path, "ppo")
    out = tmp_path / "sweep"
    argv = ["--algo", "ppo", "--flavour", "blind", "--seeds", "0", "1", "--out", str(out),
            "--hyperparams", str(params), "--no-progress"]  # fmt: skip
    t.sweep_main(argv)
    manifest = read_manifest(out)
    assert manifest["finished"] is True and manifest["program"] == "flexarm-train-sweep"
    assert manifest["seeds"] == {"training": [0, 1]}
    runs = manifest["record"]["runs"]
    assert [r["seed"] for r in runs] == [0, 1]
    assert [r["folder"] for r in runs] == ["ppo_blind_0", "ppo_blind_1"]
    assert all(r["timesteps"] > 0 for r in runs)
    # Run again with one more seed: the sweep continues, and keeps the earlier manifest.
    t.sweep_main([*argv[:7], "2", *argv[7:]])
    again = read_manifest(out)
    assert again["finished"] is True and [r["seed"] for r in again["record"]["runs"]] == [0, 1, 2]
    assert again["history"][0]["record"]["runs"] == runs
