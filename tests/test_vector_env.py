"""FlexarmVectorEnv against N single envs (with the monitor), autoreset, SB3 adapter."""

import gymnasium as gym
import numba
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode
from helpers import ENV_INFO_KEYS
from stable_baselines3 import PPO, SAC

import flexarm_gym
from flexarm_gym import (
    ActuatorFault,
    FlexarmEnv,
    FlexarmVectorEnv,
    SB3VecEnvAdapter,
    Scenario,
    ScenarioDistribution,
    paper_case,
)
from flexarm_gym.dynamics import kernels
from flexarm_gym.envs import vector_env
from flexarm_gym.monitor.identification import FAULT_ESTIMATE_CODES
from flexarm_gym.monitor.residual import DIAGNOSIS_CODES, ISOLATION_CODES
from flexarm_gym.wrappers import ResidualMonitor

SHORT = ScenarioDistribution(duration=0.12, earliest_onset=0.0, contact_duration_range=(0.02, 0.08))
KEYS = [
    *ENV_INFO_KEYS,
    "residual",
    "residual_full",
    "detected",
    "residual_exceeds",
    "joint_detection_times",
    "isolation",
    "diagnosis",
    "threshold",
    "residual_uncertainty",
    "residual_peak",
]


def scenarios(n):
    base = [
        paper_case(4),
        SHORT,
        "none",
        SHORT,
        {
            "contacts": [
                {"link": 2, "position": 0.5, "start": 0.01, "end": 0.05, "force": [2.0, -3.0]}
            ]
        },
    ]
    return (base * n)[:n]


def single_envs(n, threshold=0.01, monitor=None, **kwargs):
    options = {"threshold": threshold, "observation": "residual", **(monitor or {})}
    return [ResidualMonitor(FlexarmEnv(scenario=s, **kwargs), **options) for s in scenarios(n)]


def compare_info(vec_info, single_info, i):
    codes = {"isolation": ISOLATION_CODES, "diagnosis": DIAGNOSIS_CODES}
    for key in KEYS:
        v, s = vec_info[key][i], single_info[key]
        if isinstance(s, str):  # the vector env's infos hold the label's code
            assert vec_info[key].dtype == np.int64 and v == codes[key][s], key
        else:
            np.testing.assert_allclose(
                np.asarray(v, float), np.asarray(s, float), rtol=1e-9, atol=1e-12, err_msg=key
            )
            assert np.asarray(v).dtype == np.asarray(s).dtype, key
    s_first = single_info["first_detection_time"]
    v_first = vec_info["first_detection_time"][i]
    assert isinstance(s_first, float) and v_first.dtype == float
    assert v_first == s_first or v_first == pytest.approx(s_first, abs=1e-12)
    s_est, v_est = single_info["contact_estimate"], vec_info["contact_estimate"]
    assert v_est["valid"][i] == (s_est is not None)
    if s_est is None:
        assert v_est["link"][i] == 0 and np.isnan(v_est["position"][i])
        assert np.isnan(v_est["force"][i]).all()
    else:
        assert v_est["link"][i] == s_est["link"]
        assert v_est["position"][i] == s_est["position"]
        np.testing.assert_array_equal(v_est["force"][i], s_est["force"][:2])


def compare_readings(vec, env, i):
    """Env i's per-sample readings in the vector env against the single env's."""
    outputs = env.unwrapped.last_samples.outputs
    count = vec.last_reading_counts[i]
    assert count == len(outputs)
    np.testing.assert_allclose(vec.last_readings[i, :count], outputs, rtol=1e-9, atol=1e-12)
    assert np.isnan(vec.last_readings[i, count:]).all()


