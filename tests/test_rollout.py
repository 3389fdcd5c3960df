"""Tests of the episode runner, the trace recorder and the job runner (flexarm_gym.agents.experiments.rollout)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym  # noqa: F401
from flexarm_gym.agents import PDController
from flexarm_gym.agents.experiments.rollout import TraceRecorder, job_backend, run_episode, run_jobs
from flexarm_gym.wrappers import ResidualMonitor


def _loop(duration=1.0, scenario="paper_case_1", keys=("time", "residual", "isolation"), **kwargs):
    monitor = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=scenario, duration=duration, **kwargs)
    )
    env = TraceRecorder(monitor, keys)
    return env, PDController(env)


def test_run_episode_runs_until_truncated_and_records_every_step():
    env, pd = _loop(1.0)
    episode = run_episode(env, pd, [env], seed=0)
    assert episode.steps == 500 and episode.truncated and not episode.terminated
    assert episode.info["time"] == pytest.approx(1.0)
    (trace,) = episode.records
    assert trace["time"].shape == (501,) and trace["residual"].shape == (501, 2)
    np.testing.assert_allclose(np.diff(trace["time"]), 0.002, rtol=1e-9)
    assert trace["isolation"].dtype.kind == "U"
    np.testing.assert_array_equal(trace["residual"][-1], episode.info["residual"])


def test_the_recorder_starts_afresh_at_every_reset_and_the_runner_is_deterministic():
    env, pd = _loop(0.5)
    a = run_episode(env, pd, [env], seed=3).records[0]
    b = run_episode(env, pd, [env], seed=3).records[0]
    assert a["time"].shape == (251,)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_the_pd_loop_by_hand_gives_the_same_episode():
    """Cross-check: the runner is the plain reset/predict/step loop, nothing more."""
    env, pd = _loop(0.4, scenario="paper_case_2")
    trace = run_episode(env, pd, [env], seed=1).records[0]
    ref = ResidualMonitor(gym.make("Flexarm-v0", scenario="paper_case_2", duration=0.4))
    obs, info = ref.reset(seed=1)
    residuals = [info["residual"]]
    done = False
    while not done:
        obs, _, terminated, truncated, info = ref.step(pd.predict(obs)[0])
        residuals.append(info["residual"])
        done = terminated or truncated
    np.testing.assert_array_equal(trace["residual"], np.array(residuals))


def test_max_steps_and_bad_arguments():
    env, pd = _loop(1.0)
    episode = run_episode(env, pd, [env], seed=0, max_steps=7)
    assert episode.steps == 7 and not (episode.terminated or episode.truncated)
    assert episode.records[0]["time"].shape == (8,)
    other, _ = _loop(1.0)
    with pytest.raises(ValueError, match="not in the env's wrapper chain"):
        run_episode(env, pd, [other])
    with pytest.raises(TypeError, match="predict"):
        run_episode(env, object())
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_steps"):
            run_episode(env, pd, max_steps=bad)
    with pytest.raises(ValueError, match="keys"):
        TraceRecorder(env, "time")
    with pytest.raises(KeyError, match="no_such_key"):
        run_episode(TraceRecorder(env, ["no_such_key"]), pd)


def test_recorders_are_proper_wrappers():
    env, _ = _loop(0.1)
    assert isinstance(env, gym.utils.RecordConstructorArgs)
    assert env.spec.additional_wrappers[-1].name == "TraceRecorder"
    assert env.spec.additional_wrappers[-1].kwargs["keys"] == ("time", "residual", "isolation")


_calls = []


def _remember(tag):
    _calls.append(tag)


def test_run_jobs_keeps_the_job_order():
    jobs = [7, 3, 10, 1, 5]
    expected = [math.factorial(n) for n in jobs]
    assert run_jobs(math.factorial, jobs) == expected
    assert run_jobs(math.factorial, jobs, workers=2) == expected
    assert run_jobs(math.factorial, [], workers=2) == []
    # In this process the initializer runs here, once.
    _calls.clear()
    assert run_jobs(abs, [-1, 2], initializer=_remember, initargs=("init",)) == [1, 2]
    assert _calls == ["init"]


def test_run_jobs_rejects_bad_arguments():
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="workers"):
            run_jobs(abs, [1], workers=bad)
    with pytest.raises(ValueError, match="backend"):
        run_jobs(abs, [1], backend="dask")
    with pytest.raises(TypeError, match="callable"):
        run_jobs(3, [1])


def _logged_square(job):
    """Square job[0], appending it to the log file job[1]; fail if job[2]."""
    value, log, fail = job
    if fail:
        raise RuntimeError(f"job {value} killed")
    with open(log, "a") as f:
        f.write(f"{value}\n")
    return value * value


@pytest.mark.parametrize("workers", [1, 2])
def test_a_killed_sweep_resumes_skipping_the_finished_jobs(tmp_path, workers):
    log = tmp_path / "log.txt"
    store = tmp_path / "jobs"
    keys = [f"job{v}" for v in range(5)]
    jobs = [(v, str(log), v == 3) for v in range(5)]
    with pytest.raises(RuntimeError, match="job 3 killed"):
        run_jobs(_logged_square, jobs, workers, store=store, keys=keys)
    first = sorted(int(x) for x in log.read_text().split())
    assert 3 not in first
    stored = sorted(p.name for p in store.iterdir())
    assert all(name.endswith(".pkl") and not name.startswith(".") for name in stored)
    assert len(stored) == len(first)  # a result file for every job that ran, nothing else
    log.write_text("")
    jobs = [(v, str(log), False) for v in range(5)]
    assert run_jobs(_logged_square, jobs, workers, store=store, keys=keys) == [0, 1, 4, 9, 16]
    second = sorted(int(x) for x in log.read_text().split())
    assert sorted(first + second) == [0, 1, 2, 3, 4]  # only the unfinished jobs ran again
    log.write_text("")
    assert run_jobs(_logged_square, jobs, workers, store=store, keys=keys) == [0, 1, 4, 9, 16]
    assert log.read_text() == ""


def test_the_store_and_the_backend_refuse_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="needs keys"):
        run_jobs(abs, [1], store=tmp_path)
    with pytest.raises(ValueError, match="no store"):
        run_jobs(abs, [1], keys=["a"])
    with pytest.raises(ValueError, match="one per job"):
        run_jobs(abs, [1, 2], store=tmp_path, keys=["a"])
    with pytest.raises(ValueError, match="unique"):
        run_jobs(abs, [1, 2], store=tmp_path, keys=["a", "a"])
    for bad in ("../x", "", ".hidden", "a/b", 3):
        with pytest.raises(ValueError, match="file-name safe"):
            run_jobs(abs, [1], store=tmp_path, keys=[bad])
    with pytest.raises(ValueError, match="backend"), job_backend("dask"):
        pass
    with (
        pytest.raises(ValueError, match="needs the ray backend"),
        job_backend("process", address="localhost:6379"),
    ):
        pass
    with pytest.raises(ValueError, match="num_cpus"), job_backend("ray", num_cpus=0):
        pass


def test_run_vector_episodes_equals_run_episode_per_env_and_stops_recording_at_each_end():
    from flexarm_gym.agents.experiments.rollout import run_vector_episodes
    from flexarm_gym.scenario import ActuatorFault, Scenario

    # Env 1 loses motor 1 at 0.1 s and leaves the tracking band: it terminates early, is
    # reset by the autoreset and stepped on, but recorded no further.
    lost = Scenario(name="lost", faults=(ActuatorFault(joint=1, start=0.1, kind="total_loss"),))
    scenarios = [Scenario(), lost, "paper_case_1"]
    kwargs = {"duration": 0.6, "max_tracking_error": 0.45}
    keys = ("time", "residual", "u_delivered")
    envs = gym.make_vec("Flexarm-v0", num_envs=3, scenario=scenarios, monitor=True, **kwargs)
    out = run_vector_episodes(envs, PDController(envs), keys, seed=[4, 5, 6])
    assert out.terminated.tolist() == [False, True, False]
    assert out.truncated.tolist() == [True, False, True]
    assert out.steps[0] == out.steps[2] == 300 and out.steps[1] < 300
    assert out.records["residual"].shape == (3, 300, 2) and out.records["time"].shape == (3, 300)
    for i, scenario in enumerate(scenarios):
        env, pd = _loop(scenario=scenario, keys=keys, **kwargs)
        episode = run_episode(env, pd, [env], seed=4 + i)
        (trace,) = episode.records
        k = episode.steps
        assert k == out.steps[i] and episode.terminated == out.terminated[i]
        for key in keys:  # exact: the single env runs the vector env's compiled step alone
            np.testing.assert_array_equal(out.records[key][i, :k], trace[key][1:])
            assert np.all(np.isnan(out.records[key][i, k:]))
    with pytest.raises(ValueError, match="no \\['nope'\\]"):
        run_vector_episodes(envs, PDController(envs), ("nope",), seed=0)
    with pytest.raises(ValueError, match="max_steps"):
        run_vector_episodes(envs, PDController(envs), keys, max_steps=0)
    with pytest.raises(TypeError, match="predict"):
        run_vector_episodes(envs, object(), keys)


def test_run_vector_episodes_records_labels_and_dict_entries():
    from flexarm_gym.agents.experiments.rollout import run_vector_episodes
    from flexarm_gym.monitor.identification import FAULT_ESTIMATE_CODES
    from flexarm_gym.monitor.residual import ISOLATION_CODES
    from flexarm_gym.scenario import ActuatorFault, Scenario

    lost = Scenario(name="lost", faults=(ActuatorFault(joint=1, start=0.1, kind="total_loss"),))
    envs = gym.make_vec("Flexarm-v0", num_envs=2, scenario=[Scenario(), lost], duration=0.6,
                        max_tracking_error=0.45, monitor={"identification": True})  # fmt: skip
    out = run_vector_episodes(envs, PDController(envs), ("isolation", "fault_estimate"), seed=0)
    assert out.terminated.tolist() == [False, True]
    k = int(out.steps[1])
    isolation, kind = out.records["isolation"], out.records["fault_estimate.kind"]
    # The isolation's and the kinds' codes (numeric in the vector env's infos), as floats.
    assert isolation.dtype == float and kind.dtype == float and kind.shape == (2, 300, 2)
    assert set(isolation[0]) == {ISOLATION_CODES["none"]}
    assert isolation[1, k - 1] == ISOLATION_CODES["joint_1"]
    assert kind[1, k - 1, 0] == FAULT_ESTIMATE_CODES["total_loss"]
    assert kind[1, k - 1, 1] == FAULT_ESTIMATE_CODES["none"]
    assert np.all(np.isnan(isolation[1, k:]))  # nothing recorded after the end
    assert np.all(np.isnan(kind[1, k:]))
    effectiveness = out.records["fault_estimate.effectiveness"]
    assert effectiveness.dtype == float and abs(effectiveness[1, k - 1, 0]) < 0.05
    assert np.all(np.isnan(effectiveness[1, k:]))
