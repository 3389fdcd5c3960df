"""Evaluate the monitor's diagnosis on a seeded suite of single-fault episodes.

Runs the paper's PD on ``--per-group`` episodes each of an actuator fault (every kind), a
sensor fault (a bias of 0.005-0.05 rad or a freeze of theta_1, theta_2 or y_tip) and a
contact, and ``--fault-free`` episodes without any event
(:func:`flexarm_gym.agents.experiments.diagnosis_study.single_fault_suite`), all in one vector env
with the monitor's sensor check and fault identification on, in each ``--setting``
(:data:`flexarm_gym.agents.experiments.diagnosis_study.SETTINGS`: ``full``, the full state
noise-free; ``noisy-observer``, the measured-output study's 1e-3 rad noise, 5 % model error and
observer-fed monitor). Prints and writes per setting the confusion matrices (sensor /
actuator / contact; fault kind), the rates with Wilson 95 % intervals, detection delays and
the estimate's error; ``diagnosis_<setting>.json`` (with every episode's row),
``diagnosis_<setting>.md`` (the tables, which the docs include) and
``diagnosis_<setting>.png`` (the class and kind confusion matrices, the effectiveness and
bias estimate's error over time since the detection) go to ``--out``, with a
``manifest.json`` (:mod:`flexarm_gym.agents.experiments.outputs`: ``"finished": true`` only once
every file is in place).

Each setting's line prints its wall time (dated timings are in ``docs/changelog.md``).

Examples::

    # the sensor-faults guide's tables (docs/results/diagnosis_*.md)
    .venv/bin/python -m flexarm_gym.scripts.sensor_diagnosis --setting full \
        --per-group 200 --fault-free 100 --out results/sensor_diagnosis_full
    .venv/bin/python -m flexarm_gym.scripts.sensor_diagnosis --setting noisy-observer \
        --per-group 60 --fault-free 30 --out results/sensor_diagnosis_noisy_observer
    # both settings, a quick look
    .venv/bin/python -m flexarm_gym.scripts.sensor_diagnosis --per-group 5 --fault-free 5
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.diagnosis_study import (
    CLASSES,
    ERROR_TIMES,
    SETTINGS,
    episode_rows,
    evaluate,
    run_suite,
    single_fault_suite,
    summarize,
)
from flexarm_gym.agents.experiments.outputs import OutputRun


def _rate(r: dict[str, Any]) -> str:
    if not r["n"]:
        return "0/0"
    return f"{r['k']}/{r['n']} ({r['rate']:.1%}, 95 % CI {r['low']:.1%}-{r['high']:.1%})"


def _print(setting: str, table: dict[str, Any], seconds: float) -> None:
    rates = table["rates"]
    print(f"== {setting}: {seconds:.0f} s")
    print("class confusion (rows true, columns label):", " ".join(CLASSES))
    for name, row in zip(CLASSES, table["class_confusion"], strict=True):
        print(f"  {name:>9}: {row}")
    if "kind_confusion" in table:
        print("kind confusion (columns):", " ".join(table["kinds"]["columns"]))
        for name, row in zip(table["kinds"]["rows"], table["kind_confusion"], strict=True):
            print(f"  {name:>13}: {row}")
    for key in ("kind_right", "kind_right_all", "sensor_right", "actuator_as_sensor",
                "contact_as_sensor", "false_alarm", "false_alarm_any"):  # fmt: skip
        print(f"  {key}: {_rate(rates[key])}")
    for c, d in table["delays"].items():
        if d["n"]:
            print(f"  delay {c}: median {d['median'] * 1e3:.1f} ms, max {d['max'] * 1e3:.0f} ms "
                  f"({d['n']} detected)")  # fmt: skip
    print(f"  per sensor/kind: {table['per_sensor_kind']}")
    print(f"  contacts' label classes per link: {table['contact_by_link']}")
    print(f"  estimate error (median at s after detection): {table['estimate_error']}")
    print(f"  observer diverged: {table['diverged']} episodes")


#: The rows of the rates table in ``diagnosis_<setting>.md``: (rate key, what it counts).
_RATE_ROWS = (
    ("kind_right", "kind right, the five kinds the identifier models"),
    ("kind_right_all", "kind right, intermittent included"),
    ("sensor_right", "sensor faults named as the right sensor"),
    ("actuator_as_sensor", "actuator faults named a sensor"),
    ("contact_as_sensor", "contacts named a sensor"),
    ("false_alarm", "false alarms, fault-free episodes"),
    ("false_alarm_any", "false alarms, all episodes"),
    ("detected_actuator", "actuator faults detected"),
    ("detected_contact", "contacts detected"),
    ("detected_sensor", "sensor faults detected"),
)


def _ci(r: dict[str, Any]) -> str:
    """A rate as ``k/n, rate (95 % CI low-high)``, for a markdown cell."""
    if not r["n"]:
        return "0/0"
    return f"{r['k']}/{r['n']}, {r['rate']:.1%} ({r['low']:.1%}-{r['high']:.1%})"


def _ms(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds * 1e3:.3g} ms"


def _confusion_lines(
    caption: str, columns: Sequence[str], rows: Iterable[tuple[str, Sequence[int]]]
) -> list[str]:
    """A confusion matrix as markdown lines: the caption, then a row per truth."""
    lines = ["", caption, "", "| truth | " + " | ".join(columns) + " |"]
    lines.append("|---|" + "---|" * len(columns))
    lines += [f"| {name} | " + " | ".join(str(v) for v in row) + " |" for name, row in rows]
    return lines


def markdown_report(setting: str, a: Any, table: dict[str, Any]) -> str:
    """One setting's tables in markdown (``diagnosis_<setting>.md``): what the docs include.

    Args:
        setting: The setting's name (:data:`SETTINGS`).
        a: The parsed flags (the suite's size, named in the first line).
        table: :func:`~flexarm_gym.agents.experiments.diagnosis_study.evaluate` of its rows.

    Returns:
        The rates with Wilson 95 % intervals, the detection delays, the estimates' errors,
        and the label-class and fault-kind confusion matrices.
    """
    n = sum(sum(row) for row in table["class_confusion"])
    lines = [
        f"Setting `{setting}`: {n} episodes ({a.per_group} per group, {a.fault_free} "
        f"fault-free) of {a.duration:g} s, seed {a.seed}; observer diverged in "
        f"{table['diverged']}.",
        "",
        "| rate | episodes, rate (Wilson 95 % CI) |",
        "|---|---|",
    ]
    lines += [f"| {label} | {_ci(table['rates'][key])} |" for key, label in _RATE_ROWS]
    lines += ["", "| class | detected | delay median | delay max |", "|---|---|---|---|"]
    for c, d in table["delays"].items():
        lines.append(f"| {c} | {d['n']} | {_ms(d['median'])} | {_ms(d['max'])} |")
    lines += ["", "| estimate error, median at (s after detection) | "
              + " | ".join(f"{t:g}" for t in ERROR_TIMES) + " |",
              "|---|" + "---|" * len(ERROR_TIMES)]  # fmt: skip
    for key, unit in (("effectiveness", ""), ("bias", " (N m)")):
        at = table["estimate_error"][key]
        cells = [
            "-" if v["median"] is None else f"{v['median']:.2g} ({v['n']})" for v in at.values()
        ]
        lines.append(f"| {key}{unit} (faults) | " + " | ".join(cells) + " |")
    class_rows = list(zip(CLASSES, table["class_confusion"], strict=True)) + [
        (f"contact, link {link}", [counts[c] for c in CLASSES])
        for link, counts in table["contact_by_link"].items()
    ]
    lines += _confusion_lines(
        "Label class (rows: truth; columns: the monitor's label):", CLASSES, class_rows
    )
    if "kind_confusion" in table:
        lines += _confusion_lines(
            "Fault kind (rows: truth; columns: the estimate's kind at the fault's last step):",
            table["kinds"]["columns"],
            zip(table["kinds"]["rows"], table["kind_confusion"], strict=True),
        )
    return "\n".join(lines) + "\n"


def _plot(path: Path, setting: str, table: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Two by two: four panels in a row shrink each below legibility on a page.
    fig, grid = plt.subplots(2, 2, figsize=(12, 9.5))
    axes = grid.ravel()
    matrices = [("label class", CLASSES, CLASSES, table["class_confusion"])]
    if "kind_confusion" in table:
        k = table["kinds"]
        matrices.append(("fault kind", k["rows"], k["columns"], table["kind_confusion"]))
    for ax, (title, rlabels, clabels, m) in zip(axes, matrices, strict=False):
        m = np.asarray(m)
        # Each row as fractions of its own total, so a small class's cells are not pale
        # beside the largest one's; the counts are written on them, white on the dark cells.
        shares = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
        ax.imshow(shares, cmap="Blues", vmin=0.0, vmax=1.0)
        for (i, j), v in np.ndenumerate(m):
            if v:
                color = "white" if shares[i, j] > 0.55 else "black"
                ax.text(j, i, str(v), ha="center", va="center", fontsize=10,
                        fontweight="bold", color=color)  # fmt: skip
        ax.set_xticks(range(len(clabels)), clabels, rotation=35, ha="right", fontsize=9)
        ax.set_yticks(range(len(rlabels)), rlabels, fontsize=9)
        ax.set_xlabel("monitor's label")
        ax.set_ylabel("truth")
        ax.set_title(f"{setting}: {title} (counts; colour: share of the row)", fontsize=10)
    for ax, key, unit in zip(axes[2:], ("effectiveness", "bias"), ("", " (N m)"), strict=True):
        for r in rows:
            err = r["estimate_error"]
            if err and err["key"] == key and err["time"]:
                ax.semilogy(err["time"], np.maximum(err["error"], 1e-7), lw=0.7, alpha=0.6)
        ax.axhline(0.02 if key == "effectiveness" else 0.01, color="k", ls="--", lw=0.8)
        for s in ERROR_TIMES:
            ax.axvline(s, color="0.8", lw=0.5)
        ax.set_xlim(0, 5)
        ax.set_xlabel("time since the joint's detection (s)")
        ax.set_ylabel(f"|{key} estimate - truth|{unit}")
        ax.set_title(f"{setting}: {key} faults, one line each")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Run the suite in each setting, print its tables, write the JSON and figures."""
    p = _cli.parser(__doc__)
    p.add_argument("--per-group", type=_cli.positive_int, default=40, help="episodes per group")
    p.add_argument("--fault-free", type=_cli.nonnegative_int, default=20,
                   help="episodes without an event (false alarms)")  # fmt: skip
    p.add_argument("--setting", nargs="+", choices=tuple(SETTINGS), default=list(SETTINGS))
    _cli.add_duration(p, default=10.0)
    _cli.add_seed(p)
    _cli.add_out(p, "results/sensor_diagnosis")
    a = p.parse_args(argv)
    files = [f"diagnosis_{s}.{ext}" for s in a.setting for ext in ("json", "md", "png")]
    # From here the manifest says "unfinished"; files are staged, renamed in at the end.
    outputs = OutputRun(
        a.out, "flexarm-sensor-diagnosis", a, seeds={"seed": a.seed}, results=files
    ).start()
    scenarios = single_fault_suite(a.per_group, a.seed, a.duration, n_fault_free=a.fault_free)
    record: dict[str, Any] = {}
    for setting in a.setting:
        spec = SETTINGS[setting]
        t0 = time.time()
        result = run_suite(scenarios, a.duration, seed=a.seed, monitor=spec["monitor"],
                           **spec["env"])  # fmt: skip
        rows = episode_rows(result)
        table = evaluate(rows)
        table["sensor_summary"] = summarize(result)
        _print(setting, table, time.time() - t0)
        out = {"setting": setting, "env": spec["env"], "monitor": spec["monitor"], **table,
               "episodes": rows}  # fmt: skip
        text = json.dumps(out, indent=1, allow_nan=False, default=float)
        (outputs.stage / f"diagnosis_{setting}.json").write_text(text)
        (outputs.stage / f"diagnosis_{setting}.md").write_text(markdown_report(setting, a, table))
        _plot(outputs.stage / f"diagnosis_{setting}.png", setting, table, rows)
        record[setting] = table["rates"]
    outputs.finish(record={"rates": record})
    print(f"wrote {', '.join(files)} to {a.out}")
    return 0


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
