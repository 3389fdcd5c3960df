"""Output folders: nothing foreign moved or replaced, previous/ exact after any kill, one run
at a time, and the console scripts end in one line (bad flags, Ctrl-C, SIGTERM)."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import load_script

from flexarm_gym.agents.experiments import cli
from flexarm_gym.agents.experiments import outputs as o

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _no_program_outlives_its_test(monkeypatch):
    # A test that fails while its program still runs (a Ctrl-C that interrupted nothing, a
    # timeout) must not leave the program running: it would load every later test and run.
    started: list[subprocess.Popen] = []
    popen = subprocess.Popen

    class TrackedPopen(popen):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(self)

    monkeypatch.setattr(subprocess, "Popen", TrackedPopen)
    yield
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def _finished_run(out: Path, files: dict[str, str], **kwargs) -> dict:
    run = o.OutputRun(out, "prog", results=["*.txt", "sub"], **kwargs).start()
    for name, text in files.items():
        (run.stage / name).parent.mkdir(parents=True, exist_ok=True)
        (run.stage / name).write_text(text)
    return run.finish()


def _previous_is_exact(previous: Path) -> None:
    """previous/ holds a finished manifest and exactly the files it lists (as written)."""
    manifest = o.read_manifest(previous)
    assert manifest is not None and manifest["finished"] is True
    owned, changed = o._owned_names(manifest, previous)
    assert not changed
    on_disk = {p.relative_to(previous).as_posix() for p in previous.rglob("*") if p.is_file()}
    assert on_disk - {o.MANIFEST} == set(manifest["files"]) == owned


# --------------------------------------------------------------------------- foreign files


def test_a_foreign_file_of_a_result_name_refuses_the_run_and_stays(tmp_path):
    (tmp_path / "a.txt").write_text("mine")
    (tmp_path / "notes.md").write_text("also mine")
    with pytest.raises(ValueError, match=r"a\.txt.*not written by an earlier run"):
        o.OutputRun(tmp_path, "prog", results=["*.txt"]).start()
    assert (tmp_path / "a.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "notes.md"]  # no lock left


def test_files_of_other_names_are_left_beside_the_run(tmp_path):
    _finished_run(tmp_path, {"a.txt": "1"})
    (tmp_path / "keep.dat").write_text("not a result")
    _finished_run(tmp_path, {"a.txt": "2"})
    assert (tmp_path / "keep.dat").read_text() == "not a result"
    assert (tmp_path / "previous" / "a.txt").read_text() == "1"


def test_a_result_a_person_changed_or_replaced_is_not_taken_for_the_runs(tmp_path):
    _finished_run(tmp_path, {"a.txt": "1", "b.txt": "1"})
    (tmp_path / "a.txt").write_text("edited by hand")
    (tmp_path / "b.txt").unlink()
    (tmp_path / "b.txt").mkdir()  # the benchmark repro: a folder where a result was
    (tmp_path / "b.txt" / "keep").write_text("keep")
    with pytest.raises(ValueError, match=r"a\.txt.*b\.txt"):
        o.OutputRun(tmp_path, "prog", results=["*.txt"]).start()
    assert (tmp_path / "a.txt").read_text() == "edited by hand"
    assert (tmp_path / "b.txt" / "keep").read_text() == "keep"
    assert not (tmp_path / "previous").exists()


def test_a_foreign_file_in_previous_refuses_the_run(tmp_path):
    _finished_run(tmp_path, {"a.txt": "1"})
    _finished_run(tmp_path, {"a.txt": "2"})
    (tmp_path / "previous" / "mine.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"previous.*mine\.txt"):
        _finished_run(tmp_path, {"a.txt": "3"})
    assert (tmp_path / "previous" / "mine.txt").read_text() == "mine"
    assert (tmp_path / "previous" / "a.txt").read_text() == "1"
    assert (tmp_path / "a.txt").read_text() == "2" and o.run_is_finished(tmp_path)


def test_previous_holds_the_last_finished_run_and_replaces_only_its_own(tmp_path):
    first = _finished_run(tmp_path, {"a.txt": "1", "sub/s.txt": "1", "only_first.txt": "1"})
    second = _finished_run(tmp_path, {"a.txt": "2"})
    assert o.read_manifest(tmp_path / "previous") == first
    _previous_is_exact(tmp_path / "previous")
    _finished_run(tmp_path, {"a.txt": "3"})
    assert o.read_manifest(tmp_path / "previous") == second  # the first run's own files go
    _previous_is_exact(tmp_path / "previous")
    assert not (tmp_path / "previous" / "only_first.txt").exists()
    assert (tmp_path / "a.txt").read_text() == "3"


def test_a_killed_run_does_not_replace_the_finished_one_in_previous(tmp_path):
    _finished_run(tmp_path, {"a.txt": "1"})
    second = _finished_run(tmp_path, {"a.txt": "2"})
    for _ in range(2):  # two killed runs in a row
        killed = o.OutputRun(tmp_path, "prog", results=["*.txt"]).start()
        (killed.stage / "a.txt").write_text("never finished")
        killed._lock.release()  # as a SIGKILL would: the kernel drops the lock
        o._OPEN_RUNS.remove(killed)
        assert o.read_manifest(tmp_path / "previous") == second
    _finished_run(tmp_path, {"a.txt": "4"})
    # previous/ still holds the last finished run before this one, the second, exactly.
    assert o.read_manifest(tmp_path / "previous") == second
    _previous_is_exact(tmp_path / "previous")
    assert (tmp_path / "a.txt").read_text() == "4"


def test_a_file_put_in_place_during_the_run_is_not_replaced(tmp_path):
    run = o.OutputRun(tmp_path, "prog", results=["*.txt"]).start()
    (run.stage / "a.txt").write_text("result")
    (tmp_path / "a.txt").write_text("a person's, meanwhile")
    with pytest.raises(ValueError, match=r"a\.txt appeared"):
        run.finish()
    run.fail(ValueError("refused"))
    assert (tmp_path / "a.txt").read_text() == "a person's, meanwhile"


# ---------------------------------------------------------------------------------- locks


def test_a_second_run_into_the_same_folder_is_refused_while_the_first_lives(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", (
            "import sys, time; from flexarm_gym.agents.experiments.outputs import OutputRun; "
            "OutputRun(sys.argv[1], 'holder').start(); print('ready', flush=True); "
            "time.sleep(60)"
        ), str(tmp_path)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "ready"
        with pytest.raises(ValueError, match=rf"another run \(pid {holder.pid}, holder\)"):
            o.OutputRun(tmp_path, "prog").start()
    finally:
        holder.kill()
        holder.wait()
    # The killed holder's lock file is still there, but stale: the next run takes it over.
    assert (tmp_path / ".manifest.lock").exists()
    o.OutputRun(tmp_path, "prog").start().finish()
    assert o.run_is_finished(tmp_path) and not (tmp_path / ".manifest.lock").exists()


def test_a_run_this_process_left_open_is_taken_over_as_abandoned(tmp_path):
    left = o.OutputRun(tmp_path, "prog").start()  # e.g. main() called and interrupted
    o.OutputRun(tmp_path, "prog").start().finish()
    assert not left._lock.held and o.run_is_finished(tmp_path)
    o.OutputRun(tmp_path, "prog").start().fail(RuntimeError("x"))
    o.OutputRun(tmp_path, "prog").start().finish()


# ------------------------------------------------------------- kill at every rename point


def _killed_run(out: Path, files: dict[str, str], k: int) -> int:
    """A run writing ``files`` in a forked child that SIGKILLs itself before rename k."""
    pid = os.fork()
    if pid == 0:
        try:
            replace = os.replace
            count = [0]

            def killing_replace(src, dst, *args, **kwargs):
                count[0] += 1
                if count[0] == k:
                    os.kill(os.getpid(), signal.SIGKILL)
                return replace(src, dst, *args, **kwargs)

            os.replace = killing_replace
            _finished_run(out, files)
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


def _check_after_kill(out: Path, earlier: dict, kill: int) -> None:
    """The finished run's manifest is somewhere of ours, previous/ is exact, nothing looks
    finished that is not."""
    homes = [out, out / "previous", out / ".manifest.previous.new"]
    assert earlier in [o.read_manifest(h) for h in homes], kill  # never lost
    if (out / "previous").exists():
        _previous_is_exact(out / "previous")
    assert not o.run_is_finished(out) or o.read_manifest(out) == earlier, kill


@pytest.mark.parametrize("older_previous", [False, True])
def test_after_a_kill_at_any_rename_previous_is_exact_and_the_finished_run_survives(
    tmp_path, older_previous
):
    template = tmp_path / "template"
    if older_previous:
        _finished_run(template, {"a.txt": "oldest", "c.txt": "oldest"})
    earlier = _finished_run(template, {"a.txt": "earlier", "sub/s.txt": "earlier"})
    files = {"a.txt": "new", "b.txt": "new", "sub/s.txt": "new"}
    k = 1
    while True:  # from the same start, killed before the 1st, 2nd, ... rename
        out = tmp_path / f"kill{k}"
        shutil.copytree(template, out)  # copy2 keeps the mtimes the fingerprints hold
        if _killed_run(out, files, k) != -signal.SIGKILL:
            break  # a full run has fewer renames: all were kill points
        _check_after_kill(out, earlier, k)
        _finished_run(out, files)  # the rerun recovers and finishes
        assert o.run_is_finished(out) and (out / "b.txt").read_text() == "new", k
        assert o.read_manifest(out / "previous") == earlier, k
        _previous_is_exact(out / "previous")
        assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [], k
        k += 1
    assert k > 10, k  # the manifests, 2-3 moves aside, the swap, 3 files in place


def test_runs_killed_one_after_another_never_lose_the_finished_run(tmp_path):
    earlier = _finished_run(tmp_path, {"a.txt": "earlier", "sub/s.txt": "earlier"})
    files = {"a.txt": "new", "b.txt": "new", "sub/s.txt": "new"}
    for k in range(1, 12):  # each run starts from what the kill before it left
        if _killed_run(tmp_path, files, k) != -signal.SIGKILL:
            break  # this run reached its end: the first of them to finish
        _check_after_kill(tmp_path, earlier, k)
    else:
        _finished_run(tmp_path, files)
    assert o.run_is_finished(tmp_path) and o.read_manifest(tmp_path / "previous") == earlier
    _previous_is_exact(tmp_path / "previous")


# ---------------------------------------------------------------------- the programs


def _program_argv(name: str, out: Path) -> list[str]:
    return {
        "compare": ["--out", str(out), "--random", "0", "--policies", "pd", "--duration",
                    "0.2", "--jobs", "1", "--no-progress"],
        "calibrate_thresholds": ["--out", str(out)],
        "case_studies": ["--out", str(out)],
        "sensor_diagnosis": ["--out", str(out)],
        "terminations": ["--out", str(out), "--compare", str(out)],
        "record_video": ["--out", str(out), "--duration", "0.2"],
        "fdi_benchmark": ["--out", str(out), "--quick"],
        "train_benchmark": ["--out", str(out)],
        "plant_realism": ["--out", str(out), "--duration", "0.2"],
    }[name]  # fmt: skip


@pytest.mark.parametrize(
    "name, result",
    [("compare", "summary.md"), ("calibrate_thresholds", "calibration.json"),
     ("case_studies", "case_studies.md"), ("sensor_diagnosis", "diagnosis_full.json"),
     ("terminations", "terminations.json"), ("record_video", "case1.mp4"),
     ("fdi_benchmark", "leaderboard.md"), ("train_benchmark", "train_benchmark.md"),
     ("plant_realism", "plant_realism.md")],
)  # fmt: skip
def test_every_program_refuses_an_out_with_foreign_results(tmp_path, capsys, name, result):
    script = load_script(name)
    out = tmp_path / "out"
    out.mkdir()
    (out / result).write_text("mine")
    (out / "previous").mkdir()
    (out / "previous" / "mine.txt").write_text("mine too")
    status = cli.run(script.main, _program_argv(name, out))
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert (out / result).read_text() == "mine"
    assert (out / "previous" / "mine.txt").read_text() == "mine too"
    assert sorted(p.name for p in out.iterdir()) == sorted(["previous", result])


def test_the_benchmark_refuses_a_json_file_no_run_wrote(tmp_path, capsys):
    benchmark = load_script("benchmark")
    (tmp_path / "b.json").write_text("mine")
    (tmp_path / "previous-b").mkdir()
    (tmp_path / "previous-b" / "mine.txt").write_text("mine too")
    argv = ["--out", str(tmp_path / "b.json"), "--steps", "200", "--repeats", "1", "--sizes", "1"]
    status = cli.run(benchmark.main, argv)
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "b.json" in err, err
    assert (tmp_path / "b.json").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json", "previous-b"]
    (tmp_path / "b.json").unlink()  # now only previous-b/ holds a foreign file
    assert cli.run(benchmark.main, argv) == 2 and "previous-b" in capsys.readouterr().err
    assert (tmp_path / "previous-b" / "mine.txt").read_text() == "mine too"


def test_the_benchmark_never_replaces_a_folder_named_by_out(tmp_path, capsys):
    data = tmp_path / "x" / "data"
    data.mkdir(parents=True)
    (data / "a.txt").write_text("keep")
    benchmark = load_script("benchmark")
    with pytest.raises(SystemExit) as stop:
        benchmark.main(["--out", str(data), "--steps", "200", "--repeats", "1", "--sizes", "1"])
    assert stop.value.code == 2 and "is a folder" in capsys.readouterr().err
    assert (data / "a.txt").read_text() == "keep"
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["data"]


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        found += [int(c) for c in task.read_text().split()]
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_until(proc: subprocess.Popen, ready, timeout: float = 120.0) -> None:
    """Wait until ``ready()`` holds while ``proc`` runs (its output is the failure otherwise)."""
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)


def _start_compare(out: Path) -> subprocess.Popen:
    """flexarm-compare on two workers, long enough to be interrupted with its pool running."""
    argv = [sys.executable, "-m", "flexarm_gym.scripts.compare", "--out", str(out),
            "--random", "60", "--policies", "pd", "comp_pd", "--duration", "30", "--jobs", "2",
            "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    _wait_until(proc, lambda: len(_children(proc.pid)) >= 2)  # both workers: episodes run
    return proc


def test_a_second_program_into_a_folder_being_written_is_refused_in_one_line(tmp_path, capsys):
    # The repro: concurrent flexarm-compare runs into one --out were never detected.
    out = tmp_path / "out"
    first = _start_compare(out)
    before = o.read_manifest(out)
    status = cli.run(load_script("compare").main, _program_argv("compare", out))
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"being written by another run (pid {first.pid}" in err, err
    assert o.read_manifest(out) == before  # the first run's manifest, untouched
    first.kill()
    first.communicate(timeout=60)


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_program_ends_in_one_line_and_leaves_no_worker(tmp_path, sig, status):
    proc = _start_compare(tmp_path / "out")
    workers = _children(proc.pid)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    assert f"interrupted by {signal.Signals(sig).name}" in err
    manifest = o.read_manifest(tmp_path / "out")
    assert manifest["finished"] is False
    assert manifest["error"] == f"interrupted by {signal.Signals(sig).name}"
    time.sleep(0.5)
    assert not [w for w in workers if _alive(w)]


def test_the_workers_die_with_a_killed_program(tmp_path):
    proc = _start_compare(tmp_path / "out")
    workers = _children(proc.pid)
    proc.kill()
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while [w for w in workers if _alive(w)] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)]


@pytest.mark.parametrize(
    "module, argv, manifest",
    [("benchmark", ["--out", "{out}/b.json", "--steps", "200000", "--repeats", "3",
                    "--sizes", "1"], "b.manifest.json"),
     ("calibrate_thresholds", ["--out", "{out}", "--episodes", "200", "--jobs", "1"],
      "manifest.json"),
     ("case_studies", ["--out", "{out}", "--draws", "50", "--jobs", "1"], "manifest.json")],
)  # fmt: skip
def test_ctrl_c_ends_every_program_in_one_line(tmp_path, module, argv, manifest):
    out = tmp_path / "out"
    argv = [a.format(out=out) for a in argv]
    proc = subprocess.Popen([sys.executable, "-m", f"flexarm_gym.scripts.{module}", *argv],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    _wait_until(proc, lambda: o.read_manifest(out, manifest) is not None)  # the work started
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    record = o.read_manifest(out, manifest)
    assert record["finished"] is False and record["error"] == "interrupted by SIGINT"


def test_ctrl_c_ends_a_training_in_one_line(tmp_path):
    import yaml
    from helpers import tiny_hyperparams

    params = tiny_hyperparams(tmp_path, "ppo")
    table = yaml.safe_load(params.read_text())
    table["Flexarm-v0-blind"]["n_timesteps"] = 10**7  # runs until interrupted
    params.write_text(yaml.safe_dump(table))
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "flexarm_gym.agents.experiments.train", "--algo", "ppo",
            "--flavour", "blind", "--out", str(out), "--hyperparams", str(params),
            "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    _wait_until(proc, lambda: list((out / "checkpoints").glob("*.zip")), 180)  # it learns
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    assert o.read_manifest(out)["error"] == "interrupted by SIGINT"


def test_a_training_refuses_a_run_folder_with_foreign_results(tmp_path, capsys):
    from helpers import tiny_hyperparams

    from flexarm_gym.agents.experiments import train

    out = tmp_path / "run"
    out.mkdir()
    (out / "training.json").write_text("mine")
    argv = ["--algo", "ppo", "--flavour", "blind", "--out", str(out), "--hyperparams",
            str(tiny_hyperparams(tmp_path, "ppo")), "--no-progress"]  # fmt: skip
    status = cli.run(train.main, argv)
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert (out / "training.json").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["training.json"]


def test_a_training_refuses_a_foreign_file_in_previous(tmp_path, capsys):
    from helpers import tiny_hyperparams

    from flexarm_gym.agents.experiments import train

    out = tmp_path / "run"
    (out / "previous").mkdir(parents=True)
    (out / "previous" / "mine.txt").write_text("mine")
    argv = ["--algo", "ppo", "--flavour", "blind", "--out", str(out), "--hyperparams",
            str(tiny_hyperparams(tmp_path, "ppo")), "--no-progress"]  # fmt: skip
    status = cli.run(train.main, argv)
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "mine.txt" in err, err
    assert _tree(out) == {"previous/mine.txt": "mine"}


# A SIGKILL of the real program, while it works, after a finished run into the same --out:
# the finished run's record is never lost and previous/ describes exactly its files (the
# rename points one by one are tested on OutputRun above; this is the programs' own use).
_KILLED_PROGRAMS = {
    "benchmark": (["--out", "{out}/b.json", "--steps", "200", "--repeats", "1", "--sizes", "1"],
                  ["--out", "{out}/b.json", "--steps", "200000", "--repeats", "3", "--sizes",
                   "1"], "b.manifest.json", "previous-b"),
    "case_studies": (["--out", "{out}", "--duration", "0.5"],
                     ["--out", "{out}", "--draws", "50", "--jobs", "1"], "manifest.json",
                     "previous"),
    "record_video": (["--out", "{out}", "--duration", "0.2"],
                     ["--out", "{out}", "--duration", "30", "--every-step"],
                     "case1.manifest.json", "previous-case1"),
}  # fmt: skip


@pytest.mark.parametrize("module", sorted(_KILLED_PROGRAMS))
def test_a_sigkilled_program_keeps_the_finished_run_before_it(tmp_path, module):
    first, second, manifest, previous = _KILLED_PROGRAMS[module]
    out = tmp_path / "out"
    out.mkdir()

    def run(argv: list[str]) -> subprocess.Popen:
        argv = [a.format(out=out) for a in argv]
        return subprocess.Popen([sys.executable, "-m", f"flexarm_gym.scripts.{module}", *argv],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)  # fmt: skip

    done = run(first)
    _, err = done.communicate(timeout=300)
    assert done.returncode == 0, err
    earlier = o.read_manifest(out, manifest)
    assert earlier is not None and earlier["finished"] is True
    killed = run(second)
    _wait_until(killed, lambda: (o.read_manifest(out, manifest) or {}).get("finished") is False)
    time.sleep(0.5)
    killed.kill()
    killed.communicate(timeout=60)
    assert killed.returncode == -signal.SIGKILL
    kept = o.read_manifest(out / previous, manifest)
    assert kept == earlier  # moved aside whole, not lost
    owned, changed = o._owned_names(kept, out / previous)
    assert not changed and owned == set(kept["files"])
    assert o.read_manifest(out, manifest)["finished"] is False  # nothing looks finished
    again = run(first)  # and the folder takes the next run
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert o.read_manifest(out, manifest)["finished"] is True


def test_a_sigkilled_dataset_recording_is_never_taken_as_finished(tmp_path):
    # Minari owns the dataset folder and --overwrite deletes the earlier dataset by request,
    # so there is no earlier run to keep: the manifest beside it must say unfinished, and
    # the next run (with --overwrite) must take the place over.
    pytest.importorskip("minari")
    path = tmp_path / "datasets"
    manifest_dir = path / "flexarm"
    manifest = "paper-cases-pd-v0.manifest.json"

    def run(*extra: str) -> subprocess.Popen:
        argv = [sys.executable, "-m", "flexarm_gym.scripts.record_dataset", "--path", str(path),
                *extra]  # fmt: skip
        return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)  # fmt: skip

    killed = run("--duration", "30")
    _wait_until(killed, lambda: o.read_manifest(manifest_dir, manifest) is not None)  # started
    time.sleep(0.5)
    killed.kill()
    killed.communicate(timeout=60)
    assert killed.returncode == -signal.SIGKILL
    assert o.read_manifest(manifest_dir, manifest)["finished"] is False
    again = run("--duration", "0.3", "--overwrite")
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert o.read_manifest(manifest_dir, manifest)["finished"] is True


def _tree(folder: Path) -> dict[str, str]:
    """Every file below ``folder`` with its text: what a test compares before and after."""
    return {p.relative_to(folder).as_posix(): p.read_text(errors="replace")
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


def test_a_training_sweep_writes_beside_foreign_files_or_refuses_them(tmp_path, capsys):
    # The sweep's folder is resumed (OutputRun with resume=True, no result names of its own):
    # files of other names stay beside it, untouched; a run folder holding a result no run
    # wrote, a manifest a person wrote and a foreign file in previous/ refuse the sweep.
    from helpers import tiny_hyperparams

    from flexarm_gym.agents.experiments import train

    params = str(tiny_hyperparams(tmp_path, "ppo"))
    out = tmp_path / "sweep"
    argv = ["--algo", "ppo", "--flavour", "blind", "--seeds", "0", "--out", str(out),
            "--hyperparams", params, "--no-progress"]  # fmt: skip
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "jobs").mkdir()
    (out / "jobs" / "mine.txt").write_text("mine too")
    assert cli.run(train.sweep_main, argv) == 0, capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "jobs" / "mine.txt").read_text() == "mine too"
    assert o.run_is_finished(out) and o.run_is_finished(out / "ppo_blind_0")
    finished = _tree(out)

    def refused(place: Path, text: str) -> str:
        place.parent.mkdir(parents=True, exist_ok=True)
        place.write_text(text)
        before = _tree(out)
        status = cli.run(train.sweep_main, [*argv[:5], "1", *argv[5:]])  # a new seed too
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
        assert place.name in err, err
        assert place.read_text() == text
        place.unlink()
        return before

    # Refused before the sweep starts: nothing moved, replaced or deleted (the lock is gone).
    assert refused(out / "previous" / "mine.txt", "a person's") == _tree(out) | {
        "previous/mine.txt": "a person's"
    }
    (out / "previous").rmdir()
    (out / "manifest.json").rename(out / "theirs.json")
    refused(out / "manifest.json", '{"a": "person\'s"}')
    (out / "theirs.json").rename(out / "manifest.json")
    assert _tree(out) == finished
    # Refused by the run: the sweep's own manifest says why, the rest is as it was.
    refused(out / "ppo_blind_1" / "training.json", "a person's")
    manifest = o.read_manifest(out)
    assert manifest["finished"] is False and "training.json" in manifest["error"]
    assert {k: v for k, v in _tree(out).items() if k != "manifest.json"} == {
        k: v for k, v in finished.items() if k != "manifest.json"
    }
    assert cli.run(train.sweep_main, [*argv[:5], "1", *argv[5:]]) == 0  # and it goes on
    assert o.run_is_finished(out / "ppo_blind_1") and (out / "notes.txt").read_text() == "mine"


def test_a_dataset_recording_refuses_or_writes_beside_foreign_files(tmp_path, capsys):
    # Minari owns the dataset folder: beside it the manifest lists it and its files. A folder
    # of the dataset's name that no recording wrote, a file a person added to a recorded one,
    # a person's file of the manifest's name and a foreign previous-<name>/ refuse the run
    # (--overwrite included) before anything is deleted; other files stay beside it.
    pytest.importorskip("minari")
    record_dataset = load_script("record_dataset")
    path = tmp_path / "datasets"
    space = path / "flexarm"
    name = "paper-cases-pd-v0"
    argv = ["--path", str(path), "--duration", "0.2", "--overwrite"]

    def refused(place: Path, text: str, mentioned: str) -> None:
        place.parent.mkdir(parents=True, exist_ok=True)
        place.write_text(text)
        before = _tree(path)
        status = cli.run(record_dataset.main, argv)
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, err
        assert mentioned in err, err
        assert _tree(path) == before
        place.unlink()

    refused(space / name / "mine.txt", "a person's", "mine.txt")  # never recorded here
    (space / name).rmdir()
    (path / "notes.txt").write_text("mine")
    (space / "notes.txt").write_text("mine too")
    assert cli.run(record_dataset.main, argv) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert o.run_is_finished(space, f"{name}.manifest.json")
    assert (path / "notes.txt").read_text() == "mine"
    assert (space / "notes.txt").read_text() == "mine too"
    recorded = _tree(path)
    refused(space / name / "mine.txt", "a person's", "mine.txt")  # added to the recording
    refused(space / f"previous-{name}" / "mine.txt", "a person's", f"previous-{name}")
    (space / f"previous-{name}").rmdir()
    (space / f"{name}.manifest.json").rename(space / "theirs.json")
    refused(space / f"{name}.manifest.json", "[1, 2]", f"{name}.manifest.json")
    (space / "theirs.json").rename(space / f"{name}.manifest.json")
    assert _tree(path) == recorded
    assert cli.run(record_dataset.main, argv) == 0  # --overwrite replaces its own recording
    assert o.run_is_finished(space, f"{name}.manifest.json")
    assert (space / "notes.txt").read_text() == "mine too"
