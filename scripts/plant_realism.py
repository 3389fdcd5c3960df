"""What each plant realism option does to the paper monitor's residual, fault-free.

    python -m flexarm_gym.scripts.plant_realism
    flexarm-plant-realism --duration 30

Runs the paper's PD on the paper's trajectory without faults, with the paper's full-state
monitor and its default threshold, on the plant with each realism option (joint friction,
actuator lag, transport delay, a 4-mode plant;
:data:`flexarm_gym.agents.experiments.plant_realism.REALISM_CASES`) and prints the markdown
table of the residual's peak against the threshold (docs/guides/model.md).
"""

from __future__ import annotations

from collections.abc import Sequence

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.plant_realism import residual_peak_table, residual_peaks


def main(argv: Sequence[str] | None = None) -> str:
    """Print the table and return it."""
    parser = _cli.parser(__doc__)
    parser.add_argument(
        "--duration", type=_cli.episode_duration, default=10.0,
        help="episode length, s (default 10)",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=_cli.nonnegative_int, default=0, help="seed of the reset (default 0)"
    )
    args = parser.parse_args(argv)
    text = residual_peak_table(residual_peaks(duration=args.duration, seed=args.seed))
    print(text, end="")
    return text


def cli() -> int:
    """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
    return _cli.run(main)


if __name__ == "__main__":
    raise SystemExit(cli())
