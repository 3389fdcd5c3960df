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
    assert all(tuple(r) == ROW_KEYS and r["n_steps"] == 1000 for r in rows)
    summary = (out / "summary.md").read_text()
    assert "| pd |" in summary and "| comp_pd |" in summary and "paper_case_1" in summary
    for name in ("boxplot_post_fault_rmse.png", "case1_pd.png", "case1_comp_pd.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    assert "4 episodes" in capsys.readouterr().out


def test_cli_rejects_bad_arguments(tmp_path):
    for argv in (
        ["--policies", "nope", "--random", "0"],
        ["--scenarios", "nope", "--random", "0"],
        ["--jobs", "0"],
        ["--random", "-1"],
        ["--duration", "0"],
    ):
        with pytest.raises(SystemExit):
            cmp.main(["--out", str(tmp_path), *argv])
