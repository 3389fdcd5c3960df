"""The command-line set-up the programs share: common arguments and the output folder.

The scripts (:mod:`flexarm_gym.scripts`) and the training program
(:mod:`flexarm_gym.agents.experiments.train`, which lives in this layer, below the scripts) build
their parsers with :func:`parser` and add the arguments they have in common through
:func:`add_out`, :func:`add_jobs`, :func:`add_seed`, :func:`add_duration`,
:func:`add_no_progress` and :func:`add_backend` (with :func:`backend`, the job runner's
backend they choose), so that a flag means the same everywhere
and is checked the same way (at parse time, in one error line); :func:`out_dir`
creates the output folder (:func:`out_file` the folder of an output file).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from flexarm_gym.agents.experiments import outputs as _outputs

__all__ = [
    "add_backend",
    "add_duration",
    "add_jobs",
    "add_no_progress",
    "add_out",
    "add_seed",
    "backend",
    "check_jobs",
    "count",
    "episode_duration",
    "exit_missing_extras",
    "float_list",
    "model_error",
    "nonnegative_float",
    "nonnegative_int",
    "open_fraction",
    "out_dir",
    "out_file",
    "parser",
    "positive_float",
    "positive_int",
    "Terminated",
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


#: The most episodes one program run may ask for: each keeps a row of results in memory
#: until the end, and a million 30 s episodes are weeks of the 2 cores; a count beyond it
#: is a typo, refused before any episode runs.
MAX_EPISODES = 1_000_000
#: The most bootstrap replications: each is held in memory (8 bytes per statistic and group)
#: and 1e6 resamples are far past what a 95 % interval's second digit needs.
MAX_BOOTSTRAP_REPS = 1_000_000


def count(highest: int, what: str, lowest: int = 1) -> Callable[[str], int]:
    """An argparse ``type``: an int in [``lowest``, ``highest``]; the error says why the bound.

    Args:
        highest: The largest count accepted.
        what: Why (shown in the error), e.g. ``"episodes a run can hold"``.
        lowest: The smallest count accepted.
    """

    def parse(text: str) -> int:
        value = _int_at_least(text, lowest)
        if value > highest:
            raise argparse.ArgumentTypeError(f"must be at most {highest:,} ({what}), got {text!r}")
        return value

    return parse


def nonnegative_int(text: str) -> int:
    """An int >= 0 (an argparse ``type``)."""
    return _int_at_least(text, 0)


def _finite(text: str, what: str, accept: Callable[[float], bool]) -> float:
    """``text`` as a finite float that ``accept`` takes, else argparse's error naming it."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and accept(value)):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (an argparse ``type``)."""
    return _finite(text, "a finite number > 0", lambda x: x > 0.0)


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (an argparse ``type``)."""
    return _finite(text, "a finite number >= 0", lambda x: x >= 0.0)


def open_fraction(text: str) -> float:
    """A number in (0, 1), e.g. a rate (an argparse ``type``)."""
    return _finite(text, "a number in (0, 1)", lambda x: 0.0 < x < 1.0)


def _library_check(text: str, value: Any, check: Callable[[Any], Any]) -> Any:
    """Run one of the library's checks on a parsed value; its ValueError as argparse's."""
    try:
        check(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{err} (from {text!r})") from None
    return value


def model_error(text: str) -> float:
    """A relative std of the plant's constants, as the env takes it (an argparse ``type``)."""
    from flexarm_gym.sim.measurement import model_error_spec

    return _library_check(text, nonnegative_float(text), model_error_spec)


def episode_duration(text: str) -> float:
    """An episode length (s) the env takes at its default periods (an argparse ``type``).

    At least one control period, and not more substeps than the step counters hold: the
    env's own check (:meth:`flexarm_gym.envs.flexarm_env.FlexarmSettings.from_args`), run when the
    arguments are parsed rather than when the first episode starts.
    """
    from flexarm_gym.envs.flexarm_env import FlexarmSettings

    value = positive_float(text)
    return _library_check(text, value, lambda d: FlexarmSettings.from_args(duration=d))


def float_list(item: Callable[[str], float]) -> Callable[[str], list[float]]:
    """An argparse ``type``: comma-separated numbers, each checked by ``item`` (``""``: none)."""

    def parse(text: str) -> list[float]:
        if not text.strip():
            return []
        values = []
        for entry in text.split(","):
            try:
                values.append(item(entry.strip()))
            except argparse.ArgumentTypeError as err:
                raise argparse.ArgumentTypeError(
                    f"entry {entry.strip()!r} of {text!r}: {err}"
                ) from None
        return values

    return parse


