"""Numbers that stop being finite end the episode: the observer-fed monitor's guard.

A filter estimate can stay finite while the momenta it feeds overflow (a noise burst of
hundreds of rad on a joint sensor): the residual turns inf and the identification's estimates
inf or NaN. The monitor core then marks the env diverged, and both envs end its episode with
``observer_diverged``, as for a filter that diverged by itself.
"""

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.pd import PDController
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.monitor import core as monitor_core
from flexarm_gym.wrappers import ResidualMonitor

#: The step after which the injected residual is inf.
BREAK_AT = 5
MONITOR = {"state_source": "observer", "identification": True}


@pytest.fixture
def residual_overflows(monkeypatch):
    """monitor_step as compiled, but env 0's residual is inf after its BREAK_AT-th call."""
    original = monitor_core.monitor_step
    calls = [0]

    def overflowing(models, ekf, params, switches, samples_q, *args, **kwargs):
        original(models, ekf, params, switches, samples_q, *args, **kwargs)
        calls[0] += 1
        if calls[0] >= BREAK_AT:
            state = args[5]  # samples_qd, outputs, n_substeps, substep0, u_commanded, state
            nq, nz = samples_q.shape[2], int(switches[3])
            layout = monitor_core.state_layout(models.shape[0], nq, nz)
            state[0, layout.residual] = np.inf  # what an overflowed momentum gives

    monkeypatch.setattr(monitor_core, "monitor_step", overflowing)
    return calls


def test_the_single_env_ends_the_episode_when_the_residual_stops_being_finite(
    residual_overflows,
):
    env = ResidualMonitor(gym.make("Flexarm-v0", duration=1.0), **MONITOR)
    obs, _ = env.reset(seed=0)
    pd = PDController(env)
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(pd.predict(obs)[0])
        steps += 1
    assert terminated and not truncated and info["observer_diverged"], steps
    assert steps == residual_overflows[0] >= BREAK_AT  # ended at the step it broke
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)


def test_the_vector_env_ends_only_that_envs_episode(residual_overflows):
    vec = FlexarmVectorEnv(num_envs=3, duration=1.0, monitor=MONITOR)
    vec.reset(seed=0)
    action = np.zeros((3, 2), dtype=np.float32)
    for _ in range(BREAK_AT + 1):
        _, _, terminated, truncated, info = vec.step(action)
        if terminated.any():
            break
    assert terminated.tolist() == [True, False, False] and not truncated.any()
    assert info["observer_diverged"].tolist() == [True, False, False]


def test_an_interrupt_swallowed_by_a_finalizer_still_ends_the_program():
    """Ctrl-C landing in a __del__ (numba frees LLVM objects so) is delivered again."""
    import signal

    from flexarm_gym.agents.experiments import cli

    class InterruptedFinalizer:
        def __del__(self):
            raise KeyboardInterrupt  # what the SIGINT handler raises inside a finalizer

    import time

    def main(argv):
        InterruptedFinalizer()  # collected at once: its exception is "ignored" by Python
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # the redelivered signal ends the program here
            pass
        return 0

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    start = time.monotonic()
    assert cli.run(main, []) == 130
    assert time.monotonic() - start < 10
