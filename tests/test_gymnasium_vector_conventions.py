"""The Gymnasium conventions of the native vector env, checked against gymnasium's own.

After Gymnasium's tests/vector/test_autoreset_mode.py and test_sync_vector_env.py: the native
FlexarmVectorEnv in DISABLED mode and with ``reset_mask`` partial resets gives, array for
array, what gymnasium's SyncVectorEnv over single Flexarm envs gives; gymnasium's vector
wrappers (NumpyToTorch, RecordVideo, ...) take it; specs serialize whatever a user passes; a
refused call changes nothing; a missing optional dependency ends a program in one line.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode
from test_vector_env import (
    SHORT,
    ReturnedArrays,
    assert_same_tree,
    labels_as_codes,
    native_and_sync,
)

import flexarm_gym
from flexarm_gym import FlexarmModel, FlexarmVectorEnv, ScenarioDistribution
from flexarm_gym.envs.flexarm_env import scenario_code

KWARGS = {"scenario": SHORT, "duration": 0.1, "max_tracking_error": 0.02}


def _leaves(tree, where="info", as_array=True):
    """(where, array) of every array of a (nested) info dict (as it is: ``as_array=False``)."""
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{where}[{key!r}]", as_array)
        else:
            yield f"{where}[{key!r}]", np.asarray(value) if as_array else value


# -- 1. DISABLED autoreset and partial resets (reset_mask) ---------------------------------------


def test_disabled_autoreset_with_partial_resets_matches_the_sync_vector_env():
    native, sync = native_and_sync(4, AutoresetMode.DISABLED, **KWARGS)
    assert native.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    kept = ReturnedArrays()
    for a, b in zip(native.reset(seed=11), sync.reset(seed=11), strict=True):
        assert_same_tree(a, b, "reset")
    rng = np.random.default_rng(0)
    partial_resets = 0
    for k in range(120):
        actions = rng.uniform(-0.5, 0.5, (4, 2)).astype(np.float32)
        result, expected = native.step(actions), sync.step(actions)
        for a, b in zip(result, expected, strict=True):
            assert_same_tree(a, b, f"step {k}")
        kept.keep(result, f"step {k}")
        done = result[2] | result[3]
        if done.any():
            if not done.all():
                # No autoreset: stepping a finished env is refused (sync asserts) and changes
                # nothing, then the user resets the finished envs only.
                q = native.unwrapped._data.Q.copy()
                with pytest.raises(gym.error.ResetNeeded, match=str(np.flatnonzero(done)[0])):
                    native.step(actions)
                np.testing.assert_array_equal(native.unwrapped._data.Q, q)
            mask = done.copy()
            seed = 100 + k if partial_resets % 2 else None  # seeded and unseeded resets
            result = native.reset(seed=seed, options={"reset_mask": mask})
            expected = sync.reset(seed=seed, options={"reset_mask": mask.copy()})
            for a, b in zip(result, expected, strict=True):
                assert_same_tree(a, b, f"partial reset {k}")
            kept.keep(result, f"partial reset {k}")
            partial_resets += 1
    kept.assert_unchanged()
    assert partial_resets >= 3
    assert native.np_random_seed == sync.np_random_seed


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_partial_reset_mid_episode_keeps_the_other_envs_as_the_sync_vector_env(mode):
    native, sync = native_and_sync(3, mode, **KWARGS)
    native.reset(seed=3), sync.reset(seed=3)
    actions = np.full((3, 2), 0.1, dtype=np.float32)
    for _ in range(5):
        native.step(actions), sync.step(actions)
    before = native.unwrapped._data.Q.copy()
    mask = np.array([False, True, False])
    # A list of seeds: only env 1's is used (Gymnasium's rule), the others' ignored.
    result = native.reset(seed=[7, 8, 9], options={"reset_mask": mask})
    expected = sync.reset(seed=[7, 8, 9], options={"reset_mask": mask.copy()})
    for a, b in zip(result, expected, strict=True):
        assert_same_tree(a, b, "partial reset")
    after = native.unwrapped._data.Q
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])  # untouched
    assert native.np_random_seed[1] == 8 and native.np_random_seed == sync.np_random_seed
    for k in range(30):
        for a, b in zip(native.step(actions), sync.step(actions), strict=True):
            assert_same_tree(a, b, f"step {k} after the partial reset")


def test_partial_reset_of_monitored_envs_matches_the_sync_vector_env():
    from flexarm_gym.envs.flexarm_env import FlexarmEnv
    from flexarm_gym.wrappers import ResidualMonitor

    options = {"identification": True}
    native = FlexarmVectorEnv(num_envs=3, monitor=options, **KWARGS)
    sync = gym.vector.SyncVectorEnv(
        [lambda: ResidualMonitor(FlexarmEnv(**KWARGS), **options) for _ in range(3)]
    )
    native.reset(seed=9), sync.reset(seed=9)
    actions = np.full((3, 2), 0.2, dtype=np.float32)
    for _ in range(20):
        native.step(actions), sync.step(actions)
    mask = np.array([True, False, True])
    # contact_estimate: a dict of arrays in the native env, None-or-dict values batched by
    # the sync one (test_vector_env compares it with the single envs').
    skip = {"contact_estimate", "_contact_estimate"}
    result = native.reset(seed=30, options={"reset_mask": mask})
    expected = labels_as_codes(sync.reset(seed=30, options={"reset_mask": mask.copy()}))
    assert_same_tree(result[0], expected[0], "obs")
    info = {k: v for k, v in result[1].items() if k not in skip}
    assert_same_tree(info, {k: v for k, v in expected[1].items() if k not in skip}, "info")
    assert info["isolation"][1] == 0 and info["_isolation"].tolist() == mask.tolist()
    for k in range(30):
        stepped = zip(native.step(actions), labels_as_codes(sync.step(actions)), strict=True)
        for a, b in stepped:
            if isinstance(a, dict):
                a = {key: v for key, v in a.items() if key not in skip}
                b = {key: v for key, v in b.items() if key not in skip}
            assert_same_tree(a, b, f"step {k}")


@pytest.mark.parametrize(
    "mask",
    [[True, False], np.array([1, 0]), np.array([True]), np.array([False, False])],
    ids=["list", "int-array", "short", "none-selected"],
)
def test_bad_reset_masks_are_refused_and_change_nothing(mask):
    vec = FlexarmVectorEnv(num_envs=2, **KWARGS)
    vec.reset(seed=0)
    vec.step(np.full((2, 2), 0.2))
    q, states = vec._data.Q.copy(), [r.bit_generator.state for r in vec.np_random]
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(seed=5, options={"reset_mask": mask})
    np.testing.assert_array_equal(vec._data.Q, q)
    assert [r.bit_generator.state for r in vec.np_random] == states


# -- 2. numeric infos: gymnasium's vector wrappers take them --------------------------------------


@pytest.mark.parametrize("vectorization_mode", [None, "sync"])
def test_infos_are_numeric_and_numpy_to_torch_takes_them(vectorization_mode):
    torch = pytest.importorskip("torch")
    pytest.importorskip("array_api_compat")
    from gymnasium.wrappers.vector import NumpyToTorch

    kwargs = {} if vectorization_mode is None else {"vectorization_mode": vectorization_mode}
    envs = gym.make_vec("Flexarm-v0", num_envs=2, scenario="paper_case_1", **kwargs)
    _, info = envs.reset(seed=0)
    for where, array in _leaves(info):
        assert array.dtype.kind in "biuf", (where, array.dtype)
    wrapped = NumpyToTorch(
        gym.make_vec("Flexarm-v0", num_envs=2, scenario="paper_case_1", **kwargs)
    )
    obs, info = wrapped.reset(seed=0)
    assert isinstance(obs, torch.Tensor) and obs.shape == (
        2,
        envs.single_observation_space.shape[0],
    )
    obs, reward, *_, info = wrapped.step(torch.zeros((2, 2)))
    assert isinstance(reward, torch.Tensor)
    # The scenario's code, the same in both vector envs and in the single env.
    assert info["scenario"].tolist() == [scenario_code("paper_case_1")] * 2
    assert envs.get_attr("scenario")[0].name == "paper_case_1"


def test_a_monitored_vector_env_without_monitor_info_goes_through_numpy_to_torch():
    torch = pytest.importorskip("torch")
    pytest.importorskip("array_api_compat")
    from gymnasium.wrappers.vector import NumpyToTorch

    kwargs = {"num_envs": 2, "scenario": "paper_case_1", "monitor": {"observation": "residual"}}
    plain = gym.make_vec("Flexarm-v0", **kwargs)
    wrapped = NumpyToTorch(gym.make_vec("Flexarm-v0", monitor_info=False, **kwargs))
    obs, _ = wrapped.reset(seed=0)
    expected, _ = plain.reset(seed=0)
    for _ in range(5):
        obs, *_, info = wrapped.step(torch.full((2, 2), 0.1))
        expected, *_ = plain.step(np.full((2, 2), 0.1, dtype=np.float32))  # torch's 0.1
    # The monitor's residual in the observation, as with its infos.
    np.testing.assert_array_equal(obs.numpy(), expected)
    assert "isolation" not in info


#: Two monitored envs whose labels differ within 0.6 s: a contact on the forearm (diagnosis
#: forearm_contact, with a contact estimate) in env 0, a motor-1 bias in env 1.
_MONITORED = {
    "num_envs": 2,
    "scenario": [
        {"contacts": [{"link": 2, "position": 0.5, "start": 0.05, "end": 0.5, "force": [2, -3]}]},
        {"faults": [{"joint": 1, "start": 0.05, "kind": "bias", "bias": 1.0}]},
    ],
    "duration": 0.6,
    "monitor": {"observation": "residual"},
}


def _monitored_steps(envs, steps, action):
    """Reset with seed 0, then ``steps`` steps of ``action``: the infos of every call."""
    infos = [envs.reset(seed=0)[1]]
    for _ in range(steps):
        infos.append(envs.step(action)[-1])
    return infos


def test_a_monitored_vector_env_reports_numeric_infos_that_numpy_to_torch_takes():
    # Gymnasium's tests/wrappers/vector/test_numpy_to_torch.py, over the monitored native env:
    # every info leaf converts (the labels are codes, the contact estimate arrays).
    torch = pytest.importorskip("torch")
    pytest.importorskip("array_api_compat")
    from gymnasium.wrappers.vector import NumpyToTorch

    from flexarm_gym.monitor.residual import DIAGNOSIS_BY_CODE, ISOLATION_BY_CODE

    plain = _monitored_steps(gym.make_vec("Flexarm-v0", **_MONITORED), 200, np.zeros((2, 2)))
    for k, info in enumerate(plain):
        for where, array in _leaves(info):
            assert array.dtype.kind in "biuf", (k, where, array.dtype)
    wrapped = NumpyToTorch(gym.make_vec("Flexarm-v0", **_MONITORED))
    infos = _monitored_steps(wrapped, 200, torch.zeros((2, 2)))
    for k, (info, expected) in enumerate(zip(infos, plain, strict=True)):
        leaves = zip(_leaves(info, as_array=False), _leaves(expected), strict=True)
        for (where, tensor), (_, array) in leaves:
            assert isinstance(tensor, torch.Tensor), (k, where)
            np.testing.assert_array_equal(tensor.numpy(), array, err_msg=f"{k} {where}")
    last = plain[-1]
    # Both envs' monitors raised the labels their events call for, named by their codes.
    assert [ISOLATION_BY_CODE[c] for c in last["isolation"]] == ["joints_1_2", "joint_1"]
    assert DIAGNOSIS_BY_CODE[last["diagnosis"][0]] == "forearm_contact"
    estimate = last["contact_estimate"]
    assert estimate["valid"].tolist() == [True, False] and estimate["link"].tolist() == [2, 0]
    assert abs(estimate["position"][0] - 0.5) < 0.05 and np.isnan(estimate["position"][1])
    assert np.isnan(estimate["force"][1]).all() and np.isfinite(estimate["force"][0]).all()


def test_a_vector_env_with_identification_reports_kind_codes_that_numpy_to_torch_takes():
    # The identification's kinds are int64 codes in the vector env, the single env's names
    # in the same order (FAULT_ESTIMATE_KINDS), so NumpyToTorch converts fault_estimate too.
    torch = pytest.importorskip("torch")
    pytest.importorskip("array_api_compat")
    from gymnasium.wrappers.vector import NumpyToTorch

    from flexarm_gym.monitor.identification import FAULT_ESTIMATE_KINDS
    from flexarm_gym.wrappers import ResidualMonitor

    monitor = {"observation": "fault_estimate", "identification": True}
    kwargs = {**_MONITORED, "monitor": monitor}
    plain = _monitored_steps(gym.make_vec("Flexarm-v0", **kwargs), 200, np.zeros((2, 2)))
    for k, info in enumerate(plain):
        assert info["fault_estimate"]["kind"].dtype == np.int64, k
        for where, array in _leaves(info):
            assert array.dtype.kind in "biuf", (k, where, array.dtype)
    wrapped = NumpyToTorch(gym.make_vec("Flexarm-v0", **kwargs))
    infos = _monitored_steps(wrapped, 200, torch.zeros((2, 2)))
    for k, (info, expected) in enumerate(zip(infos, plain, strict=True)):
        kind = info["fault_estimate"]["kind"]
        assert isinstance(kind, torch.Tensor), k
        np.testing.assert_array_equal(kind.numpy(), expected["fault_estimate"]["kind"])
    # Each env's codes name what a single monitored env with the same scenario reports.
    for i, scenario in enumerate(_MONITORED["scenario"]):
        single = ResidualMonitor(
            gym.make("Flexarm-v0", scenario=scenario, duration=_MONITORED["duration"]), **monitor
        )
        names = [single.reset(seed=i)[1]["fault_estimate"]["kind"].tolist()]
        for _ in range(200):
            names.append(single.step(np.zeros(2, dtype=np.float32))[-1]["fault_estimate"]["kind"])
        for k, info in enumerate(plain):
            codes = info["fault_estimate"]["kind"][i]
            assert [FAULT_ESTIMATE_KINDS[c] for c in codes] == list(names[k]), (i, k)
    # The motor-1 bias of env 1 is identified as a bias by then.
    assert FAULT_ESTIMATE_KINDS[plain[-1]["fault_estimate"]["kind"][1, 0]] == "bias"


def test_a_monitored_vector_env_goes_through_numpy_to_jax():
    # Skipped where it cannot run: gymnasium 1.x's vector wrappers convert from jax
    # (JaxToNumpy, JaxToTorch) but have no NumpyToJax, and jax comes only with the minari extra.
    pytest.importorskip("jax")
    from gymnasium.wrappers import vector as vector_wrappers

    NumpyToJax = getattr(vector_wrappers, "NumpyToJax", None)
    if NumpyToJax is None:
        pytest.skip(f"gymnasium {gym.__version__} has no gymnasium.wrappers.vector.NumpyToJax")
    wrapped = NumpyToJax(gym.make_vec("Flexarm-v0", **_MONITORED))
    infos = _monitored_steps(wrapped, 5, np.zeros((2, 2)))
    assert infos[-1]["isolation"].shape == (2,)


def test_scenario_code_is_the_same_in_the_single_env_and_the_vector_env():
    env = gym.make("Flexarm-v0", scenario="random")
    vec = FlexarmVectorEnv(num_envs=3, scenario="random")
    _, vec_info = vec.reset(seed=40)
    for i in range(3):
        _, info = env.reset(seed=40 + i)
        name = env.unwrapped.scenario.name
        assert vec.get_attr("scenario")[i].name == name
        assert info["scenario"] == vec_info["scenario"][i] == scenario_code(name)
    assert scenario_code("paper_case_1") != scenario_code("paper_case_2")


def test_gymnasium_vector_wrappers_run_on_the_native_vector_env():
    from gymnasium.wrappers import vector as wrappers

    envs = gym.make_vec("Flexarm-v0", num_envs=2, **KWARGS)
    stack = wrappers.DictInfoToList(
        wrappers.RecordEpisodeStatistics(
            wrappers.NormalizeReward(wrappers.NormalizeObservation(wrappers.ClipAction(envs)))
        )
    )
    _, infos = stack.reset(seed=1)
    assert isinstance(infos, list) and len(infos) == 2
    ended = 0
    for _ in range(60):
        _, _, terminated, truncated, infos = stack.step(np.full((2, 2), 2.0))  # clipped to 1
        ended += int(np.sum(terminated | truncated))
        assert all(isinstance(info["scenario"], int | np.integer) for info in infos)
    assert ended >= 2
    assert any("episode" in info for info in infos) or ended


# -- 3. rendering --------------------------------------------------------------------------------


def test_native_render_gives_each_envs_single_env_frame():
    vec = gym.make_vec("Flexarm-v0", num_envs=2, scenario="paper_case_3", render_mode="rgb_array")
    single = gym.make("Flexarm-v0", scenario="paper_case_3", render_mode="rgb_array")
    vec.reset(seed=5)
    for _ in range(30):
        vec.step(np.full((2, 2), 0.3))
    frames = vec.render()
    assert isinstance(frames, tuple) and len(frames) == 2
    assert vec.call("render")[1].shape == frames[1].shape
    for i in range(2):
        single.reset(seed=5 + i)
        for _ in range(30):
            single.step(np.full(2, 0.3))
        np.testing.assert_array_equal(frames[i], single.render())
    assert vec.metadata["render_fps"] == single.metadata["render_fps"]


def test_record_video_records_the_native_vector_env(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers.vector import RecordVideo

    envs = gym.make_vec("Flexarm-v0", num_envs=2, duration=0.03, render_mode="rgb_array")
    envs = RecordVideo(envs, str(tmp_path / "videos"), episode_trigger=lambda episode: episode == 0)
    envs.reset(seed=0)
    for _ in range(20):
        envs.step(np.zeros((2, 2)))
    envs.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0


# -- 4. specs serialize what the user passes ------------------------------------------------------


def _episode(env, seed=3, steps=25):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, *_ = env.step(np.array([0.4, -0.3]))
        out.append(np.append(obs, reward))
    return out


def test_specs_with_a_model_and_numpy_values_round_trip_to_the_same_env():
    model = FlexarmModel.from_beam(payload_mass=0.05, n_modes=3)
    env = gym.make(
        "Flexarm-v0", model=model, torque_limit=np.array([12.0, 8.0]),
        duration=np.float64(0.1), action_repeat=np.int64(2), scenario="paper_case_2",
    )  # fmt: skip
    text = env.spec.to_json()
    kwargs = json.loads(text)["kwargs"]
    assert kwargs["torque_limit"] == [12.0, 8.0] and kwargs["model"]["beam"]["n_modes"] == 3
    remade = gym.make(EnvSpec.from_json(text))
    assert remade.unwrapped.model == model
    np.testing.assert_array_equal(remade.unwrapped.torque_limit, [12.0, 8.0])
    for a, b in zip(_episode(env), _episode(remade), strict=True):
        np.testing.assert_array_equal(a, b)
    assert remade.spec.to_json() == text


def test_vector_specs_with_a_model_and_numpy_values_round_trip():
    model = FlexarmModel.from_beam(payload_mass=0.05)
    vec = gym.make_vec(
        "Flexarm-v0", num_envs=2, model=model, torque_limit=np.array([12.0, 8.0]), duration=0.1
    )
    remade = gym.make_vec(EnvSpec.from_json(vec.spec.to_json()))
    assert isinstance(remade, FlexarmVectorEnv) and remade.unwrapped.model == model
    for a, b in zip(vec.reset(seed=4), remade.reset(seed=4), strict=True):
        assert_same_tree(a, b, "reset")
    actions = np.full((2, 2), 0.4)
    for k in range(20):
        for a, b in zip(vec.step(actions), remade.step(actions), strict=True):
            assert_same_tree(a, b, f"step {k}")


def test_model_to_dict_rebuilds_the_mode_shapes():
    model = FlexarmModel.from_beam(payload_mass=0.1, exact_kinetic_energy=True)
    again = FlexarmModel.from_dict(json.loads(json.dumps(model.to_dict())))
    assert again == model
    s = np.linspace(0.0, model.l2, 7)
    np.testing.assert_array_equal(again.mode_shapes(s), model.mode_shapes(s))
    assert FlexarmModel.from_dict(FlexarmModel().to_dict()) == FlexarmModel()
    with pytest.raises(ValueError, match="l3"):
        FlexarmModel.from_dict({"l3": 1.0})


# -- 5. get_attr, set_attr, call ------------------------------------------------------------------


def test_get_attr_set_attr_and_call_as_the_sync_vector_env():
    native, sync = native_and_sync(3, AutoresetMode.NEXT_STEP, **KWARGS)
    native.reset(seed=2), sync.reset(seed=2)
    for name in ("sim_dt", "action_repeat", "duration", "np_random_seed"):
        assert native.get_attr(name) == sync.get_attr(name), name
    assert [s.name for s in native.get_attr("scenario")] == [
        s.name for s in sync.get_attr("scenario")
    ]
    np.testing.assert_array_equal(native.get_attr("torque_limit"), sync.get_attr("torque_limit"))
    # Fresh generators for every env, then the same draws in both.
    for env in (native, sync):
        env.set_attr("np_random", [np.random.default_rng(50 + i) for i in range(3)])
    for a, b in zip(native.reset(), sync.reset(), strict=True):
        assert_same_tree(a, b, "reset after set_attr")
    native.set_attr("max_episode_steps", 7)  # shared: one value
    assert native.get_attr("max_episode_steps") == (7,) * 3
    native.reset(seed=0)
    ends = [native.step(np.zeros((3, 2)))[3] for _ in range(7)]
    assert ends[-1].all() and not any(e.any() for e in ends[:-1])  # truncated at step 7
    with pytest.raises(ValueError, match="share"):
        native.set_attr("max_episode_steps", [7, 8, 7])
    with pytest.raises(ValueError, match="3 values"):
        native.set_attr("max_episode_steps", [7, 8])
    with pytest.raises(ValueError, match="max_episode_steps must be"):
        native.set_attr("max_episode_steps", 0)
    with pytest.raises(ValueError, match="fixed at construction"):
        native.set_attr("max_tracking_error", 0.5)  # a setting: it would change nothing
    with pytest.raises(ValueError, match="no attribute 'nope'"):
        native.get_attr("nope")
    with pytest.raises(ValueError, match="per-env method 'reset'"):
        native.call("reset")
    assert native.call("duration") == (0.1,) * 3


# -- 8. as strict as the single env, and a refused call changes nothing ---------------------------


def test_an_off_arm_scenario_distribution_is_refused_at_construction_by_both_envs():
    wide = ScenarioDistribution(link_lengths=(0.3, 0.75))
    with pytest.raises(ValueError) as single:
        gym.make("Flexarm-v0", scenario=wide)
    with pytest.raises(ValueError) as vector:
        gym.make_vec("Flexarm-v0", num_envs=2, scenario=wide)
    assert str(single.value) == str(vector.value) and "0.75" in str(vector.value)
    vec = FlexarmVectorEnv(num_envs=2)
    with pytest.raises(ValueError, match="0.75"):
        vec.reset(options={"scenario": wide})


@pytest.mark.parametrize(
    "actions",
    [
        np.array([["0.5", "0.5"]] * 2),
        [["0.5", "0.5"]] * 2,
        np.ones((2, 2), dtype=bool),
        [[True, 0.5], [0.1, 0.2]],
        np.full((2, 2), 0.5 + 0j),
    ],
    ids=["str-array", "str-list", "bool-array", "bool-in-list", "complex"],
)
def test_non_numeric_actions_are_refused_by_both_envs_and_change_nothing(actions):
    vec = FlexarmVectorEnv(num_envs=2)
    vec.reset(seed=0)
    q = vec._data.Q.copy()
    with pytest.raises(ValueError, match="actions must be real numbers"):
        vec.step(actions)
    np.testing.assert_array_equal(vec._data.Q, q)
    env = gym.make("Flexarm-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be"):
        env.step(np.asarray(actions)[0] if isinstance(actions, np.ndarray) else actions[0])


@pytest.mark.parametrize("options", [[], (), "scenario", 0])
def test_non_dict_reset_options_are_refused_by_both_envs(options):
    with pytest.raises(ValueError, match="options must be None or a dict"):
        FlexarmVectorEnv(num_envs=2).reset(options=options)
    with pytest.raises(ValueError, match="options must be None or a dict"):
        gym.make("Flexarm-v0").unwrapped.reset(options=options)


@pytest.mark.parametrize("seed", [[100, 200, -1], [100, 200, 1.5], [100, 200], [1, True, 2]])
def test_a_refused_seed_list_reseeds_no_env(seed):
    vec = FlexarmVectorEnv(num_envs=3)
    vec.reset(seed=0)
    states = [r.bit_generator.state for r in vec.np_random]
    seeds = vec.np_random_seed
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=seed)
    assert [r.bit_generator.state for r in vec.np_random] == states
    assert vec.np_random_seed == seeds


def test_numpy_integer_seeds_are_taken_by_both_envs_as_their_ints():
    env = gym.make("Flexarm-v0", scenario="random")
    obs_np, info_np = env.reset(seed=np.int64(5))
    obs, info = env.reset(seed=5)
    np.testing.assert_array_equal(obs_np, obs)
    assert info_np["scenario"] == info["scenario"] and env.unwrapped.np_random_seed == 5
    vec = FlexarmVectorEnv(num_envs=2, scenario="random")
    a, _ = vec.reset(seed=np.int64(5))
    b, _ = vec.reset(seed=[np.int32(5), np.uint8(6)])
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[0], obs)
    assert vec.np_random_seed == (5, 6)
    for bad in (-1, 1.0, True, "5"):
        with pytest.raises(ValueError, match="seed must be None or an int >= 0") as single:
            env.reset(seed=bad)
        with pytest.raises(ValueError, match="seed must be None or an int >= 0") as vector:
            vec.reset(seed=bad)
        assert str(single.value) == str(vector.value)


# -- 6. a missing optional dependency: one line, exit status 2 -----------------------------------

_PROGRAMS = [
    ("flexarm_gym.scripts.compare", ["--help"], "matplotlib", "flexarm-compare",
     "extras rl, plots and eval", "rl,plots,eval"),
    ("flexarm_gym.scripts.case_studies", ["--help"], "matplotlib", "flexarm-case-studies",
     "extras rl and plots", "rl,plots"),
    ("flexarm_gym.agents.experiments.train", ["--help"], "stable_baselines3", "flexarm-train",
     "extra rl", "rl"),
    ("flexarm_gym.scripts.record_dataset", ["--dataset-id", "x/y-v0"], "minari",
     "flexarm-dataset", "extra minari", "minari"),
]  # fmt: skip


def _run_without(module_name: str, code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter where importing ``module_name`` fails."""
    prelude = f"import sys\nsys.modules[{module_name!r}] = None\n"
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.mark.parametrize(("module", "argv", "missing", "program", "label", "extras"), _PROGRAMS)
def test_a_missing_extra_ends_a_program_in_one_line(module, argv, missing, program, label, extras):
    done = _run_without(
        missing,
        f"""
        import runpy
        sys.argv = [{program!r}, *{argv!r}]
        runpy.run_module({module!r}, run_name="__main__")
        """,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        f"{program} needs the {label} (module {missing!r} is missing): "
        f"pip install 'flexarm-gym[{extras}]'"
    ], done.stderr


