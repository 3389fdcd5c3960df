"""Sensor faults: scenario data, the measurement model's readings, both envs, both modes."""

from __future__ import annotations

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from roundoff import assert_within, gap
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import flexarm_gym
from flexarm_gym.scenario import SENSORS, Scenario, ScenarioDistribution, SensorFault
from flexarm_gym.sim.control import PAPER_KD, PAPER_KP, pd_action
from flexarm_gym.sim.measurement import measured_state_map, sample_normal, sensor_map
from flexarm_gym.sim.task import output_matrix
from flexarm_gym.wrappers import ResidualMonitor

gym.register_envs(flexarm_gym)

START, END = 0.02, 0.06


def _run(scenario, steps=40, seed=0, **kwargs):
    """PD steps of a single env (1 sample per step); per step info and last_samples."""
    env = gym.make("Flexarm-v0", scenario=scenario, action_repeat=1, **kwargs)
    obs, info = env.reset(seed=seed)
    infos, samples, observations = [info], [env.unwrapped.last_samples], [obs]
    limit = env.unwrapped.torque_limit
    for _ in range(steps):
        obs, _, _, _, info = env.step(pd_action(obs, np.array(PAPER_KP), np.array(PAPER_KD), limit))
        infos.append(info)
        samples.append(env.unwrapped.last_samples)
        observations.append(obs)
    return env, infos, samples, observations


def _reading_gap(env, info, sample):
    """Round-off bound (5,) of the info's readings against their true values (and the change).

    Both are the output map's sums of 2 nq terms, the readings on the measured state (the true
    one moved by the faults' change of the readings, ``sample.q[-1]``, ``sample.qd[-1]``) and
    in another order (compiled) than the true ones (numpy); 4 roundings more for the change.
    """
    C = output_matrix(env.unwrapped.plant_model)
    x = np.abs(np.concatenate([info["q"], info["qd"]]))
    measured = np.abs(np.concatenate([sample.q[-1], sample.qd[-1]]))
    return gap(C.shape[1] + 4, np.abs(C) @ (x + measured))


def _fault(sensor, kind, **kw):
    return Scenario(sensor_faults=[SensorFault(sensor, START, kind, end=END, **kw)])


@pytest.mark.parametrize("sensor", SENSORS)
def test_bias_and_drift_readings_exactly(sensor):
    k = SENSORS.index(sensor)
    env, infos, samples, _ = _run(_fault(sensor, "bias", bias=0.01))
    denv, dinfos, dsamples, _ = _run(_fault(sensor, "drift", rate=0.5, bias=0.01))
    runs = zip(infos, samples, dinfos, dsamples, strict=True)
    for info, sample, dinfo, dsample in runs:
        t = info["time"]
        inside = START <= t < END
        delta = info["sensor_readings"] - info["sensor_readings_true"]
        expect = np.zeros(5)
        expect[k] = 0.01 if inside else 0.0
        np.testing.assert_allclose(delta, expect, atol=_reading_gap(env, info, sample).max())
        assert info["sensor_fault_active"].tolist() == [inside and i == k for i in range(5)]
        ddelta = dinfo["sensor_readings"] - dinfo["sensor_readings_true"]
        expect[k] = min(0.5 * (t - START), 0.01) if inside else 0.0
        # The drift's rate (t - start): 3 roundings of 0.5 t (t from the sample index).
        bound = _reading_gap(denv, dinfo, dsample).max() + gap(3, 0.5 * t)
        np.testing.assert_allclose(ddelta, expect, atol=bound)


@pytest.mark.parametrize("sensor", SENSORS)
def test_freeze_holds_the_last_reading_before_onset(sensor):
    k = SENSORS.index(sensor)
    env, infos, samples, _ = _run(_fault(sensor, "freeze"))
    times = np.array([i["time"] for i in infos])
    true = np.array([i["sensor_readings_true"][k] for i in infos])
    read = np.array([i["sensor_readings"][k] for i in infos])
    size = np.array([_reading_gap(env, i, s)[k] for i, s in zip(infos, samples, strict=True)])
    before = np.flatnonzero(times < START - 1e-12)[-1]
    inside = (times >= START - 1e-12) & (times < END - 1e-12)
    # The held reading (the one before onset, summed in its own order) read again through the
    # measured state: both round-offs.
    assert_within(read[inside], true[before], size[inside] + size[before])
    assert_within(read[~inside], true[~inside], size[~inside])
    assert np.ptp(true[inside]) > 1e-6  # the arm moved meanwhile


