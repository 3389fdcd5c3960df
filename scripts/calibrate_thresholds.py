"""Calibrate the residual monitor's thresholds under noise and model error, and evaluate them.

Runs fault-free PD + ResidualMonitor episodes with a perturbed plant (and, with ``--noise``,
noisy encoders and tip sensor read by the monitor's observer), picks per-joint thresholds
for a target episode false-alarm rate
(:func:`flexarm_gym.monitor.calibration.calibrate_thresholds`): constant ones, or with
``--uncertainty`` the base of the state-dependent thresholds ``base + scale * sigma(t)``.
Then it measures the false-alarm rate on a fresh fault-free set, and detection, delay and
isolation on the paper's four cases (every event of each) and a seeded random suite. Writes
``calibration.json``, ``calibration.md`` (the tables it prints, which the docs include),
``roc.png`` and ``residual_vs_fault.png`` to ``--out``, with
``manifest.json`` (:mod:`flexarm_gym.agents.experiments.outputs`: ``"finished": true`` only once
every file is in place). The study is
:func:`flexarm_gym.agents.experiments.calibration_study.calibration_study`; this script turns the
flags into its arguments, prints its tables and writes the files. ``--ray`` runs the episodes on a
local Ray with ``--jobs`` CPUs, ``--address HOST:PORT`` on a Ray cluster.

Examples::

    # constant thresholds, full state, 5 % model error
    .venv/bin/flexarm-calibrate --episodes 100 --model-error 0.05
    # the measured-output study: 1e-3 rad sensor noise, observer, 5 % model error,
    # state-dependent thresholds (1-3 minutes on 2 cores, on the vector env)
    .venv/bin/flexarm-calibrate --preset noisy-observer
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_gym import FlexarmEnv
from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.calibration_study import (
    NOISY_OBSERVER,
    ROC_FACTORS,
    StudySensing,
    calibration_study,
)
from flexarm_gym.agents.experiments.outputs import OutputRun
from flexarm_gym.wrappers import ResidualMonitor

#: The files a run writes into ``--out`` (an earlier run's are moved into ``previous/``).
RESULT_FILES = ("calibration.json", "calibration.md", "roc.png", "residual_vs_fault.png")

#: The measured-output study of the README: what each preset sets (other flags still apply).
PRESETS: dict[str, dict[str, Any]] = {
    "noisy-observer": {
        **dataclasses.asdict(NOISY_OBSERVER),
        "duration": 30.0,
        "margin": 1.25,
        "paper_draws": 10,
    },
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (a ``--preset`` fills the flags not given explicitly)."""
    p = _cli.parser(__doc__)
    p.add_argument("--preset", choices=sorted(PRESETS), default=None)
    p.add_argument(
        "--episodes",
        type=_cli.count(_cli.MAX_EPISODES, "episodes a run may ask for"),
        default=100,
        help="fault-free calibration episodes",
    )
    p.add_argument(
        "--model-error", type=_cli.model_error, default=0.05, help="relative std of the plant"
    )
    _cli.add_duration(p, default=None)  # 10 s, or the preset's
    _cli.add_seed(p)
    p.add_argument("--false-alarm-rate", type=_cli.open_fraction, default=0.01)
    p.add_argument(
        "--margin", type=_cli.positive_float, default=None, help="factor on the thresholds (1)"
    )
    # At least one: the ROC and the detection figures are measured on the random suite.
    p.add_argument("--random", type=_cli.count(_cli.MAX_EPISODES, "episodes a run may ask for"),
                   default=40, help="random faulty scenarios")  # fmt: skip
    p.add_argument(
        "--paper-draws", type=_cli.positive_int, default=None,
        help="plants drawn per paper case (1)",
    )  # fmt: skip
    _cli.add_jobs(p, 2, "--workers")
    _cli.add_backend(p)
    number, positive = _cli.nonnegative_float, _cli.positive_float
    p.add_argument("--noise", type=number, default=None, help="theta_c and y_tip noise std (rad)")
    p.add_argument("--rate-noise", type=number, default=None, help="theta_c rate noise (rad/s)")
    p.add_argument("--state-source", choices=("measured", "observer"), default=None)
    p.add_argument("--disturbance-std", type=positive, default=None, help="observer d (N m/s^0.5)")
    p.add_argument("--gain", type=positive, default=None, help="monitor Kr (1/s), default 100")
    p.add_argument("--blanking", type=number, default=None, help="start-up window (s), 0")
    p.add_argument("--uncertainty", type=number, default=None, help="model std for sigma(t)")
    p.add_argument("--scale", type=number, default=None, help="factor on sigma (3)")
    p.add_argument(
        "--roc-model-errors", type=_cli.float_list(_cli.model_error), default=[],
        help="ROC at more model errors: 0,0.01",
    )  # fmt: skip
    _cli.add_out(p, "results/calibration")
    a = p.parse_args(argv)
    defaults = {
        "duration": 10.0, "margin": 1.0, "paper_draws": 1, **dataclasses.asdict(StudySensing())
    }  # fmt: skip
    preset = PRESETS.get(a.preset, {})
    for key, value in defaults.items():
        if getattr(a, key) is None:
            setattr(a, key, preset.get(key, value))
    if a.blanking >= a.duration:
        p.error(f"--blanking {a.blanking:g} s leaves nothing of the {a.duration:g} s episodes")
    # The env's and the monitor's own checks (ranges, their combination), before any work.
    sensing = study_sensing(a)
    try:
        env = FlexarmEnv(duration=a.duration, model_error=a.model_error, **sensing.env_kwargs())
        ResidualMonitor(env, gain=a.gain, **sensing.monitor_kwargs()).close()
    except ValueError as err:
        p.error(str(err))
    return a


