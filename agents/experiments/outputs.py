"""Durable, self-describing outputs: atomic files and a run manifest beside the results.

Every program that writes results (the scripts, :mod:`flexarm_gym.agents.experiments.train`) writes
them through this module, so that a run killed at any moment never leaves files that look
finished:

* :func:`atomic_write` writes one file to a temporary name beside it, fsyncs it and renames
  it onto the target (atomic on POSIX): a reader sees the old file or the new one, never a
  truncated one.
* :class:`OutputRun` stages a whole run. :meth:`OutputRun.start` locks the folder
  (:class:`OutputLock`: a second run into it is refused while the first lives), checks that
  it touches nothing it did not write (a file of a result name that no manifest lists is
  refused, other files are left alone), writes the manifest (``manifest.json`` by default)
  with ``"finished": false`` and moves the files of an earlier finished run into
  ``previous/``: into a hidden folder first, with the earlier manifest, which then replaces
  ``previous/`` whole by one rename, so ``previous/`` always holds one finished run and the
  manifest that lists exactly its files, whenever the program is killed. A killed run's own
  partial files are removed by the next run; ``previous/`` keeps the last finished one. The
  program writes its results into :attr:`OutputRun.stage`, a hidden folder inside the output
  folder; :meth:`OutputRun.finish` lists them in the manifest, fsyncs and renames each of them
  into place and writes the manifest with ``"finished": true`` last.

So the results in a folder are a complete run exactly when its manifest says
``"finished": true``; they are then the files it lists under ``"files"``. A manifest with
``"finished": false`` is a run that is still going, was killed, or failed (then with its
``"error"``); no manifest at all is a folder no run of these programs has finished in.

The manifest records what is needed to reproduce and to trust the run: the program, its
command line and parsed arguments, its seeds, the git commit of the code (and whether the
checkout had uncommitted changes; None with the reason outside a git checkout, e.g. an
installed wheel), the package version, the start and end time (UTC, ISO 8601), the wall
time and a program-specific ``"record"`` (e.g. a training run's steps). A run that
continues an earlier one (``resume=True``, a resumed training) keeps the earlier manifests
under ``"history"``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO

__all__ = [
    "MANIFEST",
    "PREVIOUS",
    "OutputLock",
    "OutputRun",
    "atomic_write",
    "atomic_write_json",
    "atomic_write_text",
    "fail_open_runs",
    "git_state",
    "jsonable",
    "open_run_count",
    "read_manifest",
    "run_is_finished",
]

#: The default manifest file name.
MANIFEST = "manifest.json"
#: The subfolder an earlier run's files are moved into when a new run starts.
PREVIOUS = "previous"


# ------------------------------------------------------------------------------ single files


def _fsync_dir(path: Path) -> None:
    """Flush a folder's entries (a rename) to disk, where the platform allows it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path | str, write: Callable[[BinaryIO], Any]) -> None:
    """Write a file so that a reader (or a resume) never sees it half-written.

    ``write`` fills a temporary file beside ``path`` (``.<name>.tmp``); it is flushed to disk
    and renamed onto ``path`` (atomic on POSIX), so a kill at any moment leaves either the
    old file or the new one (and at worst a stray ``.tmp``).

    Args:
        path: The file written.
        write: Called with the open binary temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: Path | str, text: str) -> None:
    """:func:`atomic_write` of a UTF-8 text."""
    data = text.encode()
    atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: Path | str, data: Any, indent: int | None = 2) -> None:
    """:func:`atomic_write` of a JSON document (NaN and inf refused: they are not JSON)."""
    atomic_write_text(path, json.dumps(data, indent=indent, allow_nan=False) + "\n")


# -------------------------------------------------------------------------------- provenance


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: paths as strings, tuples as lists, numpy scalars unboxed.

    Used for the parsed arguments of a manifest; anything else is shown by its ``repr``.
    """
    if isinstance(value, argparse.Namespace):
        value = vars(value)
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else repr(value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    item = getattr(value, "item", None)  # numpy scalars
    if callable(item):
        try:
            return jsonable(item())
        except (TypeError, ValueError):
            pass
    return repr(value)


def git_state(source: Path | str | None = None) -> dict[str, Any]:
    """The git commit of the code that runs, and whether its checkout has local changes.

    Args:
        source: A folder of the code (default: the repository root above this package).

    Returns:
        ``{"commit": sha, "dirty": bool, "reason": None}`` in a git checkout of this project
        (``dirty``: tracked files differ from the commit), else ``{"commit": None, "dirty":
        None, "reason": why}`` (an installed wheel, no git executable).
    """
    root = Path(source) if source is not None else Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():  # a folder in a worktree, a file in a linked one
        return {"commit": None, "dirty": None, "reason": f"{root} is not a git checkout"}

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=20,
            check=True,
        )  # fmt: skip
        return done.stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError) as err:
        return {"commit": None, "dirty": None, "reason": f"git failed: {err}"}
    return {"commit": commit, "dirty": dirty, "reason": None}


