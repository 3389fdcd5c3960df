"""End-to-end test of the comparison script (flexarm-compare); its logic is tested in
test_evaluation.py."""

from __future__ import annotations

import json

import pytest
from helpers import load_script

from flexarm_gym.agents.experiments.evaluation import ROW_KEYS

cmp = load_script("compare")


def test_main_writes_its_files(tmp_path, capsys):
    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "1", "--duration", "2", "--jobs", "1",
            "--policies", "pd", "comp_pd", "--scenarios", "paper_case_1", "fault_free",
            "random_000", "--reps", "50", "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    rows = json.loads((out / "results.json").read_text())
    assert [(r["policy"], r["scenario"]) for r in rows] == [
        (p, s) for s in ("paper_case_1", "fault_free", "random_000") for p in ("pd", "comp_pd")
    ]
    keys = (*ROW_KEYS, "suite_seed", "reset_seed")
    assert all(tuple(r) == keys and r["n_steps"] == 1000 for r in rows)
    assert all(r["suite_seed"] == 0 for r in rows)
    summary = (out / "summary.md").read_text()
    board = (out / "leaderboard.md").read_text()
    assert board.startswith("**Leaderboard** (3 scenarios") and board in summary
    assert "| pd | 1 |" in board and "| comp_pd | 1 |" in board
    details = (out / "details.md").read_text()
    assert "| pd |" in details and "paper_case_1" in details
    for name in ("boxplot_post_fault_rmse.png", "case1_pd.png", "case1_comp_pd.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    printed = capsys.readouterr().out
    assert "8 episodes" in printed  # 6 batched and the case-1 series of each method's run
    protocol = json.loads((out / "protocol.json").read_text())
    assert protocol["runs"] == {"pd": ["pd"], "comp_pd": ["comp_pd"]}
    assert protocol["reps"] == 50 and protocol["groups"]["all"] == [
        "paper_case_1", "fault_free", "random_000"
    ]  # fmt: skip
    assert "Evaluation protocol" in details and "have a single run" in details
    for name in ("intervals", "breakdown", "improvement", "profiles", "paired"):
        assert (out / f"protocol_{name}.png").read_bytes()[:4] == b"\x89PNG", name
    assert len(list((out / "jobs").glob("*.pkl"))) == 4  # a chunk per run, a series per method

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["finished"] is True and manifest["program"] == "flexarm-compare"
    assert manifest["seeds"] == {"suite": 0, "reset": 0, "bootstrap": 0}
    assert manifest["arguments"]["random"] == 1
    assert sorted(manifest["files"]) == sorted(
        ["results.json", "protocol.json", "summary.md", "leaderboard.md", "details.md",
         "boxplot_post_fault_rmse.png", "case1_pd.png", "case1_comp_pd.png",
         *(f"protocol_{n}.png" for n in ("intervals", "breakdown", "improvement", "profiles",
                                          "paired"))]
    )  # fmt: skip
    assert manifest["started_utc"] <= manifest["ended_utc"]
    assert not any(p.name.startswith(".") for p in out.iterdir())  # no stage, no temporary


def _tiny_runs(tmp_path, seeds=(0, 1, 2)):
    """Folders of untrained PPO runs of one method ``tiny`` (blind), one per seed."""
    from stable_baselines3 import PPO

    from flexarm_gym.agents.learned import make_policy_env

    env = make_policy_env("blind", "paper_case_1", duration=0.5)
    folders = []
    for seed in seeds:
        folder = tmp_path / f"tiny_s{seed}"
        folder.mkdir()
        PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, n_steps=8, batch_size=8,
            seed=seed).save(folder / "model.zip")  # fmt: skip
        config = {"name": f"tiny_s{seed}", "method": "tiny", "algo": "ppo", "flavour": "blind",
                  "training": {"seed": seed}}  # fmt: skip
        (folder / "config.json").write_text(json.dumps(config))
        folders.append(str(folder))
    env.close()
    return folders