def step_side_by_side(
    vec, singles, mode, seed, steps, action_scale, rng_seed, check_final, compare_reset_info=True,
    compare=compare_info, readings=False,
):  # fmt: skip
    """Step the vector env and N single envs (emulating its autoreset) and compare each step.

    ``compare(vec_info, single_info, i)`` compares the infos; with ``readings`` the per-sample
    sensor readings are compared too. Returns the number of episodes the single envs finished.
    """
    n = len(singles)
    obs, info = vec.reset(seed=seed)
    for i, env in enumerate(singles):
        o, inf = env.reset(seed=seed + i)
        np.testing.assert_allclose(obs[i], o, rtol=1e-9, atol=1e-9)
        if compare_reset_info:
            compare(info, inf, i)
        if readings:
            compare_readings(vec, env, i)
    pending = [False] * n
    rng = np.random.default_rng(rng_seed)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(-action_scale, action_scale, (n, 2)).astype(np.float32)
        obs, rew, term, trunc, info = vec.step(actions)
        for i, env in enumerate(singles):
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                o, inf = env.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
            else:
                o, r, te, tr, inf = env.step(actions[i])
                if te or tr:
                    ends += 1
                    if mode == AutoresetMode.NEXT_STEP:
                        pending[i] = True
                    else:
                        np.testing.assert_allclose(info["final_obs"][i], o, rtol=1e-9, atol=1e-9)
                        check_final(info["final_info"], inf, i)
                        o, inf = env.reset()
            assert (bool(term[i]), bool(trunc[i])) == (te, tr)
            assert rew[i] == pytest.approx(r, rel=1e-9, abs=1e-12)
            np.testing.assert_allclose(obs[i], o, rtol=1e-9, atol=1e-9)
            compare(info, inf, i)
            if readings:
                compare_readings(vec, env, i)
    return ends


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "kwargs",
    [
        {"duration": 0.1, "max_tracking_error": 0.02},
        {
            "duration": 0.105,
            "action_repeat": 3,
            "observation_mode": "outputs",
            "sensor_noise": {"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3},
            "initial_state_noise": 0.01,
        },
    ],
)
def test_vector_env_matches_single_envs_step_by_step(mode, kwargs):
    n = 5
    vec = FlexarmVectorEnv(
        num_envs=n,
        scenario=scenarios(n),
        monitor={"observation": "residual"},
        autoreset_mode=mode,
        **kwargs,
    )
    singles = single_envs(n, **kwargs)
    episodes_done = step_side_by_side(
        vec,
        singles,
        mode,
        seed=11,
        steps=80,
        action_scale=0.5,
        rng_seed=0,
        check_final=compare_info,
        readings=True,
    )
    assert episodes_done >= n  # the comparison crossed episode boundaries


