"""Record labelled fault episodes (monitor on) as a Minari dataset, then load it back.

``flexarm-dataset --dataset-id flexarm/paper-cases-pd-v0`` records the paper's four cases
(30 s each) with the paper's PD; ``--scenarios random --episodes 50`` records seeded random
fault and contact scenarios; ``--policy ppo_fault_aware`` uses a shipped policy. The dataset
goes to Minari's folder (``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``; ``--path``
sets it). What the dataset holds: :mod:`flexarm_gym.agents.datasets`. Needs the ``minari``
extra. Also ``python -m flexarm_gym.scripts.record_dataset``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from flexarm_gym.agents import cli as _cli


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
    args = parser.parse_args(argv)
    if args.scenarios == "random" and args.episodes is None:
        parser.error("--scenarios random needs --episodes")
    if args.path is not None:
        os.environ["MINARI_DATASETS_PATH"] = os.path.abspath(args.path)

    import minari

    from flexarm_gym.agents.datasets import (
        ISOLATION_CODES,
        load_fault_dataset,
        record_fault_dataset,
    )

    if args.overwrite and args.dataset_id in minari.list_local_datasets():
        minari.delete_dataset(args.dataset_id)
    start = time.perf_counter()
    record_fault_dataset(
        args.dataset_id,
        scenarios=args.scenarios,
        episodes=args.episodes,
        policy=args.policy,
        seed=args.seed,
        duration=args.duration,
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
    print(
        f"{args.dataset_id}: {summary['episodes']} episodes, {summary['steps']} steps, "
        f"{detected} with a detection; isolation labels seen (episodes): {labels}; "
        f"recorded in {wall:.1f} s into {summary['path']}"
    )
    return summary


def cli() -> int:
    """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
    return _cli.run(main)


if __name__ == "__main__":
    raise SystemExit(cli())
