"""Durable, self-describing outputs: atomic files and a run manifest beside the results.

Every program that writes results (the scripts, :mod:`flexarm_gym.agents.experiments.train`) writes
them through this module, so that a run killed at any moment never leaves files that look
finished:

* :func:`atomic_write` writes one file to a temporary name beside it, fsyncs it and renames
  it onto the target (atomic on POSIX): a reader sees the old file or the new one, never a
  truncated one.
* :class:`OutputRun` stages a whole run. :meth:`OutputRun.start` writes the manifest
  (``manifest.json`` by default) with ``"finished": false`` and then moves the files of an
  earlier run in the same folder (those its manifest lists, and any file of the names the
  program writes) into ``previous/``, so that stale results cannot pass for this run's. The
  program writes its results into :attr:`OutputRun.stage`, a hidden folder inside the
  output folder; :meth:`OutputRun.finish` fsyncs and renames each of them into place and
  writes the manifest with ``"finished": true`` last.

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


def fail_open_runs(err: BaseException, since: int = 0) -> None:
    """Record ``err`` in the manifest of the runs still open, those opened after ``since``.

    :func:`flexarm_gym.agents.experiments.cli.run` calls it when a program stops on an exception,
    with the :func:`open_run_count` from before the program started, so the manifests of the runs
    the program opened say why they did not finish (they stay ``"finished": false``).
    """
    while len(_OPEN_RUNS) > since:
        _OPEN_RUNS.pop().fail(err)


class OutputRun:
    """One run of a program writing into a folder: the manifest and the staged results.

    Use it as::

        run = OutputRun(out, program="flexarm-compare", arguments=args, seeds={"suite": 0},
                        results=["results.json", "summary.md", "*.png"]).start()
        ...  # the work, writing files into run.stage
        run.finish(record={...})

    or as a context manager (``with OutputRun(...) as run:``), which records an exception
    in the manifest (``"error"``, still ``"finished": false``) and cleans the stage.

    Args:
        out: The output folder (created).
        program: The program's name (the console script).
        arguments: The parsed arguments (an ``argparse.Namespace`` or a mapping).
        seeds: The run's seeds by role, e.g. ``{"suite": 0}``.
        results: Names (glob patterns, relative to ``out``) of the files the program
            writes: files of these names left by an earlier run are moved into
            ``previous/`` at the start, as are the files the earlier manifest lists.
        manifest: The manifest's file name (programs sharing a folder use their own).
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
        self.stage = self.out / f".{Path(manifest).stem}.staging"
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
            "record": {},
        }
        self._clock = 0.0

    # --------------------------------------------------------------------------- life cycle

    def start(self) -> OutputRun:
        """Mark the run unfinished, move an earlier run's files aside, open the stage."""
        self.out.mkdir(parents=True, exist_ok=True)
        earlier = read_manifest(self.out, self.manifest_path.name)
        if self.resume and earlier is not None:
            history = earlier.pop("history", [])
            self.manifest["history"] = [*history, earlier]
            self.manifest["files"] = list(earlier.get("files", []))
        self.manifest["started_utc"] = _utc_now()
        self._clock = time.perf_counter()
        self._write_manifest()  # first: from now on the folder says "unfinished"
        if self.move_earlier and not self.resume:
            self._move_aside(earlier)
        shutil.rmtree(self.stage, ignore_errors=True)  # a killed run's leftovers
        self.stage.mkdir()
        _OPEN_RUNS.append(self)
        return self

    def finish(self, record: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Rename the staged files into place, then write the manifest finished; return it.

        Args:
            record: Program-specific facts to keep in the manifest (JSON data).
        """
        moved = []
        if self.stage.is_dir():
            for path in sorted(p for p in self.stage.rglob("*") if p.is_file()):
                rel = path.relative_to(self.stage)
                target = self.out / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                with open(path, "rb") as f:
                    os.fsync(f.fileno())
                os.replace(path, target)
                moved.append(rel.as_posix())
            shutil.rmtree(self.stage, ignore_errors=True)
        _fsync_dir(self.out)
        files = list(dict.fromkeys([*self.manifest["files"], *moved]))
        self.manifest["files"] = files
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
        """Record files the program wrote into :attr:`out` itself (each atomically)."""
        self.manifest["files"] = list(dict.fromkeys([*self.manifest["files"], *names]))

    def fail(self, err: BaseException) -> None:
        """Record why the run stopped (the manifest stays unfinished) and drop the stage."""
        self.manifest["error"] = f"{type(err).__name__}: {err}"
        self.manifest["ended_utc"] = _utc_now()
        self.manifest["wall_time_s"] = round(time.perf_counter() - self._clock, 3)
        shutil.rmtree(self.stage, ignore_errors=True)
        self._close()
        try:
            self._write_manifest()
        except OSError:
            pass

    def __enter__(self) -> OutputRun:
        return self.start()

    def __exit__(self, kind: Any, err: BaseException | None, trace: Any) -> None:
        if err is not None:
            self.fail(err)

    # -------------------------------------------------------------------------------- inner

    def _close(self) -> None:
        if self in _OPEN_RUNS:
            _OPEN_RUNS.remove(self)

    def _write_manifest(self) -> None:
        atomic_write_json(self.manifest_path, self.manifest)

    def _move_aside(self, earlier: dict[str, Any] | None) -> None:
        """Move an earlier run's results (and manifest) into ``previous/``, file by file."""
        names = set(earlier.get("files", [])) if earlier else set()
        for pattern in self.results:
            names.update(p.relative_to(self.out).as_posix() for p in self.out.glob(pattern))
        names.discard(self.manifest_path.name)
        previous = self.out / PREVIOUS
        root = self.out.resolve()
        for name in sorted(names):
            source = self.out / name
            if not source.exists() or source.is_relative_to(previous):
                continue
            if source.resolve() == root or not source.resolve().is_relative_to(root):
                continue  # a manifest naming files outside the folder: not this run's
            target = previous / name
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            os.replace(source, target)
        if earlier is not None:
            atomic_write_json(previous / self.manifest_path.name, earlier)
