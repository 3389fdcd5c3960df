"""ResidualMonitor: residual floor, the paper's four cases, contact location, filter response."""

import copy
import functools
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym import ActuatorFault, Contact, FlexarmEnv, FlexarmModel, Scenario, SensorFault
from flexarm_gym.agents import PDController
from flexarm_gym.wrappers import ResidualMonitor

GAIN = 100.0
THRESHOLD = 0.01


def run(scenario, duration, policy="pd", seed=0, **env_kwargs):
    """Run the PD (or a callable policy) under the monitor; record info series per step."""
    env = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=scenario, duration=duration, **env_kwargs),
        gain=GAIN,
        threshold=THRESHOLD,
    )
    pd = PDController(env)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    rows = []
    while True:
        action = pd.predict(obs)[0] if policy == "pd" else policy(env, obs, rng)
        obs, _, term, trunc, info = env.step(action)
        rows.append(info)
        if term or trunc:
            break
    assert not term
    series = {
        key: np.array([row[key] for row in rows])
        for key in (
            "time",
            "residual",
            "residual_full",
            "u_commanded",
            "u_delivered",
            "tau_ext",
            "detected",
        )
    }
    series["isolation"] = [row["isolation"] for row in rows]
    series["diagnosis"] = [row["diagnosis"] for row in rows]
    series["contact_estimate"] = [row["contact_estimate"] for row in rows]
    series["last_info"] = info
    series["true_extra"] = series["u_delivered"] - series["u_commanded"] + series["tau_ext"][:, :2]
    return series


@functools.cache
def paper_case(n, duration):
    return run(f"paper_case_{n}", duration)


def test_fault_free_paper_scenario_residual_below_1e_4():
    s = run("none", 30.0)
    floor = np.abs(s["residual"]).max()
    print(f"fault-free paper scenario, 30 s: max |r| = {floor:.2e} N m")
    assert floor < 1e-4
    assert np.abs(s["residual_full"]).max() < 1e-3
    assert s["last_info"]["first_detection_time"] == np.inf
    assert set(s["isolation"]) == {"none"}


def test_fault_free_random_torques_held_20ms_floor_below_1e_3():
    def random_torque(env, obs, rng):
        return rng.uniform(-3.0, 3.0, 2) / env.unwrapped.torque_limit

    s = run("none", 10.0, policy=random_torque, action_repeat=20)
    floor = np.abs(s["residual"]).max()
    print(
        f"fault-free, random +-3 N m torques held 20 ms, monitor at 1 ms: max |r| = {floor:.2e} N m"
    )
    assert floor < 1e-3


def _after(s, t0):
    return s["time"] > t0


def test_case_1_detects_and_isolates_motor_1():
    s = paper_case(1, 10.0)
    info = s["last_info"]
    t1, t2 = info["joint_detection_times"]
    assert 5.0 < t1 <= 5.02
    assert np.isinf(t2) and np.abs(s["residual"][:, 1]).max() < THRESHOLD
    assert not s["detected"][s["time"] <= 5.0].any()
    late = _after(s, 5.0 + 20 / GAIN)
    uf = s["true_extra"][late, 0]
    err = np.abs(s["residual"][late, 0] - uf).max() / np.abs(uf).max()
    print(f"case 1: detection at {t1:.3f} s, max |r1 - u_F1| / max |u_F1| = {100 * err:.2f} %")
    assert err < 0.02
    # The label is instantaneous: it drops to "none" where the fault torque crosses zero.
    labels = np.array(s["isolation"])[_after(s, 5.01)]
    assert set(labels) <= {"joint_1", "none"} and np.mean(labels == "joint_1") > 0.9
    assert set(np.array(s["diagnosis"])[_after(s, 5.01)]) <= {"joint_1", "none"}


