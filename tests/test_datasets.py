"""Minari datasets of labelled fault episodes: record, load back, compare to a direct rollout."""

from __future__ import annotations

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("jax")  # minari's DataCollector needs it (the minari extra brings it)

from helpers import load_script  # noqa: E402

from flexarm_gym import ScenarioDistribution, paper_case  # noqa: E402
from flexarm_gym.agents import PDController  # noqa: E402
from flexarm_gym.agents.experiments.datasets import (  # noqa: E402
    DIAGNOSIS_CODES,
    ISOLATION_CODES,
    dataset_scenarios,
    load_fault_dataset,
    native_info,
    record_fault_dataset,
)
from flexarm_gym.wrappers import ResidualMonitor  # noqa: E402

DURATION = 0.4
# Events inside the short episodes: a motor-2 loss, and a contact on the forearm tip.
EARLY = [
    {
        "name": "motor_2",
        "faults": [{"joint": 2, "start": 0.1, "kind": "effectiveness", "effectiveness": 0.1}],
    },
    {
        "name": "tip_contact",
        "contacts": [{"link": 2, "position": 0.7, "start": 0.1, "end": 0.3, "force": [1.0, 1.0]}],
    },
]


@pytest.fixture
def datasets_path(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def _direct_rollout(scenario, seed):
    env = ResidualMonitor(gym.make("Flexarm-v0", duration=DURATION))
    pd = PDController(env)
    obs, info = env.reset(seed=seed, options={"scenario": scenario})
    observations, actions, infos = [obs], [], [info]
    while True:
        action = pd.predict(obs)[0]
        obs, _, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(action)
        infos.append(info)
        if terminated or truncated:
            return np.array(observations), np.array(actions), infos


def test_record_and_load_two_labelled_episodes(datasets_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # minari: no author email given
        record_fault_dataset("flexarm/test-v0", scenarios=EARLY, duration=DURATION, seed=3)
    assert (datasets_path / "flexarm" / "test-v0").is_dir()
    dataset = load_fault_dataset("flexarm/test-v0")
    assert dataset.total_episodes == 2
    steps = round(DURATION / 0.002)
    assert dataset.total_steps == 2 * steps
    metadata = list(dataset.storage.get_episode_metadata([0, 1]))
    assert dataset.storage.metadata["flexarm_isolation_codes"] == list(ISOLATION_CODES)
    assert dataset.storage.metadata["flexarm_diagnosis_codes"] == list(DIAGNOSIS_CODES)

    for episode, meta, spec in zip(dataset.iterate_episodes(), metadata, EARLY, strict=True):
        scenario = json.loads(meta["options"]["scenario"])
        assert scenario["name"] == spec["name"]
        assert meta["seed"] == 3 + episode.id
        observations, actions, infos = _direct_rollout(meta["options"]["scenario"], meta["seed"])
        assert episode.observations.shape == (steps + 1, 12)
        assert episode.actions.shape == (steps, 2)
        np.testing.assert_array_equal(episode.observations, observations)
        np.testing.assert_array_equal(episode.actions, actions)
        assert episode.truncations[-1] and not episode.terminations.any()
        stored = episode.infos
        assert stored["isolation"].dtype == np.int64
        assert stored["residual"].shape == (steps + 1, 2)
        np.testing.assert_array_equal(stored["residual"], [i["residual"] for i in infos])
        np.testing.assert_array_equal(stored["fault_active"], [i["fault_active"] for i in infos])
        np.testing.assert_array_equal(
            stored["contact_active"], [i["contact_active"] for i in infos]
        )
        labels = [ISOLATION_CODES[c] for c in stored["isolation"]]
        assert labels == [i["isolation"] for i in infos]
        assert [DIAGNOSIS_CODES[c] for c in stored["diagnosis"]] == [i["diagnosis"] for i in infos]
        # Before the event (t < 0.1 s) nothing is detected: +inf and no label.
        before = stored["time"] < 0.1
        assert np.all(np.isinf(stored["first_detection_time"][before]))
        assert set(np.array(labels)[before]) == {"none"}
        detected_at = stored["first_detection_time"][-1]
        assert 0.1 <= detected_at < 0.11
        if spec["name"] == "motor_2":
            assert stored["fault_active"][-1].tolist() == [False, True]
            assert "joint_2" in labels and "motor_2" in {
                DIAGNOSIS_CODES[c] for c in stored["diagnosis"]
            }
            assert np.all(np.isnan(stored["contact_estimate"]["position"]))
        else:
            assert stored["contact_active"][:, 1].any()
            assert "joints_1_2" in labels
            located = stored["contact_estimate"]["position"]
            assert np.nanmax(located) == pytest.approx(0.7, abs=0.05)
            assert np.isnan(stored["contact_estimate"]["force"][0]).all()


def test_native_info_maps_none_and_nan():
    env = ResidualMonitor(gym.make("Flexarm-v0", scenario=paper_case(1), duration=0.01))
    _, info = env.reset(seed=0)
    native = native_info(info)
    assert native["first_detection_time"] == math.inf
    assert np.all(np.isinf(native["joint_detection_times"]))
    assert np.isnan(native["contact_estimate"]["position"])
    assert native["isolation"] == ISOLATION_CODES.index("none")
    for value in native.values():
        if isinstance(value, np.ndarray | np.generic):
            assert value.dtype != object
    # Detection times as the monitor may give them: None or NaN (none yet), +inf, a time.
    stepped = dict(info, first_detection_time=math.inf, joint_detection_times=[np.nan, 5.5])
    native = native_info(stepped)
    assert native["first_detection_time"] == math.inf
    assert native["joint_detection_times"].tolist() == [math.inf, 5.5]
    assert native_info(dict(info, first_detection_time=5.25))["first_detection_time"] == 5.25
    with pytest.raises(ValueError, match="ResidualMonitor"):
        native_info(gym.make("Flexarm-v0").reset(seed=0)[1])


def test_dataset_scenarios():
    assert [s.name for s in dataset_scenarios("paper", None, 0)] == [
        f"paper_case_{k}" for k in (1, 2, 3, 4)
    ]
    draws = dataset_scenarios("random", 3, 5)
    assert draws == ScenarioDistribution().sample_many(3, 5)
    with pytest.raises(ValueError, match="episodes"):
        dataset_scenarios("random", None, 0)
    with pytest.raises(ValueError, match="episodes"):
        dataset_scenarios(["paper_case_1"], 2, 0)
    with pytest.raises(ValueError, match="distribution"):
        dataset_scenarios(["random"], None, 0)
    with pytest.raises(ValueError, match="scenarios must be"):
        dataset_scenarios("nonsense", None, 0)


def test_record_refuses_an_existing_id_and_bad_policy(datasets_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        record_fault_dataset("flexarm/once-v0", scenarios=["paper_case_1"], duration=0.01)
        with pytest.raises(ValueError, match="exists already"):
            record_fault_dataset("flexarm/once-v0", scenarios=["paper_case_1"], duration=0.01)
    with pytest.raises(ValueError, match="policy must be"):
        record_fault_dataset("flexarm/other-v0", scenarios=["paper_case_1"], policy="nope")


def test_dataset_script_end_to_end(datasets_path, capsys):
    script = load_script("record_dataset")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        script.main(
            ["--dataset-id", "flexarm/script-v0", "--scenarios", "random", "--episodes", "2",
             "--duration", "0.02", "--seed", "1", "--author", "A. Tester",
             "--author-email", "tester@example.org"]
        )  # fmt: skip
    out = capsys.readouterr().out
    # Minari's metadata: who made it (from the command line), the code and the eval env.
    metadata = load_fault_dataset("flexarm/script-v0").storage.metadata
    assert metadata["author"] in ({"A. Tester"}, "A. Tester")
    assert metadata["author_email"] in ({"tester@example.org"}, "tester@example.org")
    assert metadata["code_permalink"].startswith("flexarm-gym ") and metadata["eval_env_spec"]
    assert "flexarm/script-v0" in out and "2 episodes" in out
    assert load_fault_dataset("flexarm/script-v0").total_episodes == 2
    manifest = json.loads((datasets_path / "flexarm" / "script-v0.manifest.json").read_text())
    # The dataset's folder and each file Minari wrote in it (an --overwrite deletes only them).
    folder = datasets_path / "flexarm" / "script-v0"
    inside = sorted(
        p.relative_to(folder.parent).as_posix() for p in folder.rglob("*") if p.is_file()
    )
    assert manifest["finished"] is True and manifest["files"] == ["script-v0", *inside]
    assert "script-v0/data/main_data.hdf5" in inside
    assert manifest["record"]["episodes"] == 2 and manifest["seeds"] == {"reset": 1}
    # An existing id is refused before anything, its manifest untouched; --overwrite records.
    argv = ["--dataset-id", "flexarm/script-v0", "--scenarios", "paper", "--duration", "0.02"]
    with pytest.raises(SystemExit):
        script.main(argv)
    assert json.loads((datasets_path / "flexarm" / "script-v0.manifest.json").read_text()) == (
        manifest
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        script.main([*argv, "--overwrite"])
    assert load_fault_dataset("flexarm/script-v0").total_episodes == 4


def test_record_with_a_shipped_policy_at_the_policy_rate(datasets_path):
    pytest.importorskip("stable_baselines3")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        dataset = record_fault_dataset(
            "flexarm/ppo-v0",
            scenarios=["paper_case_1"],
            policy="ppo_compensated_fault_aware_s0",
            duration=0.1,
        )
    (episode,) = dataset.iterate_episodes()
    assert episode.actions.shape == (5, 2)  # 0.1 s of 20 ms policy steps
    assert episode.observations.shape == (6, 14)  # the residual appended (fault-aware)
    wrappers = [w.name for w in dataset.spec.env_spec.additional_wrappers]
    assert wrappers == ["ResidualMonitor", "PDResidualAction"]
    assert dataset.storage.metadata["flexarm_policy"] == "ppo_compensated_fault_aware_s0"
    with pytest.raises(ValueError, match="monitor"):
        record_fault_dataset(
            "flexarm/ppo2-v0",
            scenarios=["paper_case_1"],
            policy="ppo_blind_s0",
            monitor={"gain": 5},
        )