#: Every form of the measurement options the single env takes.
MEASUREMENT_CASES = [
    {"sensor_noise": {"theta_c": 2e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3}},
    {"sensor_noise": {"theta_c": 2e-3}, "observation_mode": "outputs"},
    {"sensor_noise": {"y_tip": 1e-3, "theta_c_rate": 0.0}, "observation_mode": "outputs"},
    {"sensor_noise": {}, "quantization": {"theta_c": 2 * np.pi / 2**12}},
    {
        "sensor_noise": {"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3},
        "quantization": {"theta_c": 1e-3, "y_tip": 5e-4},
        "observation_mode": "outputs",
    },
    {"quantization": {"y_tip": 1e-3}, "observation_mode": "outputs", "model_error": 0.1},
    {
        "model_error": {"omega": 0.2, "h": 0.1, "phil": 0.1, "J1t": 0.05},
        "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3},
        "quantization": {"theta_c": 1e-3},
    },
]


def compare_env_info(vec_info, single_info, i):
    for key in ENV_INFO_KEYS:
        np.testing.assert_allclose(
            np.asarray(vec_info[key][i], float), np.asarray(single_info[key], float),
            rtol=1e-9, atol=1e-12, err_msg=key,
        )  # fmt: skip
    assert vec_info["scenario"][i] == single_info["scenario"]
    if "plant_model_error" in single_info:
        assert vec_info["_plant_model_error"][i]
        for name, eps in single_info["plant_model_error"].items():
            np.testing.assert_array_equal(vec_info["plant_model_error"][name][i], eps)
    else:
        assert not vec_info.get("_plant_model_error", np.zeros(len(vec_info["time"])))[i]


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("measurement", MEASUREMENT_CASES)
def test_measurement_model_matches_single_envs_step_by_step(mode, measurement):
    # Noise, quantization and a plant per env: readings, observations and plants agree.
    n, kwargs = 4, {"duration": 0.06, "action_repeat": 3, "initial_state_noise": 0.01}
    kwargs.update(measurement)
    vec = FlexarmVectorEnv(num_envs=n, scenario=scenarios(n), autoreset_mode=mode, **kwargs)
    singles = [FlexarmEnv(scenario=s, **kwargs) for s in scenarios(n)]
    ends = step_side_by_side(
        vec, singles, mode, seed=21, steps=45, action_scale=0.5, rng_seed=2,
        check_final=compare_env_info, compare=compare_env_info, readings=True,
    )  # fmt: skip
    assert ends >= n
    if "model_error" in measurement:
        for i, env in enumerate(singles):
            assert vec.plant_models[i] == env.plant_model
        assert vec.plant_models[0] != vec.plant_models[1]


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_monitor_under_measurement_options_matches_single_envs(mode):
    # The monitor's residual on a plant per env (model error) and noisy, quantized readings.
    n = 5
    kwargs = {
        "duration": 0.1,
        "observation_mode": "outputs",
        "sensor_noise": {"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3},
        "quantization": {"theta_c": 1e-4},
        "model_error": 0.05,
    }
    vec = FlexarmVectorEnv(
        num_envs=n, scenario=scenarios(n), monitor={"observation": "residual"},
        autoreset_mode=mode, **kwargs,
    )  # fmt: skip
    ends = step_side_by_side(
        vec, single_envs(n, **kwargs), mode, seed=5, steps=60, action_scale=0.5, rng_seed=4,
        check_final=compare_info, readings=True,
    )  # fmt: skip
    assert ends >= n


#: Monitor options beyond the paper's, each run side by side with N wrapped single envs.
MONITOR_OPTION_SETS = {
    "observer": {"state_source": "observer", "observation": "residual_full"},
    "sigma-blanking-per-joint": {
        "uncertainty": 0.05,
        "blanking": 0.02,
        "threshold": (0.02, 0.005),
    },
    "observer-sigma-blanking": {
        "state_source": "observer",
        "observer": {"disturbance_std": 30.0, "measurement_noise": (1e-3, 1e-3)},
        "gain": 20.0,
        "blanking": 0.01,
        "uncertainty": {"J1t": 0.05, "h": 0.1},
        "uncertainty_scale": 2.0,
    },
}

#: The measurement options under which the monitors run side by side (none, and the
#: measured-output study's: noise, quantization, a plant per env).
MONITOR_MEASUREMENTS = {
    "ideal": {},
    "noisy-quantized-model-error": {
        "observation_mode": "outputs",
        "sensor_noise": {"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3},
        "quantization": {"theta_c": 1e-4},
        "model_error": 0.05,
    },
}


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("measurement", list(MONITOR_MEASUREMENTS))
@pytest.mark.parametrize("name", list(MONITOR_OPTION_SETS))
def test_every_monitor_option_matches_single_envs_step_by_step(name, measurement, mode):
    # The same monitor core behind both: every info key equal over faulted scenarios and
    # episode boundaries (fast-starting events and 0.1 s episodes); the observer reads the
    # same noisy, quantized samples of the same per-env plants.
    options = {"observation": "residual", **MONITOR_OPTION_SETS[name]}
    n = 5
    kwargs = {"duration": 0.1, "initial_state_noise": 0.01, **MONITOR_MEASUREMENTS[measurement]}
    vec = FlexarmVectorEnv(
        num_envs=n, scenario=scenarios(n), monitor=options, autoreset_mode=mode, **kwargs
    )
    singles = single_envs(n, monitor=options, **kwargs)
    ends = step_side_by_side(
        vec, singles, mode, seed=7, steps=70, action_scale=0.5, rng_seed=2,
        check_final=compare_info, readings=True,
    )  # fmt: skip
    assert ends >= n


@pytest.mark.parametrize(
    "options",
    [
        {"gain": -1.0},
        {"threshold": (0.01, -1.0)},
        {"observation": "state"},
        {"state_source": "telepathy"},
        {"observer": {"process_noise": 1.0}},
        {"state_source": "observer", "observer": {"disturbance_std": 0.0}},
        {"blanking": float("nan")},
        {"uncertainty": {"mass": 0.1}},
        {"uncertainty_scale": -3.0},
        {"min_contact_position": 0.9},
        {"model": "published"},
    ],
)
def test_bad_monitor_options_give_the_same_error_from_both_envs(options):
    with pytest.raises(ValueError) as single:
        ResidualMonitor(FlexarmEnv(), **options)
    with pytest.raises(ValueError) as vector:
        FlexarmVectorEnv(num_envs=2, monitor=options)
    assert str(vector.value) == str(single.value)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sensor_noise": 0.01}, "sensor_noise must be None or a dict"),
        ({"sensor_noise": {"theta": 0.01}}, "unknown sensor_noise keys"),
        ({"sensor_noise": {"y_tip": -1.0}}, r"sensor_noise\['y_tip'\]"),
        ({"quantization": {"theta_c": float("nan")}}, r"quantization\['theta_c'\]"),
        ({"quantization": [1e-3]}, "quantization must be None or a dict"),
        ({"model_error": 0.5}, "model_error must be below"),
        ({"model_error": {"mass": 0.1}}, "unknown model_error keys"),
        ({"model_error": True}, "model_error must be None, a number or a dict"),
        ({"observation_mode": "pixels"}, "observation_mode"),
    ],
)
def test_bad_measurement_specs_raise_the_same_error_from_both_envs(kwargs, match):
    with pytest.raises(ValueError, match=match) as single:
        gym.make("Flexarm-v0", **kwargs)
    with pytest.raises(ValueError, match=match) as vector:
        gym.make_vec("Flexarm-v0", num_envs=2, **kwargs)
    assert str(single.value) == str(vector.value)


def test_vector_env_per_joint_thresholds_match_single_envs():
    # Joint 1's threshold out of reach, joint 2's low: detections and labels still agree.
    n, threshold = 5, (1e3, 0.005)
    vec = FlexarmVectorEnv(
        num_envs=n,
        scenario=scenarios(n),
        monitor={"observation": "residual", "threshold": threshold},
        duration=0.1,
    )
    singles = single_envs(n, threshold=threshold, duration=0.1)
    step_side_by_side(
        vec, singles, AutoresetMode.NEXT_STEP, seed=3, steps=60, action_scale=0.5, rng_seed=1,
        check_final=compare_info,
    )  # fmt: skip
    with pytest.raises(ValueError, match="threshold"):
        FlexarmVectorEnv(num_envs=2, monitor={"threshold": (0.01, -1.0)})


def test_make_vec_registration_truncation_and_seeding():
    vec = gym.make_vec("Flexarm-v0", num_envs=3, max_episode_steps=4, scenario="random")
    assert isinstance(vec, FlexarmVectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    vec.reset(seed=1)
    truncs = [vec.step(np.zeros((3, 2)))[3].copy() for _ in range(4)]
    assert not truncs[2].any() and truncs[3].all()
    a = FlexarmVectorEnv(num_envs=3, scenario="random")
    b = FlexarmVectorEnv(num_envs=3, scenario="random")
    a.reset(seed=5)
    b.reset(seed=5)
    assert a.scenarios == b.scenarios
    assert flexarm_gym.FlexarmVectorEnv is FlexarmVectorEnv


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": 2, "scenario": ["none"] * 3}, "3 entries"),
        ({"num_envs": 2, "monitor": {"gane": 1.0}}, "gane"),
        ({"num_envs": 2, "autoreset_mode": "Whenever"}, "autoreset_mode"),
        ({"num_envs": 2, "sim_dt": -1.0}, "sim_dt"),
        ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
        ({"num_envs": 2, "render_mode": "human"}, "render"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlexarmVectorEnv(**kwargs)


def test_bad_actions_raise_and_change_nothing():
    vec = FlexarmVectorEnv(num_envs=3)
    vec.reset(seed=0)
    vec.step(np.full((3, 2), 0.2))
    q = vec._data.Q.copy()
    bad = np.zeros((3, 2))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"env\(s\) \[1\]"):
        vec.step(bad)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((2, 2)))
    np.testing.assert_array_equal(vec._data.Q, q)


def test_sb3_trains_on_the_vector_env_through_the_adapter():
    torch.set_num_threads(1)
    vec = FlexarmVectorEnv(
        num_envs=4,
        scenario=SHORT,
        duration=0.1,
        action_repeat=10,
        autoreset_mode=AutoresetMode.SAME_STEP,
        monitor={"observation": "residual"},
    )
    adapter = SB3VecEnvAdapter(vec, info_keys=())
    obs = adapter.reset()
    assert obs.shape == (4, 14)
    seen_terminal = False
    for _ in range(25):
        adapter.step_async(np.zeros((4, 2), np.float32))
        obs, rewards, dones, infos = adapter.step_wait()
        for done, info in zip(dones, infos, strict=True):
            if done:
                seen_terminal = True
                assert info["terminal_observation"].shape == (14,)
                assert info["TimeLimit.truncated"]
    assert seen_terminal
    PPO("MlpPolicy", adapter, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu").learn(
        128
    )
    SAC("MlpPolicy", adapter, learning_starts=20, batch_size=32, seed=0, device="cpu").learn(60)


@pytest.mark.parametrize(("compensation", "gated"), [(0.0, False), (1.0, False), (1.0, True)])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_batched_two_rate_loop_matches_the_single_wrapper(mode, compensation, gated):
    from flexarm_gym.agents import PDResidualAction

    n, kwargs = 4, {"duration": 0.2, "max_tracking_error": 0.3}
    monitor = {"observation": "residual"}
    envs = scenarios(n)
    if compensation:
        # A motor stuck from 0.02 s on, which the identification reads within the episode;
        # the compensated loop then ends that env inside a policy step while the others run
        # on (its info must stay its last control period's).
        envs[1] = Scenario(faults=[ActuatorFault(joint=2, start=0.02, kind="stuck")])
    if gated:
        monitor["identification"] = True
    vec = FlexarmVectorEnv(
        num_envs=n,
        scenario=envs,
        monitor=monitor,
        autoreset_mode=mode,
        inner_pd={"inner_steps": 5, "compensation": compensation, "gated": gated},
        **kwargs,
    )
    singles = [
        PDResidualAction(
            ResidualMonitor(FlexarmEnv(scenario=s, **kwargs), threshold=0.01, **monitor),
            inner_steps=5,
            compensation=compensation,
            gated=gated,
        )
        for s in envs
    ]

    def check_final(final_info, inf, i):
        assert final_info["inner_steps"][i] == inf["inner_steps"]

    ends = step_side_by_side(
        vec,
        singles,
        mode,
        seed=3,
        steps=60,
        action_scale=0.3,
        rng_seed=1,
        check_final=check_final,
        compare_reset_info=False,
    )
    assert ends >= n
    # One validation of the loop's settings (the core's TwoRateLoop) for both.
    bads = (
        {"inner_steps": 0},
        {"kp": (1.0, -1.0)},
        {"correction_limit": (0.0, 1.0)},
        {"compensation": -0.5},
        {"compensation": 1.5},
        {"compensation": "full"},
        {"compensation": True},
        {"compensation": float("nan")},
    )
    for bad in bads:
        with pytest.raises(ValueError) as single:
            PDResidualAction(singles[0].env, **bad)
        with pytest.raises(ValueError) as vector:
            FlexarmVectorEnv(num_envs=2, inner_pd=bad)
        assert str(vector.value) == "inner_pd " + str(single.value)
        assert repr(next(iter(bad.values()))) in str(single.value)
    # Compensation feeds back the monitor's residual: refused without a monitor, in both.
    with pytest.raises(ValueError, match="compensation=1.0 needs the monitor"):
        FlexarmVectorEnv(num_envs=2, inner_pd={"compensation": 1.0})
    with pytest.raises(ValueError, match="needs a ResidualMonitor"):
        PDResidualAction(FlexarmEnv(duration=0.2), compensation=1.0)


# ---------------------------------------------------------------- gymnasium's vector contracts
#
# Adapted from Gymnasium's own vector tests (tests/vector/test_vector_env.py and
# test_autoreset.py): the native vector env must give what gymnasium's SyncVectorEnv over
# single Flexarm envs gives, array for array, and never change what it has returned.


def assert_same_tree(native, sync, where="info"):
    """Two step results equal: same keys, masks, dtypes kinds and values (numbers to 1e-9)."""
    if isinstance(sync, dict):
        assert isinstance(native, dict), where
        assert sorted(native) == sorted(sync), where
        for key in sync:
            assert_same_tree(native[key], sync[key], f"{where}[{key!r}]")
        return
    if isinstance(sync, np.ndarray) and sync.dtype == object:
        assert isinstance(native, np.ndarray) and native.dtype == object, where
        assert native.shape == sync.shape, where
        for i, (a, b) in enumerate(zip(native, sync, strict=True)):
            assert_same_tree(a, b, f"{where}[{i}]")
        return
    if sync is None or isinstance(sync, str):
        assert native == sync, where
        return
    native, sync = np.asarray(native), np.asarray(sync)
    assert native.shape == sync.shape, where
    assert native.dtype == sync.dtype, (where, native.dtype, sync.dtype)
    if sync.dtype.kind in "fc":
        np.testing.assert_allclose(native, sync, rtol=1e-9, atol=1e-12, err_msg=where)
    else:
        np.testing.assert_array_equal(native, sync, err_msg=where)


class ReturnedArrays:
    """Every array a vector env returned, with a copy taken when it was returned."""

    def __init__(self):
        self.kept = []

    def keep(self, result, where):
        if isinstance(result, dict):
            for key, value in result.items():
                self.keep(value, f"{where}[{key!r}]")
        elif isinstance(result, tuple | list):
            for k, value in enumerate(result):
                self.keep(value, f"{where}[{k}]")
        elif isinstance(result, np.ndarray):
            self.kept.append((result, result.copy(), where))
            if result.dtype == object:
                for k, value in enumerate(result):
                    self.keep(value, f"{where}[{k}]")

    def assert_unchanged(self):
        for array, copy, where in self.kept:
            if array.dtype == object:
                pairs = zip(array.ravel(), copy.ravel(), strict=True)
                assert all(a is b for a, b in pairs), where
            else:
                np.testing.assert_array_equal(array, copy, err_msg=f"{where} changed")


def labels_as_codes(tree):
    """``tree`` (a step or reset result, or an info) with the monitor's labels as their codes.

    SyncVectorEnv over single monitored envs batches ``isolation`` and ``diagnosis`` as object
    arrays of the labels (None where an env gave none); the native env reports the codes
    (ISOLATION_CODES, DIAGNOSIS_CODES; 0 where an env gave none, as _add_info zero-fills),
    and the identification's ``fault_estimate["kind"]`` (N, 2) the codes of the kinds
    (FAULT_ESTIMATE_CODES).
    """
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            codes = {"isolation": ISOLATION_CODES, "diagnosis": DIAGNOSIS_CODES}.get(key)
            if codes is not None and isinstance(value, np.ndarray) and value.dtype == object:
                out[key] = np.array([0 if v is None else codes[v] for v in value], np.int64)
            elif key == "kind" and isinstance(value, np.ndarray) and value.dtype == object:
                out[key] = np.vectorize(
                    lambda v: FAULT_ESTIMATE_CODES[v] if isinstance(v, str) else 0,
                    otypes=[np.int64],
                )(value)
            else:
                out[key] = labels_as_codes(value)
        return out
    if isinstance(tree, tuple | list):
        return type(tree)(labels_as_codes(v) for v in tree)
    return tree


def _without(tree, skip):
    """``tree`` with the info keys ``skip`` (and their masks) left out, at every depth."""
    if isinstance(tree, dict):
        drop = set(skip) | {"_" + key for key in skip}
        return {k: _without(v, skip) for k, v in tree.items() if k not in drop}
    if isinstance(tree, tuple | list):
        return type(tree)(_without(v, skip) for v in tree)
    return tree


def step_against_sync(native, sync, steps, seed, action_scale=0.5, rng_seed=0, skip=()):
    """Step the native and the sync vector env alike; compare and keep all they return.

    ``skip``: info keys not compared (documented differences of form).
    """
    kept = ReturnedArrays()
    result_native, result_sync = native.reset(seed=seed), labels_as_codes(sync.reset(seed=seed))
    for a, b in zip(_without(result_native, skip), _without(result_sync, skip), strict=True):
        assert_same_tree(a, b, "reset")
    kept.keep(result_native, "reset")
    rng = np.random.default_rng(rng_seed)
    ends = 0
    for k in range(steps):
        actions = rng.uniform(-action_scale, action_scale, (native.num_envs, 2))
        actions = actions.astype(np.float32)
        result_native, result_sync = native.step(actions), labels_as_codes(sync.step(actions))
        pairs = zip(_without(result_native, skip), _without(result_sync, skip), strict=True)
        for a, b in pairs:
            assert_same_tree(a, b, f"step {k}")
        kept.keep(result_native, f"step {k}")
        ends += int(np.sum(result_native[2] | result_native[3]))
    kept.assert_unchanged()
    assert native.np_random_seed == sync.np_random_seed
    return ends


def native_and_sync(n, mode, **kwargs):
    native = gym.make_vec("Flexarm-v0", num_envs=n, autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(
        "Flexarm-v0", num_envs=n, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode}, **kwargs,
    )  # fmt: skip
    assert isinstance(native, FlexarmVectorEnv)
    return native, sync


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": SHORT, "duration": 0.1, "max_tracking_error": 0.02},
        {
            "scenario": SHORT,
            "duration": 0.105,
            "action_repeat": 3,
            "observation_mode": "outputs",
            "sensor_noise": {"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3},
            "initial_state_noise": 0.01,
        },
        {
            "scenario": SHORT,
            "duration": 0.08,
            "observation_mode": "outputs",
            "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3},
            "quantization": {"theta_c": 1e-3, "y_tip": 1e-3},
            "model_error": {"omega": 0.2, "h": 0.1},
        },
    ],
)
def test_native_vector_env_matches_gymnasium_sync_vector_env(mode, kwargs):
    native, sync = native_and_sync(4, mode, **kwargs)
    assert native.single_observation_space == sync.single_observation_space
    assert native.single_action_space == sync.single_action_space
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == mode
    ends = step_against_sync(native, sync, steps=70, seed=7)
    assert ends >= 4  # the comparison crossed episode boundaries (final_info, masks)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_two_rate_loop_never_changes_a_returned_array(mode):
    # The inner PD loop autoresets as the plain env: the arrays of a step stay as returned.
    # Its per-sample readings too: a fresh array each time (the monitor core keeps them).
    vec = FlexarmVectorEnv(
        num_envs=3, scenario=SHORT, duration=0.06, max_tracking_error=0.1,
        autoreset_mode=mode, inner_pd={"inner_steps": 4}, sensor_noise={"theta_c": 1e-3},
        quantization={"y_tip": 1e-4}, model_error=0.05,
    )  # fmt: skip
    kept = ReturnedArrays()
    kept.keep(vec.reset(seed=2), "reset")
    rng = np.random.default_rng(3)
    ends = 0
    for k in range(40):
        result = vec.step(rng.uniform(-0.5, 0.5, (3, 2)))
        kept.keep(result, f"step {k}")
        kept.keep((vec.last_readings, vec.last_reading_counts), f"readings {k}")
        ends += int(np.sum(result[2] | result[3]))
    assert ends >= 3
    kept.assert_unchanged()