def test_case_2_detects_and_isolates_motor_2_never_as_a_contact():
    s = paper_case(2, 10.0)
    t1, t2 = s["last_info"]["joint_detection_times"]
    assert 5.0 < t2 <= 5.02
    assert np.isinf(t1) and np.abs(s["residual"][:, 0]).max() < THRESHOLD
    late = _after(s, 5.0 + 20 / GAIN)
    uf = s["true_extra"][late, 1]
    assert np.abs(s["residual"][late, 1] - uf).max() < 0.02 * np.abs(uf).max()
    labels = np.array(s["isolation"])[_after(s, 5.01)]
    assert set(labels) <= {"joint_2", "none"} and np.mean(labels == "joint_2") > 0.9
    diagnoses = np.array(s["diagnosis"])[_after(s, 5.01)]
    assert set(diagnoses) <= {"motor_2", "none"} and np.mean(diagnoses == "motor_2") > 0.9
    # The complete residual's modal rows are phi'(0) r2: the fault enters through G.
    phi0p = np.array(FlexarmModel().phi0p)
    np.testing.assert_allclose(
        s["residual_full"][late, 2:], s["residual_full"][late, 1:2] * phi0p, atol=1e-5
    )


def test_case_3_isolates_both_motors_separately():
    s = paper_case(3, 12.0)
    t1, t2 = s["last_info"]["joint_detection_times"]
    assert 5.0 < t1 <= 5.02
    # Motor 2's commanded torque is ~1e-3 N m at 10 s (its reference turns there), so the
    # 20 % loss stays under the threshold until the torque grows: detection about 1 s later.
    assert 10.0 < t2 < 11.5
    assert (
        np.abs(s["true_extra"][(s["time"] > 10.0) & (s["time"] < t2 - 0.05), 1]).max() < THRESHOLD
    )
    between = (s["time"] > 5.05) & (s["time"] < t2)
    assert set(np.array(s["isolation"])[between]) <= {"joint_1", "none"}
    late = _after(s, t2 + 20 / GAIN)
    for j in (0, 1):
        uf = s["true_extra"][late, j]
        assert np.abs(s["residual"][late, j] - uf).max() < 0.02 * np.abs(uf).max()
    assert set(np.array(s["isolation"])[late]) <= {"joints_1_2", "joint_1", "joint_2"}
    assert "joint_1+motor_2" in set(np.array(s["diagnosis"])[late])


def test_case_4_link_1_contact_raises_only_r1_link_2_contact_both():
    s = paper_case(4, 28.0)
    t = s["time"]
    r = np.abs(s["residual"])
    link1 = (t > 10.05) & (t < 12.0)
    link2 = (t > 25.05) & (t < 27.0)
    quiet = ((t > 0) & (t < 10.0)) | ((t > 12.2) & (t < 25.0))
    assert r[quiet].max() < THRESHOLD
    assert r[link1, 0].min() >= THRESHOLD and r[link1, 1].max() < THRESHOLD
    assert r[link2, 0].max() >= THRESHOLD and r[link2, 1].max() >= THRESHOLD
    iso = np.array(s["isolation"])
    assert set(iso[link1]) == {"joint_1"}
    assert "joints_1_2" in set(iso[link2])
    diag = np.array(s["diagnosis"])
    assert set(diag[link1]) == {"joint_1"}
    assert not ({"motor_2", "joint_1+motor_2"} & set(diag[t > 24.0]))
    assert "forearm_contact" in set(diag[link2])
    # The residual converges to the joint rows of J^T F.
    steady = (t > 10.2) & (t < 12.0)
    np.testing.assert_allclose(
        s["residual"][steady], s["true_extra"][steady], atol=0.02 * r[steady].max()
    )


