"""What each plant realism option does to the paper monitor's residual, fault-free.

    python -m flexarm_gym.scripts.plant_realism
    flexarm-plant-realism --duration 30 --out results/plant_realism

Runs the paper's PD on the paper's trajectory without faults, with the paper's full-state
monitor and its default threshold, on the plant with each realism option (joint friction,
actuator lag, transport delay, a 4-mode plant;
:data:`flexarm_gym.agents.experiments.plant_realism.REALISM_CASES`) and prints the markdown
table of the residual's peak against the threshold. The table goes to ``plant_realism.md``
in ``--out`` (and every row's figures to ``plant_realism.json``) through the package's
atomic outputs, with a ``manifest.json``; the model guide includes the table
(``python -m flexarm_gym.scripts.refresh_docs`` copies it into docs/results/).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import OutputRun, jsonable
from flexarm_gym.agents.experiments.plant_realism import residual_peak_table, residual_peaks

RESULT_FILES = ("plant_realism.md", "plant_realism.json")


def _plain(row: dict[str, Any]) -> dict[str, Any]:
    """A row of :func:`residual_peaks` as JSON data (its per-joint arrays as lists)."""
    return jsonable({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in row.items()})


def main(argv: Sequence[str] | None = None) -> str:
    """Print the table, write it and the rows into ``--out``; return the table."""
    parser = _cli.parser(__doc__)
    parser.add_argument(
        "--duration", type=_cli.episode_duration, default=10.0,
        help="episode length, s (default 10)",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=_cli.nonnegative_int, default=0, help="seed of the reset (default 0)"
    )
    _cli.add_out(parser, "results/plant_realism")
    args = parser.parse_args(argv)
    # The command as a user types it (refresh_docs' header line), also when called as main().
    command = ["flexarm-plant-realism", *(sys.argv[1:] if argv is None else argv)]
    outputs = OutputRun(
        args.out, "flexarm-plant-realism", args, seeds={"reset": args.seed},
        results=RESULT_FILES, argv=command,
    ).start()  # fmt: skip
    rows = residual_peaks(duration=args.duration, seed=args.seed)
    text = residual_peak_table(rows)
    (outputs.stage / "plant_realism.md").write_text(text)
    (outputs.stage / "plant_realism.json").write_text(
        json.dumps({"duration_s": args.duration, "rows": [_plain(r) for r in rows]}, indent=1)
        + "\n"
    )
    outputs.finish()
    print(text, end="")
    print(f"written: {args.out / 'plant_realism.md'}, {args.out / 'plant_realism.json'}")
    return text


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