def test_seeds_are_reported_as_gymnasium_vector_envs_report_them():
    native, sync = native_and_sync(3, AutoresetMode.NEXT_STEP)
    native.reset(seed=5)
    sync.reset(seed=5)
    assert native.np_random_seed == sync.np_random_seed == (5, 6, 7)
    native.reset(seed=[1, None, 3])
    assert native.np_random_seed == (1, 6, 3)  # an unseeded env keeps its generator
    assert len(native.np_random) == 3


def _record_run(monkeypatch, threads, parallel, fused=True, **kwargs):
    """Every returned array of a faulted vector-env run, on ``threads`` numba threads.

    With ``parallel`` every batched kernel (engine, task, monitor) runs in chunks of 4 envs
    over the threads (11 envs: a partial last chunk), else in one serial call each. With
    ``fused`` the control periods that can run as one compiled call per chunk do
    (``flexarm_gym.envs.fused_step``), else every period takes the separate calls.
    """
    monkeypatch.setattr(kernels, "PARALLEL_MIN_ENVS", 1 if parallel else 10**9)
    monkeypatch.setattr(kernels, "CHUNK_ENVS", 4)
    monkeypatch.setattr(vector_env, "FUSED_STEP", fused)
    previous = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        vec = FlexarmVectorEnv(num_envs=11, scenario=scenarios(11), **kwargs)
        arrays = []

        def keep(tree):
            if isinstance(tree, dict):
                for key in sorted(tree):
                    keep(tree[key])
            elif isinstance(tree, tuple | list):
                for item in tree:
                    keep(item)
            else:
                arrays.append(np.array(tree, copy=True))

        keep(vec.reset(seed=4))
        rng = np.random.default_rng(5)
        for _ in range(70):
            keep(vec.step(rng.uniform(-0.6, 0.6, (11, 2)).astype(np.float32)))
            keep((vec.last_readings, vec._data.samples_q, vec._data.tau_ext))
        return arrays
    finally:
        numba.set_num_threads(previous)


