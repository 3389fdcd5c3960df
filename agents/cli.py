"""The command-line set-up the programs share: common arguments and the output folder.

The scripts (:mod:`flexarm_gym.scripts`) and the training program
(:mod:`flexarm_gym.agents.train`, which lives in this layer, below the scripts) build their
parsers with :func:`parser` and add the arguments they have in common through
:func:`add_out`, :func:`add_jobs`, :func:`add_seed`, :func:`add_duration`,
:func:`add_no_progress` and :func:`add_backend` (with :func:`backend`, the job runner's
backend they choose), so that a flag means the same everywhere
and is checked the same way (at parse time, with argparse's usage message); :func:`out_dir`
creates the output folder (:func:`out_file` the folder of an output file).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "add_backend",
    "add_duration",
    "add_jobs",
    "add_no_progress",
    "add_out",
    "add_seed",
    "backend",
    "nonnegative_int",
    "out_dir",
    "out_file",
    "parser",
    "positive_float",
    "positive_int",
    "run",
    "writable_path",
]


def _int_at_least(text: str, lowest: int) -> int:
    """``text`` as an int >= ``lowest``, else argparse's error naming the value."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < lowest:
        raise argparse.ArgumentTypeError(f"must be an int >= {lowest}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An int >= 1 (an argparse ``type``)."""
    return _int_at_least(text, 1)


def nonnegative_int(text: str) -> int:
    """An int >= 0 (an argparse ``type``)."""
    return _int_at_least(text, 0)


def positive_float(text: str) -> float:
    """A finite number > 0 (an argparse ``type``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def writable_path(text: str) -> Path:
    """A path the program can create or write into (an argparse ``type``, for ``--out``).

    Checked when the arguments are parsed, so that an unwritable ``--out`` is refused before
    any work, not after a long run.
    """
    path = Path(text)
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    target = probe if probe.is_dir() else probe.parent
    if not (target.is_dir() and os.access(target, os.W_OK | os.X_OK)):
        raise argparse.ArgumentTypeError(f"{text!r} is not writable (nearest folder: {target})")
    return path


def run(main: Callable[[Sequence[str] | None], Any], argv: Sequence[str] | None = None) -> int:
    """Run a program's ``main``; bad input ends in one line on stderr and exit status 2.

    ``main`` validates its arguments (argparse and the library's checks) before any work; a
    ValueError or OSError it raises is the user's input (a bad value, an unwritable
    folder), so it is reported as ``<program>: error: <message>`` without a traceback.
    """
    try:
        result = main(argv)
    except (ValueError, OSError) as err:
        print(f"{Path(sys.argv[0]).name}: error: {err}", file=sys.stderr)
        return 2
    return result if isinstance(result, int) else 0


def parser(doc: str | None, full: bool = False) -> argparse.ArgumentParser:
    """A parser described by a program's docstring: its first line, or all of it if ``full``.

    Args:
        doc: The docstring (or any description).
        full: Show the whole text as written (e.g. a usage example), not only its first line.

    Returns:
        The parser.
    """
    if full:
        return argparse.ArgumentParser(
            description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
        )
    description = doc.strip().splitlines()[0] if doc and doc.strip() else None
    return argparse.ArgumentParser(description=description)


def add_out(p: argparse.ArgumentParser, default: str | None, what: str = "output folder") -> None:
    """``--out``: where the program writes (a Path; None if no default and not given)."""
    p.add_argument(
        "--out", type=writable_path, default=default,
        help=what if default is None else f"{what} (default: {default})",
    )  # fmt: skip


def add_jobs(p: argparse.ArgumentParser, default: int = 2, *aliases: str) -> None:
    """``--jobs``: worker processes, >= 1 (1: in this process); ``aliases`` name it too."""
    p.add_argument(
        "--jobs", *aliases, dest="jobs", type=positive_int, default=default,
        help=f"worker processes, 1 runs in this process (default: {default})",
    )  # fmt: skip


def add_seed(p: argparse.ArgumentParser, default: int = 0, what: str = "base seed") -> None:
    """``--seed``: an int >= 0."""
    p.add_argument("--seed", type=nonnegative_int, default=default,
                   help=f"{what} (default: {default})")  # fmt: skip


def add_duration(p: argparse.ArgumentParser, default: float | None = 30.0) -> None:
    """``--duration``: the episode length (s), > 0."""
    shown = "" if default is None else f" (default: {default:g})"
    p.add_argument("--duration", type=positive_float, default=default,
                   help=f"episode length, s{shown}")  # fmt: skip


def add_no_progress(p: argparse.ArgumentParser) -> None:
    """``--no-progress``: hide the progress bar."""
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def add_backend(p: argparse.ArgumentParser) -> None:
    """``--ray`` (start a local Ray with ``--jobs`` CPUs) and ``--address HOST:PORT`` (join one).

    Either runs the program's jobs on Ray (the ``ray`` extra) instead of local processes.
    """
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--ray", action="store_true",
        help="run the jobs on a local Ray started with --jobs CPUs (needs the ray extra)",
    )  # fmt: skip
    group.add_argument(
        "--address", default=None, metavar="HOST:PORT",
        help="run the jobs on the Ray cluster whose head is at HOST:PORT (or 'auto')",
    )  # fmt: skip


def backend(args: argparse.Namespace) -> Any:
    """The job backend that ``--ray`` / ``--address`` / ``--jobs`` choose, as a context.

    Enter it around the program's work: every :func:`flexarm_gym.agents.rollout.run_jobs`
    inside runs on that backend, and a Ray started for it is shut down on leaving.
    """
    from flexarm_gym.agents.rollout import job_backend

    if getattr(args, "address", None) is not None:
        return job_backend("ray", address=args.address)
    if getattr(args, "ray", False):
        return job_backend("ray", num_cpus=getattr(args, "jobs", None))
    return job_backend("process")


def out_dir(path: Path | str) -> Path:
    """Create the output folder (and its parents) if needed; return it as a Path."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def out_file(path: Path | str) -> Path:
    """Create the folder of an output file if needed; return the file's Path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path
