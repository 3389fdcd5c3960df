"""Calibrate the residual monitor's thresholds under model error and evaluate them.

Runs fault-free PD + ResidualMonitor episodes with a perturbed plant, picks per-joint
thresholds for a target episode false-alarm rate (:func:`flexarm_gym.calibration.
calibrate_thresholds`), then measures the false-alarm rate on a fresh fault-free set, and
detection, delay and isolation on the paper's four cases (30 s) and a seeded random suite.
Writes ``calibration.json``, ``roc.png`` and ``residual_vs_fault.png`` to ``--out``.

Example::

    .venv/bin/python scripts/calibrate_thresholds.py --episodes 100 --model-error 0.05
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flexarm_gym.calibration import (  # noqa: E402
    calibrate_thresholds,
    episode_maxima,
    evaluate_traces,
    faulty_maxima_after_onset,
    residual_traces,
    roc_curve,
)
from flexarm_gym.scenario import ScenarioDistribution, paper_case  # noqa: E402

PAPER_DURATION = 30.0
ROC_MODEL_ERRORS = (0.0, 0.01, 0.05)
ROC_SCALES = np.logspace(-2.0, 2.0, 121)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100, help="fault-free calibration episodes")
    p.add_argument("--model-error", type=float, default=0.05, help="relative std of the plant")
    p.add_argument("--duration", type=float, default=10.0, help="episode length (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--false-alarm-rate", type=float, default=0.01)
    p.add_argument("--margin", type=float, default=1.0, help="factor on the thresholds")
    p.add_argument("--random", type=int, default=40, help="random faulty scenarios")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("results/calibration"))
    return p.parse_args(argv)


def _fmt(x: Any, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def main(argv: list[str] | None = None) -> int:
    """Run the calibration and the evaluation; print a table, write the outputs."""
    a = parse_args(argv)
    if a.episodes < 1 or a.random < 0 or a.workers < 1:
        raise SystemExit("--episodes and --workers must be >= 1, --random >= 0")
    a.out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    me, dur, w = a.model_error, a.duration, a.workers
    dist = ScenarioDistribution(duration=dur)
    randoms = [s for s in dist.sample_many(a.random, a.seed) if s.onset_time() is not None]
    papers = [paper_case(k) for k in (1, 2, 3, 4)]

    # Seeds: calibration a.seed, fresh fault-free a.seed + 1, random suite a.seed + 2,
    # paper cases a.seed + 3 (each derived per episode, see residual_traces).
    calib = residual_traces(a.episodes, a.seed, dur, me, workers=w)
    thresholds = calibrate_thresholds(calib, a.false_alarm_rate, margin=a.margin)
    fresh = residual_traces(a.episodes, a.seed + 1, dur, me, workers=w)
    rand_tr = residual_traces(None, a.seed + 2, dur, me, scenario=randoms, workers=w)
    paper_tr = residual_traces(None, a.seed + 3, PAPER_DURATION, me, scenario=papers, workers=w)

    results: dict[str, Any] = {}
    for name, tr in (
        ("calibration", calib),
        ("fresh_fault_free", fresh),
        ("random", rand_tr),
        ("paper", paper_tr),
    ):
        rows, summary = evaluate_traces(thresholds, tr)
        results[name] = {"summary": summary, "episodes": rows}

    print(
        f"model error {me:.0%}, {a.episodes} calibration episodes of {dur:g} s, "
        f"target false-alarm rate {a.false_alarm_rate:g}, margin {a.margin:g}"
    )
    print(f"thresholds: r1 {thresholds[0]:.4f} N m, r2 {thresholds[1]:.4f} N m")
    print(f"{'set':<18}{'n':>5}{'FA rate':>9}{'missed':>8}{'med delay':>11}{'isol acc':>10}")
    for name, res in results.items():
        s = res["summary"]
        missed = "-" if s["n_faulty"] == 0 else f"{s['missed']}/{s['n_faulty']}"
        print(
            f"{name:<18}{s['n_episodes']:>5}{s['false_alarm_rate']:>9.3f}{missed:>8}"
            f"{_fmt(s['median_delay']):>11}{_fmt(s['isolation_accuracy'], '.2f'):>10}"
        )
    print("paper cases:")
    for row in results["paper"]["episodes"]:
        print(
            f"  {row['name']}: detected={row['detected']} delay={_fmt(row['delay'])} s "
            f"false_alarm={row['false_alarm']} fired={row['isolation']} "
            f"expected={row['isolation_expected']}"
        )

    # Second fault of case 3 (motor 2 at 10 s): is it seen on r2 after its onset?
    case3 = paper_tr.residual[2]
    after10 = paper_tr.time >= 10.0
    case3_r2 = float(np.nanmax(case3[after10, 1]))
    case3_r1 = float(np.nanmax(case3[(paper_tr.time >= 5.0) & ~after10, 0]))
    results["paper_case_3"] = {
        "max_r1_5_to_10s": case3_r1,
        "max_r2_after_10s": case3_r2,
        "motor1_fault_detected_on_r1": bool(case3_r1 >= thresholds[0]),
        "motor2_fault_detected_on_r2": bool(case3_r2 >= thresholds[1]),
    }
    print(
        f"  case 3: max|r1| on [5,10) s {case3_r1:.4f} vs th1 {thresholds[0]:.4f}; "
        f"max|r2| after 10 s {case3_r2:.4f} vs th2 {thresholds[1]:.4f}"
    )

    # ROC at several model errors: thresholds = scale * that error's calibrated ones.
    roc: dict[str, Any] = {}
    for err in ROC_MODEL_ERRORS:
        if err == me:
            ff_tr, f_tr = fresh, rand_tr
            base = thresholds
        else:
            ff_tr = residual_traces(a.episodes, a.seed + 1, dur, err, workers=w)
            f_tr = residual_traces(None, a.seed + 2, dur, err, scenario=randoms, workers=w)
            base = calibrate_thresholds(
                residual_traces(a.episodes, a.seed, dur, err, workers=w), a.false_alarm_rate
            )
        grid = ROC_SCALES[:, None] * base
        fa_rate, det_rate = roc_curve(
            episode_maxima(ff_tr.residual), faulty_maxima_after_onset(f_tr), grid
        )
        roc[f"{err:g}"] = {
            "base_thresholds": base.tolist(),
            "scales": ROC_SCALES.tolist(),
            "false_alarm_rate": fa_rate.tolist(),
            "detection_rate": det_rate.tolist(),
        }
        at1 = int(np.argmin(np.abs(ROC_SCALES - 1.0)))
        print(
            f"ROC model error {err:.0%}: calibrated {base.round(5).tolist()}, at scale 1 "
            f"FA {fa_rate[at1]:.3f} detection {det_rate[at1]:.3f}"
        )

    out = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()},
        "thresholds": thresholds.tolist(),
        "results": results,
        "roc": roc,
        "runtime_s": time.time() - t_start,
    }
    (a.out / "calibration.json").write_text(json.dumps(out, indent=1))
    _plots(a.out, roc, paper_tr, thresholds, me)
    print(
        f"wrote {a.out}/calibration.json, roc.png, residual_vs_fault.png "
        f"in {time.time() - t_start:.0f} s"
    )
    return 0


def _plots(out: Path, roc: dict[str, Any], paper_tr: Any, th: np.ndarray, me: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for err, d in roc.items():
        ax.step(
            d["false_alarm_rate"],
            d["detection_rate"],
            where="post",
            label=f"model error {float(err):.0%}",
        )
    ax.set_xlabel("episode false-alarm rate (fault-free)")
    ax.set_ylabel("detection rate (random faulty suite)")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("ROC: threshold scale varied")
    fig.tight_layout()
    fig.savefig(out / "roc.png", dpi=120)
    plt.close(fig)

    t = paper_tr.time
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, paper_tr.residual[2][:, j], label=f"|r{j + 1}|")
        ax.plot(t, np.abs(paper_tr.fault_torque[2][:, j]), alpha=0.7, label=f"|u_F,{j + 1}| (true)")
        ax.axhline(th[j], color="k", ls="--", label=f"threshold {th[j]:.3f}")
        ax.set_yscale("log")
        ax.set_ylim(1e-4, None)
        ax.set_ylabel("N m")
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"paper case 3 (80 % faults at 5 s and 10 s), model error {me:.0%}")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "residual_vs_fault.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