@pytest.mark.parametrize(
    "kwargs",
    [
        # One plant for all envs; an episode end inside a control period (0.105 s / 2 ms).
        {"duration": 0.105, "monitor": {"uncertainty": 0.05, "blanking": 0.01}},
        # The fused step's case (the plain monitor, noise-free), with episode ends and
        # NEXT_STEP autoresets (some envs reset while the others step), and the two-rate
        # loop (some envs finish inside it: the separate calls for the rest).
        {"duration": 0.06, "monitor": {}, "max_tracking_error": 0.05},
        {"duration": 0.05, "monitor": {"observation": "residual"}, "inner_pd": {"inner_steps": 3}},
        {"duration": 0.06, "monitor": False, "model_error": 0.05},
        # One plant per env, measured outputs, SAME_STEP autoreset.
        {
            "duration": 0.06,
            "monitor": True,
            "model_error": 0.05,
            "observation_mode": "outputs",
            "sensor_noise": {"theta_c": 1e-3},
            "autoreset_mode": AutoresetMode.SAME_STEP,
        },
    ],  # fmt: skip
)
def test_threads_and_chunks_give_the_same_numbers_bit_for_bit(monkeypatch, kwargs):
    # The engine's advance, the task step and the monitor's residual loop over numba's
    # threads: each env's arithmetic in the same order as in one serial call, so the
    # results are equal to the last bit with 1 or 2 threads, chunked or not.
    # The fused step (one compiled call per chunk) against the separate calls, too.
    runs = [
        _record_run(monkeypatch, 1, False, fused=False, **kwargs),
        _record_run(monkeypatch, 1, False, **kwargs),
        _record_run(monkeypatch, 1, True, **kwargs),
        _record_run(monkeypatch, 2, True, **kwargs),
        _record_run(monkeypatch, 2, True, fused=False, **kwargs),
    ]
    assert len({len(run) for run in runs}) == 1
    for arrays in zip(*runs, strict=True):
        assert len({a.dtype for a in arrays}) == 1
        if arrays[0].dtype == object:
            assert len({repr(a.tolist()) for a in arrays}) == 1
        else:
            assert len({a.tobytes() for a in arrays}) == 1