def test_the_leaderboard_is_the_protocols_and_the_console_is_short(tmp_path, capsys):
    from flexarm_gym.agents.experiments import protocol as pr

    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "1", "--duration", "1", "--jobs", "1",
            "--policies", "pd", "comp_pd", "tiny", "--policy-dirs", *_tiny_runs(tmp_path),
            "--scenarios", "paper_case_1", "fault_free", "random_000", "--reps", "30",
            "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    printed = capsys.readouterr().out
    assert len(printed.splitlines()) <= 30
    board = (out / "leaderboard.md").read_text()
    assert board in printed  # the console opens with the leaderboard itself
    # One case-1 figure per method, of its median run by the case-1 score.
    assert sorted(p.name for p in out.glob("case1_*.png")) == [
        "case1_comp_pd.png", "case1_pd.png", "case1_tiny.png"
    ]  # fmt: skip
    rows = json.loads((out / "results.json").read_text())
    case_1 = sorted((pr.scenario_score(r), r["run"]) for r in rows
                    if r["policy"] == "tiny" and r["scenario"] == "paper_case_1")  # fmt: skip
    assert pr.median_runs(rows, "paper_case_1")["tiny"] == case_1[1][1]
    # Every number of the leaderboard is protocol.json's, to the digits shown.
    protocol = json.loads((out / "protocol.json").read_text())
    table = [line.split(" | ") for line in board.splitlines() if line.startswith("| ")][1:]
    assert [cells[0].removeprefix("| ") for cells in table] == sorted(
        protocol["runs"], key=lambda m: protocol["aggregates"]["faulted"][m]["iqm"]["point"]
    )
    for cells in table:
        method = cells[0].removeprefix("| ")
        agg = protocol["aggregates"]
        assert int(cells[1]) == len(protocol["runs"][method])
        assert cells[2] == pr._ci(agg["faulted"][method]["iqm"])
        assert cells[3] == "—"  # no residual-using method here: no blind partner
        assert cells[4] == f"{agg['fault_free'][method]['iqm']['point']:.3g}"
        assert cells[5] == f"{agg['paper_case_1'][method]['mean']['point']:.3g}"
        per_run = pr.terminations_per_run(protocol, method)  # the criterion's count
        assert cells[6].removesuffix(" |") == f"{per_run:.2g}"
    board_rows = pr.leaderboard(protocol, {"tiny": ("ppo", "blind")})
    assert [r["method"] for r in board_rows] == [c[0].removeprefix("| ") for c in table]