def writable_path(text: str) -> Path:
    """A path the program can create or write into (an argparse ``type``, for ``--out``).

    Checked when the arguments are parsed, so that an unwritable ``--out`` is refused before
    any work, not after a long run.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a path, got ''")
    path = Path(text)
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    target = probe if probe.is_dir() else probe.parent
    if not (target.is_dir() and os.access(target, os.W_OK | os.X_OK)):
        raise argparse.ArgumentTypeError(f"{text!r} is not writable (nearest folder: {target})")
    return path


#: The top-level modules of the optional dependencies (pyproject's extras): a missing one is
#: the installation's, reported in one line; any other missing module is a bug (traceback).
OPTIONAL_MODULES = frozenset({
    "h5py", "imageio_ffmpeg", "jax", "matplotlib", "minari", "moviepy", "pandas", "pyod",
    "ray", "rich", "rl_zoo3", "rliable", "sklearn", "stable_baselines3", "torch", "tqdm",
    "yaml",
})  # fmt: skip


def exit_missing_extras(program: str, extras: Sequence[str], err: ModuleNotFoundError) -> NoReturn:
    """End a program whose optional dependency is missing: one line, exit status 2.

    ``<program> needs the extras rl and plots: pip install 'flexarm-gym[rl,plots]'`` on stderr
    instead of a traceback. A missing module that is no optional dependency is re-raised.

    Args:
        program: The command's name (``flexarm-compare``).
        extras: The extras the command needs (pyproject's ``optional-dependencies``).
        err: The import's error.

    Raises:
        SystemExit: With status 2, after the line.
        ModuleNotFoundError: ``err`` itself, when its module is not an optional dependency.
    """
    top = (err.name or "").split(".")[0]
    if top not in OPTIONAL_MODULES:
        raise err
    names = list(extras)
    label = f"extra {names[0]}" if len(names) == 1 else (
        "extras " + ", ".join(names[:-1]) + " and " + names[-1]
    )  # fmt: skip
    print(
        f"{program} needs the {label} (module {top!r} is missing): "
        f"pip install 'flexarm-gym[{','.join(names)}]'",
        file=sys.stderr,
    )
    raise SystemExit(2)


def run(main: Callable[[Sequence[str] | None], Any], argv: Sequence[str] | None = None) -> int:
    """Run a program's ``main``; bad input ends in one line on stderr and exit status 2.

    ``main`` validates its arguments (argparse and the library's checks) before any work; a
    ValueError or OSError it raises is the user's input (a bad value, an unwritable
    folder), so it is reported as ``<program>: error: <message>`` without a traceback.
    Ctrl-C (SIGINT) and SIGTERM end the program with one line and exit status 130 and 143;
    the job pool's workers are stopped on the way out.
    Either way, a run that started writing
    (:class:`flexarm_gym.agents.experiments.outputs.OutputRun`) gets the error in its manifest,
    which stays unfinished.
    """
    opened = _outputs.open_run_count()
    name = Path(sys.argv[0]).name
    restore = _stop_on_sigterm()
    restore_hook = _redeliver_swallowed_interrupts()
    try:
        result = main(argv)
    except (ValueError, OSError) as err:
        _outputs.fail_open_runs(err, since=opened)
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as err:
        signame, status = ("SIGTERM", 143) if isinstance(err, Terminated) else ("SIGINT", 130)
        _outputs.fail_open_runs(err, since=opened, reason=f"interrupted by {signame}")
        print(f"{name}: interrupted by {signame}; the run is recorded as unfinished",
              file=sys.stderr)  # fmt: skip
        return status
    except BaseException as err:  # a bug: the traceback follows
        _outputs.fail_open_runs(err, since=opened)
        raise
    finally:
        restore_hook()
        restore()
    return result if isinstance(result, int) else 0


def console_script(main: Callable[[Sequence[str] | None], Any]) -> Callable[[], int]:
    """A program's console-script entry point: :func:`run` of ``main`` on the command line.

    Every program ends with ``cli = console_script(main)`` (its ``[project.scripts]`` entry)
    and ``if __name__ == "__main__": raise SystemExit(cli())``.

    Args:
        main: The program's ``main(argv)``.

    Returns:
        A function of no arguments that returns the exit status (0, 2 after one error line,
        130 / 143 when interrupted).
    """

    def cli() -> int:
        """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
        return run(main)

    # Found as the program's own ``cli`` (autodoc, pickle), not as a local of this module.
    cli.__module__, cli.__qualname__ = main.__module__, "cli"
    return cli


def _kill_later(pid: int, sig: int) -> None:
    import os
    import time

    time.sleep(0.01)
    os.kill(pid, sig)


def _redeliver_swallowed_interrupts() -> Callable[[], None]:
    """Deliver again a Ctrl-C or SIGTERM that landed in a finalizer; return the undo.

    A signal's exception raised while Python runs a ``__del__`` (numba's compiler frees
    LLVM objects that way) is printed as "Exception ignored" and dropped, and the program
    would go on as if never interrupted. Python hands such exceptions to
    ``sys.unraisablehook``: this hook sends the signal again from another thread (raised in
    the hook itself, it would be dropped the same way), so its handler runs in the program's
    own code once the finalizer has returned; one landing in a finalizer again comes back here.
    """
    import _thread
    import os
    import signal

    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        err = unraisable.exc_value
        if isinstance(err, KeyboardInterrupt | Terminated):
            sig = signal.SIGTERM if isinstance(err, Terminated) else signal.SIGINT
            # start_new_thread does not wait for the thread (Thread.start would, and the
            # signal would land in this hook); the short sleep lets the finalizer return.
            _thread.start_new_thread(_kill_later, (os.getpid(), sig))
        else:
            previous(unraisable)

    sys.unraisablehook = hook
    return lambda: setattr(sys, "unraisablehook", previous)


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM while :func:`run` runs a program.

    A BaseException like KeyboardInterrupt, so that the program's ``except Exception``
    clauses do not swallow it and its ``finally`` clauses (the job pool's) run.
    """


def _stop_on_sigterm() -> Callable[[], None]:
    """Make SIGTERM raise :class:`Terminated`; return the function restoring the old handler."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def terminate(signum: int, frame: Any) -> None:
        raise Terminated(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, terminate)
    return lambda: signal.signal(signal.SIGTERM, previous)


def parser(doc: str | None, full: bool = False) -> argparse.ArgumentParser:
    """A parser described by a program's docstring: its first line, or all of it if ``full``.

    Args:
        doc: The docstring (or any description).
        full: Show the whole text as written (e.g. a usage example), not only its first line.

    Returns:
        The parser.
    """
    if full:
        return _OneLineErrors(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    description = doc.strip().splitlines()[0] if doc and doc.strip() else None
    return _OneLineErrors(description=description)


class _OneLineErrors(argparse.ArgumentParser):
    """argparse, but a refused argument is one line (no usage block), as :func:`run`'s."""

    def error(self, message: str) -> NoReturn:
        """Print ``<program>: error: <message>`` and exit with status 2."""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        """argparse's, then the checks across arguments (``--jobs`` against the cores)."""
        parsed, extras = super().parse_known_args(args, namespace)
        refused = check_jobs(parsed)
        if refused is not None:
            given = sys.argv[1:] if args is None else list(args)
            flags = [a for a in self._actions if a.dest == "jobs"][0].option_strings
            if any(a in flags or a.split("=")[0] in flags for a in given):
                self.error(refused)
            parsed.jobs = _cores()  # the default, on a machine of fewer cores: all of them
        return parsed, extras


def add_out(p: argparse.ArgumentParser, default: str | None, what: str = "output folder") -> None:
    """``--out``: where the program writes (a Path; None if no default and not given)."""
    p.add_argument(
        "--out", type=writable_path, default=default,
        help=what if default is None else f"{what} (default: {default})",
    )  # fmt: skip


def add_jobs(p: argparse.ArgumentParser, default: int = 2, *aliases: str) -> None:
    """``--jobs``: worker processes, >= 1 (1: in this process); ``aliases`` name it too.

    At most the machine's cores (checked when the arguments are parsed), unless
    ``--oversubscribe`` asks for more; a Ray cluster (``--address``) has its own count.
    """
    p.add_argument(
        "--jobs", *aliases, dest="jobs", type=count(MAX_WORKERS, "worker processes"),
        default=default,
        help=f"worker processes, 1 runs in this process, at most the cores (default: {default})",
    )  # fmt: skip
    p.add_argument(
        "--oversubscribe", action="store_true",
        help="allow --jobs beyond this machine's cores",
    )  # fmt: skip


#: The most worker processes even with ``--oversubscribe``: each holds its own interpreter,
#: numba's compiled code and torch (a few hundred MB).
MAX_WORKERS = 256


def _cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def check_jobs(args: argparse.Namespace) -> str | None:
    """Why ``args.jobs`` is refused (more workers than cores, unasked), or None."""
    jobs = getattr(args, "jobs", None)
    if jobs is None or getattr(args, "oversubscribe", False):
        return None
    if getattr(args, "address", None) is not None:
        return None  # a Ray cluster's CPUs, not this machine's
    cores = _cores()
    if jobs > cores:
        return (
            f"argument --jobs: {jobs} workers on {cores} cores would only compete for them; "
            f"use at most {cores}, or add --oversubscribe"
        )
    return None


def add_seed(p: argparse.ArgumentParser, default: int = 0, what: str = "base seed") -> None:
    """``--seed``: an int >= 0."""
    p.add_argument("--seed", type=nonnegative_int, default=default,
                   help=f"{what} (default: {default})")  # fmt: skip


def add_duration(p: argparse.ArgumentParser, default: float | None = 30.0) -> None:
    """``--duration``: the episode length (s), as the env takes it (:func:`episode_duration`)."""
    shown = "" if default is None else f" (default: {default:g})"
    p.add_argument("--duration", type=episode_duration, default=default,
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

    Enter it around the program's work: every
    :func:`flexarm_gym.agents.experiments.rollout.run_jobs` inside runs on that backend, and a Ray
    started for it is shut down on leaving.
    """
    from flexarm_gym.agents.experiments.rollout import job_backend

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
