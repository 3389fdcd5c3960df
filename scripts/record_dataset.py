"""Record labelled fault episodes (monitor on) as a Minari dataset, then load it back.

``flexarm-dataset --dataset-id flexarm/paper-cases-pd-v0`` records the paper's four cases
(30 s each) with the paper's PD; ``--scenarios random --episodes 50`` records seeded random
fault and contact scenarios; ``--policy ppo_compensated_s0`` uses a shipped policy;
``--author`` and ``--author-email`` fill Minari's metadata of who made it (the code's commit
and the evaluation env's spec are filled in always). The dataset
goes to Minari's folder (``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``; ``--path``
sets it); beside its folder, ``<name>.manifest.json``
(:mod:`flexarm_gym.agents.experiments.outputs`) says ``"finished": true`` once it is recorded. What
the dataset holds: :mod:`flexarm_gym.agents.experiments.datasets`. Needs the ``minari`` extra. Also
``python -m flexarm_gym.scripts.record_dataset``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import OutputRun
from flexarm_gym.agents.learned import shipped_policies


def main(argv: list[str] | None = None) -> dict:
    """Record the dataset, load it back and return a summary."""
    parser = _cli.parser(__doc__)
    parser.add_argument("--dataset-id", default="flexarm/paper-cases-pd-v0")
    parser.add_argument(
        "--scenarios", default="paper", choices=("paper", "random"), help="the paper's cases"
    )
    parser.add_argument(
        "--episodes", type=_cli.positive_int, default=None, help="with --scenarios random"
    )
    parser.add_argument("--policy", default="pd", help="pd, or a shipped policy's name")
    _cli.add_duration(parser)
    _cli.add_seed(parser)
    parser.add_argument("--path", default=None, help="Minari datasets folder")
    parser.add_argument("--overwrite", action="store_true", help="delete the id first")
    parser.add_argument(
        "--author", default=None,
        help="the dataset's author (Minari's metadata; default: flexarm-gym contributors)",
    )  # fmt: skip
    parser.add_argument(
        "--author-email", default=None, help="the author's contact (Minari's author_email)"
    )
    args = parser.parse_args(argv)
    if args.scenarios == "random" and args.episodes is None:
        parser.error("--scenarios random needs --episodes")
    shipped = [p.name for p in shipped_policies()]
    if args.policy != "pd" and args.policy not in shipped:
        parser.error(f"--policy must be pd or a shipped policy {shipped}, got {args.policy!r}")
    if args.path is not None:
        if not args.path.strip():
            parser.error("--path must name a folder, got ''")
        _cli.writable_path(args.path)  # before anything is deleted or recorded
        os.environ["MINARI_DATASETS_PATH"] = os.path.abspath(args.path)

    try:  # the optional dependency: one line naming the extra when it is missing
        import minari
        from minari.dataset.minari_dataset import parse_dataset_id
        from minari.storage.datasets_root_dir import get_dataset_path

        from flexarm_gym.agents.experiments.datasets import (
            ISOLATION_CODES,
            load_fault_dataset,
            record_fault_dataset,
        )
    except ModuleNotFoundError as err:
        extras = ("minari",) if args.policy == "pd" else ("minari", "rl")
        _cli.exit_missing_extras("flexarm-dataset", extras, err)

    try:
        parse_dataset_id(args.dataset_id)
    except ValueError as err:
        parser.error(f"--dataset-id: {err}")
    # The dataset folder is Minari's (it must not exist before recording), so the manifest
    # sits beside it: <datasets>/<namespace>/<name>.manifest.json.
    # The manifest lists the dataset's folder and, once recorded, each of its files: the run
    # refuses (before anything is deleted) a folder of that name no run of this program
    # recorded, or one holding files a person added or changed since.
    folder = Path(get_dataset_path(args.dataset_id))
    outputs = OutputRun(
        folder.parent, "flexarm-dataset", args, seeds={"reset": args.seed},
        results=[folder.name], manifest=f"{folder.name}.manifest.json", move_earlier=False,
    )  # fmt: skip
    exists = args.dataset_id in minari.list_local_datasets()
    if exists and not args.overwrite:  # refused before its manifest could say "unfinished"
        parser.error(f"Minari dataset {args.dataset_id!r} exists already (--overwrite)")
    outputs.start()  # the lock and the foreign-file check come before --overwrite deletes
    if exists:
        minari.delete_dataset(args.dataset_id)
    # Listed before Minari writes it, so a killed recording's partial folder is known as ours.
    outputs.add_files([folder.name])
    start = time.perf_counter()
    record_fault_dataset(
        args.dataset_id,
        scenarios=args.scenarios,
        episodes=args.episodes,
        policy=args.policy,
        seed=args.seed,
        duration=args.duration,
        author_email=args.author_email,
        # Minari's metadata: without --author the library's default author.
        **({} if args.author is None else {"author": args.author}),
    )
    wall = time.perf_counter() - start
    dataset = load_fault_dataset(args.dataset_id)
    detected = 0
    labels: dict[str, int] = {}
    for episode in dataset.iterate_episodes():
        detected += bool(np.isfinite(episode.infos["first_detection_time"][-1]))
        for code in np.unique(episode.infos["isolation"]):
            labels[ISOLATION_CODES[code]] = labels.get(ISOLATION_CODES[code], 0) + 1
    summary = {
        "dataset_id": args.dataset_id,
        "path": str(dataset.storage.data_path),
        "episodes": dataset.total_episodes,
        "steps": dataset.total_steps,
        "episodes_with_detection": detected,
        "episodes_per_isolation_label": labels,
        "wall_time_s": round(wall, 1),
    }
    outputs.add_files(
        sorted(f"{folder.name}/{p.relative_to(folder).as_posix()}" for p in folder.rglob("*")
               if p.is_file())
    )  # fmt: skip
    outputs.finish(record=summary)
    print(
        f"{args.dataset_id}: {summary['episodes']} episodes, {summary['steps']} steps, "
        f"{detected} with a detection; isolation labels seen (episodes): {labels}; "
        f"recorded in {wall:.1f} s into {summary['path']}"
    )
    return summary


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