def test_interior_forearm_contact_located_within_5_cm():
    contact = Contact(link=2, position=0.4, start=1.0, end=3.0, force=(0.5, 2.0))
    s = run(Scenario(contacts=[contact]), 3.0)
    t = s["time"]
    window = (t > 1.2) & (t < 3.0)
    diag = np.array(s["diagnosis"])[window]
    assert set(diag) == {"forearm_contact"}
    positions = np.array(
        [e["position"] for e, w in zip(s["contact_estimate"], window, strict=True) if w]
    )
    print(f"interior contact at 0.40 m: estimates {positions.min():.3f} .. {positions.max():.3f} m")
    assert np.abs(positions - 0.4).max() < 0.05
    forces = np.array([e["force"] for e, w in zip(s["contact_estimate"], window, strict=True) if w])
    np.testing.assert_allclose(np.median(forces, axis=0), [0.5, 2.0], rtol=0.1, atol=0.1)
    assert all(e is None for e, tt in zip(s["contact_estimate"], t, strict=True) if tt < 1.0)


@pytest.mark.parametrize("position", [0.2, 0.55])
def test_motor_2_fault_and_forearm_contact_are_told_apart(position):
    fault = ActuatorFault(joint=2, start=1.0, kind="bias", bias=0.3)
    contact = Contact(link=2, position=position, start=1.0, end=2.0, force=(-1.0, 1.5))
    fs = run(Scenario(faults=[fault]), 2.0)
    cs = run(Scenario(contacts=[contact]), 2.0)
    assert "forearm_contact" not in fs["diagnosis"]
    assert set(np.array(fs["diagnosis"])[fs["time"] > 1.01]) == {"motor_2"}  # constant bias
    assert not {"motor_2", "joint_1+motor_2"} & set(cs["diagnosis"])


def test_first_order_response_to_a_step_fault():
    """A bias fault u_F = b from t0: r(t) = b (1 - exp(-Kr (t - t0))) (eq. 17)."""
    fault = ActuatorFault(joint=1, start=1.0, kind="bias", bias=0.5)
    s = run(Scenario(faults=[fault]), 1.3)
    t = s["time"]
    expected = np.where(t > 1.0, 0.5 * (1 - np.exp(-GAIN * (t - 1.0))), 0.0)
    np.testing.assert_allclose(s["residual"][:, 0], expected, atol=1e-5)
    assert np.abs(s["residual"][:, 1]).max() < 1e-5


def test_reset_clears_the_residual():
    def make():
        fault = ActuatorFault(joint=1, start=0.0, kind="total_loss")
        return ResidualMonitor(gym.make("Flexarm-v0", scenario=Scenario(faults=[fault])))

    env = make()
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.5, 0.0]))
    assert info["detected"] and info["first_detection_time"] < np.inf
    _, info = env.reset(seed=0)
    assert not info["detected"] and info["first_detection_time"] == np.inf
    np.testing.assert_array_equal(info["residual_full"], 0.0)
    assert np.isinf(info["joint_detection_times"]).all()
    # After reset the monitor behaves exactly like a fresh one.
    fresh = make()
    fresh.reset(seed=0)
    for _ in range(5):
        a = env.step(np.array([0.5, 0.0]))[-1]
        b = fresh.step(np.array([0.5, 0.0]))[-1]
        np.testing.assert_array_equal(a["residual_full"], b["residual_full"])


def test_residual_observation_and_checkers():
    for observation, extra in (("residual", 2), ("residual_full", 4)):
        env = ResidualMonitor(
            gym.make("Flexarm-v0", scenario="paper_case_1"), observation=observation
        )
        assert env.observation_space.shape == (12 + extra,)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            gym_check_env(env.unwrapped, skip_render_check=True)
            sb3_check_env(env, warn=True)
        obs, _ = env.reset(seed=0)
        obs, *_, info = env.step(np.zeros(2))
        np.testing.assert_allclose(obs[12:], info["residual_full"][:extra], atol=1e-6)
    assert ResidualMonitor(gym.make("Flexarm-v0")).observation_space.shape == (12,)


