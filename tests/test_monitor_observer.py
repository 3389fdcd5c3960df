"""ResidualMonitor on observer estimates (state_source="observer"): what works so far."""

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym  # noqa: F401
from agents import PDController
from wrappers import ResidualMonitor


def run(case, source, duration):
    scenario = "none" if case is None else f"paper_case_{case}"
    env = ResidualMonitor(gym.make("Flexarm-v0", scenario=scenario, duration=duration), state_source=source)
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    peak = 0.0
    while True:
        obs, _, term, trunc, info = env.step(pd.predict(obs)[0])
        peak = max(peak, float(np.abs(info["residual"]).max()))
        if term or trunc:
            return info, peak


def test_fault_free_floor_from_the_outputs_only():
    _, peak = run(None, "observer", 5.0)
    assert peak < 1e-4


@pytest.mark.parametrize("case", [1, 2])
def test_detection_within_50_ms_of_the_full_state_monitor(case):
    full, _ = run(case, "measured", 5.5)
    observed, _ = run(case, "observer", 5.5)
    joint = case - 1
    t_full = full["joint_detection_times"][joint]
    t_obs = observed["first_detection_time"]
    print(f"case {case}: full state {t_full:.3f} s, observer {t_obs:.3f} s")
    assert 5.0 < t_obs <= t_full + 0.05
    # Known limit, see ResidualMonitor's docstring: the other joint's residual also crosses
    # the threshold in the transient, so the paper's isolation is not yet reproduced.


def test_observer_arguments_are_checked():
    with pytest.raises(ValueError, match="state_source"):
        ResidualMonitor(gym.make("Flexarm-v0"), state_source="telepathy")
    with pytest.raises(ValueError, match="state_source='observer'"):
        ResidualMonitor(gym.make("Flexarm-v0"), observer={"process_noise": 1.0})
    with pytest.raises(ValueError, match="process_noise"):
        ResidualMonitor(gym.make("Flexarm-v0"), state_source="observer", observer={"process_noise": -1.0})
