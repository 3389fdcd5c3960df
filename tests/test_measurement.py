"""The env's measurement model (per-sample noise, quantization) and plant-model mismatch."""

import math

import numpy as np
import pytest
from roundoff import gamma

from flexarm_gym import FlexarmEnv
from flexarm_gym.agents import PDController
from flexarm_gym.sim.measurement import MODEL_ERROR_PARAMETERS
from flexarm_gym.sim.task import output_matrix
from flexarm_gym.wrappers import ResidualMonitor

NOISE = {"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 2e-3}
ENCODER = 2 * math.pi / 2**16
TIP_RESOLUTION = 1e-4


def true_outputs(env, q):
    """Noise-free theta_c1, theta_c2, y_tip of the true plant at samples q (k, nq)."""
    plant = env.plant_model
    return np.column_stack([plant.clamped_angles(q), plant.tip_deflection(q)])


def run_samples(env, steps, seed=0, action=None):
    """Step ``env`` and collect the StepSamples of every step (reset's first)."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    samples = [env.last_samples]
    for _ in range(steps):
        a = rng.uniform(-0.3, 0.3, 2) if action is None else action
        env.step(a)
        samples.append(env.last_samples)
    return samples


# ---------------------------------------------------------------- sensor noise


@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_sample_noise_has_the_set_std_and_zero_mean(mode):
    env = FlexarmEnv(observation_mode=mode, sensor_noise=NOISE, duration=5.0)
    samples = run_samples(env, 2000)
    # Each sample time once: sample 0 of a step repeats the previous step's last reading.
    errors = np.concatenate(
        [samples[0].outputs - true_outputs(env, samples[0].q)]
        + [s.outputs[1:] - true_outputs(env, s.q[1:]) for s in samples[1:]]
    )
    assert len(errors) == 4001
    expected = np.array([NOISE["theta_c"], NOISE["theta_c"], NOISE["y_tip"]])
    np.testing.assert_allclose(errors.std(axis=0), expected, rtol=0.1)
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * expected / np.sqrt(len(errors)))
    # The two encoders and the tip sensor draw independently.
    assert abs(np.corrcoef(errors.T)[0, 1]) < 0.1


def test_outputs_observation_reads_the_last_sample_and_rate_noise_separately():
    env = FlexarmEnv(observation_mode="outputs", sensor_noise=NOISE, duration=5.0)
    obs, _ = env.reset(seed=3)
    rate_errors = []
    for step in range(1500):
        if step:
            obs, _, _, _, info = env.step(np.array([0.1, -0.1]))
            true_rate = env.plant_model.clamped_rates(info["qd"])
            # Observation entries 2-3: ref rate - measured rate; 6-7: ref rate.
            rate_errors.append(obs[6:8] - obs[2:4] - true_rate)
        last = env.last_samples.outputs[-1]
        # Entries 0-1 are ref - measured theta_c (4-5 the ref), entry 8 the measured y_tip.
        np.testing.assert_allclose(obs[4:6] - obs[0:2], last[:2], atol=2e-6)
        assert obs[8] == pytest.approx(last[2], abs=1e-7)
    rate_std = np.std(rate_errors, axis=0)
    np.testing.assert_allclose(rate_std, NOISE["theta_c_rate"], rtol=0.1)


def test_noise_is_reproduced_by_the_seed():
    def outputs(seed):
        env = FlexarmEnv(observation_mode="outputs", sensor_noise=NOISE, action_repeat=3)
        return np.concatenate([s.outputs for s in run_samples(env, 50, seed=seed)])

    np.testing.assert_array_equal(outputs(5), outputs(5))
    assert not np.allclose(outputs(5), outputs(6))
    # Later episodes (reset without a seed) get new noise, still reproducibly.
    env = FlexarmEnv(sensor_noise=NOISE)
    env.reset(seed=1)
    first = env.last_samples.outputs.copy()
    env.reset()
    assert not np.array_equal(env.last_samples.outputs, first)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"sensor_noise": NOISE},
        {"sensor_noise": NOISE, "observation_mode": "outputs", "action_repeat": 3},
        {"quantization": {"theta_c": ENCODER, "y_tip": TIP_RESOLUTION}, "action_repeat": 1},
    ],
)
def test_sample_0_is_the_previous_steps_last_reading(kwargs):
    env = FlexarmEnv(**kwargs)
    samples = run_samples(env, 30)
    for before, after in zip(samples, samples[1:], strict=False):
        np.testing.assert_array_equal(after.outputs[0], before.outputs[-1])
        assert after.time[0] == before.time[-1]


def test_per_sample_noise_leaves_the_envs_own_draws_alone():
    """Scenarios, initial states and (outputs mode) observation noise are as without it."""
    common = {"scenario": "random", "initial_state_noise": 0.05, "duration": 0.02}
    plain = FlexarmEnv(**common)
    noisy = FlexarmEnv(sensor_noise=NOISE, **common)
    for seed in (4, None, None):
        plain.reset(seed=seed)
        noisy.reset(seed=seed)
        assert plain.scenario == noisy.scenario
        np.testing.assert_array_equal(plain.q, noisy.q)
        for _ in range(5):
            plain.step(np.array([0.2, 0.1]))
            noisy.step(np.array([0.2, 0.1]))
        np.testing.assert_array_equal(plain.q, noisy.q)


def test_no_measurement_options_keeps_exact_outputs():
    env = FlexarmEnv(observation_mode="outputs")
    for s in run_samples(env, 10):
        np.testing.assert_allclose(s.outputs, true_outputs(env, s.q), atol=1e-15)


# ---------------------------------------------------------------- quantization


@pytest.mark.parametrize("noise", [None, {"theta_c": 3e-4, "y_tip": 3e-4}])
@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_quantized_readings_are_multiples_of_the_resolution(noise, mode):
    env = FlexarmEnv(
        observation_mode=mode,
        sensor_noise=noise,
        quantization={"theta_c": ENCODER, "y_tip": TIP_RESOLUTION},
        duration=5.0,
    )
    samples = run_samples(env, 500)
    readings = np.concatenate([s.outputs for s in samples])
    truth = np.concatenate([true_outputs(env, s.q) for s in samples])
    resolution = np.array([ENCODER, ENCODER, TIP_RESOLUTION])
    counts = readings / resolution
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert len(np.unique(readings[:, 0])) > 10  # the arm moved over many encoder counts
    if noise is None:
        assert np.all(np.abs(readings - truth) <= resolution / 2 * (1 + 1e-9))
    if mode == "outputs":
        obs, _, _, _, _ = env.step(np.zeros(2))
        last = env.last_samples.outputs[-1]
        np.testing.assert_allclose(obs[4:6] - obs[0:2], last[:2], atol=2e-6)
        assert obs[8] == pytest.approx(last[2], abs=1e-7)


def test_quantization_of_one_sensor_only():
    env = FlexarmEnv(quantization={"y_tip": TIP_RESOLUTION})
    samples = run_samples(env, 200)
    readings = np.concatenate([s.outputs for s in samples])
    truth = np.concatenate([true_outputs(env, s.q) for s in samples])
    np.testing.assert_allclose(readings[:, :2], truth[:, :2], atol=1e-15)
    counts = readings[:, 2] / TIP_RESOLUTION
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)


# ---------------------------------------------------------------- model error


def factors(env):
    """plant / nominal of every lumped constant, as flat arrays."""
    return {
        name: np.asarray(getattr(env.plant_model, name)) / np.asarray(getattr(env.model, name))
        for name in MODEL_ERROR_PARAMETERS
    }


def test_model_error_draws_a_plant_within_3_std_and_reports_it():
    std = 0.05
    env = FlexarmEnv(model_error=std)
    _, info = env.reset(seed=0)
    assert env.plant_model != env.model
    errors = info["plant_model_error"]
    assert set(errors) == set(MODEL_ERROR_PARAMETERS)
    assert isinstance(errors["J1t"], float) and isinstance(errors["h"], list)
    drawn = []
    for name, factor in factors(env).items():
        eps = np.asarray(errors[name])
        # plant = nominal * (1 + eps), then divided by nominal: two roundings of 1 + eps.
        np.testing.assert_allclose(factor, 1 + eps, rtol=gamma(2))
        assert np.all(np.abs(eps) <= 3 * std)
        drawn.append(eps.reshape(-1))
    drawn = np.concatenate(drawn)
    assert len(np.unique(drawn)) == len(drawn)  # independent draws per entry
    assert env.plant_model.l1 == env.model.l1 and env.plant_model.l2 == env.model.l2
    # The nominal model stays what it was.
    assert env.model == FlexarmEnv().model


def test_model_error_clips_at_3_std():
    std = 0.3
    env = FlexarmEnv(model_error=std)
    eps = []
    for seed in range(40):
        _, info = env.reset(seed=seed)
        eps.append(np.concatenate([np.ravel(v) for v in info["plant_model_error"].values()]))
    eps = np.concatenate(eps)
    assert np.abs(eps).max() <= 3 * std + 1e-15  # clipped to the same 3 * std: exact
    assert np.isclose(np.abs(eps).max(), 3 * std)  # some draws were clipped


def test_model_error_dict_perturbs_the_named_constants_only():
    env = FlexarmEnv(model_error={"omega": 0.1, "J2t": 0.02})
    _, info = env.reset(seed=2)
    for name, factor in factors(env).items():
        if name in ("omega", "J2t"):
            assert np.all(factor != 1.0)
        else:  # exact: nominal * (1 + 0) / nominal
            np.testing.assert_array_equal(factor, 1.0)
            assert np.all(np.asarray(info["plant_model_error"][name]) == 0.0)


def test_model_error_seeding_and_a_new_plant_per_episode():
    a, b = FlexarmEnv(model_error=0.05), FlexarmEnv(model_error=0.05)
    a.reset(seed=9)
    b.reset(seed=9)
    assert a.plant_model == b.plant_model
    first = a.plant_model
    a.reset()
    assert a.plant_model != first
    a.reset(seed=10)
    assert a.plant_model != first
    a.reset(seed=9)
    assert a.plant_model == first


def test_model_error_keeps_the_episode_start_of_the_seed():
    common = {"scenario": "random", "initial_state_noise": 0.05}
    plain, mismatched = FlexarmEnv(**common), FlexarmEnv(model_error=0.05, **common)
    plain.reset(seed=3)
    mismatched.reset(seed=3)
    assert plain.scenario == mismatched.scenario
    np.testing.assert_array_equal(plain.q, mismatched.q)


def test_physics_and_sensors_follow_the_plant():
    env = FlexarmEnv(model_error={"omega": 0.2, "phil": 0.2, "phi0p": 0.2}, action_repeat=3)
    samples = run_samples(env, 20, seed=1)
    np.testing.assert_allclose(env.task.C[0], output_matrix(env.plant_model))
    for s in samples:
        np.testing.assert_allclose(s.outputs, true_outputs(env, s.q), atol=1e-15)
    # The same motion on the nominal model differs: the engine runs the plant.
    nominal = FlexarmEnv(action_repeat=3)
    run_samples(nominal, 20, seed=1)
    assert not np.allclose(nominal.q, env.q, atol=1e-6)


def test_no_model_error_means_the_nominal_plant():
    env = FlexarmEnv()
    _, info = env.reset(seed=0)
    assert env.plant_model is env.model
    assert "plant_model_error" not in info


def max_fault_free_residual(**env_kwargs):
    env = ResidualMonitor(FlexarmEnv(duration=2.0, **env_kwargs))
    pd = PDController(env)
    obs, _ = env.reset(seed=0)
    peak = 0.0
    while True:
        obs, _, term, trunc, info = env.step(pd.predict(obs)[0])
        peak = max(peak, float(np.abs(info["residual"]).max()))
        if term or trunc:
            break
    assert not term
    return peak


def test_nominal_monitor_sees_the_model_error():
    assert max_fault_free_residual() < 1e-5
    assert max_fault_free_residual(model_error=0.05) > 1e-3


# ---------------------------------------------------------------- bad arguments


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sensor_noise": {"y_tip": float("inf")}}, "inf"),
        ({"sensor_noise": {"theta_c": float("nan")}}, "nan"),
        ({"quantization": {"encoder": 1e-4}}, "encoder"),
        ({"quantization": {"theta_c": -1e-4}}, "-0.0001"),
        ({"quantization": {"y_tip": float("nan")}}, "nan"),
        ({"quantization": 1e-4}, "0.0001"),
        ({"model_error": -0.05}, "-0.05"),
        ({"model_error": 0.5}, "0.5"),
        ({"model_error": float("nan")}, "nan"),
        ({"model_error": "large"}, "large"),
        ({"model_error": True}, "True"),
        ({"model_error": {"mass": 0.1}}, "mass"),
        ({"model_error": {"omega": float("inf")}}, "inf"),
        ({"model_error": {"zeta": -0.1}}, "zeta"),
    ],
)
def test_bad_measurement_and_model_error_arguments_raise_clearly(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlexarmEnv(**kwargs)