def test_dropout_holds_and_noise_burst_is_the_seeded_draw():
    # Every sample lost: held at the previous reading.
    env, infos, samples, _ = _run(_fault("theta_2", "dropout"))
    window = [(i, s) for i, s in zip(infos, samples, strict=True) if START <= i["time"] < END]
    held = [i["sensor_readings"][1] for i, _ in window]
    # The info's reading goes through the measured state: each within its round-off of the
    # one held value.
    assert np.ptp(held) <= max(_reading_gap(env, i, s)[1] for i, s in window)
    # Random loss: each reading either fresh (the true one) or the previous one.
    env, infos, samples, _ = _run(_fault("y_tip", "dropout", dropout_rate=0.5, seed=7), steps=80)
    sizes = [_reading_gap(env, i, s)[4] for i, s in zip(infos, samples, strict=True)]
    lost = 0
    for j in range(1, len(infos)):
        prev, info = infos[j - 1], infos[j]
        if START <= info["time"] < END:
            r, true = info["sensor_readings"][4], info["sensor_readings_true"][4]
            if r != pytest.approx(true, abs=sizes[j]):
                lost += 1
                assert r == pytest.approx(prev["sensor_readings"][4], abs=sizes[j] + sizes[j - 1])
    assert 0 < lost < 40
    # Noise burst: the counter-based normal of (seed, sample index).
    env, infos, samples, _ = _run(_fault("theta_1_rate", "noise_burst", std=0.02, seed=3))
    for info, sample in zip(infos, samples, strict=True):
        step = round(info["time"] / 0.001)
        delta = info["sensor_readings"][2] - info["sensor_readings_true"][2]
        inside = START <= info["time"] < END
        expect = 0.02 * sample_normal(3, step) if inside else 0.0
        assert delta == pytest.approx(expect, abs=_reading_gap(env, info, sample)[2])


@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_measured_state_and_readings_see_the_faults(mode):
    """The encoders and tip sensor's per-sample readings, the measured state, the obs."""
    sc = Scenario(
        sensor_faults=[
            SensorFault("theta_1", START, "bias", bias=0.01),
            SensorFault("y_tip", START, "bias", bias=-0.004),
            SensorFault("theta_2_rate", START, "bias", bias=0.2),
        ]
    )
    env, infos, samples, observations = _run(sc, observation_mode=mode)
    plant = env.unwrapped.plant_model
    m = sensor_map(plant)
    info, last, obs = infos[-1], samples[-1], observations[-1]
    C = output_matrix(plant)
    # Round-off only: the map's sums of nq terms in two orders, on the true and the measured
    # state, and the bias added and taken off again (4 roundings).
    size = np.abs(m) @ (np.abs(info["q"]) + np.abs(last.q[-1])) + 0.01
    bias = [0.01, 0.0, -0.004]
    bound = gap(plant.nq + 4, size).max()
    np.testing.assert_allclose(last.outputs[-1] - m @ info["q"], bias, atol=bound)
    # The measured state reads what the faulty sensors read, and moves the rate of joint 2.
    np.testing.assert_allclose(m @ last.q[-1] - m @ info["q"], bias, atol=bound)
    rate_size = np.abs(info["qd"]).max() + (np.abs(C[2:4, plant.nq :]) @ np.abs(info["qd"])).max()
    np.testing.assert_allclose(
        last.qd[-1] - info["qd"], [0, 0.2, 0, 0], atol=gap(4, rate_size + 0.2)
    )
    # A right inverse, to the round-off of its entries (c / |c|^2, phi'(0) . that) and the product.
    right_inverse = measured_state_map(C)
    positions = C[[0, 1, 4], : plant.nq]
    bound = gap(2 * plant.nq + 2, np.abs(positions) @ np.abs(right_inverse)).max()
    np.testing.assert_allclose(positions @ right_inverse, np.eye(3), atol=bound)
    # The observation's tracking error is that of the measured angles and rates.
    measured = info["sensor_readings"]
    np.testing.assert_allclose(obs[0:2], info["theta_c_ref"] - measured[0:2], atol=1e-5)
    if mode == "outputs":
        assert obs[8] == pytest.approx(measured[4], abs=1e-6)
    else:
        np.testing.assert_allclose(obs[8:10], last.q[-1][2:], atol=1e-5)
    # The true state is untouched.
    np.testing.assert_allclose(m @ info["q"], info["sensor_readings_true"][[0, 1, 4]])


