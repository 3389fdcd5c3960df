"""The motor-rate readings (Readings.rates) and the motor-rate check (sensor_check.RateCheck)."""

import math

import numpy as np
import pytest

from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.fdi.data import LabelledData, generate
from flexarm_gym.monitor.sensor_check import RATE_CHECK_GAIN, RateCheck
from flexarm_gym.scenario import Scenario, SensorFault
from flexarm_gym.sim.task import output_matrix

RATE_NOISE = 1e-2
NOISY = {
    "observation_mode": "outputs",
    "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3, "theta_c_rate": RATE_NOISE},
}


def _rate_bias(sensor="theta_1_rate", start=0.1, bias=0.03):
    fault = SensorFault(sensor, start, "bias", bias=bias)
    return Scenario(sensor_faults=(fault,), name=f"{sensor}_bias")


@pytest.mark.parametrize(
    "env_kwargs",
    [{}, NOISY, {**NOISY, "plant_modes": 4, "model_error": 0.05}],
    ids=["noise-free", "noisy", "noisy-4-modes-model-error"],
)
def test_both_envs_read_the_same_rates_bit_for_bit(env_kwargs):
    # One measurement model: N single envs and the vector env (seeds s + i) read the same
    # rates at every sample, with and without a rate fault, noise, extra modes.
    scenarios = [Scenario(name="healthy"), _rate_bias(), _rate_bias("theta_1", bias=0.02)]
    vec = FlexarmVectorEnv(num_envs=3, scenario=scenarios, duration=0.5, **env_kwargs)
    singles = [FlexarmEnv(scenario=s, duration=0.5, **env_kwargs) for s in scenarios]
    obs, _ = vec.reset(seed=11)
    for i, env in enumerate(singles):
        assert np.array_equal(obs[i], env.reset(seed=11 + i)[0])
        assert np.array_equal(vec.last_rate_readings[i, :1], env.last_samples.rates)
    rng = np.random.default_rng(3)
    for _ in range(60):
        actions = rng.uniform(-0.5, 0.5, (3, 2)).astype(np.float32)
        obs, *_ = vec.step(actions)
        for i, env in enumerate(singles):
            o, *_ = env.step(actions[i])
            assert np.array_equal(obs[i], o)
            assert np.array_equal(vec.last_rate_readings[i], env.last_samples.rates)
            assert np.array_equal(vec.last_readings[i], env.last_samples.outputs)


def test_noise_free_rates_are_the_output_maps_rate_rows_of_the_true_velocities():
    # An independent computation: C's rate rows (eq. (7) differentiated) on the plant's qd.
    env = FlexarmEnv(duration=0.5)
    env.reset(seed=2)
    C = output_matrix(env.plant_model)
    nq = env.plant_model.nq
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.3, -0.2], dtype=np.float32))
    rates = env.last_samples.rates
    assert rates.shape == (env.action_repeat + 1, 2)
    np.testing.assert_allclose(rates[-1], C[2:4, nq:] @ info["qd"], rtol=1e-12, atol=1e-12)


def test_noisy_rates_carry_the_settings_std_and_the_last_is_what_the_observation_reads():
    healthy, biased = Scenario(name="h"), _rate_bias(start=0.0, bias=0.03)
    env = FlexarmVectorEnv(num_envs=2, scenario=[healthy, biased], duration=2.0, **NOISY)
    env.reset(seed=[4, 4])
    errors = [[], []]
    for _ in range(900):
        _, _, _, _, info = env.step(np.zeros((2, 2), dtype=np.float32))
        rates = env.last_rate_readings
        # The controller's rate reading is the step's last sample.
        np.testing.assert_array_equal(rates[:, -1], info["sensor_readings"][:, 2:4])
        for i in range(2):
            true = info["sensor_readings_true"][i, 2:4]
            errors[i].append(rates[i, -1] - true)
    # The same seed: the same noise draws; the bias is the difference, to round-off.
    healthy_err, biased_err = np.array(errors[0]), np.array(errors[1])
    np.testing.assert_allclose(biased_err[:, 0] - healthy_err[:, 0], 0.03, atol=1e-9)
    # 900 draws: the sample std is within 4 standard errors (std / sqrt(2 n)) of the std.
    std = healthy_err.std(axis=0)
    assert np.all(np.abs(std - RATE_NOISE) < 4 * RATE_NOISE / math.sqrt(2 * 900)), std


def test_labelled_data_keeps_the_rates_and_loads_files_without_them(tmp_path):
    scenarios = [Scenario(name="h"), _rate_bias(start=0.2)]
    data = generate(scenarios, [1, 2], NOISY, duration=0.4)
    k = data.samples_per_step
    assert data.rates.shape == (2, 1 + data.n_steps * k, 2)
    step = data.readings(3)
    assert step.rates.shape == (2, k + 1, 2)
    np.testing.assert_array_equal(step.rates, data.rates[:, 3 * k : 4 * k + 1])
    assert data.reset_readings().rates.shape == (2, 1, 2)
    data.save(tmp_path / "d.npz")
    back = LabelledData.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(back.rates, data.rates)
    # A file written before the rates existed: the readings have none, nothing else moves.
    old = LabelledData(**{**back.__dict__, "rates": None})
    old.save(tmp_path / "old.npz")
    older = LabelledData.load(tmp_path / "old.npz")
    assert older.rates is None and older.readings(3).rates is None
    np.testing.assert_array_equal(older.readings(3).outputs, step.outputs)


# ------------------------------------------------------------------------- the rate check