def _fmt(x: Any, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def study_sensing(a: argparse.Namespace) -> StudySensing:
    """The sensing and monitor the flags describe."""
    fields = (f.name for f in dataclasses.fields(StudySensing))
    return StudySensing(**{name: getattr(a, name) for name in fields})


def main(argv: list[str] | None = None) -> int:
    """Run the calibration and the evaluation; print a table, write the outputs."""
    a = parse_args(argv)
    scale = a.scale if a.uncertainty is not None else 0.0
    # From here the manifest says "unfinished"; the files are staged, renamed in at the end.
    outputs = OutputRun(
        a.out, "flexarm-calibrate", a, seeds={"seed": a.seed}, results=RESULT_FILES
    ).start()
    t_start = time.time()
    sensing = study_sensing(a)
    with _cli.backend(a):  # --ray / --address: the episodes run on Ray
        study = calibration_study(
            episodes=a.episodes, model_error=a.model_error, duration=a.duration, seed=a.seed,
            false_alarm_rate=a.false_alarm_rate, margin=a.margin, n_random=a.random,
            paper_draws=a.paper_draws, gain=a.gain, scale=scale,
            env_kwargs=sensing.env_kwargs(), monitor_kwargs=sensing.monitor_kwargs(),
            workers=a.jobs, roc_model_errors=a.roc_model_errors,
        )  # fmt: skip
    thresholds, constant, results = study.thresholds, study.constant, study.results

    kind = f"base + {scale:g} sigma(t)" if scale else "constant"
    print(
        f"model error {a.model_error:.0%}, noise {a.noise:g} rad, state from {a.state_source}, "
        f"Kr {a.gain:g} 1/s, blanking {a.blanking:g} s, {a.episodes} calibration episodes of "
        f"{a.duration:g} s, target false-alarm rate {a.false_alarm_rate:g}, margin {a.margin:g}"
    )
    print(f"thresholds ({kind}): r1 {thresholds[0]:.4g} N m, r2 {thresholds[1]:.4g} N m")
    print(f"{'set':<18}{'n':>5}{'FA rate':>9}{'missed':>8}{'med delay':>11}{'isol acc':>10}")
    for name in ("calibration", "fresh_fault_free", "random", "paper"):
        s = results[name]["summary"]
        missed = "-" if s["n_faulty"] == 0 else f"{s['missed']}/{s['n_faulty']}"
        print(
            f"{name:<18}{s['n_episodes']:>5}{s['false_alarm_rate']:>9.3f}{missed:>8}"
            f"{_fmt(s['median_delay']):>11}{_fmt(s['isolation_accuracy'], '.2f'):>10}"
        )
    print(
        f"paper cases, {a.paper_draws} plant draw(s) each, every event (delay after its onset, "
        "on the joints it acts on):"
    )
    for row in results["paper_event_table"]:
        print(
            f"  {row['case']} {row['event']}: detected {row['detected']}/{row['n']}, delay "
            f"median {_fmt(row['median_delay'])} s, max {_fmt(row['max_delay'])} s"
            + (f"; first event isolated {row['isolated']}/{row['n']}" if "isolated" in row else "")
        )
    const = results["constant_thresholds"]
    cmiss = [f"{r['case']} {r['event']} {r['n'] - r['detected']}/{r['n']}"
             for r in const["paper_event_table"] if r["detected"] < r["n"]]  # fmt: skip
    print(
        f"constant thresholds {constant.round(4).tolist()}: fresh FA "
        f"{const['fresh_fault_free']['false_alarm_rate']:.3f}, random suite missed "
        f"{const['random']['missed']}/{const['random']['n_faulty']}, paper events missed: "
        f"{', '.join(cmiss) or 'none'}"
    )
    at1 = int(np.argmin(np.abs(ROC_FACTORS - 1.0)))
    for label, curve in study.roc.items():
        print(
            f"ROC {label}: thresholds {np.round(curve['base_thresholds'], 5).tolist()}, at "
            f"factor 1 FA {curve['false_alarm_rate'][at1]:.3f} detection "
            f"{curve['detection_rate'][at1]:.3f}"
        )

    out = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()},
        "env_kwargs": sensing.env_kwargs(),
        "monitor_kwargs": sensing.monitor_kwargs(),
        "thresholds": thresholds.tolist(),
        "scale": scale,
        "results": results,
        "roc": study.roc,
        "runtime_s": time.time() - t_start,
    }
    (outputs.stage / "calibration.json").write_text(json.dumps(out, indent=1))
    (outputs.stage / "calibration.md").write_text(markdown_report(a, out, constant))
    _plots(
        outputs.stage, study.roc, study.paper_traces, thresholds, constant, scale, a.model_error, a
    )
    outputs.finish(record={"thresholds": thresholds.tolist(), "runtime_s": out["runtime_s"]})
    print(
        f"wrote {a.out}/calibration.json, calibration.md, roc.png, residual_vs_fault.png "
        f"in {time.time() - t_start:.0f} s"
    )
    return 0