def test_faults_are_deterministic_and_leave_other_draws_alone():
    noise = {"sensor_noise": {"theta_c": 1e-3, "theta_c_rate": 1e-3, "y_tip": 1e-3}}
    sc = Scenario(
        sensor_faults=[
            SensorFault("theta_1", START, "noise_burst", std=0.01, seed=1),
            SensorFault("y_tip", START, "dropout", dropout_rate=0.3, seed=2),
        ]
    )
    _, a, _, _ = _run(sc, observation_mode="outputs", **noise)
    _, b, _, _ = _run(sc, observation_mode="outputs", **noise)
    _, c, _, _ = _run(Scenario(), observation_mode="outputs", **noise)
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(x["sensor_readings"], y["sensor_readings"])
        if x["time"] < START:  # same noise draws as without the faults
            np.testing.assert_array_equal(x["sensor_readings"], z["sensor_readings"])


@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_vector_env_matches_single_envs(mode):
    # Exact by construction: the single env runs the vector env's compiled engine, readings
    # and monitor as a batch of one, each env's numbers in the same order.
    scenarios = [
        _fault("theta_1", "bias", bias=0.01),
        _fault("theta_2", "freeze"),
        _fault("y_tip", "dropout", dropout_rate=0.5, seed=2),
        _fault("theta_1_rate", "noise_burst", std=0.02, seed=5),
        Scenario(),
    ]
    extra = {"sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3}, "quantization": {"theta_c": 1e-4}}
    monitor = {"state_source": "observer"} if mode == "outputs" else {}
    venv = gym.make_vec(
        "Flexarm-v0", num_envs=len(scenarios), vectorization_mode="vector_entry_point",
        scenario=scenarios, observation_mode=mode, monitor=monitor or True, **extra,
    )  # fmt: skip
    envs = [
        ResidualMonitor(
            gym.make("Flexarm-v0", scenario=s, observation_mode=mode, **extra), **monitor
        )
        for s in scenarios
    ]
    vo, _ = venv.reset(seed=3)
    for i, e in enumerate(envs):
        o, _ = e.reset(seed=3 + i)
        np.testing.assert_array_equal(o, vo[i])
    keys = ["sensor_readings", "sensor_readings_true", "sensor_fault_active", "residual_full"]
    for t in range(40):
        a = np.tile([0.3, -0.2], (len(scenarios), 1)) * math.sin(t / 5)
        vo, vr, _, _, vi = venv.step(a)
        for i, e in enumerate(envs):
            o, r, _, _, info = e.step(a[i])
            np.testing.assert_array_equal(o, vo[i])
            assert r == vr[i]
            for key in keys:
                np.testing.assert_array_equal(info[key], vi[key][i])
            np.testing.assert_array_equal(
                e.unwrapped.last_samples.outputs, venv.unwrapped.last_readings[i]
            )


def test_round_trips():
    sc = Scenario(
        sensor_faults=[
            SensorFault("theta_1", 1.0, "bias", bias=0.01, end=2.0),
            {"sensor": "y_tip", "start": 0.5, "kind": "dropout", "dropout_rate": 0.2, "seed": 4},
        ],
        name="mixed",
    )
    assert Scenario.from_json(sc.to_json()) == sc
    assert Scenario.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc
    dist = ScenarioDistribution(max_sensor_faults=2, sensor_fault_kinds=("bias", "freeze"))
    assert ScenarioDistribution.from_dict(json.loads(json.dumps(dist.to_dict()))) == dist
    drawn = dist.sample_many(30, 1)
    assert any(s.sensor_faults for s in drawn)
    assert {f.kind for s in drawn for f in s.sensor_faults} <= {"bias", "freeze"}
    # Off by default: the draws of a seed are those without the option.
    assert all(not s.sensor_faults for s in ScenarioDistribution().sample_many(30, 1))
    assert ScenarioDistribution().sample_many(5, 2) == ScenarioDistribution(
        max_sensor_faults=0
    ).sample_many(5, 2)
    # Through the env spec.
    env = gym.make("Flexarm-v0", scenario=sc)
    again = gym.make(gym.envs.registration.EnvSpec.from_json(env.spec.to_json()))
    assert again.unwrapped._scenario_source == sc


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sensor": "theta_3", "start": 1.0}, "SensorFault.sensor must be one of"),
        ({"sensor": "theta_1", "start": -1.0}, "SensorFault.start must be a number >= 0"),
        ({"sensor": "theta_1", "start": 1.0, "bias": math.nan}, "SensorFault.bias"),
        ({"sensor": "theta_1", "start": 1.0}, "bias must be nonzero"),
        ({"sensor": "theta_1", "start": 1.0, "kind": "melt"}, "SensorFault.kind"),
        ({"sensor": "theta_1", "start": 1.0, "bias": 0.1, "end": 0.5}, "end must be > start"),
        ({"sensor": "y_tip", "start": 1.0, "kind": "freeze", "bias": 0.1}, "not used by kind"),
        ({"sensor": "y_tip", "start": 1.0, "kind": "dropout", "dropout_rate": 0.0}, "(0, 1]"),
        ({"sensor": "y_tip", "start": 1.0, "kind": "noise_burst"}, "SensorFault.std"),
        ({"sensor": "y_tip", "start": 1.0, "kind": "noise_burst", "std": 0.1, "seed": -1},
         "SensorFault.seed"),
        ({"sensor": "y_tip", "start": 1.0, "kind": "noise_burst", "std": 0.1, "seed": True},
         "SensorFault.seed"),
        ({"sensor": "theta_1", "start": "1", "bias": 0.1}, "SensorFault.start"),
    ],
)  # fmt: skip
def test_bad_specs_are_refused_naming_the_value(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        SensorFault(**kwargs)


def test_bad_specs_in_dicts_and_distributions():
    with pytest.raises(ValueError, match=r"sensor_faults\[0\].*unknown keys \['gain'\]"):
        Scenario.from_dict({"sensor_faults": [{"sensor": "y_tip", "start": 1.0, "gain": 2}]})
    with pytest.raises(ValueError, match="sensor_fault_sensors"):
        ScenarioDistribution(max_sensor_faults=1, sensor_fault_sensors=("elbow",))
    with pytest.raises(ValueError, match="sensor_bias_range low must be > 0"):
        ScenarioDistribution(sensor_bias_range=(0.0, 0.1))
    with pytest.raises(ValueError, match="max_sensor_faults"):
        ScenarioDistribution(max_sensor_faults=-1)


@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_check_env_passes_with_sensor_faults(mode):
    sc = Scenario(
        sensor_faults=[
            SensorFault("theta_1", 0.0, "noise_burst", std=0.01, seed=1),
            SensorFault("y_tip", 0.0, "freeze"),
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("Flexarm-v0", scenario=sc, observation_mode=mode).unwrapped)
        env = ResidualMonitor(gym.make("Flexarm-v0", scenario=sc, observation_mode=mode))
        sb3_check_env(env, warn=True)


def test_vector_env_draws_sensor_faults_across_autoresets():
    """Drawn sensor faults, episodes ending and restarting: the vector env as N single envs.

    Equal to the last bit: each single env runs the same compiled code as a batch of one.
    """
    dist = ScenarioDistribution.for_duration(
        0.1, max_faults=0, max_contacts=0, max_sensor_faults=1, p_fault_free=0.3
    )
    n = 3
    venv = gym.make_vec(
        "Flexarm-v0", num_envs=n, vectorization_mode="vector_entry_point", scenario=dist,
        duration=0.1, monitor=True,
    )  # fmt: skip
    envs = [ResidualMonitor(gym.make("Flexarm-v0", scenario=dist, duration=0.1)) for _ in range(n)]
    vo, _ = venv.reset(seed=11)
    for i, e in enumerate(envs):
        e.reset(seed=11 + i)
    done = np.zeros(n, dtype=bool)
    drawn = set()
    for t in range(160):
        a = np.tile([0.2, -0.1], (n, 1)) * math.cos(t / 7)
        vo, _, vte, vtr, vi = venv.step(a)
        for i, e in enumerate(envs):
            if done[i]:
                o, info = e.reset()
            else:
                o, _, te, tr, info = e.step(a[i])
            np.testing.assert_array_equal(o, vo[i])
            for key in ("sensor_readings", "sensor_fault_active", "residual_full"):
                np.testing.assert_array_equal(info[key], vi[key][i])
            drawn.add(bool(e.unwrapped.scenario.sensor_faults))
        done = vte | vtr
    assert drawn == {True, False}
