"""Measure the monitor's sensor diagnosis on a seeded suite of single-fault episodes.

Runs the paper's PD on ``--per-group`` episodes each of an actuator fault (every kind), a
sensor fault (a bias of 0.005-0.05 rad or a freeze of theta_1, theta_2 or y_tip) and a
contact (:func:`flexarm_gym.agents.sensor_diagnosis.single_fault_suite`), all in one vector
env with the monitor on, and prints how often the faulty sensor is named right and how often
an actuator fault or a contact is named a sensor fault. Writes ``sensor_diagnosis.json`` to
``--out``, with a ``manifest.json`` (:mod:`flexarm_gym.agents.outputs`: ``"finished": true``
only once the file is in place).

Examples::

    # the full-state monitor, noise-free (about 40 s for 40 per group)
    .venv/bin/python -m flexarm_gym.scripts.sensor_diagnosis --per-group 40
    # the observer-fed monitor (sensor faults last 0.5-1 s: see the function's docstring)
    .venv/bin/python -m flexarm_gym.scripts.sensor_diagnosis --state-source observer
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

from flexarm_gym.agents import cli as _cli
from flexarm_gym.agents.outputs import OutputRun
from flexarm_gym.agents.sensor_diagnosis import run_suite, single_fault_suite, summarize


def main(argv: list[str] | None = None) -> int:
    """Run the suite, print its rates, write the JSON."""
    p = _cli.parser(__doc__)
    p.add_argument("--per-group", type=_cli.positive_int, default=40, help="episodes per group")
    _cli.add_duration(p, default=10.0)
    _cli.add_seed(p)
    p.add_argument("--state-source", choices=("measured", "observer"), default="measured")
    _cli.add_out(p, "results/sensor_diagnosis")
    a = p.parse_args(argv)
    # From here the manifest says "unfinished"; the file is staged, renamed in at the end.
    outputs = OutputRun(
        a.out, "flexarm-sensor-diagnosis", a, seeds={"seed": a.seed},
        results=["sensor_diagnosis.json"],
    ).start()  # fmt: skip
    observer = a.state_source == "observer"
    monitor: dict[str, Any] = {"state_source": a.state_source}
    if observer:
        # The filter's start-up transient is blanked; noise-free readings, a small R.
        monitor.update(blanking=0.5, observer={"measurement_noise": (1e-4, 1e-4)})
    scenarios = single_fault_suite(
        a.per_group, a.seed, a.duration, (0.5, 1.0) if observer else None
    )
    t0 = time.time()
    result = run_suite(scenarios, a.duration, seed=a.seed, monitor=monitor)
    summary = summarize(result)
    s, act, con = summary["sensor"], summary["actuator"], summary["contact"]
    print(
        f"{a.state_source} state, {a.per_group} episodes per group of {a.duration:g} s, "
        f"seed {a.seed}, {time.time() - t0:.0f} s"
    )
    print(
        f"sensor faults named right: {s['right']}/{s['n']} ({s['rate_right']:.1%}); wrong "
        f"sensor {s['wrong_sensor']}, missed {s['missed']}, before the onset {s['early']}"
    )
    print(f"  per sensor/kind: {summary['per_kind']}")
    print(f"actuator faults named a sensor: {act['as_sensor']}/{act['n']}")
    print(f"contacts named a sensor: {con['as_sensor']}/{con['n']}")
    out = {
        "args": {k: str(v) for k, v in vars(a).items()},
        "monitor": monitor,
        "summary": summary,
        "episodes": [
            {
                "scenario": sc.to_dict(),
                "label": label,
                "detection_time": float(t) if math.isfinite(t) else None,  # None: not named
            }
            for sc, label, t in zip(
                result.scenarios, result.labels, result.detection_times, strict=True
            )
        ],
    }
    (outputs.stage / "sensor_diagnosis.json").write_text(json.dumps(out, indent=1, allow_nan=False))
    outputs.finish(record={"summary": summary})
    print(f"wrote {a.out}/sensor_diagnosis.json")
    return 0


def cli() -> int:
    """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
    return _cli.run(main)


if __name__ == "__main__":
    raise SystemExit(cli())