def test_the_pd_controller_drives_the_vector_env_as_n_single_envs():
    # torque_limit as the single env's (a copy), so agents.PDController takes a batch.
    from flexarm_gym.agents import PDController

    envs = gym.make_vec("Flexarm-v0", num_envs=2, torque_limit=(4.0, 2.0), scenario="paper_case_2")
    np.testing.assert_array_equal(envs.unwrapped.torque_limit, [4.0, 2.0])
    envs.unwrapped.torque_limit[0] = 0.0
    np.testing.assert_array_equal(envs.unwrapped.torque_limit, [4.0, 2.0])
    pd = PDController(envs)
    singles = [gym.make("Flexarm-v0", torque_limit=(4.0, 2.0), scenario="paper_case_2")
               for _ in range(2)]  # fmt: skip
    obs, _ = envs.reset(seed=3)
    single_obs = [env.reset(seed=3 + i)[0] for i, env in enumerate(singles)]
    for _ in range(50):
        obs = envs.step(pd.predict(obs)[0])[0]
        single_obs = [
            env.step(pd.predict(o)[0])[0] for env, o in zip(singles, single_obs, strict=True)
        ]
    # Exact by construction: a single env runs the vector env's compiled step as a batch of one.
    np.testing.assert_array_equal(obs, np.stack(single_obs))


