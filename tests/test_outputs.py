"""Durable outputs: atomic files, the run manifest, and killed runs that never look finished."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import load_script

from flexarm_gym.agents.experiments import cli
from flexarm_gym.agents.experiments import outputs as o

compare = load_script("compare")

# A comparison of one short PD episode: about a second in this process.
TINY = ["--random", "0", "--policies", "pd", "--duration", "0.2", "--jobs", "1", "--no-progress"]


# ----------------------------------------------------------------------------- single files


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    o.atomic_write_json(path, {"v": 1})

    def half_then_fail(f):
        f.write(b'{"v": ')
        raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError):
        o.atomic_write(path, half_then_fail)
    assert json.loads(path.read_text()) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_json_outputs_refuse_nan(tmp_path):
    with pytest.raises(ValueError):
        o.atomic_write_json(tmp_path / "x.json", {"v": float("nan")})
    assert not (tmp_path / "x.json").exists()


# --------------------------------------------------------------------------------- manifest


def test_git_state_in_the_checkout_and_outside_one(tmp_path):
    state = o.git_state()
    root = Path(o.__file__).resolve().parents[2]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()  # fmt: skip
    assert state["commit"] == head and isinstance(state["dirty"], bool)
    assert state["reason"] is None
    # An installed wheel has no checkout above it: no commit, and the reason why.
    outside = o.git_state(tmp_path)
    assert outside["commit"] is None and outside["dirty"] is None
    assert "not a git checkout" in outside["reason"]


def test_a_run_is_unfinished_until_its_files_are_in_place(tmp_path):
    run = o.OutputRun(tmp_path, "prog", {"n": 3, "out": tmp_path}, seeds={"suite": 7},
                      results=["r.txt"], argv=["prog", "--n", "3"]).start()  # fmt: skip
    manifest = o.read_manifest(tmp_path)
    assert manifest["finished"] is False and manifest["ended_utc"] is None
    assert manifest["command"] == "prog --n 3" and manifest["arguments"]["out"] == str(tmp_path)
    assert manifest["seeds"] == {"suite": 7} and manifest["package"]["name"] == "flexarm-gym"
    (run.stage / "r.txt").write_text("result")
    (run.stage / "sub").mkdir()
    (run.stage / "sub" / "s.txt").write_text("deeper")
    assert not (tmp_path / "r.txt").exists() and not o.run_is_finished(tmp_path)
    run.finish(record={"rows": 1})
    manifest = o.read_manifest(tmp_path)
    assert manifest["finished"] is True and manifest["record"] == {"rows": 1}
    assert manifest["files"] == ["r.txt", "sub/s.txt"]
    assert manifest["started_utc"] <= manifest["ended_utc"] and manifest["wall_time_s"] >= 0
    assert (tmp_path / "sub" / "s.txt").read_text() == "deeper"
    assert o.run_is_finished(tmp_path) and not run.stage.exists()
    (tmp_path / "r.txt").unlink()
    assert not o.run_is_finished(tmp_path)  # a listed file went missing


def test_a_new_run_moves_the_earlier_one_aside(tmp_path):
    first = o.OutputRun(tmp_path, "prog", results=["*.txt"]).start()
    (first.stage / "a.txt").write_text("old a")
    (first.stage / "only_old.txt").write_text("old")
    first.finish()
    (tmp_path / "keep.dat").write_text("not a result")  # not this program's: stays
    second = o.OutputRun(tmp_path, "prog", results=["*.txt"]).start()
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == [
        "keep.dat", "manifest.json", "previous"
    ]  # fmt: skip
    assert (tmp_path / "previous" / "only_old.txt").read_text() == "old"
    assert o.read_manifest(tmp_path / "previous")["finished"] is True
    (second.stage / "a.txt").write_text("new a")
    second.finish()
    assert (tmp_path / "a.txt").read_text() == "new a"
    assert o.read_manifest(tmp_path)["files"] == ["a.txt"]


def test_a_resumed_run_keeps_the_earlier_manifests(tmp_path):
    killed = o.OutputRun(tmp_path, "prog", argv=["prog", "one"]).start()  # never finished
    killed._lock.release()  # as its death would: the kernel drops the lock
    o._OPEN_RUNS.remove(killed)
    resumed = o.OutputRun(tmp_path, "prog", argv=["prog", "two"], resume=True).start()
    resumed.finish()
    manifest = o.read_manifest(tmp_path)
    assert manifest["finished"] is True and manifest["command"] == "prog two"
    assert [m["command"] for m in manifest["history"]] == ["prog one"]
    assert manifest["history"][0]["finished"] is False


def test_a_manifest_cannot_move_files_outside_its_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "precious.txt").write_text("mine")
    o.atomic_write_json(out / "manifest.json", {"finished": True, "files": ["../precious.txt"]})
    o.OutputRun(out, "prog").start()
    assert (tmp_path / "precious.txt").read_text() == "mine"


def test_a_program_that_fails_says_so_in_its_manifest(tmp_path, monkeypatch, capsys):
    def boom(*args, **kwargs):
        raise ValueError("the study went wrong")

    monkeypatch.setattr(compare, "run_comparison", boom)
    monkeypatch.setattr(sys, "argv", ["flexarm-compare"])
    assert cli.run(compare.main, ["--out", str(tmp_path), *TINY]) == 2
    assert "the study went wrong" in capsys.readouterr().err
    manifest = o.read_manifest(tmp_path)
    assert manifest["finished"] is False and "the study went wrong" in manifest["error"]
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # stage cleaned


# ---------------------------------------------------------------------- killed comparisons


def _killed_comparison(out: Path, argv: list[str], kill: tuple[str, int]) -> int:
    """Run the comparison in a forked child that SIGKILLs itself as ``kill`` says.

    ``("run", 0)``: as the episodes start; ``("write", k)``: half-way through the k-th text
    file the script writes (results.json, summary.md); ``("replace", k)``: just before the
    k-th rename (the manifest's atomic writes, the moves into previous/, the staged files
    put in place). Forking keeps the compiled kernels and imports: no start-up per kill.
    """
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        try:
            kind, k = kill
            die = lambda: os.kill(os.getpid(), signal.SIGKILL)  # noqa: E731
            count = [0]
            if kind == "run":
                compare.run_comparison = lambda *a, **kw: die()
            elif kind == "write":
                original = Path.write_text

                def write_text(self, text, *args, **kwargs):
                    count[0] += 1
                    if count[0] == k:
                        original(self, text[: len(text) // 2])
                        die()
                    return original(self, text, *args, **kwargs)

                Path.write_text = write_text
            else:
                replace = os.replace

                def killing_replace(src, dst, *args, **kwargs):
                    count[0] += 1
                    if count[0] == k:
                        die()
                    return replace(src, dst, *args, **kwargs)

                os.replace = killing_replace
            sys.stdout = sys.stderr = open(os.devnull, "w")
            compare.main(["--out", str(out), *argv])
        finally:
            os._exit(0)  # the kill point was not reached
    _, status = os.waitpid(pid, 0)
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


def test_a_killed_comparison_never_leaves_files_that_look_finished(tmp_path):
    out = tmp_path / "compare"
    assert compare.main(["--out", str(out), *TINY, "--scenarios", "fault_free"]) == 0
    earlier = o.read_manifest(out)
    # The killed runs are of another scenario, so their rows and the earlier ones differ.
    # A full run renames 11 times: the earlier manifest into a hidden folder, its own manifest,
    # 3 earlier files into that folder, the folder onto previous/, its manifest listing the
    # staged files, its 3 staged files, its finished manifest; the runs are killed one after
    # another, each before the next rename point (a later run has less to move aside).
    argv = [*TINY, "--scenarios", "paper_case_2"]
    kills = [("run", 0), ("write", 1), ("write", 2), *(("replace", k) for k in range(1, 10))]
    for kill in kills:
        assert _killed_comparison(out, argv, kill) == -signal.SIGKILL, kill
        manifest = o.read_manifest(out)
        # The finished run's manifest is never lost, and previous/ lists exactly its files.
        homes = [out, out / o.PREVIOUS, out / ".manifest.previous.new"]
        assert earlier in [o.read_manifest(home) for home in homes], kill
        if (out / o.PREVIOUS).exists():
            described = o.read_manifest(out / o.PREVIOUS)
            beside = {p.name for p in (out / o.PREVIOUS).iterdir()} - {o.MANIFEST}
            assert described["finished"] is True and set(described["files"]) == beside, kill
        if manifest == earlier:  # killed before the new run wrote anything
            assert o.run_is_finished(out), kill
            rows = json.loads((out / "results.json").read_text())
            assert [r["scenario"] for r in rows] == ["fault_free"], kill
            continue
        assert manifest is not None and manifest["finished"] is False, kill
        assert not o.run_is_finished(out), kill
        for path in out.iterdir():  # whatever is in place is whole, never a truncated file
            if path.is_file() and not path.name.startswith("."):
                assert path.stat().st_size > 0, (kill, path.name)
        if (out / "results.json").exists():  # renamed in before the kill: this run's, whole
            rows = json.loads((out / "results.json").read_text())
            assert [r["scenario"] for r in rows] == ["paper_case_2"], kill
        if (out / "summary.md").exists():
            assert (out / "summary.md").read_text().endswith("|\n"), kill
    # An uninterrupted run afterwards finishes cleanly in the same folder.
    assert compare.main(["--out", str(out), *argv]) == 0
    assert o.run_is_finished(out)
    assert o.read_manifest(out / o.PREVIOUS) == earlier  # the last finished run before it
    assert not any(p.name.startswith(".") for p in out.iterdir())
