"""ResidualMonitor on observer estimates (state_source="observer", disturbance-augmented EKF)."""

import functools

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym  # noqa: F401
from flexarm_gym.agents import PDController
from flexarm_gym.wrappers import ResidualMonitor

THRESHOLD = 0.01


@functools.cache
def run(case, source, duration, observer=None):
    """Final info, sample times and joint residuals (one per step) of a PD episode."""
    scenario = "none" if case is None else f"paper_case_{case}"
    env = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=scenario, duration=duration),
        state_source=source,
        observer=None if observer is None else dict(observer),
    )
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    times, residuals = [], []
    while True:
        obs, _, term, trunc, info = env.step(pd.predict(obs)[0])
        times.append(env.unwrapped.time)
        residuals.append(info["residual"].copy())
        if term or trunc:
            return info, np.array(times), np.array(residuals)


def test_fault_free_floor_from_the_outputs_only():
    _, _, r = run(None, "observer", 5.0)
    assert np.abs(r).max() < 1e-4


@pytest.mark.parametrize("case", [1, 2])
def test_isolation_and_detection_match_the_full_state_monitor(case):
    full, _, _ = run(case, "measured", 6.0)
    observed, t, r = run(case, "observer", 6.0)
    joint, other = case - 1, 2 - case
    t_full = full["joint_detection_times"][joint]
    t_obs = observed["joint_detection_times"][joint]
    print(f"case {case}: full state {t_full:.3f} s, observer {t_obs:.3f} s, "
          f"other joint max {np.abs(r[:, other]).max():.2e} N m")  # fmt: skip
    assert 5.0 < t_obs <= t_full + 0.05
    # The paper's isolation: only the faulty joint's residual crosses the threshold.
    assert np.abs(r[t < 5.0]).max() < 1e-4
    assert np.abs(r[:, other]).max() < 0.7 * THRESHOLD
    assert np.isinf(observed["joint_detection_times"][other])
    assert observed["isolation"] == f"joint_{case}"
    # After the transient the residual follows the full-state one.
    assert abs(observed["residual"][joint] - full["residual"][joint]) < 0.01 * abs(
        full["residual"][joint]
    )


def test_the_plain_filter_is_still_available_and_does_not_isolate():
    # Without the disturbance state the filter spreads a motor-2 fault over both joints.
    _, t, r = run(2, "observer", 5.3, observer=(("disturbance", False),))
    assert np.abs(r[:, 0]).max() > THRESHOLD


def test_observer_arguments_are_checked():
    with pytest.raises(ValueError, match="state_source"):
        ResidualMonitor(gym.make("Flexarm-v0"), state_source="telepathy")
    with pytest.raises(ValueError, match="state_source='observer'"):
        ResidualMonitor(gym.make("Flexarm-v0"), observer={"process_noise": 1.0})
    with pytest.raises(ValueError, match="process_noise"):
        ResidualMonitor(
            gym.make("Flexarm-v0"), state_source="observer", observer={"process_noise": -1.0}
        )
    with pytest.raises(ValueError, match="disturbance_std"):
        ResidualMonitor(
            gym.make("Flexarm-v0"), state_source="observer", observer={"disturbance_std": 0.0}
        )
