"""Short demo: the paper's PD on Flexarm-v0 under one of the paper's faults, with the monitor.

Prints a timeline (every second: tracking error, commanded and delivered torque, residual,
isolation label) and a summary. ``python scripts/demo.py --case 2 --duration 12``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents import PDController
from flexarm_gym.wrappers import ResidualMonitor


def main(argv: list[str] | None = None) -> dict:
    """Run the demo and return its summary."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--case", type=int, default=1, choices=(1, 2, 3, 4))
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    args = parser.parse_args(argv)

    env = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=f"paper_case_{args.case}", duration=args.duration)
    )
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    print(f"Flexarm-v0, paper case {args.case}: {env.unwrapped.scenario.to_json()}")
    print(
        f"PD gains Kp {pd.kp}, Kd {pd.kd}; control period {env.unwrapped.control_period} s; "
        f"monitor gain {env.gain} 1/s, threshold {env.threshold} N m\n"
    )
    header = (
        f"{'t (s)':>6} {'e1 (rad)':>9} {'e2 (rad)':>9} {'u1 cmd':>8} {'u1 del':>8} "
        f"{'u2 cmd':>8} {'u2 del':>8} {'r1':>9} {'r2':>9}  isolation / diagnosis"
    )
    print(header)
    errors = []
    wall = time.perf_counter()
    while True:
        obs, _, terminated, truncated, info = env.step(pd.predict(obs)[0])
        errors.append((info["time"], *(info["theta_c_ref"] - info["theta_c"])))
        if abs(info["time"] - round(info["time"])) < 1e-9:
            e = info["theta_c_ref"] - info["theta_c"]
            uc, ud, r = info["u_commanded"], info["u_delivered"], info["residual"]
            print(
                f"{info['time']:6.1f} {e[0]:9.4f} {e[1]:9.4f} {uc[0]:8.3f} {ud[0]:8.3f} "
                f"{uc[1]:8.3f} {ud[1]:8.3f} {r[0]:9.2e} {r[1]:9.2e}  "
                f"{info['isolation']} / {info['diagnosis']}"
            )
        if terminated or truncated:
            break
    wall = time.perf_counter() - wall
    errors = np.array(errors)
    onset = env.unwrapped.scenario.onset_time()
    before = errors[errors[:, 0] <= onset, 1:] if onset is not None else errors[:, 1:]
    after = errors[errors[:, 0] > onset, 1:] if onset is not None else errors[:0, 1:]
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


def cli() -> int:
    """Console-script entry point: run :func:`main` on the command line, exit status 0."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