def test_a_missing_extra_names_itself_for_the_sb3_adapter():
    done = _run_without(
        "stable_baselines3",
        """
        import flexarm_gym
        try:
            flexarm_gym.SB3VecEnvAdapter
        except ModuleNotFoundError as err:
            print(err)
        """,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == (
        "flexarm_gym.SB3VecEnvAdapter needs the extra rl (module 'stable_baselines3' is "
        "missing): pip install 'flexarm-gym[rl]'"
    )
    assert flexarm_gym.SB3VecEnvAdapter.__name__ == "SB3VecEnvAdapter"  # installed here


# -- 7. Minari metadata ---------------------------------------------------------------------------


def test_minari_datasets_carry_author_code_permalink_and_eval_env_spec(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("jax")  # minari's DataCollector needs it
    from flexarm_gym.agents.experiments import datasets
    from flexarm_gym.agents.experiments.outputs import git_state

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    dataset = datasets.record_fault_dataset(
        "flexarm/meta-test-v0", scenarios=[flexarm_gym.paper_case(1)], duration=0.05,
        author="A. Tester", author_email="tester@example.org",
    )  # fmt: skip
    meta = dataset.storage.metadata
    assert meta["author"] == {"A. Tester"} or meta["author"] == "A. Tester"
    assert meta["author_email"] in ({"tester@example.org"}, "tester@example.org")
    state = git_state()
    if state["commit"] is not None:  # a checkout: the commit that recorded it
        assert state["commit"] in meta["code_permalink"]
    assert meta["code_permalink"].startswith(f"flexarm-gym {flexarm_gym.__version__}")
    spec = EnvSpec.from_json(meta["eval_env_spec"])
    assert spec.id == "Flexarm-v0" and spec.kwargs["duration"] == 0.05
    assert [w.name for w in spec.additional_wrappers] == ["ResidualMonitor"]
    env = dataset.recover_environment(eval_env=True)
    episode = next(dataset.iterate_episodes())
    seed = int(next(iter(dataset.storage.get_episode_metadata([0])))["seed"])
    obs, _ = env.reset(seed=seed, options={"scenario": flexarm_gym.paper_case(1).to_json()})
    np.testing.assert_array_equal(obs, episode.observations[0])