def markdown_report(a: argparse.Namespace, out: dict[str, Any], constant: np.ndarray) -> str:
    """The study's tables in markdown (``calibration.md``): what the docs include.

    Args:
        a: The parsed flags (the study's settings, named in the first line).
        out: What ``calibration.json`` holds (thresholds, scale, results).
        constant: The constant thresholds calibrated beside (2,) (N m).

    Returns:
        The settings line, the thresholds, one row per set (false alarms, missed faulty
        episodes, delay, isolation) under both kinds of thresholds, and the paper's events.
    """
    results, scale, th = out["results"], out["scale"], out["thresholds"]
    const = results["constant_thresholds"]
    kind = f"base + {scale:g} sigma(t)" if scale else "constant"
    lines = [
        f"{a.episodes} calibration episodes of {a.duration:g} s, model error "
        f"{a.model_error:.0%}, sensor noise {a.noise:g} rad, state from {a.state_source}, "
        f"Kr {a.gain:g} 1/s, blanking {a.blanking:g} s, target false-alarm rate "
        f"{a.false_alarm_rate:g}, margin {a.margin:g}, {a.paper_draws} plant draw(s) per "
        "paper case.",
        "",
        f"| | {kind} | constant |",
        "|---|---|---|",
        f"| thresholds r1 / r2 (N m) | {th[0]:.4g} / {th[1]:.4g}"
        + (f" + {scale:g} sigma" if scale else "")
        + f" | {constant[0]:.4g} / {constant[1]:.4g} |",
    ]

    def rate(summary: dict[str, Any]) -> str:
        return f"{summary['false_alarms']}/{summary['n_episodes']}"

    def missed(summary: dict[str, Any]) -> str:
        return "-" if summary["n_faulty"] == 0 else f"{summary['missed']}/{summary['n_faulty']}"

    fresh, c_fresh = results["fresh_fault_free"]["summary"], const["fresh_fault_free"]
    lines.append(f"| false alarms, fresh fault-free episodes | {rate(fresh)} | {rate(c_fresh)} |")
    events = results["paper_event_table"]
    c_events = const["paper_event_table"]
    lines.append(
        f"| paper events detected | {sum(r['detected'] for r in events)}/"
        f"{sum(r['n'] for r in events)} | {sum(r['detected'] for r in c_events)}/"
        f"{sum(r['n'] for r in c_events)} |"
    )
    lines.append(
        f"| random suite, faulty episodes missed | {missed(results['random']['summary'])} | "
        f"{missed(const['random'])} |"
    )
    lines += [
        "",
        f"Each set with the {kind} thresholds:",
        "",
        "| set | episodes | false alarms | missed | median delay (s) | isolation accuracy |",
        "|---|---|---|---|---|---|",
    ]
    for name in ("calibration", "fresh_fault_free", "random", "paper"):
        s = results[name]["summary"]
        lines.append(
            f"| {name.replace('_', ' ')} | {s['n_episodes']} | {rate(s)} | {missed(s)} | "
            f"{_fmt(s['median_delay'])} | {_fmt(s['isolation_accuracy'], '.2f')} |"
        )
    lines += [
        "",
        f"The paper's events with the {kind} thresholds (delay after each event's onset, on "
        "the joints it acts on; over the plant draws):",
        "",
        "| case | event | detected | delay median (s) | delay max (s) | first event isolated |",
        "|---|---|---|---|---|---|",
    ]
    for row in events:
        isolated = f"{row['isolated']}/{row['n']}" if "isolated" in row else ""
        lines.append(
            f"| {row['case']} | {row['event']} | {row['detected']}/{row['n']} | "
            f"{_fmt(row['median_delay'])} | {_fmt(row['max_delay'])} | {isolated} |"
        )
    return "\n".join(lines) + "\n"


