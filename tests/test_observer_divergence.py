"""A diverged observer ends its own episode, in the single and the vector env alike.

A long encoder freeze opens the PD loop: the motor runs away and, when the frozen reading
jumps back several radians, the observer-fed monitor's filter diverges. That env's episode
ends (terminated, ``info["observer_diverged"]``); the other envs of a batch go on.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from flexarm_gym import FlexarmEnv, FlexarmVectorEnv, Scenario, SensorFault
from flexarm_gym.agents import PDResidualAction
from flexarm_gym.wrappers import ResidualMonitor

# theta_1 frozen from 1.78 s to 4 s: the motor has run to about 4 rad by then, and the
# filter diverges on the reading's jump at 4 s (seed 6, as the sensor suite first met it).
FREEZE = Scenario((), (), "freeze", (SensorFault("theta_1", 1.78, "freeze", end=4.0),))
MONITOR = {
    "state_source": "observer",
    "blanking": 0.5,
    "observer": {"measurement_noise": (1e-4, 1e-4)},
}
DURATION, SEED = 4.2, 6


def test_vector_env_ends_the_diverged_episode_and_runs_the_others_on():
    envs = FlexarmVectorEnv(
        num_envs=2, scenario=[FREEZE, Scenario((), (), "none")], duration=DURATION,
        monitor=MONITOR, inner_pd={"inner_steps": 10},
    )  # fmt: skip
    envs.reset(seed=[SEED, 1])
    zeros = np.zeros((2, 2))
    ended_at = None
    for _ in range(int(DURATION / 0.02) + 1):
        _, rewards, terminated, truncated, info = envs.step(zeros)
        if ended_at is None:
            assert not info["observer_diverged"][1]
            if terminated[0]:
                ended_at = float(info["time"][0])
                assert info["observer_diverged"][0]
                assert rewards[0] < -1.0  # the termination penalty, averaged over the inner steps
                assert not terminated[1] and not truncated[1]
        if truncated[1]:
            break
    assert ended_at is not None and 4.0 <= ended_at < 4.05
    assert not terminated[1] and truncated[1]  # the healthy env ran its whole episode
    assert float(info["time"][1]) == DURATION
    envs.close()


def test_single_env_ends_the_diverged_episode_at_the_vector_envs_step():
    env = PDResidualAction(
        ResidualMonitor(FlexarmEnv(scenario=FREEZE, duration=DURATION), **MONITOR),
        inner_steps=10,
    )
    _, info = env.reset(seed=SEED)
    assert info["observer_diverged"] is False
    terminated = truncated = False
    while not (terminated or truncated):
        _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated and info["observer_diverged"] is True
    assert 4.0 <= info["time"] < 4.05
    assert reward < -1.0
    # The vector env ends it at the same sample.
    vec = gym.make_vec(
        "Flexarm-v0", num_envs=1, vectorization_mode="vector_entry_point", scenario=[FREEZE],
        duration=DURATION, monitor=MONITOR, inner_pd={"inner_steps": 10},
    )  # fmt: skip
    vec.reset(seed=SEED)
    while True:
        _, _, vterm, _, vinfo = vec.step(np.zeros((1, 2)))
        if vterm[0]:
            break
    assert float(vinfo["time"][0]) == info["time"]
    vec.close()


def test_measured_state_monitor_reports_no_divergence():
    env = ResidualMonitor(FlexarmEnv(duration=0.1))
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["observer_diverged"] is False