def test_monitor_uses_its_own_model_for_mismatch_studies():
    wrong = FlexarmModel(J2t=0.303 * 1.05)
    env = ResidualMonitor(gym.make("Flexarm-v0"), model=wrong)
    pd = PDController(env)
    obs, _ = env.reset(seed=0)
    for _ in range(500):
        obs, *_, info = env.step(pd.predict(obs)[0])
    assert np.abs(info["residual"]).max() > 1e-3  # 5 % inertia error shows in the residual


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gain": 0.0}, "gain"),
        ({"threshold": -1.0}, "threshold"),
        ({"observation": "everything"}, "everything"),
        ({"model": FlexarmModel.from_beam(n_modes=3)}, "3 modes"),
        ({"min_contact_position": 0.9}, "0.9"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ResidualMonitor(gym.make("Flexarm-v0"), **kwargs)
    with pytest.raises(ValueError, match="last_samples"):
        ResidualMonitor(gym.make("CartPole-v1"))


@pytest.mark.parametrize("state_source", ["measured", "observer"])
def test_gymnasium_and_sb3_checkers_pass_on_the_wrapped_env(state_source):
    # gymnasium's determinism check compares infos with data_equivalence: NaN (never equal to
    # itself) in joint_detection_times failed it; +inf passes.
    for options in ({}, {"observation": "residual", "uncertainty": 0.05, "blanking": 0.01}):
        env = ResidualMonitor(
            gym.make("Flexarm-v0", scenario="paper_case_1"), state_source=state_source, **options
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gym_check_env(env, skip_render_check=True)
            sb3_check_env(env, warn=True)
        # The only warning: check_env recommends env.unwrapped, since this is a wrapper.
        assert all("unwrapped" in str(w.message) for w in caught), [str(w.message) for w in caught]


def test_detection_keys_keep_one_dtype_before_and_after_a_detection():
    fault = ActuatorFault(joint=1, start=0.01, kind="total_loss")
    env = ResidualMonitor(gym.make("Flexarm-v0", scenario=Scenario(faults=[fault])))
    _, info = env.reset(seed=0)
    seen = [info]
    for _ in range(30):
        seen.append(env.step(np.array([0.5, 0.0]))[-1])
    assert seen[0]["first_detection_time"] == np.inf and seen[-1]["first_detection_time"] < 1.0
    for info in seen:
        assert type(info["first_detection_time"]) is float
        times = info["joint_detection_times"]
        assert times.dtype == np.float64 and times.shape == (2,) and not np.isnan(times).any()


@pytest.mark.parametrize("state_source", ["measured", "observer"])
def test_a_pickled_or_copied_monitor_steps_as_the_original(state_source):
    # The core's fields (and the sensor check's state) are views of one state array; a copy
    # must view its own, or the copy's kernel and its info would disagree.
    scenario = Scenario(
        faults=[ActuatorFault(1, 0.05, effectiveness=0.2)],
        sensor_faults=[SensorFault("theta_2", 0.1, "bias", bias=0.005)],
    )
    env = ResidualMonitor(FlexarmEnv(scenario=scenario, duration=0.3), state_source=state_source)
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([0.1, -0.1]))
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    for k in range(100):
        a = np.array([0.2, 0.1 * (-1) ** k])
        infos = [env.step(a)[4]] + [clone.step(a)[4] for clone in clones]
        for clone, info in zip(clones, infos[1:], strict=True):
            for key in ("residual_full", "threshold", "sensor_residual", "joint_detection_times"):
                np.testing.assert_array_equal(info[key], infos[0][key])
            for key in ("diagnosis", "sensor_label_code", "first_detection_time"):
                assert info[key] == infos[0][key]
            np.testing.assert_array_equal(clone.core.sensor_check.state, clone.core.state[:, -14:])
            assert np.shares_memory(clone.core.R, clone.core.state)
    assert infos[0]["first_detection_time"] < np.inf  # the copies saw detections
    if state_source == "measured":
        assert infos[0]["diagnosis"] == "sensor_theta_2"  # and the sensor check's latch
