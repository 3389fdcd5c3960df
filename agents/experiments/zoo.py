r"""RL Baselines3 Zoo support: where the shipped Zoo hyperparameter files are.

``agents/hyperparams/zoo/<algo>.yml`` (package data) is keyed by ``Flexarm-v0`` and names
the monitor and the two-rate PD wrapper as the Zoo's ``env_wrapper``, so that::

    python -m rl_zoo3.train --algo ppo --env Flexarm-v0 --gym-packages flexarm_gym \
        --conf-file "$(python -m flexarm_gym.agents.experiments.zoo ppo)"

trains with them (needs the ``zoo`` extra). ``python -m flexarm_gym.agents.experiments.zoo ALGO``
prints the file's path.
"""

from __future__ import annotations

import sys
from pathlib import Path

#: Folder of the Zoo hyperparameter files.
ZOO_HYPERPARAM_DIR = Path(__file__).resolve().parents[1] / "hyperparams" / "zoo"


def zoo_algos() -> tuple[str, ...]:
    """The algorithms with a shipped Zoo hyperparameter file."""
    return tuple(sorted(p.stem for p in ZOO_HYPERPARAM_DIR.glob("*.yml")))


def zoo_conf_file(algo: str = "ppo") -> Path:
    """The shipped Zoo hyperparameter file of ``algo`` (for ``rl_zoo3.train --conf-file``).

    Raises:
        ValueError: If no file is shipped for ``algo``, naming the ones that are.
    """
    path = ZOO_HYPERPARAM_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"no Zoo hyperparameters for algo {algo!r}; shipped: {zoo_algos()}")
    return path


def main(argv: list[str] | None = None) -> int:
    """Print the path of the Zoo hyperparameter file of the algorithm given (default ppo)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) > 1:
        print(f"usage: python -m flexarm_gym.agents.experiments.zoo [ALGO], ALGO in {zoo_algos()}")
        return 2
    try:
        print(zoo_conf_file(args[0] if args else "ppo"))
    except ValueError as err:
        print(err, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
