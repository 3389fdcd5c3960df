"""End-to-end test of the comparison script (flexarm-compare); its logic is tested in
test_evaluation.py."""

from __future__ import annotations

import json

import pytest
from helpers import load_script

from flexarm_gym.agents.evaluation import ROW_KEYS

cmp = load_script("compare")


def test_main_writes_its_files(tmp_path, capsys):
    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "1", "--duration", "2", "--jobs", "1",
            "--policies", "pd", "comp_pd", "--scenarios", "paper_case_1", "random_000",
            "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    rows = json.loads((out / "results.json").read_text())
    assert [(r["policy"], r["scenario"]) for r in rows] == [
        (p, s) for s in ("paper_case_1", "random_000") for p in ("pd", "comp_pd")
    ]
    keys = (*ROW_KEYS, "suite_seed", "reset_seed")
    assert all(tuple(r) == keys and r["n_steps"] == 1000 for r in rows)
    assert all(r["suite_seed"] == 0 for r in rows)
    summary = (out / "summary.md").read_text()
    assert "| pd |" in summary and "| comp_pd |" in summary and "paper_case_1" in summary
    for name in ("boxplot_post_fault_rmse.png", "case1_pd.png", "case1_comp_pd.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    assert "4 episodes" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["finished"] is True and manifest["program"] == "flexarm-compare"
    assert manifest["seeds"] == {"suite": 0, "reset": 0} and manifest["arguments"]["random"] == 1
    assert sorted(manifest["files"]) == sorted(
        ["results.json", "summary.md", "boxplot_post_fault_rmse.png", "case1_pd.png",
         "case1_comp_pd.png"]
    )  # fmt: skip
    assert manifest["started_utc"] <= manifest["ended_utc"]
    assert not any(p.name.startswith(".") for p in out.iterdir())  # no stage, no temporary


def test_a_rerun_moves_the_earlier_results_aside(tmp_path, capsys):
    out = tmp_path / "compare"
    argv = ["--out", str(out), "--random", "0", "--duration", "1", "--jobs", "1",
            "--policies", "pd", "--scenarios", "paper_case_1", "--no-progress"]  # fmt: skip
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
    ):
        with pytest.raises(SystemExit):
            cmp.main(["--out", str(tmp_path), *argv])
