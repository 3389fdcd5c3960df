"""Short demo: the paper's PD on Flexarm-v0 under one of the paper's faults, with the monitor.

Prints a timeline (every second: tracking error, commanded and delivered torque, residual,
isolation label) and a summary. ``python scripts/demo.py --case 2 --duration 12``.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents import PDController
from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode
from flexarm_gym.wrappers import ResidualMonitor

#: What the timeline shows, recorded at every control period.
TIMELINE_KEYS = ("time", "theta_c", "theta_c_ref", "u_commanded", "u_delivered", "residual",
                 "isolation", "diagnosis")  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    """Run the demo and return its summary."""
    parser = _cli.parser(__doc__)
    parser.add_argument("--case", type=int, default=1, choices=(1, 2, 3, 4))
    _cli.add_duration(parser, default=10.0)
    _cli.add_seed(parser, what="seed of the reset")
    args = parser.parse_args(argv)

    monitor = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=f"paper_case_{args.case}", duration=args.duration)
    )
    env = TraceRecorder(monitor, TIMELINE_KEYS, include_reset=False)
    pd = PDController(env)
    env.reset(seed=args.seed)  # the first reset loads the compiled kernels: keep it off the clock
    wall = time.perf_counter()
    episode = run_episode(env, pd, [env], seed=args.seed)
    wall = time.perf_counter() - wall
    env.close()
    trace, info = episode.records[0], episode.info
    print(f"Flexarm-v0, paper case {args.case}: {env.unwrapped.scenario.to_json()}")
    print(
        f"PD gains Kp {pd.kp}, Kd {pd.kd}; control period {env.unwrapped.control_period} s; "
        f"monitor gain {monitor.gain} 1/s, threshold {monitor.threshold} N m\n"
    )
    header = (
        f"{'t (s)':>6} {'e1 (rad)':>9} {'e2 (rad)':>9} {'u1 cmd':>8} {'u1 del':>8} "
        f"{'u2 cmd':>8} {'u2 del':>8} {'r1':>9} {'r2':>9}  isolation / diagnosis"
    )
    print(header)
    t = trace["time"].astype(float)
    e = trace["theta_c_ref"] - trace["theta_c"]
    for k in np.flatnonzero(np.abs(t - np.round(t)) < 1e-9):  # every whole second
        uc, ud, r = trace["u_commanded"][k], trace["u_delivered"][k], trace["residual"][k]
        print(
            f"{t[k]:6.1f} {e[k, 0]:9.4f} {e[k, 1]:9.4f} {uc[0]:8.3f} {ud[0]:8.3f} "
            f"{uc[1]:8.3f} {ud[1]:8.3f} {r[0]:9.2e} {r[1]:9.2e}  "
            f"{trace['isolation'][k]} / {trace['diagnosis'][k]}"
        )
    onset = env.unwrapped.scenario.onset_time()
    before = e[t <= onset] if onset is not None else e
    after = e[t > onset] if onset is not None else e[:0]
    summary = {
        "first_detection_time": info["first_detection_time"],
        "joint_detection_times": info["joint_detection_times"].tolist(),
        "rmse_before_onset": np.sqrt(np.mean(before**2, axis=0)).tolist(),
        "rmse_after_onset": np.sqrt(np.mean(after**2, axis=0)).tolist() if len(after) else None,
        "wall_time_s": wall,
    }
    print(
        f"\nfirst onset {onset} s; first detection {summary['first_detection_time']} s; "
        f"per joint {summary['joint_detection_times']}"
    )
    print(
        f"tracking RMSE per joint before onset {np.round(summary['rmse_before_onset'], 4)} rad"
        + (
            f", after {np.round(summary['rmse_after_onset'], 4)} rad"
            if summary["rmse_after_onset"]
            else ""
        )
    )
    print(f"{args.duration} s simulated in {wall:.1f} s wall time")
    return summary


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
