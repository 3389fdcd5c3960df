"""Training throughput of PPO under named hyperparameter settings, interleaved on one machine.

    python -m flexarm_gym.scripts.train_benchmark --timesteps 200000 --rounds 4

Trains each setting (default: the shipped ``ppo.yml`` and ``ppo_large_batch.yml``; or
``--settings NAME=FILE[,key=value,...] ...``) for ``--timesteps`` policy steps, taking turns
over ``--rounds``, and prints per setting the policy steps/s, seconds per 1M steps
(extrapolated when the budget is shorter), the time split (env stepping, rollout overhead,
gradient updates, evaluations), torch threads, n_envs, rollout, minibatch size and epochs.
Writes ``train_benchmark.json`` and ``train_benchmark.md`` (the table) into ``--out``. The
measurement is :mod:`flexarm_gym.agents.experiments.train_benchmark`.
"""

from __future__ import annotations

import json
import shlex
import sys
from collections.abc import Sequence
from typing import Any

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import OutputRun, git_state
from flexarm_gym.agents.experiments.train_benchmark import (
    DEFAULT_SETTINGS,
    RESULT_FIELDS,
    machine_meta,
    parse_setting,
    results_markdown,
    run_benchmark,
)
from flexarm_gym.agents.learned import FLAVOURS

RESULT_FILES = ("train_benchmark.json", "train_benchmark.md")


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark, print its table and write its files; returns the results."""
    parser = _cli.parser(__doc__, full=True)
    parser.add_argument(
        "--settings", nargs="+", default=list(DEFAULT_SETTINGS),
        help="NAME=FILE[,key=value,...]: a hyperparameter file with keys replaced; the first "
        "is the reference of the speed-ups (default: shipped and large_batch)",
    )  # fmt: skip
    parser.add_argument("--flavour", choices=FLAVOURS, default="compensated_estimate")
    parser.add_argument(
        "--timesteps", type=_cli.positive_int, default=100_000,
        help="policy steps per setting (default: 100000)",
    )  # fmt: skip
    parser.add_argument(
        "--rounds", type=_cli.positive_int, default=2,
        help="turns the settings take, so a changing load falls on all of them (default: 2)",
    )  # fmt: skip
    parser.add_argument(
        "--no-eval", action="store_true", help="do not time an evaluation per setting"
    )
    parser.add_argument(
        "--table", type=_cli.writable_path, default=None,
        help="also write the table there (docs/results/train_benchmark.md for the guide)",
    )  # fmt: skip
    _cli.add_seed(parser)
    _cli.add_out(parser, "results/train_benchmark")
    args = parser.parse_args(argv)
    settings = [parse_setting(text) for text in args.settings]
    argv_list = [
        "python -m flexarm_gym.scripts.train_benchmark",
        *(sys.argv[1:] if argv is None else argv),
    ]
    outputs = OutputRun(
        args.out, "train_benchmark", args, seeds={"training": args.seed}, results=RESULT_FILES,
        argv=argv_list,
    ).start()  # fmt: skip
    results = run_benchmark(
        settings, flavour=args.flavour, timesteps=args.timesteps, rounds=args.rounds,
        seed=args.seed, evaluate=not args.no_eval,
    )  # fmt: skip
    command = " ".join([argv_list[0], *map(shlex.quote, argv_list[1:])])
    git = git_state()
    commit = (
        None if git["commit"] is None else git["commit"][:10] + (" (dirty)" if git["dirty"] else "")
    )
    meta = machine_meta(command, commit, args.flavour)
    table = results_markdown(results, meta)
    (outputs.stage / "train_benchmark.json").write_text(
        json.dumps({"meta": meta, "fields": list(RESULT_FIELDS), "results": results}, indent=1)
        + "\n"
    )
    (outputs.stage / "train_benchmark.md").write_text(table)
    outputs.finish(record={"results": results})
    if args.table is not None:
        args.table.write_text(table)
    print(table, end="")
    print(f"written: {args.out / 'train_benchmark.md'}, {args.out / 'train_benchmark.json'}")
    return results


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
