"""What the plant's realism options do to the paper monitor's residual in fault-free motion.

The momentum residual of the paper's monitor is computed with the nominal model, which has
no joint friction, no actuator dynamics and 2 modes: on a plant that has them (or more
modes, ``plant_modes``), the residual is no longer zero without a fault, and a fixed
threshold has to stay above what it then reads.
:func:`residual_peaks` runs the paper's PD on the paper's trajectory, fault-free, under each
option (the paper's full-state measurements, so that nothing else moves the residual) and
returns the largest |r_i| of the episode against the default threshold;
:func:`residual_peak_table` makes it a markdown table (``flexarm-plant-realism``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from flexarm_gym.agents.pd import PDController
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.validation import positive_number, seed_value
from flexarm_gym.wrappers import ResidualMonitor

__all__ = ["REALISM_CASES", "SETTLED_AFTER", "residual_peak_table", "residual_peaks"]

#: The friction of the settings' documented example (N m s/rad, N m per joint).
EXAMPLE_FRICTION = {"viscous": (0.05, 0.05), "coulomb": (0.05, 0.05)}

#: The options compared by default: each alone, then together (env keyword arguments).
REALISM_CASES: dict[str, dict[str, Any]] = {
    "none (the paper's plant)": {},
    "viscous 0.05 N m s/rad": {"joint_friction": {"viscous": (0.05, 0.05)}},
    "Coulomb 0.05 N m": {"joint_friction": {"coulomb": (0.05, 0.05)}},
    "viscous + Coulomb (the settings' example)": {"joint_friction": EXAMPLE_FRICTION},
    # F_c + F_s = 0.08 N m over the default eps of 0.01 rad/s is too stiff for RK4 at 1 ms on
    # motor 2's hub (the settings refuse it): a smooth sign twice as wide.
    "+ Stribeck 0.03 N m (eps 0.02 rad/s)": {
        "joint_friction": {
            **EXAMPLE_FRICTION,
            "stribeck": (0.03, 0.03),
            "smoothing_velocity": 0.02,
        },
    },
    "lag 50 Hz (314 rad/s)": {"actuator_bandwidth": 2 * math.pi * 50.0},
    "lag 10 Hz (63 rad/s)": {"actuator_bandwidth": 2 * math.pi * 10.0},
    "delay 2 samples (2 ms)": {"actuator_delay": 2},
    "friction + lag 50 Hz + delay 2": {
        "joint_friction": EXAMPLE_FRICTION,
        "actuator_bandwidth": 2 * math.pi * 50.0,
        "actuator_delay": 2,
    },
    "4-mode plant (modes 3, 4 unmodelled)": {"plant_modes": 4},
    # The 4-mode plant's hub is lighter (1.4e-3 kg m^2 against 3.3e-3 for motor 2): the
    # settings refuse the example's Coulomb term at the default eps, 0.02 rad/s will do.
    "friction (eps 0.02 rad/s) + lag 50 Hz + 4-mode plant": {
        "joint_friction": {**EXAMPLE_FRICTION, "smoothing_velocity": 0.02},
        "actuator_bandwidth": 2 * math.pi * 50.0,
        "plant_modes": 4,
    },
}


#: From this time on (s) the PD's start-up transient is over (its settled peak).
SETTLED_AFTER = 1.0


def residual_peaks(
    cases: Mapping[str, Mapping[str, Any]] | None = None,
    duration: float = 10.0,
    seed: int | None = 0,
) -> list[dict[str, Any]]:
    """The paper monitor's residual peak in fault-free motion under each realism option.

    Args:
        cases: ``{label: env keyword arguments}`` (default :data:`REALISM_CASES`).
        duration: Episode length (s) on the paper's trajectory.
        seed: Seed of the reset.

    Returns:
        One row per case: ``case``, ``peak`` (2,) the largest |r_i| of the episode (N m),
        ``threshold`` (2,) the monitor's default threshold (N m), ``ratio`` (2,) their
        quotient, ``settled_peak`` (2,) the largest |r_i| after :data:`SETTLED_AFTER`, and
        ``first_alarm`` (s, inf: none), the time of the first (false) alarm.

    Raises:
        ValueError: For a bad duration, seed or env argument, naming it.
    """
    duration = positive_number("duration", duration)
    seed = seed_value("seed", seed)
    rows = []
    for label, kwargs in (REALISM_CASES if cases is None else cases).items():
        env = ResidualMonitor(FlexarmEnv(scenario="none", duration=duration, **kwargs))
        policy = PDController(env)
        obs, info = env.reset(seed=seed)
        peak = np.zeros(2)
        settled = np.zeros(2)
        done = False
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            peak = np.maximum(peak, info["residual_peak"])
            if info["time"] > SETTLED_AFTER:
                settled = np.maximum(settled, info["residual_peak"])
            done = terminated or truncated
        threshold = np.asarray(info["threshold"], dtype=float).copy()
        rows.append(
            {
                "case": label,
                "peak": peak,
                "threshold": threshold,
                "ratio": peak / threshold,
                "settled_peak": settled,
                "first_alarm": float(info["first_detection_time"]),
            }
        )
        env.close()
    return rows


def residual_peak_table(rows: list[dict[str, Any]]) -> str:
    """A markdown table of :func:`residual_peaks`' rows."""
    lines = [
        "| plant option | peak \\|r1\\| (N m) | peak \\|r2\\| (N m) | peak / threshold | "
        f"after {SETTLED_AFTER:g} s / threshold | first false alarm (s) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        alarm = f"{r['first_alarm']:.3f}" if math.isfinite(r["first_alarm"]) else "none"
        settled = max(r["settled_peak"] / r["threshold"])
        lines.append(
            f"| {r['case']} | {r['peak'][0]:.4f} | {r['peak'][1]:.4f} | "
            f"{max(r['ratio']):.2f} | {settled:.2f} | {alarm} |"
        )
    threshold = rows[0]["threshold"] if rows else np.full(2, math.nan)
    lines.append("")
    lines.append(
        f"Default threshold {threshold[0]:g} / {threshold[1]:g} N m; the paper's PD on the "
        "paper's trajectory, fault-free, full state."
    )
    return "\n".join(lines) + "\n"
