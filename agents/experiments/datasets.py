"""Labelled fault episodes as Minari datasets, for data-driven fault detection.

:func:`record_fault_dataset` runs a policy (the paper's PD, or a shipped learned policy) on
Flexarm-v0 with the :class:`flexarm_gym.wrappers.ResidualMonitor` attached, over the paper's
cases or random fault and contact scenarios, through ``minari.DataCollector``, and writes a
Minari dataset; :func:`load_fault_dataset` loads it back. Needs the ``minari`` extra
(``pip install "flexarm-gym[minari]"``; Minari's collector needs jax).

What a dataset holds, per episode (Minari's layout: ``observations`` and ``infos`` have one
entry more than ``actions``, ``rewards``, ``terminations`` and ``truncations``, the reset's):

* ``observations``, ``actions``, ``rewards``, ``terminations``, ``truncations``: those of the
  env the policy acts on (Flexarm-v0 at 2 ms for the PD; the two-rate
  :class:`~flexarm_gym.agents.PDResidualAction` at 20 ms for a learned policy, whose action
  is the normalized correction).
* ``infos``: the monitor's and the env's info mapped to native dtypes (the raw info holds
  None, dicts and strings, which HDF5 cannot store) by :class:`FaultLabelStepData`:

  - ground truth: ``fault_active`` and ``contact_active`` (2,) bool (per joint, per link),
    ``tau_ext`` (2+n,) and ``u_delivered`` (2,);
  - the monitor: ``residual`` (2,), ``residual_full`` (2+n,), ``residual_peak`` (2,),
    ``threshold`` (2,) (inf while blanking), ``detected`` bool, ``residual_exceeds`` (2,)
    bool, ``isolation`` and ``diagnosis`` as int64 codes (indices into
    :data:`ISOLATION_CODES` and :data:`DIAGNOSIS_CODES`), ``first_detection_time`` float and
    ``joint_detection_times`` (2,) (s, +inf until a detection), ``contact_estimate`` as
    ``{"position": float, "force": (2,)}`` (NaN unless the diagnosis is a forearm contact);
  - the plant: ``time``, ``q``, ``qd``, ``theta_c``, ``theta_c_ref``, ``y_tip``,
    ``u_commanded``, ``reward_tracking``, ``reward_effort``.

* episode metadata: ``seed`` and ``options/scenario``, the scenario's JSON (each episode is
  reset with ``options={"scenario": scenario.to_json()}``), so ``env.reset(seed=...,
  options=...)`` on the recovered env replays it.
* dataset metadata: Minari's ``author``, ``code_permalink`` (the recording checkout's git
  commit) and ``eval_env_spec``; ``flexarm_isolation_codes`` and ``flexarm_diagnosis_codes``
  (the label tables), ``flexarm_policy``; the env spec is the recorded stack (Flexarm-v0 with the
  monitor, and PDResidualAction for a learned policy), so ``dataset.recover_environment()``
  makes it again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

try:
    import minari
    from minari import StepDataCallback
except ImportError as exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        "flexarm_gym.agents.experiments.datasets needs the minari extra: "
        "pip install 'flexarm-gym[minari]'"
    ) from exc

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.experiments.outputs import git_state
from flexarm_gym.agents.experiments.rollout import run_episode
from flexarm_gym.agents.pd import PDController
from flexarm_gym.envs.flexarm_env import _resolve_scenario
from flexarm_gym.monitor import residual as _labels
from flexarm_gym.scenario import PAPER_CASES, Scenario, ScenarioDistribution
from flexarm_gym.wrappers import ResidualMonitor

if TYPE_CHECKING:
    from flexarm_gym.fdi.data import LabelledData

__all__ = [
    "DEFAULT_AUTHOR",
    "DIAGNOSIS_CODES",
    "ISOLATION_CODES",
    "FaultLabelStepData",
    "code_permalink",
    "dataset_scenarios",
    "labelled_data_dataset",
    "load_fault_dataset",
    "native_info",
    "record_fault_dataset",
]

#: Isolation labels by code: code = exceeds_1 + 2 exceeds_2 (the paper's rule); the codes
#: are :data:`flexarm_gym.monitor.residual.ISOLATION_CODES`, as in the vector env's infos.
ISOLATION_CODES: tuple[str, ...] = tuple(_labels.ISOLATION_CODES)
#: Diagnosis labels (complete residual) by code:
#: :data:`flexarm_gym.monitor.residual.DIAGNOSIS_BY_CODE`.
DIAGNOSIS_CODES: tuple[str, ...] = _labels.DIAGNOSIS_BY_CODE

_FLOAT_KEYS = (
    "time", "q", "qd", "theta_c", "theta_c_ref", "y_tip", "u_commanded", "u_delivered",
    "tau_ext", "reward_tracking", "reward_effort", "residual", "residual_full",
    "residual_peak", "threshold", "residual_uncertainty",
)  # fmt: skip
_BOOL_KEYS = ("fault_active", "contact_active", "detected", "residual_exceeds")


def _detection_time(value: Any) -> float:
    """A detection time as a float: +inf until a detection (None and NaN mean none yet)."""
    if value is None:
        return math.inf
    value = float(value)
    return math.inf if math.isnan(value) else value


def native_info(info: dict[str, Any]) -> dict[str, Any]:
    """The monitor's info with native dtypes only (see the module docstring for the keys).

    Args:
        info: The info of a Flexarm env wrapped by a ResidualMonitor (reset or step).

    Returns:
        A dict of float64 and bool arrays, int64 label codes and a nested
        ``contact_estimate`` dict, the same keys and shapes at every call.

    Raises:
        ValueError: If the info lacks a monitor key (the env is not monitored), naming it.
    """
    missing = [
        key
        for key in (*_FLOAT_KEYS, *_BOOL_KEYS, "isolation", "diagnosis", "contact_estimate")
        if key not in info
    ]
    if missing:
        raise ValueError(f"info lacks {missing}: record a Flexarm env wrapped by a ResidualMonitor")
    out: dict[str, Any] = {key: np.asarray(info[key], dtype=np.float64) for key in _FLOAT_KEYS}
    out.update({key: np.asarray(info[key], dtype=np.bool_) for key in _BOOL_KEYS})
    out["isolation"] = np.int64(_labels.ISOLATION_CODES[str(info["isolation"])])
    out["diagnosis"] = np.int64(_labels.DIAGNOSIS_CODES[str(info["diagnosis"])])
    out["first_detection_time"] = np.float64(_detection_time(info.get("first_detection_time")))
    out["joint_detection_times"] = np.array(
        [_detection_time(t) for t in info["joint_detection_times"]], dtype=np.float64
    )
    estimate = info["contact_estimate"]
    out["contact_estimate"] = {
        "position": np.float64(math.nan if estimate is None else estimate["position"]),
        "force": np.full(2, math.nan)
        if estimate is None
        else np.asarray(estimate["force"], dtype=np.float64)[:2].copy(),
    }
    return out


class FaultLabelStepData(StepDataCallback):
    """Minari step data whose info is :func:`native_info` of the monitor's info.

    Pass the class to ``minari.DataCollector(env, step_data_callback=FaultLabelStepData,
    record_infos=True)`` to record any monitored Flexarm env.
    """

    def __call__(self, env: gym.Env, **kwargs: Any) -> dict[str, Any]:
        """The default step data, with the info mapped by :func:`native_info`."""
        step_data = super().__call__(env, **kwargs)
        step_data["info"] = native_info(step_data["info"])
        return step_data


def dataset_scenarios(
    scenarios: str | Sequence[Any] | ScenarioDistribution, episodes: int | None, seed: int
) -> list[Scenario]:
    """The scenarios of the episodes to record, one per episode.

    Args:
        scenarios: ``"paper"`` (the paper's four cases), ``"random"`` or a
            ScenarioDistribution (``episodes`` seeded draws, ``sample_many(episodes, seed)``),
            or a list of scenario specs (anything Flexarm-v0 takes but a distribution).
        episodes: Number of episodes for a distribution; for a list, None or its length.
        seed: Seed of the draws.

    Raises:
        ValueError: For an unknown name, a missing or bad episode count, or a distribution
            inside a list.
    """
    if isinstance(scenarios, str) and scenarios == "paper":
        scenarios = list(PAPER_CASES)
    if isinstance(scenarios, str) and scenarios == "random":
        scenarios = ScenarioDistribution()
    if isinstance(scenarios, ScenarioDistribution):
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(
                f"episodes must be a positive integer for a distribution, got {episodes!r}"
            )
        return scenarios.sample_many(episodes, seed)
    if isinstance(scenarios, str) or not isinstance(scenarios, Sequence) or not scenarios:
        raise ValueError(
            "scenarios must be 'paper', 'random', a ScenarioDistribution or a non-empty list "
            f"of scenario specs, got {scenarios!r}"
        )
    resolved = [_resolve_scenario(spec, "record_fault_dataset") for spec in scenarios]
    for spec, scenario in zip(scenarios, resolved, strict=True):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"a scenario list holds fixed scenarios, got a distribution: {spec!r}")
    if episodes is not None and episodes != len(resolved):
        raise ValueError(f"episodes={episodes!r} for a list of {len(resolved)} scenarios")
    return resolved


def _policy_env(policy: str, env_kwargs: dict[str, Any], monitor: dict[str, Any]):
    """The env stack and the policy (with ``predict``) for ``"pd"`` or a shipped policy's name."""
    if policy == "pd":
        env = ResidualMonitor(gym.make("Flexarm-v0", **env_kwargs), **monitor)
        return env, PDController(env)
    from flexarm_gym.agents.learned import POLICY_DIR, load_policy, make_policy_env

    names = sorted(p.name for p in POLICY_DIR.iterdir() if (p / "config.json").is_file())
    if policy not in names:
        raise ValueError(f"policy must be 'pd' or a shipped policy {names}, got {policy!r}")
    if monitor:
        raise ValueError(
            "a shipped policy runs with the monitor it was trained with: no monitor args"
        )
    model, config = load_policy(POLICY_DIR / policy)
    env = make_policy_env(
        config["flavour"],
        inner_steps=int(config["inner_steps"]),
        correction_limit=tuple(config["correction_limit"]),
        **env_kwargs,
    )
    return env, model


#: The ``author`` of a dataset :func:`record_fault_dataset` writes, unless told otherwise.
DEFAULT_AUTHOR = "flexarm-gym contributors"


def code_permalink() -> str:
    """What identifies the code that records a dataset (Minari's ``code_permalink``).

    ``flexarm-gym <version> @ <git commit>`` in a git checkout (``+ local changes`` when its
    tracked files differ from the commit, :func:`flexarm_gym.agents.experiments.outputs.git_state`),
    else ``flexarm-gym <version>`` (an installed release).

    Returns:
        The string.
    """
    from flexarm_gym import __version__

    state = git_state()
    if state["commit"] is None:
        return f"flexarm-gym {__version__}"
    dirty = " + local changes" if state["dirty"] else ""
    return f"flexarm-gym {__version__} @ {state['commit']}{dirty}"


def record_fault_dataset(
    dataset_id: str,
    scenarios: str | Sequence[Any] | ScenarioDistribution = "paper",
    episodes: int | None = None,
    policy: str = "pd",
    seed: int = 0,
    duration: float = 30.0,
    monitor: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    description: str | None = None,
    author: str = DEFAULT_AUTHOR,
    author_email: str | None = None,
):
    """Record labelled fault episodes (monitor on) as a Minari dataset.

    The datasets folder is Minari's: ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``.

    Args:
        dataset_id: Minari id, ``(namespace/)name-v<version>``, e.g.
            ``"flexarm/paper-cases-pd-v0"``; it must not exist yet.
        scenarios: See :func:`dataset_scenarios`.
        episodes: See :func:`dataset_scenarios`.
        policy: ``"pd"`` (the paper's PD at the 2 ms control period) or the name of a shipped
            policy (``"ppo_compensated_s0"``, ...: the two-rate loop at 20 ms; needs ``rl``).
        seed: Seed of the random draws and of episode i's reset (``seed + i``).
        duration: Episode length (s).
        monitor: ResidualMonitor arguments (PD only; default the paper's Kr = 100, 0.01 N m).
        env_kwargs: Further Flexarm-v0 arguments (``sim_dt``, ``sensor_noise``, ...).
        description: Dataset description (default: says what was recorded).
        author: The dataset's author (Minari's ``author`` metadata).
        author_email: The author's email, if any.

    The dataset's metadata also holds ``code_permalink`` (:func:`code_permalink`: the git
    commit of the checkout that recorded it) and ``eval_env_spec``, the spec of the recorded
    stack (``dataset.recover_environment(eval_env=True)`` makes it).

    Returns:
        The written ``minari.MinariDataset``.

    Raises:
        ValueError: For bad scenarios, policy or arguments, or an existing dataset id,
            before anything is recorded.
    """
    env_kwargs = dict(env_kwargs or {})
    for key in ("scenario", "duration"):
        if key in env_kwargs:
            raise ValueError(f"env_kwargs must not set {key!r}: it is an argument of its own")
    env_kwargs["duration"] = duration
    episode_scenarios = dataset_scenarios(scenarios, episodes, seed)
    if dataset_id in minari.list_local_datasets():
        raise ValueError(f"Minari dataset {dataset_id!r} exists already (minari.delete_dataset)")
    env, agent = _policy_env(policy, env_kwargs, dict(monitor or {}))
    collector = minari.DataCollector(env, step_data_callback=FaultLabelStepData, record_infos=True)
    try:
        for i, scenario in enumerate(episode_scenarios):
            # deterministic: the PD is, and a shipped policy acts as in the comparison
            run_episode(collector, agent, seed=seed + i, options={"scenario": scenario.to_json()})
        names = sorted({s.name for s in episode_scenarios})
        dataset = collector.create_dataset(
            dataset_id=dataset_id,
            eval_env=env.spec,
            algorithm_name=f"flexarm_gym {policy}",
            author=author,
            author_email=author_email,
            code_permalink=code_permalink(),
            description=description
            or (
                f"Flexarm-v0 with the residual monitor, policy {policy}, {len(episode_scenarios)} "
                f"episodes of {duration} s over scenarios {names[:8]}; infos hold the ground "
                "truth and the monitor's labels (flexarm_gym.agents.experiments.datasets)."
            ),
        )
    finally:
        collector.close()
    dataset.storage.update_metadata(
        {
            "flexarm_isolation_codes": list(ISOLATION_CODES),
            "flexarm_diagnosis_codes": list(DIAGNOSIS_CODES),
            "flexarm_policy": policy,
        }
    )
    return dataset


def load_fault_dataset(dataset_id: str):
    """Load a dataset written by :func:`record_fault_dataset` (``minari.load_dataset``).

    Each episode's ``infos["isolation"]`` and ``infos["diagnosis"]`` index
    :data:`ISOLATION_CODES` and :data:`DIAGNOSIS_CODES`; ``dataset.episode_indices`` and
    ``dataset.storage.get_episode_metadata`` give each episode's seed and scenario JSON.
    """
    return minari.load_dataset(dataset_id)


def labelled_data_dataset(
    data: LabelledData,
    dataset_id: str,
    description: str | None = None,
    author: str = DEFAULT_AUTHOR,
):
    """A benchmark split (:class:`flexarm_gym.fdi.data.LabelledData`) as a Minari dataset.

    The split's episodes as they are (no episode is run again), one Minari step per control
    step: the observation is the reading at the step's end (theta_c1, theta_c2, y_tip; the
    reset reading first), the action the commanded torque (N m), the reward 0. The infos
    (one entry per observation) hold every sensor sample of the step (``samples``, (K, 3),
    the reset reading repeated at the reset), the motor-rate readings likewise
    (``rate_samples``, (K, 2), where the split has them), the time (s), the ground truth of the
    benchmark's labels (``labels_active``, (len(LABELS),) bool, the step's ``active`` row;
    ``label``, the first event's code while it holds: what the protocol scores) and, where
    the setting measures it, ``q`` and ``qd`` at the step's end. The labels are the sensor
    faults' too, which the env's recorder (:func:`record_fault_dataset`) has not. An episode
    that terminated ends terminated, the others truncated. The dataset's metadata holds
    ``flexarm_labels`` (:data:`flexarm_gym.fdi.labels.LABELS`, the codes' names), each
    episode's seed, onset and scenario JSON (``flexarm_seeds``, ``flexarm_onsets``,
    ``flexarm_scenarios``), and the split's ``meta`` as JSON (``flexarm_split_meta``).

    Args:
        data: The split.
        dataset_id: Minari id, ``(namespace/)name-v<version>``; it must not exist yet in
            Minari's folder (``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``).
        description: The dataset's description (default: says what it is).
        author: Minari's ``author`` metadata.

    Returns:
        The written ``minari.MinariDataset``.

    Raises:
        ValueError: If the id exists already (before anything is written).
    """
    import json

    from minari.data_collector import EpisodeBuffer

    from flexarm_gym.fdi import labels as L

    if dataset_id in minari.list_local_datasets():
        raise ValueError(f"Minari dataset {dataset_id!r} exists already (minari.delete_dataset)")
    k = data.samples_per_step
    labels = data.labels
    buffers = []
    for e in range(data.n_episodes):
        n = int(data.length[e])
        samples = data.outputs[e, : n * k + 1]
        steps = samples[1:].reshape(n, k, 3)
        infos = {
            "samples": np.concatenate([np.repeat(samples[:1][None], k, axis=1), steps]),
            "time": np.concatenate([[0.0], data.t[e, :n]]),
            "labels_active": np.concatenate(
                [np.zeros((1, len(L.LABELS)), dtype=bool), data.active[e, :n]]
            ),
            "label": np.concatenate([[0], labels[e, :n]]).astype(np.int64),
        }
        if data.rates is not None:
            rates = data.rates[e, : n * k + 1]
            infos["rate_samples"] = np.concatenate(
                [np.repeat(rates[:1][None], k, axis=1), rates[1:].reshape(n, k, 2)]
            )
        if data.q is not None:
            infos["q"] = data.q[e, : n * k + 1 : k]
            infos["qd"] = data.qd[e, : n * k + 1 : k]
        ended = np.zeros(n, dtype=bool)
        ended[-1] = True
        terminated = n < data.n_steps
        buffers.append(
            EpisodeBuffer(
                id=e,
                seed=int(data.seed[e]),
                observations=samples[::k].astype(np.float64),
                actions=data.u[e, :n].astype(np.float64),
                rewards=np.zeros(n),
                terminations=ended if terminated else np.zeros(n, dtype=bool),
                truncations=np.zeros(n, dtype=bool) if terminated else ended,
                infos=infos,
            )
        )
    dataset = minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        observation_space=gym.spaces.Box(-np.inf, np.inf, (3,), np.float64),
        action_space=gym.spaces.Box(-np.inf, np.inf, (2,), np.float64),
        algorithm_name="flexarm_gym fdi benchmark split (the paper's PD)",
        author=author,
        code_permalink=code_permalink(),
        description=description
        or (
            f"The FDI benchmark's {data.meta.get('split', '?')} split: {data.n_episodes} "
            "episodes of Flexarm-v0 readings and commands with per-step ground-truth labels "
            "(flexarm_gym.agents.experiments.datasets.labelled_data_dataset)."
        ),
    )
    dataset.storage.update_metadata(
        {
            "flexarm_labels": list(L.LABELS),
            "flexarm_seeds": [int(x) for x in data.seed],
            "flexarm_onsets": [float(x) for x in data.onset],
            "flexarm_scenarios": [str(x) for x in data.scenario],
            "flexarm_split_meta": json.dumps(data.meta, default=str),
        }
    )
    return dataset
