"""End-to-end tests of the demo, benchmark and plant-realism scripts and their shared CLI set-up.

(The comparison, case-study and calibration scripts have theirs in test_compare.py,
test_case_studies.py and test_calibration.py.)
"""

from __future__ import annotations

import json

import pytest
from helpers import load_script

from flexarm_gym.agents.experiments import cli


def test_demo_prints_the_timeline_and_detects_the_fault(capsys):
    summary = load_script("demo").main(["--case", "2", "--duration", "6"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line[:6].strip() in {"1.0", "5.0", "6.0"}]
    assert len(rows) == 3 and "joint_2" in rows[-1]  # one row per second
    assert 5.0 <= summary["first_detection_time"] <= 5.002
    assert summary["joint_detection_times"][1] == summary["first_detection_time"]
    assert len(summary["rmse_before_onset"]) == 2 and len(summary["rmse_after_onset"]) == 2


def test_benchmark_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "nested" / "bench.json"
    results = load_script("benchmark").main(
        ["--steps", "50", "--repeats", "1", "--sizes", "2", "--out", str(out)]
        + ["--wait-policy", "PASSIVE"]
    )
    written = json.loads(out.read_text())
    assert written["vector"].keys() == {"2"} and written["single"]["flexarm_v0_steps_per_s"] > 0
    # The vector env again in a process of its own, under the asked OpenMP waiting policy.
    assert written["vector_wait_policy"]["policy"] == "PASSIVE"
    assert written["vector_wait_policy"]["rates"].keys() == {"2"}
    assert written["vector_wait_policy"]["rates"]["2"] > 0
    assert written["case_studies"]["simulated_s"] == pytest.approx(120.0)
    # the paper's fault-free run: the residual stays at the integration floor
    assert 0.0 < written["fault_free_residual_floor_Nm"] < 1e-5
    assert results["case_studies"] == written["case_studies"]
    printed = capsys.readouterr().out
    assert "real-time factor" in printed and "OMP_WAIT_POLICY=PASSIVE" in printed
    manifest = json.loads((out.parent / "bench.manifest.json").read_text())
    # and the markdown table the speed guide includes (scripts/refresh_docs.py)
    assert manifest["finished"] is True and manifest["files"] == ["bench.json", "bench.md"]


def test_shared_cli_arguments(tmp_path):
    p = cli.parser("Title line.\n\nMore text.")
    assert p.description == "Title line."
    cli.add_out(p, "results/x")
    cli.add_jobs(p, 2, "--workers")
    cli.add_seed(p)
    cli.add_duration(p, 5.0)
    cli.add_no_progress(p)
    a = p.parse_args([])
    assert (str(a.out), a.jobs, a.seed, a.duration, a.no_progress) == (
        "results/x",
        2,
        0,
        5.0,
        False,
    )
    a = p.parse_args(
        ["--workers", "3", "--oversubscribe", "--out", str(tmp_path / "a" / "b"), "--no-progress"]
    )
    assert a.jobs == 3 and a.no_progress
    assert cli.out_dir(a.out).is_dir()
    assert cli.out_file(tmp_path / "c" / "f.json").parent.is_dir()
    for bad in (["--jobs", "0"], ["--seed", "-1"], ["--duration", "nan"], ["--duration", "x"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)


def test_list_policies_prints_every_shipped_run_with_its_record():
    from flexarm_gym.agents.learned import policy_record, shipped_policies

    text = load_script("list_policies").main([])
    for folder in shipped_policies():
        record = policy_record(folder)
        assert f"| `{record['name']}` | {record['method']} | {record['flavour']} |" in text
        if record["commit"] is not None:
            assert f"`{record['commit'][:10]}`" in text


def test_plant_realism_writes_the_table_the_model_guide_includes(tmp_path, capsys):
    from flexarm_gym.agents.experiments.plant_realism import REALISM_CASES
    from flexarm_gym.scripts import refresh_docs

    out = tmp_path / "results" / "plant_realism"
    table = load_script("plant_realism").main(["--duration", "0.2", "--out", str(out)])
    assert capsys.readouterr().out.startswith(table)
    assert (out / "plant_realism.md").read_text() == table
    rows = json.loads((out / "plant_realism.json").read_text())["rows"]
    assert [r["case"] for r in rows] == list(REALISM_CASES)
    # The paper's plant: the residual stays at the integration floor (as the benchmark's);
    # the unmodelled friction is read at once, above the threshold.
    assert max(rows[0]["peak"]) < 1e-5 and all(len(r["peak"]) == 2 for r in rows)
    friction = rows[list(REALISM_CASES).index("viscous + Coulomb (the settings' example)")]
    assert max(friction["ratio"]) > 1
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["finished"] is True
    assert set(manifest["files"]) == {"plant_realism.md", "plant_realism.json"}
    # refresh_docs copies it under the command line it was run with.
    docs = tmp_path / "docs"
    argv = ["--no-compare", "--results", str(tmp_path / "results"), "--docs", str(docs)]
    tables = refresh_docs.main([*argv, "--readme", str(tmp_path / "absent.md")])
    copied = (docs / "results" / "plant_realism.md").read_text()
    assert copied == tables["plant_realism"] and copied.endswith(table)
    assert copied.startswith("*Generated by `flexarm-plant-realism --duration 0.2 --out ")