def test_a_killed_comparison_resumes_from_its_stored_episodes(tmp_path, monkeypatch, capsys):
    from flexarm_gym.agents.experiments import evaluation as ev

    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "1", "--duration", "0.5", "--jobs", "1",
            "--policies", "pd", "comp_pd", "--scenarios", "fault_free", "random_000",
            "--reps", "20", "--no-progress"]  # fmt: skip
    real = ev.run_comparison_unit
    ran = []

    def killed_at_the_second(unit):
        if len(ran) == 1:
            raise KeyboardInterrupt
        ran.append(unit.policy)
        return real(unit)

    # One job per run: its two scenarios side by side (a chunk).
    monkeypatch.setattr(ev, "run_comparison_unit", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        cmp.main(argv)
    assert len(list((out / "jobs").glob("*.pkl"))) == 1
    ran.clear()
    monkeypatch.setattr(ev, "run_comparison_unit", lambda u: ran.append(u.policy) or real(u))
    assert cmp.main([*argv, "--resume"]) == 0
    assert ran == ["comp_pd"]
    resumed = json.loads((out / "results.json").read_text())
    assert [(r["policy"], r["scenario"]) for r in resumed] == [
        (p, s) for s in ("fault_free", "random_000") for p in ("pd", "comp_pd")
    ]
    ran.clear()
    assert cmp.main(argv) == 0  # without --resume: everything again, the same numbers
    assert len(ran) == 2
    fresh = json.loads((out / "results.json").read_text())
    strip = [{k: v for k, v in r.items() if k != "wall_time"} for r in fresh]
    assert strip == [{k: v for k, v in r.items() if k != "wall_time"} for r in resumed]


def test_a_rerun_moves_the_earlier_results_aside(tmp_path, capsys):
    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "0", "--duration", "1", "--jobs", "1",
            "--policies", "pd", "--reps", "20", "--scenarios", "paper_case_1",
            "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    first = json.loads((out / "manifest.json").read_text())
    assert cmp.main([*argv[:-2], "fault_free", "--no-progress"]) == 0
    rows = json.loads((out / "results.json").read_text())
    assert [r["scenario"] for r in rows] == ["fault_free"]
    # case1_pd.png belongs to the first run: it went into previous/ with its manifest.
    assert not (out / "case1_pd.png").exists()
    assert (out / "previous" / "case1_pd.png").is_file()
    assert json.loads((out / "previous" / "manifest.json").read_text()) == first
    assert "case1_pd.png" not in json.loads((out / "manifest.json").read_text())["files"]


def test_cli_rejects_bad_arguments(tmp_path):
    for argv in (["--policies", "nope", "--random", "0"], ["--scenarios", "nope", "--random", "0"]):
        with pytest.raises(ValueError, match="unknown"):
            cmp.main(["--out", str(tmp_path), *argv])
    assert not (tmp_path / "manifest.json").exists()  # refused before any run started
    for argv in (
        ["--jobs", "0"],
        ["--random", "-1"],
        ["--duration", "0"],
        ["--reps", "5"],
        ["--ray", "--address", "head:6379"],
    ):
        with pytest.raises(SystemExit):
            cmp.main(["--out", str(tmp_path), *argv])


def test_error_bars_never_have_negative_lengths():
    """A percentile interval may miss its point; a zero-width one may sit a rounding off."""
    points, (below, above) = cmp._bars([
        {"point": 1.0, "low": 1.0 + 1e-16, "high": 1.0 - 1e-16},
        {"point": 2.0, "low": 1.5, "high": 3.0},
    ])  # fmt: skip
    assert points.tolist() == [1.0, 2.0]
    assert below.tolist() == [0.0, 0.5] and above.tolist() == [0.0, 1.0]


def test_the_default_comparison_adds_the_headline_with_its_shield(tmp_path, monkeypatch, capsys):
    """Without --policies the headline (known from the episodes) also runs shielded."""
    from stable_baselines3 import PPO

    from flexarm_gym.agents.learned import make_policy_env

    folders = []
    for method, flavour in (("tinyb", "blind"), ("tinyc", "compensated")):
        env = make_policy_env(flavour, "paper_case_1", duration=0.5)
        folder = tmp_path / f"{method}_s0"
        folder.mkdir()
        PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, n_steps=8, batch_size=8,
            seed=0).save(folder / "model.zip")  # fmt: skip
        config = {"name": f"{method}_s0", "method": method, "algo": "ppo", "flavour": flavour,
                  "training": {"seed": 0}}  # fmt: skip
        (folder / "config.json").write_text(json.dumps(config))
        folders.append(str(folder))
        env.close()
    real = cmp.available_methods
    keep = ("pd", "comp_pd", "tinyb", "tinyc")
    monkeypatch.setattr(
        cmp, "available_methods", lambda dirs: {m: r for m, r in real(dirs).items() if m in keep}
    )
    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "1", "--duration", "0.5", "--jobs", "1",
            "--policy-dirs", *folders, "--scenarios", "paper_case_1", "fault_free",
            "random_000", "--reps", "20", "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    rows = json.loads((out / "results.json").read_text())
    shielded = [r for r in rows if r["policy"] == "tinyc+shield_arm"]
    assert [(r["run"], r["scenario"]) for r in shielded] == [
        ("tinyc_s0+shield_arm", s) for s in ("paper_case_1", "fault_free", "random_000")
    ]
    protocol = json.loads((out / "protocol.json").read_text())
    assert protocol["headline"]["method"] in ("tinyc", "tinyc+shield_arm")
    assert set(protocol["headline_checks"]) == {"tinyc", "tinyc+shield_arm"}
    printed = capsys.readouterr().out
    assert "Headline claim for tinyc vs tinyb" in printed
    assert "Headline claim for tinyc+shield_arm vs tinyb" in printed
    # --headline-shield none: the methods alone.
    assert cmp.main([*argv, "--headline-shield", "none"]) == 0
    assert {r["policy"] for r in json.loads((out / "results.json").read_text())} == set(keep)