def _package_version() -> str | None:
    from importlib import metadata

    try:
        return metadata.version("flexarm-gym")
    except metadata.PackageNotFoundError:
        return None


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def read_manifest(folder: Path | str, name: str = MANIFEST) -> dict[str, Any] | None:
    """The manifest in ``folder``, or None if there is none (or it is unreadable)."""
    try:
        data = json.loads((Path(folder) / name).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_is_finished(folder: Path | str, name: str = MANIFEST) -> bool:
    """Whether ``folder`` holds a complete run: a finished manifest whose files are all there."""
    manifest = read_manifest(folder, name)
    if manifest is None or manifest.get("finished") is not True:
        return False
    return all((Path(folder) / f).exists() for f in manifest.get("files", []))


# ------------------------------------------------------------------------------- staged runs

#: The runs of this process that started and have not finished (see :func:`fail_open_runs`).
_OPEN_RUNS: list[OutputRun] = []


def open_run_count() -> int:
    """How many runs of this process have started and not finished (or failed)."""
    return len(_OPEN_RUNS)


def fail_open_runs(err: BaseException, since: int = 0, reason: str | None = None) -> None:
    """Record ``err`` in the manifest of the runs still open, those opened after ``since``.

    :func:`flexarm_gym.agents.experiments.cli.run` calls it when a program stops on an exception,
    with the :func:`open_run_count` from before the program started, so the manifests of the runs
    the program opened say why they did not finish (they stay ``"finished": false``).
    """
    while len(_OPEN_RUNS) > since:
        _OPEN_RUNS[-1].fail(err, reason)


def _previous_name(manifest: str) -> str:
    """The folder an earlier run goes into: ``previous/`` for the default manifest.

    Programs that share an output folder use manifests of their own names (e.g.
    ``benchmark.manifest.json``); each gets its own earlier-run folder
    (``previous-benchmark/``), so that one program's earlier run never replaces another's.
    """
    if manifest == MANIFEST:
        return PREVIOUS
    return f"{PREVIOUS}-{manifest.removesuffix('.json').removesuffix('.manifest')}"


def _fingerprint(path: Path) -> list[int] | str | None:
    """What a manifest records of a file it lists: ``[size, mtime_ns]``, ``"dir"``, or None.

    A rename keeps both, so a run's file moved into ``previous/`` is still recognised as the
    run's; a file a person changed, or replaced by a folder, is not.
    """
    try:
        stat = path.lstat()
    except OSError:
        return None
    if path.is_symlink():
        return None
    if path.is_dir():
        return "dir"
    return [stat.st_size, stat.st_mtime_ns]


def _owned_names(manifest: Mapping[str, Any] | None, folder: Path) -> tuple[set[str], set[str]]:
    """The names a manifest lists that are in ``folder`` as the run wrote them, and the others.

    Returns:
        ``(owned, changed)``: listed names present and matching the manifest's fingerprint
        (a manifest without fingerprints, from before they were recorded: any file or folder
        of the name), and listed names present but changed (or replaced) since. Names outside
        ``folder`` are neither.
    """
    owned: set[str] = set()
    changed: set[str] = set()
    if not manifest:
        return owned, changed
    prints = manifest.get("fingerprints") or {}
    root = folder.resolve()
    for name in manifest.get("files", []):
        if not isinstance(name, str):
            continue
        path = folder / name
        if not path.resolve().is_relative_to(root) or path.resolve() == root:
            continue  # a manifest naming files outside its folder: not this run's
        now = _fingerprint(path)
        if now is None:
            if path.is_symlink():
                changed.add(name)
            continue
        expected = prints.get(name)
        if expected is None and name not in prints:
            expected = now  # an older manifest without fingerprints: trust the name
        (owned if jsonable(expected) == jsonable(now) else changed).add(name)
    return owned, changed


def _is_manifest(data: Mapping[str, Any] | None, path: Path) -> bool:
    """Whether ``data``, read from ``path``, is a manifest an :class:`OutputRun` wrote.

    What every manifest has had from the first version on: ``"finished"`` (true or false) and
    the list ``"files"``.
    """
    return (
        not path.is_symlink() and path.is_file() and isinstance(data, Mapping)
        and isinstance(data.get("finished"), bool) and isinstance(data.get("files"), list)
    )  # fmt: skip


def _files_under(folder: Path) -> set[str]:
    """Every file below ``folder`` (relative POSIX names), skipping hidden ones."""
    if not folder.is_dir():
        return set()
    names = set()
    for path in folder.rglob("*"):
        rel = path.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts):
            continue
        if path.is_file() or path.is_symlink():
            names.add(rel.as_posix())
    return names


