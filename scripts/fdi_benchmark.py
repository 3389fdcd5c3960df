"""Fault-detection benchmark: every detector scored in every setting, one leaderboard.

The library is :mod:`flexarm_gym.agents.experiments.fdi_benchmark` (settings, built-in
detectors, :func:`~flexarm_gym.agents.experiments.fdi_benchmark.run_benchmark`) over the core
:mod:`flexarm_gym.fdi` (interface, labelled data, protocol); this script parses the arguments
and writes the files.

Outputs in ``--out`` (through :mod:`flexarm_gym.agents.experiments.outputs`: a fingerprinted
``manifest.json``, ``"finished": true`` once every file is in place, an earlier run moved to
``previous/``, a lock against a second run): ``leaderboard.md`` and ``leaderboard.json``
(detector x setting with 95 % intervals; the JSON holds every score, the confusion
matrices and the delays), ``roc.png``, ``delays.png``, ``confusion.png``, and with
``--save-data`` the labelled splits as ``data/<setting>_<split>.npz``, with ``--minari`` as
Minari datasets ``flexarm-fdi/<setting>-<split>-v0`` in ``data/minari`` (load them with
``MINARI_DATASETS_PATH`` set to that folder; the ``minari`` extra). ``jobs/`` (the job
runner's store) keeps every finished (setting, detector) row and its ROC points as soon as
it is scored: ``--resume`` reuses those of the same sizes, seed and package code (a killed
run resumes where it was; a setting whose rows are all there generates no data), otherwise
they are cleared first.

The episodes and the rows run through the job runner
(:func:`flexarm_gym.agents.experiments.rollout.run_jobs`) on ``--jobs`` local processes;
``--ray`` runs them on a local Ray with ``--jobs`` CPUs, ``--address HOST:PORT`` on a Ray
cluster (the ``ray`` extra). The leaderboard does not depend on either. The wall and CPU
seconds of each phase (data, training, scoring, figures) are printed at the end and kept in
the manifest's record (``timings``), not in ``leaderboard.json``, which is the same file on
every run of the same arguments and code.

Usage::

    flexarm-fdi-benchmark [--out results/fdi] [--quick] [--settings ideal realistic ood]
        [--detectors NAME...] [--detector package.module:Class ...] [--seed 0]
        [--save-data] [--minari] [--jobs 2] [--ray | --address HOST:PORT] [--resume]
        [--no-progress]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from flexarm_gym.agents.experiments import cli as _cli

try:  # the optional dependency: one line naming the extra when it is missing
    import matplotlib  # noqa: F401

    from flexarm_gym.agents.experiments.fdi_benchmark import (
        DETECTORS,
        QUICK,
        SETTINGS,
        SIZES,
        leaderboard_markdown,
        make_detector,
        result_json,
        run_benchmark,
        timings_line,
    )
    from flexarm_gym.agents.experiments.outputs import OutputRun
except ModuleNotFoundError as _err:
    _cli.exit_missing_extras("flexarm-fdi-benchmark", ("plots",), _err)

RESULT_FILES = ("leaderboard.md", "leaderboard.json", "roc.png", "delays.png", "confusion.png",
                "data/*.npz", "data/minari")  # fmt: skip


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = _cli.parser(__doc__)
    _cli.add_out(parser, "results/fdi")
    parser.add_argument(
        "--quick", action="store_true",
        help="small splits for CI (4 / 4 / 8 episodes, 100 bootstrap replications)",
    )  # fmt: skip
    parser.add_argument(
        "--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS),
        help="settings to score (default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--detectors", nargs="+", choices=list(DETECTORS), default=None,
        help="built-in detectors (default: all, or none when --detector is given)",
    )  # fmt: skip
    parser.add_argument(
        "--detector", action="append", default=[], metavar="MODULE:CLASS",
        help="a detector of your own by import path (repeatable)",
    )  # fmt: skip
    _cli.add_seed(parser)
    parser.add_argument(
        "--save-data", action="store_true",
        help="also write the labelled splits as data/<setting>_<split>.npz",
    )  # fmt: skip
    parser.add_argument(
        "--minari", action="store_true",
        help="also write the labelled splits as Minari datasets in data/minari (minari extra)",
    )  # fmt: skip
    _cli.add_jobs(parser)
    _cli.add_backend(parser)
    parser.add_argument(
        "--resume", action="store_true",
        help="reuse the rows finished in --out/jobs by an earlier (killed) run of the same "
        "sizes, seed and package code",
    )  # fmt: skip
    _cli.add_no_progress(parser)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and write the leaderboard and the figures.

    Raises:
        ValueError: For a bad detector path (before any episode runs).
    """
    args = _parse(argv)
    builtin = args.detectors if args.detectors is not None else (
        [] if args.detector else list(DETECTORS))  # fmt: skip
    detectors = [*builtin, *args.detector]
    sizes = QUICK if args.quick else SIZES
    for spec in detectors:  # a bad import path is one error line, before the folder is touched
        try:
            make_detector(spec)
        except ModuleNotFoundError as err:  # a learned detector without the fdi extra
            _cli.exit_missing_extras("flexarm-fdi-benchmark", ("fdi",), err)
    if args.minari:
        try:
            import minari  # noqa: F401
        except ModuleNotFoundError as err:
            _cli.exit_missing_extras("flexarm-fdi-benchmark --minari", ("minari",), err)
    outputs = OutputRun(args.out, "flexarm-fdi-benchmark", args, results=RESULT_FILES,
                        seeds={"episodes": args.seed, "bootstrap": args.seed}).start()  # fmt: skip
    store = Path(args.out) / "jobs"  # beside the staged results, kept across runs
    if not args.resume and store.is_dir():
        # The job runner's files, and those of the versions before it (a row as .json + .npz).
        for stale in (*store.glob("*.pkl"), *store.glob("*.json"), *store.glob("*.npz")):
            stale.unlink()
    start, cpu = time.perf_counter(), time.process_time()
    say = (lambda line: None) if args.no_progress else (lambda line: print(line, flush=True))
    with _cli.backend(args):  # --ray / --address: the jobs run on Ray
        result = run_benchmark(detectors, args.settings, sizes, args.seed, out=outputs.stage,
                               save_data=args.save_data, progress=say, store=store,
                               resume=args.resume, save_minari=args.minari,
                               workers=args.jobs)  # fmt: skip
    # The times differ from run to run: the manifest keeps them, leaderboard.json does not.
    timings = result.pop("timings")
    wall = time.perf_counter() - start
    timings["wall_s"], timings["process_cpu_s"] = wall, time.process_time() - cpu
    backend = f"Ray ({args.address or 'local'})" if args.ray or args.address else "processes"
    table = leaderboard_markdown(result)
    stage = outputs.stage
    (stage / "leaderboard.md").write_text(table)
    (stage / "leaderboard.json").write_text(result_json(result))
    outputs.finish(record={"wall_time_s": wall, "quick": args.quick, "detectors": detectors,
                           "jobs": args.jobs, "backend": backend,
                           "timings": timings})  # fmt: skip
    print(table)
    print(timings_line(timings))
    print(f"{'quick ' if args.quick else ''}benchmark of {len(detectors)} detectors in "
          f"{len(args.settings)} settings: {wall:.1f} s wall on {args.jobs} job(s), "
          f"{backend}; files in {outputs.out}")  # fmt: skip
    return 0


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