def _synthetic(n, dt, encoder_std, rate_std, rate_bias=0.0, encoder_bias=0.0, at=2.0, seed=0):
    """One motor moving as sin t: encoder and rate readings with noise and a bias from ``at``."""
    rng = np.random.default_rng(seed)
    t = np.arange(n + 1) * dt
    y = np.sin(t) + rng.normal(0.0, encoder_std, n + 1) + np.where(t >= at, encoder_bias, 0.0)
    w = np.cos(t) + rng.normal(0.0, rate_std, n + 1) + np.where(t >= at, rate_bias, 0.0)
    outputs = np.zeros((1, n + 1, 3))
    outputs[0, :, 0] = y
    rates = np.zeros((1, n + 1, 2))
    rates[0, :, 0] = w
    return outputs, rates


def _run(check, outputs, rates, k=2):
    for j in range(0, outputs.shape[1] - 1, k):
        check.update(
            outputs[:, j : j + k + 1], rates[:, j : j + k + 1], np.array([k]), np.array([j])
        )


def test_the_rate_check_names_a_rate_bias_and_an_encoder_jump_and_not_the_motion():
    dt, m, mr = 1e-3, 1e-3, 1e-2
    # The low-passed residual of white encoder noise has a std of about g m (module
    # docstring): a threshold of 6 of those, a jump level of 6 stds of a sample's residual.
    threshold = 6 * RATE_CHECK_GAIN * m
    jump = 6 * math.sqrt(2) * m
    make = lambda: RateCheck(dt, 1, (threshold, threshold), (jump, jump))  # noqa: E731
    quiet = make()
    _run(quiet, *_synthetic(8000, dt, m, mr))
    assert quiet.codes[0] == -1 and np.isinf(quiet.detection_time[0])
    # A rate bias of 0.02 rad/s from t = 2 s: named as the motor-1 rate reading (code 3)
    # once the low-pass has reached the threshold, about -ln(1 - 6e-3 / 0.02) / g s later.
    rate = make()
    _run(rate, *_synthetic(8000, dt, m, mr, rate_bias=0.02))
    assert rate.codes[0] == 3
    assert 2.0 < rate.detection_time[0] < 2.0 + 3.0 / RATE_CHECK_GAIN
    # An encoder bias of 0.02 rad: a jump, answered at once, named as the encoder (code 0).
    encoder = make()
    _run(encoder, *_synthetic(8000, dt, m, mr, encoder_bias=0.02))
    assert encoder.codes[0] == 0
    assert 2.0 <= encoder.detection_time[0] < 2.0 + 2 * dt
    encoder.reset(np.array([True]))
    assert encoder.codes[0] == -1


def test_the_rate_check_refuses_bad_arguments():
    with pytest.raises(ValueError, match="thresholds"):
        RateCheck(1e-3, 1, (0.0, 1.0))
    with pytest.raises(ValueError, match="jump_levels"):
        RateCheck(1e-3, 1, jump_levels=(1.0,))
    with pytest.raises(ValueError, match="gain"):
        RateCheck(1e-3, 1, gain=-1.0)
    with pytest.raises(ValueError, match="n_envs"):
        RateCheck(1e-3, 0)


def test_the_compensated_monitor_calibrates_its_sensor_checks_and_names_the_sensor():
    """Fitted on fault-free noisy readings only (no sensor fault seen), the compensated
    monitor's rate check names a rate bias (which no residual sees) and an encoder bias (at
    its jump), the tip check a tip bias, and no check names a sensor in a fault-free run."""
    from flexarm_gym.agents.experiments.fdi_benchmark import builtin_detector
    from flexarm_gym.fdi import labels as L
    from flexarm_gym.monitor.sensor_check import RATE_THRESHOLD_FLOOR

    train = generate([Scenario()] * 4, [21, 22, 23, 24], NOISY, duration=4.0)
    validation = generate([Scenario()] * 4, [31, 32, 33, 34], NOISY, duration=4.0)
    detector = builtin_detector("observer_compensated")
    detector.fit(train, validation=validation)
    assert np.all(detector.fitted_rate_thresholds >= RATE_THRESHOLD_FLOOR)
    assert np.all(np.isfinite(detector.fitted_jump_levels))
    assert 0 < detector.fitted_tip_level < 0.03 and detector.fitted_sensor_threshold > 0
    onset = 1.5
    scenarios = [
        Scenario(name="healthy"),
        _rate_bias("theta_2_rate", start=onset, bias=0.04),
        _rate_bias("theta_1", start=onset, bias=0.03),
        _rate_bias("y_tip", start=onset, bias=0.04),
    ]
    data = generate(scenarios, [41, 42, 43, 44], NOISY, duration=4.0)
    from flexarm_gym.fdi.data import run_detector

    trace = run_detector(detector, data)
    named = [L.LABELS[int(trace.label[i, -1])] for i in range(4)]
    assert named[1:] == ["sensor_theta_2_rate", "sensor_theta_1", "sensor_y_tip"], named
    assert not np.isin(trace.label[0], [L.label_code(n) for n in named[1:]]).any()
    first = [float(trace.alarm_time[i][trace.alarm[i]].min()) for i in (1, 2, 3)]
    # The encoder's and the tip's jumps are named at their 1 ms sample; the rate bias once
    # the 1 s low-pass has reached its threshold.
    assert onset <= first[1] < onset + 2e-3 and onset <= first[2] < onset + 2e-3, first
    assert onset < first[0] < onset + 3.0 / RATE_CHECK_GAIN, first
    # The score reaches 1 where a check crossed (its statistic over its threshold).
    for i, at in zip((1, 2, 3), first, strict=True):
        step = int(np.flatnonzero(data.t[i] >= at)[0])
        assert trace.score[i, step] >= 1.0