def _covered(name: str, owned: set[str]) -> bool:
    """Whether ``name`` is one of ``owned`` or inside one of its listed folders."""
    return any(name == o or name.startswith(o.rstrip("/") + "/") for o in owned)


def _remove_empty_dirs(folder: Path) -> None:
    """Remove the empty folders below ``folder`` and ``folder`` itself if it ends up empty."""
    if not folder.is_dir():
        return
    for path in sorted(folder.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if path.is_dir() and not path.is_symlink():
            try:
                path.rmdir()
            except OSError:
                pass
    try:
        folder.rmdir()
    except OSError:
        pass


class OutputLock:
    """An exclusive lock on an output folder, held by one run at a time.

    The lock file (``.<manifest stem>.lock`` in the folder) names its owner's pid; the lock
    itself is an ``flock`` on it, which the kernel releases when the owner dies however it
    dies (a SIGKILL included), so a lock left by a killed run is stale and simply taken over.

    Raises:
        ValueError: (from :meth:`acquire`) another live process holds the lock.
    """

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._fd: int | None = fd

    @classmethod
    def acquire(cls, path: Path, program: str) -> OutputLock:
        """Take the lock at ``path`` or refuse with one line naming its owner."""
        import fcntl

        for _ in range(10):  # another owner may unlink the file between our open and flock
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                try:
                    owner = os.read(fd, 200).decode(errors="replace").strip() or "unknown"
                finally:
                    os.close(fd)
                raise ValueError(
                    f"{path.parent} is being written by another run ({owner}); wait for it "
                    f"to end or choose another --out"
                ) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"pid {os.getpid()}, {program}".encode())
                return cls(path, fd)
            os.close(fd)
        raise OSError(f"could not lock {path}: it keeps being replaced")

    def release(self) -> None:
        """Remove the lock file and drop the lock (again: nothing)."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object still holds the lock."""
        return self._fd is not None