def test_monitored_vector_env_with_identification_matches_the_sync_vector_env():
    # The identification's info is a dict of arrays (fault_estimate), with masks inside as
    # SyncVectorEnv over wrapped envs gives it. (In SAME_STEP mode gymnasium 1.x's own
    # SyncVectorEnv fails on that nested info in final_info; the native env's SAME_STEP
    # final_info is checked against the single envs by the identification tests.)
    mode = AutoresetMode.NEXT_STEP
    options = {"identification": True, "observation": "residual_identification"}
    kwargs = {"scenario": SHORT, "duration": 0.1, "max_tracking_error": 0.02}
    native = FlexarmVectorEnv(num_envs=4, autoreset_mode=mode, monitor=options, **kwargs)
    sync = gym.vector.SyncVectorEnv(
        [lambda: ResidualMonitor(FlexarmEnv(**kwargs), **options) for _ in range(4)],
        autoreset_mode=mode,
    )
    # contact_estimate is a dict of arrays in the native env (documented), where
    # SyncVectorEnv batches None-or-dict values; compare_info checks it against single envs.
    ends = step_against_sync(native, sync, steps=70, seed=7, skip=("contact_estimate",))
    assert ends >= 4


def test_non_finite_actions_are_refused_naming_the_envs():
    vec = FlexarmVectorEnv(num_envs=3, scenario="none")
    vec.reset(seed=0)
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros((3, 2))
        a[1, 0] = bad
        with pytest.raises(ValueError, match=r"actions must be finite; env\(s\) \[1\]"):
            vec.step(a)
    # Huge finite actions are clipped to [-1, 1] as any action.
    huge = np.full((3, 2), 1e308)
    _, _, _, _, info = vec.step(huge)
    np.testing.assert_array_equal(info["u_commanded"], np.tile(vec.torque_limit, (3, 1)))
