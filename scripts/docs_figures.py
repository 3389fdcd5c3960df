"""The documentation's figure: the arm under the paper's fault 1 and the residual detecting it.

    python -m flexarm_gym.scripts.docs_figures --out docs/_static

Runs the paper's PD on ``paper_case_1`` (motor 1 keeps 10 % of its torque from 5 s) with the
residual monitor (Kr = 100 1/s, threshold 0.01 N m) for ``--duration`` seconds, through the
project's episode runner, and writes ``case1_overview.png``: left, the env's ``rgb_array``
frame ``--frame-delay`` after the fault (the faulty joint drawn red); right, the joint
residuals against the threshold and the true fault torque, with the detection time.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import flexarm_gym
from flexarm_gym import paper_case
from flexarm_gym.agents import PDController
from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode
from flexarm_gym.wrappers import ResidualMonitor

FIGURE = "case1_overview.png"
FAULT_START = paper_case(1).faults[0].start


def case1_series(duration: float, frame_time: float) -> dict[str, np.ndarray]:
    """The PD on paper case 1 with the monitor: time, residuals, fault torque, one frame.

    Args:
        duration: Episode length (s), past the fault's onset at 5 s.
        frame_time: The simulated time (s) of the frame to keep.

    Returns:
        ``time`` (steps,), ``residual`` and ``fault_torque`` (steps, 2) in N m, ``threshold``
        (N m), ``detection`` (s, +inf if none) and ``frame`` (an RGB image).
    """
    gym.register_envs(flexarm_gym)

    def monitored(length: float) -> gym.Env:
        return ResidualMonitor(
            gym.make(
                "Flexarm-v0", scenario="paper_case_1", duration=length, render_mode="rgb_array"
            )
        )

    keys = ("time", "residual", "u_delivered", "u_commanded", "threshold")
    env = TraceRecorder(monitored(duration), keys)
    episode = run_episode(env, PDController(env), recorders=[env], seed=0)
    trace = episode.records[0]
    # The frame: the same episode (same seed, deterministic) stopped at frame_time.
    still = monitored(frame_time)
    run_episode(still, PDController(still), seed=0)
    frame = still.render()
    still.close()
    env.close()
    return {
        "time": trace["time"],
        "residual": trace["residual"],
        "fault_torque": trace["u_delivered"] - trace["u_commanded"],
        "threshold": float(np.max(trace["threshold"][-1])),
        "detection": float(episode.info["first_detection_time"]),
        "frame": frame,
    }


def plot_overview(series: dict[str, np.ndarray], path: Path) -> Path:
    """Draw the frame beside the residuals and write the PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (arm, res) = plt.subplots(
        1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [1, 1.6]}, constrained_layout=True
    )
    arm.imshow(series["frame"])
    arm.set_axis_off()
    arm.set_title("Flexarm-v0, paper case 1: motor 1 at 10 % from 5 s", fontsize=9)
    t = series["time"]
    window = t >= FAULT_START - 0.5
    for joint, color in ((0, "tab:blue"), (1, "tab:orange")):
        res.plot(t[window], series["residual"][window, joint], color=color, label=f"r{joint + 1}")
    res.plot(
        t[window], series["fault_torque"][window, 0], "k--", lw=1,
        label="true fault torque, joint 1",
    )  # fmt: skip
    threshold = series["threshold"]
    for sign in (1, -1):
        res.axhline(sign * threshold, color="red", lw=0.8)
    res.axvline(series["detection"], color="gray", lw=0.8, ls=":")
    res.annotate(
        f"detected at {series['detection']:.3f} s (threshold {threshold:g} N m)",
        xy=(series["detection"], threshold), xytext=(10, 20), textcoords="offset points",
        fontsize=8, arrowprops={"arrowstyle": "->", "lw": 0.6},
    )  # fmt: skip
    res.set_xlabel("time (s)")
    res.set_ylabel("residual (N m)")
    res.set_title("momentum residual against the threshold", fontsize=9)
    res.legend(fontsize=8, loc="lower left")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> Path:
    """Write the figure into ``--out``; returns its path."""
    parser = _cli.parser(__doc__)
    parser.add_argument("--out", type=Path, default=Path("docs/_static"), help="output folder")
    parser.add_argument(
        "--duration", type=_cli.positive_float, default=7.0, help="episode length (s, > 5)"
    )
    parser.add_argument(
        "--frame-delay", type=_cli.positive_float, default=1.5,
        help="time after the fault of the frame drawn (s)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.duration <= FAULT_START + args.frame_delay:
        parser.error(
            f"argument --duration: must exceed the fault's onset {FAULT_START} s plus "
            f"--frame-delay, got {args.duration!r}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    series = case1_series(args.duration, FAULT_START + args.frame_delay)
    path = plot_overview(series, args.out / FIGURE)
    print(f"wrote {path} (detected at {series['detection']:.3f} s)")
    return path


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