class OutputRun:
    """One run of a program writing into a folder: the manifest and the staged results.

    Use it as::

        run = OutputRun(out, program="flexarm-compare", arguments=args, seeds={"suite": 0},
                        results=["results.json", "summary.md", "*.png"]).start()
        ...  # the work, writing files into run.stage
        run.finish(record={...})

    or as a context manager (``with OutputRun(...) as run:``), which records an exception
    in the manifest (``"error"``, still ``"finished": false``) and cleans the stage.

    What it may touch: only what a run of these programs wrote, i.e. the files a manifest in
    the folder lists (each with its size and modification time, so a file a person changed
    or replaced is not taken for the run's), the manifests, ``previous/`` as a whole and its
    own hidden files (``.<stem>.staging``, ``.<stem>.lock``, temporaries). A file of a result
    name (``results``) that no manifest accounts for, or a file in ``previous/`` its manifest
    does not list, makes :meth:`start` refuse the run (ValueError naming them) before it
    changes anything; every other file in the folder is left alone.

    Args:
        out: The output folder (created).
        program: The program's name (the console script).
        arguments: The parsed arguments (an ``argparse.Namespace`` or a mapping).
        seeds: The run's seeds by role, e.g. ``{"suite": 0}``.
        results: Names (glob patterns, relative to ``out``) of the files the program
            writes: a foreign file of such a name refuses the run.
        manifest: The manifest's file name (programs sharing a folder use their own; their
            earlier runs go into ``previous-<name>/``).
        argv: The command line (default: ``sys.argv``).
        resume: The run continues the one in ``out`` (a resumed training): nothing is moved
            aside and the earlier manifest goes under ``"history"``.
        move_earlier: Move an earlier run's files into ``previous/`` (False: leave them, and
            only replace the manifest: for a folder that is not the program's own, e.g.
            Minari's datasets folder, where the program deals with an earlier dataset).
    """

    def __init__(
        self,
        out: Path | str,
        program: str,
        arguments: argparse.Namespace | Mapping[str, Any] | None = None,
        seeds: Mapping[str, Any] | None = None,
        results: Iterable[str] = (),
        manifest: str = MANIFEST,
        argv: Iterable[str] | None = None,
        resume: bool = False,
        move_earlier: bool = True,
    ) -> None:
        self.out = Path(out)
        self.manifest_path = self.out / manifest
        stem = Path(manifest).stem
        self.stage = self.out / f".{stem}.staging"
        self.previous = self.out / _previous_name(manifest)
        self._pending = self.out / f".{stem}.previous.new"
        self._retired = self.out / f".{stem}.previous.old"
        self._lock_path = self.out / f".{stem}.lock"
        self._lock: OutputLock | None = None
        self.program = program
        self.results = tuple(results)
        self.resume = bool(resume)
        self.move_earlier = bool(move_earlier)
        argv = list(sys.argv if argv is None else argv)
        self.manifest: dict[str, Any] = {
            "program": program,
            "finished": False,
            "command": shlex.join(argv),
            "argv": argv,
            "arguments": jsonable(arguments or {}),
            "seeds": jsonable(seeds or {}),
            "git": git_state(),
            "package": {"name": "flexarm-gym", "version": _package_version()},
            "python": platform.python_version(),
            "platform": platform.platform(),
            "started_utc": None,
            "ended_utc": None,
            "wall_time_s": None,
            "files": [],
            "fingerprints": {},
            "record": {},
        }
        self._clock = 0.0
        self._inherited: set[str] = set()  # an earlier run's files this run may replace

    # --------------------------------------------------------------------------- life cycle

    def start(self) -> OutputRun:
        """Lock the folder, check it, mark the run unfinished, move an earlier run aside.

        Raises:
            ValueError: another run holds the folder, or it holds files no run wrote where
                this run would write (nothing is changed then).
        """
        self.out.mkdir(parents=True, exist_ok=True)
        for run in list(_OPEN_RUNS):  # one of this process's, left open by an exception
            if run._lock_path.resolve() == self._lock_path.resolve():
                run.fail(RuntimeError("abandoned: a new run started in its folder"))
        self._lock = OutputLock.acquire(self._lock_path, self.program)
        try:
            self._start_locked()
        except BaseException:
            self._lock.release()
            raise
        _OPEN_RUNS.append(self)
        return self

    def _start_locked(self) -> None:
        self._refuse_foreign_manifests()
        self._finish_killed_start()
        earlier = read_manifest(self.out, self.manifest_path.name)
        if earlier is not None and earlier == read_manifest(self.previous, self.manifest_path.name):
            earlier_moved = True  # a run killed after moving it aside: only the manifest is left
        else:
            earlier_moved = False
        owned, changed = _owned_names(None if earlier_moved else earlier, self.out)
        self._refuse_foreign(owned, changed)
        if self.resume and earlier is not None:
            history = earlier.pop("history", [])
            self.manifest["history"] = [*history, earlier]
            self.manifest["files"] = sorted(owned)
            self._inherited = set(owned)
        elif not self.move_earlier:
            self._inherited = set(owned)  # the program deals with them itself
        self.manifest["started_utc"] = _utc_now()
        self._clock = time.perf_counter()
        moving = (
            self.move_earlier and not self.resume and not earlier_moved
            and earlier is not None and earlier.get("finished") is True
        )  # fmt: skip
        if moving:  # the earlier manifest is saved before the folder's own is replaced
            self._pending.mkdir(exist_ok=True)
            atomic_write_json(self._pending / self.manifest_path.name, earlier)
        self._write_manifest()  # from now on the folder says "unfinished"
        if moving:
            self._move_into_pending(earlier)
        elif self.move_earlier and not self.resume and earlier is not None and not earlier_moved:
            self._remove_owned(self.out, owned)  # a killed or failed run's partial results
        if self.stage.exists():
            shutil.rmtree(self.stage)  # a killed run's leftovers (the stage is this module's)
        self.stage.mkdir()

    def finish(self, record: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Rename the staged files into place, then write the manifest finished; return it.

        The manifest lists the staged files (still unfinished) before the first rename, so a
        run killed half-way leaves only files a manifest accounts for.

        Args:
            record: Program-specific facts to keep in the manifest (JSON data).

        Raises:
            ValueError: a staged file would replace a file no run wrote (one put there
                while this run ran); nothing is replaced then.
        """
        staged = []
        if self.stage.is_dir():
            staged = sorted(p for p in self.stage.rglob("*") if p.is_file())
        names = [p.relative_to(self.stage).as_posix() for p in staged]
        mine = set(self.manifest["files"]) | self._inherited
        clash = [n for n in names if (self.out / n).exists() and not _covered(n, mine)]
        if clash:
            raise ValueError(
                f"{self.out}: {', '.join(clash)} appeared while the run went on and would be "
                f"replaced; the run's files are not put in place"
            )
        files = list(dict.fromkeys([*self.manifest["files"], *names]))
        self.manifest["files"] = files
        prints = {n: _fingerprint(p) for n, p in zip(names, staged, strict=True)}
        self.manifest["fingerprints"] = {**self._fingerprints(files), **prints}
        self._write_manifest()  # still unfinished, but it accounts for every file renamed in
        for name, path in zip(names, staged, strict=True):
            target = self.out / name
            target.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "rb") as f:
                os.fsync(f.fileno())
            os.replace(path, target)
        if self.stage.exists():
            shutil.rmtree(self.stage, ignore_errors=True)
        _fsync_dir(self.out)
        files = [n for n in files if (self.out / n).exists()]
        self.manifest["files"] = files
        self.manifest["fingerprints"] = self._fingerprints(files)
        if record is not None:
            self.manifest["record"] = jsonable(record)
        self.manifest.pop("error", None)
        self.manifest["ended_utc"] = _utc_now()
        self.manifest["wall_time_s"] = round(time.perf_counter() - self._clock, 3)
        self.manifest["finished"] = True
        self._write_manifest()  # last: only now does the folder say "finished"
        self._close()
        return self.manifest

    def add_files(self, names: Iterable[str]) -> None:
        """Record files the program writes into :attr:`out` itself (each atomically).

        The manifest is written at once (still unfinished), so the files of a run killed
        after this call are known as the run's. Names that do not exist at :meth:`finish`
        are dropped then.
        """
        names = list(names)
        self.manifest["files"] = list(dict.fromkeys([*self.manifest["files"], *names]))
        self.manifest["fingerprints"] = self._fingerprints(self.manifest["files"])
        self._write_manifest()

    def fail(self, err: BaseException, reason: str | None = None) -> None:
        """Record why the run stopped (the manifest stays unfinished) and drop the stage.

        Args:
            err: The exception that stopped it.
            reason: The manifest's ``"error"`` (default: the exception's type and message).
        """
        self.manifest["error"] = reason or f"{type(err).__name__}: {err}"
        self.manifest["ended_utc"] = _utc_now()
        self.manifest["wall_time_s"] = round(time.perf_counter() - self._clock, 3)
        files = [n for n in self.manifest["files"] if (self.out / n).exists()]
        self.manifest["files"] = files
        self.manifest["fingerprints"] = self._fingerprints(files)
        shutil.rmtree(self.stage, ignore_errors=True)
        try:
            self._write_manifest()
        except OSError:
            pass
        self._close()

    def __enter__(self) -> OutputRun:
        return self.start()

    def __exit__(self, kind: Any, err: BaseException | None, trace: Any) -> None:
        if err is not None:
            self.fail(err)

    # -------------------------------------------------------------------------------- inner

    def _close(self) -> None:
        if self in _OPEN_RUNS:
            _OPEN_RUNS.remove(self)
        if self._lock is not None:
            self._lock.release()

    def _write_manifest(self) -> None:
        atomic_write_json(self.manifest_path, self.manifest)

    def _fingerprints(self, names: Iterable[str]) -> dict[str, Any]:
        return {n: p for n in names if (p := _fingerprint(self.out / n)) is not None}

    def _refuse_foreign_manifests(self) -> None:
        """Refuse the run if a file of the manifest's name is not a manifest of these programs.

        The run replaces the manifest in the folder (and the one in ``previous/`` when it
        moves an earlier run aside): a person's own ``manifest.json`` there must stay.
        """
        for folder in (self.out, self.previous):
            path = folder / self.manifest_path.name
            if (path.exists() or path.is_symlink()) and not _is_manifest(
                read_manifest(folder, self.manifest_path.name), path
            ):
                raise ValueError(
                    f"{path} is not a manifest written by these programs; refusing to "
                    f"replace it: choose another --out or move it away"
                )

    def _refuse_foreign(self, owned: set[str], changed: set[str]) -> None:
        """Refuse the run if it would move or replace a file no run of these programs wrote."""
        hidden = (self.previous.name, self.manifest_path.name)
        foreign = set(changed)
        for pattern in self.results:
            for path in self.out.glob(pattern):
                rel = path.relative_to(self.out).as_posix()
                if rel.split("/")[0] in hidden or any(
                    part.startswith(".") for part in Path(rel).parts
                ):
                    continue
                if _covered(rel, owned):
                    # A folder listed with its files (a Minari dataset) is vouched for file by
                    # file: what else it holds now was put there by someone else.
                    inner = {n for n in owned if n.startswith(f"{rel}/")}
                    if inner and path.is_dir() and not path.is_symlink():
                        foreign.update(f"{rel}/{n}" for n in _files_under(path)
                                       if f"{rel}/{n}" not in inner)  # fmt: skip
                    continue
                if path.is_dir() and not path.is_symlink():  # foreign only for what it holds
                    foreign.update(f"{rel}/{n}" for n in _files_under(path)
                                   if not _covered(f"{rel}/{n}", owned))  # fmt: skip
                else:
                    foreign.add(rel)
        if foreign:
            raise ValueError(
                f"{self.out} holds {', '.join(sorted(foreign))}, of the names this program "
                f"writes but not written by an earlier run of it; refusing to move or replace "
                f"them: choose another --out or move them away"
            )
        if self.previous.exists():
            described = read_manifest(self.previous, self.manifest_path.name)
            listed, changed = _owned_names(described, self.previous)
            extra = {
                n for n in _files_under(self.previous)
                if n != self.manifest_path.name and not _covered(n, listed)
            } | changed  # fmt: skip
            if extra or not self.previous.is_dir():
                raise ValueError(
                    f"{self.previous} holds {', '.join(sorted(extra)) or 'a file'} that its "
                    f"manifest does not list; refusing to replace it: move it away first"
                )

    def _move_into_pending(self, earlier: Mapping[str, Any]) -> None:
        """Move the earlier run's files into the hidden pending folder, then swap it in."""
        owned, _ = _owned_names(earlier, self.out)
        for name in sorted(owned):
            target = self._pending / name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.out / name, target)
            for parent in Path(name).parents[:-1]:  # the folders it leaves empty
                try:
                    (self.out / parent).rmdir()
                except OSError:
                    break
        _fsync_dir(self._pending)
        self._swap_previous()

    def _swap_previous(self) -> None:
        """Make the complete pending folder ``previous/``, replacing the older one whole."""
        if self.previous.exists():
            os.replace(self.previous, self._retired)
        os.replace(self._pending, self.previous)
        _fsync_dir(self.out)
        self._remove_retired()

    def _remove_retired(self) -> None:
        """Delete the retired earlier-run folder: the files its manifest lists, then itself."""
        if not self._retired.exists():
            return
        described = read_manifest(self._retired, self.manifest_path.name)
        owned, _ = _owned_names(described, self._retired)
        self._remove_owned(self._retired, owned)
        (self._retired / self.manifest_path.name).unlink(missing_ok=True)
        _remove_empty_dirs(self._retired)

    @staticmethod
    def _remove_owned(folder: Path, owned: set[str]) -> None:
        for name in sorted(owned):
            path = folder / name
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)

    def _finish_killed_start(self) -> None:
        """Complete what a run killed in :meth:`start` left half done (our hidden folders)."""
        self._remove_retired()
        if not self._pending.exists():
            return
        moved = read_manifest(self._pending, self.manifest_path.name)
        if moved is None:  # killed before the earlier manifest was saved: nothing moved yet
            for tmp in self._pending.glob(".*.tmp"):
                tmp.unlink()
            _remove_empty_dirs(self._pending)
            if self._pending.exists():
                raise ValueError(f"{self._pending} holds files no run wrote: move them away")
            return
        self._move_into_pending(moved)