def _plots(
    out: Path,
    roc: dict[str, Any],
    paper_tr: Any,
    th: np.ndarray,
    constant: np.ndarray,
    scale: float,
    me: float,
    a: argparse.Namespace,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for label, d in roc.items():
        ax.step(d["false_alarm_rate"], d["detection_rate"], where="post", label=label)
    ax.set_xlabel("episode false-alarm rate (fault-free)")
    ax.set_ylabel("detection rate (random faulty suite)")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("ROC: thresholds scaled by a common factor", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "roc.png", dpi=120)
    plt.close(fig)

    t = paper_tr.time
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    sigma = paper_tr.uncertainty[2]
    for j, ax in enumerate(axes):
        ax.plot(t, paper_tr.residual[2][:, j], lw=0.8, label=f"|r{j + 1}| (step peak)")
        ax.plot(t, np.abs(paper_tr.fault_torque[2][:, j]), alpha=0.8, label=f"|u_F,{j + 1}| (true)")
        if scale:
            ax.plot(t, th[j] + scale * sigma[:, j], "k", lw=0.8,
                    label=f"threshold {th[j]:.3f} + {scale:g} sigma")  # fmt: skip
        ax.axhline(constant[j], color="r", ls="--", lw=0.8,
                   label=f"constant threshold {constant[j]:.3f}")  # fmt: skip
        ax.set_yscale("log")
        ax.set_ylim(1e-4, None)
        ax.set_ylabel("N m")
        ax.legend(loc="lower right", fontsize=7)
        ax.grid(alpha=0.3)
    noise = f", sensor noise {a.noise:g} rad, {a.state_source}" if a.noise else ""
    axes[0].set_title(
        f"paper case 3 (80 % faults at 5 s and 10 s), model error {me:.0%}{noise}", fontsize=10
    )
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "residual_vs_fault.png", dpi=120)
    plt.close(fig)


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
