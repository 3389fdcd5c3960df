"""The fault-aware comparison of policies over a suite of fault and contact scenarios.

Policies:

* ``pd``: the paper's PD (:class:`flexarm_gym.agents.PDController`) acting every control period
  (2 ms) on ``ResidualMonitor(Flexarm-v0)``;
* ``comp_pd``: the PD minus the monitor's residual
  (:class:`flexarm_gym.agents.ResidualCompensatingPD`) on
  ``ResidualMonitor(Flexarm-v0, observation="residual")``, every control period;
* every learned policy (the shipped ones and those of other folders, see
  :func:`available_policies`), named by its ``config.json`` ``name``: the SB3 model acts
  deterministically every policy step (``inner_steps`` control periods, 20 ms by default) on
  :func:`flexarm_gym.agents.learned.make_policy_env` of its flavour, the PD below it every
  control period.

Methods and runs (:func:`available_methods`): a *method* is what the comparison ranks (``pd``,
``comp_pd``, ``ppo_fault_aware``, ...); each has one or more *runs*, its training seeds, each a
policy folder whose ``config.json`` names the method under ``"method"`` (default: its
``name``). The baselines are deterministic and have one run each. Rows name both the method
(``policy``) and the run (``run``).

Held-out suite (:func:`build_suite`): ``paper_case_1`` .. ``paper_case_4``, ``fault_free`` (the
paper's trajectory with no event) and ``n_random`` scenarios of
``ScenarioDistribution.for_duration(duration).sample_many(n_random, seed)``, renamed
``random_000``, ... Every episode starts from ``reset(seed=0)`` and runs until truncated
(the duration) or terminated, through :func:`flexarm_gym.agents.experiments.rollout.run_episode`.

Why the random scenarios are held out from training, by construction: training
(:mod:`flexarm_gym.agents.experiments.train`) draws every episode's scenario from the env's
generator, seeded by gymnasium's ``reset(seed=s)`` with an int ``s`` (the run's seed + the env's
rank, and seed + 10,000 for its evaluation env), that is from ``PCG64(SeedSequence(s))``: a root
sequence, no spawn key, and ``s < 2**32`` (train refuses seeds above
:data:`MAX_TRAINING_SEED`).
The suite's scenario ``i`` is drawn from ``SeedSequence(seed).spawn(n)[i]``, a child
sequence with spawn key ``(i,)``. numpy feeds a sequence's entropy words, padded to four,
then its spawn key into its seeding hash; an int entropy below ``2**128`` with no spawn key
gives at most four words, a child at least five, so no training generator is seeded from the
input of a suite generator, whatever the seeds on either side (the streams could meet only
through a collision of that 128-bit hash). ``tests/test_protocol.py`` checks the generators'
states and the scenarios drawn through the training envs themselves.

Metrics (one row per policy x scenario) are accumulated at *every control period* for every
policy by the core's :class:`flexarm_gym.envs.episode_metrics.EpisodeMetrics`, so all rows are
sampled alike: on one env (:func:`compare_episode`) through the :class:`ComparisonMetrics`
wrapper, fed from the monitor's info (for a learned policy it sits between its
:class:`flexarm_gym.agents.PDResidualAction` and the monitor); batched
(:func:`compare_chunk`, what :func:`run_comparison` runs) by the vector env itself
(``metrics=True``), inside its two-rate ``inner_pd`` loop too. The two give the same rows.
With e = theta_c,ref - theta_c (rad) and u the commanded torque (N m):

* ``rmse``: sqrt(mean_t(e1^2 + e2^2)) over the episode; ``rmse_post_onset``: the same over
  t >= the first fault or contact onset (None for a fault-free scenario);
  ``max_error``: max_t max_i |e_i|;
* ``rms_torque``: sqrt(mean_t(u1^2 + u2^2)); ``saturation_fraction``: fraction of control
  periods with some |u_i| >= 0.999 torque_limit_i;
* ``detection_time``: the monitor's ``first_detection_time`` (sensor resolution, s), None
  without a detection (the monitor's None, NaN or +inf); ``detection_delay`` = detection_time
  - onset (None if either is None); ``false_alarm``: detected before the first onset (any
  detection, for a fault-free scenario);
* ``isolation_correct`` (isolation rule, see below), ``isolation_detail``;
* ``terminated``, ``n_steps`` (control periods run), ``end_time`` (s), ``wall_time`` (s).

Isolation rule. At every control period the ground truth (the env's ``fault_active`` per joint
and ``contact_active`` per link) gives the joints whose residual the paper's rule expects above
threshold (:func:`expected_isolation_label`): a motor-j fault raises r_j, a contact on link 1
raises r_1, a contact on link 2 raises r_1 and r_2; their union maps to the expected label
({1} -> ``joint_1``, {2} -> ``joint_2``, {1, 2} -> ``joints_1_2``). The control periods are
grouped by expected label (one group per combination of simultaneously active events); in
each group the most frequent non-``"none"`` label of the monitor's ``isolation`` is the
observed one (``isolation_detail[expected] = observed``, None if the group saw only
``"none"``). The isolation is correct when every group with an observed label matches its
expected one; it is None for a fault-free scenario and when the monitor never raised a label
while an event was active (a missed detection, which the detection rate counts).

:func:`comparison_jobs` describes the episodes of a run (picklable :class:`ComparisonJob`),
:func:`run_comparison` runs them in fixed chunks of one run's scenarios
(:class:`ComparisonChunk`, :func:`comparison_units`; in a process pool with ``workers`` > 1,
or on Ray) and :func:`policy_summary` aggregates the rows of one policy.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.experiments.protocol import RECOVERY_PREFIX
from flexarm_gym.agents.experiments.rollout import (
    Policy,
    TraceRecorder,
    run_episode,
    run_jobs,
    run_vector_episodes,
)
from flexarm_gym.agents.learned import (
    RowPolicy,
    load_config,
    load_policy,
    make_policy_env,
    make_policy_vector_env,
    shipped_policies,
)
from flexarm_gym.agents.pd import PDController, ResidualCompensatingPD
from flexarm_gym.agents.residual_policy import SHIELD_VARIANTS, ShieldSettings
from flexarm_gym.envs.episode_metrics import (
    EpisodeMetrics,
    detection_time,
    expected_isolation_label,
)
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.monitor.residual import ISOLATION_CODES
from flexarm_gym.scenario import ActuatorFault, Scenario, ScenarioDistribution, paper_case
from flexarm_gym.wrappers.residual_monitor import ResidualMonitor

__all__ = [
    "BASELINES",
    "CHUNK_SIZE",
    "MAX_TRAINING_SEED",
    "ROW_KEYS",
    "SERIES_KEYS",
    "ComparisonChunk",
    "ComparisonJob",
    "ComparisonMetrics",
    "HandbackPolicy",
    "PolicyRun",
    "available_methods",
    "available_policies",
    "build_suite",
    "closed_loop",
    "closed_loop_batch",
    "compare_chunk",
    "compare_episode",
    "detection_time",
    "comparison_jobs",
    "expected_isolation_label",
    "handback_jobs",
    "handback_rows",
    "init_worker",
    "method_definition",
    "policy_summary",
    "recovery_scenarios",
    "run_comparison",
    "shielded_methods",
    "split_method",
]

#: The two baselines, which need no policy folder.
BASELINES = ("pd", "comp_pd")

#: Seed of every episode's reset.
RESET_SEED = 0

#: Scenarios of one run per batched job (:class:`ComparisonChunk`): a fixed number, so the
#: jobs, and every number, do not depend on the workers or the backend.
CHUNK_SIZE = 32

#: Largest seed a training run takes (its envs' seeds stay below 2**32; see the module's
#: docstring on why the held-out suite's draws are disjoint from training's).
MAX_TRAINING_SEED = 2**31 - 1

#: The info entries of the time series (one row per control period, the reset's first).
SERIES_KEYS = ("time", "theta_c", "theta_c_ref", "u_commanded", "u_delivered", "residual")

#: Keys of every row, in order.
ROW_KEYS = (
    "policy",
    "run",
    "scenario",
    "onset_time",
    "rmse",
    "rmse_post_onset",
    "max_error",
    "rms_torque",
    "saturation_fraction",
    "detection_time",
    "detection_delay",
    "false_alarm",
    "isolation_correct",
    "isolation_detail",
    "terminated",
    "n_steps",
    "end_time",
    "wall_time",
)


# --------------------------------------------------------------------------------------------
# Suite and policies
# --------------------------------------------------------------------------------------------


#: The recovery scenarios (:func:`recovery_scenarios`): (joint, kind, onset, end) in seconds
#: of a 30 s episode, scaled to the episode's duration. A motor stuck (at the torque it
#: delivered at onset) or lost for seconds lets its joint drift by several radians under
#: any controller; then the motor recovers, and the controller must bring the joint back
#: from an error larger than any training episode reached (training ends at 2 rad).
RECOVERY_EVENTS = (
    (2, "stuck", 6.0, 10.0),
    (2, "stuck", 14.0, 21.0),
    (2, "stuck", 19.5, 26.6),
    (1, "stuck", 10.0, 14.0),
    (2, "total_loss", 8.0, 11.0),
    (1, "total_loss", 16.0, 20.0),
)


def recovery_scenarios(duration: float) -> list[Scenario]:
    """The recovery group: a stuck or lost motor that recovers after a large error.

    Named ``recovery_<kind><joint>_<onset>s_<length>s`` (at the 30 s timing); the times of
    :data:`RECOVERY_EVENTS` scaled by ``duration`` / 30 s, so each recovers inside the episode.
    """
    scale = float(duration) / 30.0
    out = []
    for joint, kind, start, end in RECOVERY_EVENTS:
        label = "stuck" if kind == "stuck" else "lost"
        name = f"{RECOVERY_PREFIX}{label}{joint}_{start:g}s_{end - start:.2g}s"
        fault = ActuatorFault(joint=joint, start=start * scale, kind=kind, end=end * scale)
        out.append(Scenario(name=name, faults=(fault,)))
    return out


def build_suite(
    n_random: int, seed: int, duration: float, recovery: bool = False
) -> list[Scenario]:
    """The comparison suite: the paper's cases, a fault-free run and seeded random scenarios.

    Args:
        n_random: Number of random scenarios, >= 0.
        seed: Seed of ``ScenarioDistribution.sample_many``.
        duration: Episode length (s); random onsets are drawn up to 0.8 of it.
        recovery: Append the recovery group (:func:`recovery_scenarios`); the protocol scores
            it in a group of its own and leaves it out of every other group.

    Returns:
        ``paper_case_1`` .. ``paper_case_4``, ``fault_free`` and ``random_000`` ..
        (zero-padded to at least three digits), then the ``recovery_...`` ones, in that order.
    """
    suite = [paper_case(k) for k in (1, 2, 3, 4)]
    suite.append(Scenario(name="fault_free"))
    randoms = ScenarioDistribution.for_duration(duration).sample_many(n_random, seed)
    width = max(3, len(str(max(n_random - 1, 0))))
    suite += [dataclasses.replace(s, name=f"random_{i:0{width}d}") for i, s in enumerate(randoms)]
    if recovery:
        suite += recovery_scenarios(duration)
    return suite


def available_policies(policy_dirs: Sequence[str | Path] = ()) -> dict[str, str | None]:
    """Every policy the comparison can run: name -> policy folder (None for the baselines).

    Args:
        policy_dirs: Learned-policy folders beyond the shipped ones.

    Returns:
        ``pd``, ``comp_pd``, then the shipped and the extra learned policies, each under its
        ``config.json`` name.

    Raises:
        ValueError: If a folder is not a valid policy folder or two policies share a name.
    """
    out: dict[str, str | None] = {name: None for name in BASELINES}
    for folder in [*shipped_policies(), *(Path(p) for p in policy_dirs)]:
        name = str(load_config(folder)["name"])
        folder = str(Path(folder).resolve())
        if name in out and out[name] != folder:
            raise ValueError(f"two policies are named {name!r}: {out[name]} and {folder}")
        out[name] = folder
    return out


class PolicyRun(NamedTuple):
    """One run (training seed) of a method.

    Attributes:
        name: The run's name (its ``config.json`` ``name``; the method's for a baseline).
        folder: Its policy folder (None for a baseline).
        seed: Its training seed (None for a baseline or an unrecorded one).
    """

    name: str
    folder: str | None
    seed: int | None = None


def available_methods(policy_dirs: Sequence[str | Path] = ()) -> dict[str, list[PolicyRun]]:
    """Every method the comparison can run, with its runs: method -> runs.

    A learned policy folder belongs to the method its ``config.json`` names under
    ``"method"`` (default: its ``name``); the runs of a method are sorted by name.

    Args:
        policy_dirs: Learned-policy folders beyond the shipped ones.

    Returns:
        ``pd`` and ``comp_pd`` (one run each, no folder), then the learned methods.

    Raises:
        ValueError: If a folder is not a valid policy folder, two runs share a name or a
            run's name is that of another method.
    """
    methods: dict[str, list[PolicyRun]] = {name: [PolicyRun(name, None)] for name in BASELINES}
    runs: dict[str, str] = {}
    for name, folder in available_policies(policy_dirs).items():
        if folder is None:
            continue
        config = load_config(folder)
        method = str(config.get("method", name))
        if method in BASELINES:
            raise ValueError(f"{folder}: a learned run cannot belong to the baseline {method!r}")
        seed = config.get("training", {}).get("seed")
        runs[name] = method
        methods.setdefault(method, []).append(
            PolicyRun(name, folder, None if seed is None else int(seed))
        )
    clash = sorted(n for n, m in runs.items() if n in methods and m != n)
    if clash:
        raise ValueError(f"runs {clash} are named like a method they do not belong to")
    return {m: sorted(r, key=lambda run: run.name) for m, r in methods.items()}


def split_method(name: str) -> tuple[str, ShieldSettings | None]:
    """A method's name as (the learned method, its shield): ``"m+shield"`` -> ("m", settings).

    A name without ``+`` has no shield; after ``+`` comes one of
    :data:`flexarm_gym.agents.residual_policy.SHIELD_VARIANTS` (``shield``, ``shield_error``,
    ``shield_ident``, ``shield_rate``, ``shield_arm``): the same runs, their correction
    supervised. The job keys hash the variant's settings, not only its name
    (:func:`method_definition`): change what a variant means and ``--resume`` runs it again.

    Raises:
        ValueError: If the variant is unknown, or a baseline is given a shield.
    """
    base, plus, variant = str(name).partition("+")
    if not plus:
        return base, None
    if variant not in SHIELD_VARIANTS:
        raise ValueError(
            f"unknown shield {variant!r} in method {name!r}; known: {', '.join(SHIELD_VARIANTS)}"
        )
    if base in BASELINES:
        raise ValueError(f"{name!r}: the baselines have no learned correction to shield")
    return base, SHIELD_VARIANTS[variant]


def shielded_methods(
    names: Sequence[str], available: Mapping[str, list[PolicyRun]]
) -> dict[str, list[PolicyRun]]:
    """The runs of the methods ``names``, shielded ones (``"m+shield"``) included.

    A shielded method's runs are those of ``m``, each renamed ``<run>+<variant>``.

    Args:
        names: Method names, each an available method or one with a shield suffix
            (:func:`split_method`).
        available: From :func:`available_methods`.

    Raises:
        ValueError: If a method (or the method a shield is put on) is not available, or a
            shield variant is unknown.
    """
    out: dict[str, list[PolicyRun]] = {}
    unknown = []
    for name in names:
        base, shield = split_method(name)
        if base not in available:
            unknown.append(name)
            continue
        variant = name.partition("+")[2]
        runs = available[base]
        out[name] = runs if shield is None else [
            r._replace(name=f"{r.name}+{variant}") for r in runs
        ]  # fmt: skip
    if unknown:
        raise ValueError(
            f"unknown policies {unknown}; available: {list(available)} (and each learned one "
            f"with +{', +'.join(SHIELD_VARIANTS)})"
        )
    return out


def training_group(config: Mapping[str, Any]) -> str:
    """The algorithm and training budget of a policy's config, e.g. ``"ppo, 300000 steps"``.

    Methods are compared with the blind method of their own group (and ablated within it):
    a method trained for more steps is not judged against a blind one trained for fewer.
    """
    steps = (config.get("training") or {}).get("timesteps")
    return str(config["algo"]) if steps is None else f"{config['algo']}, {int(steps)} steps"


def method_flavours(
    policy_dirs: Sequence[str | Path] = (), methods: Sequence[str] = ()
) -> dict[str, tuple[str, str]]:
    """(training group, flavour) of every learned method (from its first run's config).

    The group is :func:`training_group`: the protocol pairs methods within one group. A
    shielded method of ``methods`` (``"m+shield"``) has ``m``'s group and flavour.
    """
    out = {
        method: (training_group(config), str(config["flavour"]))
        for method, runs in available_methods(policy_dirs).items()
        if runs[0].folder is not None
        for config in [load_config(runs[0].folder)]
    }
    for name in methods:
        base, shield = split_method(name)
        if shield is not None and base in out:
            out[name] = out[base]
    return out


@functools.cache
def _learned(policy_dir: str) -> tuple[Any, dict[str, Any]]:
    """The SB3 model and config of a policy folder, loaded once per process."""
    return load_policy(policy_dir)


# --------------------------------------------------------------------------------------------
# Episodes
# --------------------------------------------------------------------------------------------


class ComparisonMetrics(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Accumulate the comparison's metrics from the monitor's info at every step.

    Wrap the :class:`flexarm_gym.wrappers.ResidualMonitor` directly (below any two-rate
    wrapper), so that it sees every control period. The statistics are the core's
    :class:`flexarm_gym.envs.episode_metrics.EpisodeMetrics` for one env (the vector env keeps the
    same for N envs with ``metrics=True``); the onset is the first event of the scenario the
    env runs after each reset, where the sums start afresh.

    Args:
        env: The monitored env.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self.metrics = EpisodeMetrics(1, env.unwrapped.torque_limit)
        self._all = np.ones(1, dtype=bool)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the sums; the onset is that of the env's new scenario."""
        obs, info = self.env.reset(seed=seed, options=options)
        detection = info.get("first_detection_time")
        self.metrics.reset(
            self._all, [self.env.unwrapped.scenario.onset_time()],
            float(info.get("time", 0.0)), math.inf if detection is None else float(detection),
        )  # fmt: skip
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env and add the step to the sums."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        detection = info["first_detection_time"]
        self.metrics.update(
            None, np.array([info["time"]], dtype=float), np.asarray(info["theta_c"])[None],
            np.asarray(info["theta_c_ref"])[None], np.asarray(info["u_commanded"])[None],
            np.asarray(info["fault_active"], dtype=bool)[None],
            np.asarray(info["contact_active"], dtype=bool)[None],
            np.array([ISOLATION_CODES[str(info["isolation"])]]),
            np.array([math.inf if detection is None else detection], dtype=float),
        )  # fmt: skip
        return obs, reward, terminated, truncated, info

    def isolation(self) -> tuple[bool | None, dict[str, str | None]]:
        """Whether the isolation is correct (module rule), and the observed label per group."""
        return self.metrics.isolation(0)

    def result(self) -> dict[str, Any]:
        """The metrics since the last reset, JSON-serializable.

        Returns:
            The row entries of :data:`ROW_KEYS` from ``onset_time`` to ``end_time``, but
            ``terminated`` (the episode runner's).
        """
        return self.metrics.result(0)


def closed_loop(
    policy_name: str,
    scenario: Scenario,
    duration: float,
    policy_dir: str | Path | None = None,
    wrap_monitor: Callable[[gym.Env], gym.Env] | None = None,
) -> tuple[gym.Env, Policy]:
    """The env chain and the policy of one comparison policy.

    Args:
        policy_name: ``"pd"``, ``"comp_pd"`` or a learned policy's name.
        scenario: The scenario.
        duration: Episode length (s).
        policy_dir: Folder of the learned policy (default: the shipped one of that name).
        wrap_monitor: Applied to the monitored env, below the policy's own wrappers: what it
            adds sees every control period.

    Returns:
        (the outer env, the object whose ``predict`` acts on it).

    Raises:
        ValueError: If the policy is unknown or its folder invalid.
    """
    wrap = wrap_monitor if wrap_monitor is not None else (lambda env: env)
    if policy_name in BASELINES:
        observation = "residual" if policy_name == "comp_pd" else None
        monitor = ResidualMonitor(
            gym.make("Flexarm-v0", scenario=scenario, duration=duration), observation=observation
        )
        env = wrap(monitor)
        cls = ResidualCompensatingPD if policy_name == "comp_pd" else PDController
        return env, cls(env)
    base, shield = split_method(policy_name)
    policy_dir = _policy_folder(base, policy_dir)
    model, config = _learned(str(Path(policy_dir).resolve()))
    env = make_policy_env(
        config["flavour"],
        scenario,
        inner_steps=int(config["inner_steps"]),
        correction_limit=tuple(config["correction_limit"]),
        wrap_monitor=wrap,
        shield=shield,
        duration=duration,
    )
    return env, model


def compare_episode(
    policy_name: str,
    scenario: Scenario | dict[str, Any],
    duration: float,
    policy_dir: str | Path | None = None,
    record_series: bool = False,
    run: str | None = None,
) -> dict[str, Any]:
    """Run one policy on one scenario and compute the comparison metrics.

    Args:
        policy_name: ``"pd"``, ``"comp_pd"`` or a learned policy's name (the method's name
            in the rows).
        scenario: The scenario (or its dict form).
        duration: Episode length (s).
        policy_dir: Folder of the learned policy (default: the shipped one of that name).
        record_series: Also return the time series (one row per control period, the reset
            included) under ``"series"``.
        run: The run's name in the row (default: ``policy_name``).

    Returns:
        The row (keys :data:`ROW_KEYS`, JSON-serializable), plus ``"series"`` (a dict of
        arrays ``time`` (T,), ``theta_c``, ``theta_c_ref``, ``u_commanded``, ``u_delivered``,
        ``residual`` (T, 2) and the float ``threshold``) when ``record_series``.

    Raises:
        ValueError: If the policy is unknown or its folder invalid.
    """
    if isinstance(scenario, dict):
        scenario = Scenario.from_dict(scenario)
    start = time.perf_counter()
    recorders: list[Any] = []

    def wrap(monitor: gym.Env) -> gym.Env:
        recorders.append(ComparisonMetrics(monitor))
        if record_series:
            recorders.append(TraceRecorder(recorders[0], SERIES_KEYS))
        return recorders[-1]

    env, policy = closed_loop(policy_name, scenario, duration, policy_dir, wrap)
    try:
        episode = run_episode(env, policy, recorders, seed=RESET_SEED)
    finally:
        env.close()
    metrics = episode.records[0]
    row: dict[str, Any] = {
        "policy": policy_name,
        "run": policy_name if run is None else run,
        "scenario": scenario.name,
    }
    row.update(metrics)
    row["terminated"] = episode.terminated
    row["wall_time"] = time.perf_counter() - start
    row = {key: row[key] for key in ROW_KEYS}
    if record_series:
        series: dict[str, Any] = {
            k: np.asarray(v, dtype=float) for k, v in episode.records[1].items()
        }
        series["threshold"] = float(getattr(recorders[0].env, "threshold", math.nan))
        row["series"] = series
    return row


@functools.cache
def _row_policy(policy_dir: str) -> RowPolicy:
    """The row-by-row policy of a policy folder's model, built once per process."""
    return RowPolicy(_learned(policy_dir)[0])


def closed_loop_batch(
    policy_name: str,
    scenarios: Sequence[Scenario],
    duration: float,
    policy_dir: str | Path | None = None,
) -> tuple[gym.vector.VectorEnv, Policy]:
    """The vector env and the policy of one comparison policy on several scenarios at once.

    Env i runs what :func:`closed_loop` builds for ``scenarios[i]``: the same monitor options,
    the learned policies' two-rate loop as the vector env's ``inner_pd`` (with the flavour's
    compensation), the baselines' PD laws (:class:`PDController`,
    :class:`ResidualCompensatingPD`) on the batch of observations every control period, a
    learned model through :class:`flexarm_gym.agents.learned.RowPolicy` (each row as its own
    ``predict``); the vector env keeps the metrics (``metrics=True``).

    Args:
        policy_name: ``"pd"``, ``"comp_pd"`` or a learned policy's name.
        scenarios: The scenarios, one env each.
        duration: Episode length (s).
        policy_dir: Folder of the learned policy (default: the shipped one of that name).

    Returns:
        (the vector env, the object whose ``predict`` acts on its batch of observations).

    Raises:
        ValueError: If the policy is unknown or its folder invalid, or ``scenarios`` is empty.
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("closed_loop_batch needs at least one scenario")
    if policy_name in BASELINES:
        observation = "residual" if policy_name == "comp_pd" else None
        envs = FlexarmVectorEnv(
            num_envs=len(scenarios), scenario=scenarios, duration=duration,
            monitor={"observation": observation}, metrics=True, monitor_info=False,
        )  # fmt: skip
        cls = ResidualCompensatingPD if policy_name == "comp_pd" else PDController
        return envs, cls(envs)
    base, shield = split_method(policy_name)
    folder = str(Path(_policy_folder(base, policy_dir)).resolve())
    _, config = _learned(folder)
    envs = make_policy_vector_env(
        config["flavour"], scenarios, inner_steps=int(config["inner_steps"]),
        correction_limit=tuple(config["correction_limit"]), shield=shield, duration=duration,
        metrics=True, monitor_info=False,
    )  # fmt: skip
    return envs, _row_policy(folder)


def compare_chunk(
    policy_name: str,
    scenarios: Sequence[Scenario | dict[str, Any]],
    duration: float,
    policy_dir: str | Path | None = None,
    run: str | None = None,
    handback: bool = False,
) -> list[dict[str, Any]]:
    """Run one policy on several scenarios side by side in one vector env: their rows.

    The batched :func:`compare_episode` (without the time series): each row is the one
    :func:`compare_episode` gives for that scenario (the tests compare them), but for
    ``wall_time``, here the batch's wall time over its scenarios. Each env's row is read
    when its episode ends (an episode that terminates early stops there, as on one env).

    Args:
        policy_name: ``"pd"``, ``"comp_pd"`` or a learned policy's name.
        scenarios: The scenarios (or their dict forms).
        duration: Episode length (s).
        policy_dir: Folder of the learned policy (default: the shipped one of that name).
        run: The run's name in the rows (default: ``policy_name``).
        handback: The learned correction 0 from each scenario's first onset on
            (:class:`HandbackPolicy`).

    Returns:
        One row per scenario (keys :data:`ROW_KEYS`), in order.

    Raises:
        ValueError: If the policy is unknown or its folder invalid, or ``handback`` is asked
            of a baseline.
    """
    scenarios = [Scenario.from_dict(s) if isinstance(s, dict) else s for s in scenarios]
    start = time.perf_counter()
    if handback and split_method(policy_name)[0] in BASELINES:
        raise ValueError(f"{policy_name!r} is a baseline: it has no correction to hand back")
    envs, policy = closed_loop_batch(policy_name, scenarios, duration, policy_dir)
    if handback:
        base = envs.unwrapped
        period = base._inner.inner_steps * base.settings.action_repeat * base.settings.sim_dt
        policy = HandbackPolicy(policy, [s.onset_time() for s in scenarios], period)
    n = len(scenarios)
    metrics: list[dict[str, Any] | None] = [None] * n

    def read(i: int) -> None:
        metrics[i] = envs.unwrapped.metrics.result(i)

    try:
        episodes = run_vector_episodes(envs, policy, seed=[RESET_SEED] * n, on_end=read)
    finally:
        envs.close()
    wall = (time.perf_counter() - start) / n
    rows = []
    for i, scenario in enumerate(scenarios):
        row: dict[str, Any] = {
            "policy": policy_name,
            "run": policy_name if run is None else run,
            "scenario": scenario.name,
            **metrics[i],
            "terminated": bool(episodes.terminated[i]),
            "wall_time": wall,
        }
        rows.append({key: row[key] for key in ROW_KEYS})
    return rows


class HandbackPolicy:
    """A learned policy whose correction is 0 from each env's first onset on.

    The counterfactual of a supervisor that hands the loop to its inner law the moment the
    first event begins. What the learned loop did before any fault or contact existed is the
    policy's, the correction held through the onset included; from the first policy step
    that starts at or after the scenario's first onset (the earliest a supervisor acting at
    the policy's rate could act) the correction is 0, so the loop is its inner law alone
    (the compensating PD, ``comp_pd``'s law, for a compensated flavour; the PD for the
    others). An outcome this still gives was set before any residual
    could exist (e.g. the torque a motor stuck at its onset locked): no supervisor, shield
    or re-engagement law acting on the fault could have changed it.

    Args:
        policy: The policy, acting on a batch of observations (one row per env).
        onsets: Each env's first onset (s), None for a scenario without events (never
            handed back).
        policy_period: Time between two ``predict`` calls (s).
    """

    def __init__(
        self, policy: Policy, onsets: Sequence[float | None], policy_period: float
    ) -> None:
        self.policy = policy
        self.onsets = np.array([math.inf if t is None else float(t) for t in onsets])
        self.policy_period = float(policy_period)
        self.steps = 0

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The policy's actions, 0 in the rows whose first onset has come."""
        actions, state = self.policy.predict(observation, deterministic=deterministic)
        actions = np.array(actions, dtype=np.float32)
        # The policy step's start time. The step that holds the onset keeps the policy's
        # correction: no supervisor can see a fault before it begins, and the torque a motor
        # stuck at its onset locks is the one commanded then.
        t = self.steps * self.policy_period
        self.steps += 1
        actions[t >= self.onsets] = 0.0
        return actions, state


def handback_jobs(
    policy_name: str,
    runs: Sequence[PolicyRun],
    scenarios: Sequence[Scenario],
    duration: float,
) -> list[ComparisonJob]:
    """Every run of a learned method on ``scenarios``, handed back at the first onset.

    Each (run, scenario) episode as the comparison runs it (the same batched loop and reset
    seed) with :class:`HandbackPolicy` around the policy (``ComparisonJob.handback``): their
    rows (:func:`run_comparison`) are the counterfactual
    :func:`flexarm_gym.agents.experiments.protocol.evaluation_report` uses to leave out what
    was set before the first onset.

    Args:
        policy_name: A learned method's name (a shield suffix allowed).
        runs: Its runs.
        scenarios: The scenarios.
        duration: Episode length (s).

    Returns:
        The jobs, in (scenario, run) order.

    Raises:
        ValueError: If ``policy_name`` is a baseline (it has no correction to hand back).
    """
    if split_method(policy_name)[0] in BASELINES:
        raise ValueError(f"{policy_name!r} is a baseline: it has no correction to hand back")
    return [
        dataclasses.replace(job, handback=True)
        for job in comparison_jobs(scenarios, {policy_name: list(runs)}, duration)
    ]


def handback_rows(
    policy_name: str,
    runs: Sequence[PolicyRun],
    scenarios: Sequence[Scenario],
    duration: float,
) -> list[dict[str, Any]]:
    """The rows of :func:`handback_jobs`, run in this process.

    Raises:
        ValueError: If ``policy_name`` is a baseline.
    """
    return run_comparison(handback_jobs(policy_name, runs, scenarios, duration))


def _policy_folder(policy_name: str, policy_dir: str | Path | None) -> str | Path:
    """The folder of a learned policy: ``policy_dir``, else the shipped one of that name."""
    if policy_dir is not None:
        return policy_dir
    policies = available_policies()
    if policy_name not in policies or policies[policy_name] is None:
        raise ValueError(
            f"unknown policy {policy_name!r}; available: {sorted(policies)} "
            "(pass policy_dir for a policy that is not shipped)"
        )
    return policies[policy_name]


# --------------------------------------------------------------------------------------------
# Jobs
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ComparisonJob:
    """One episode of a comparison run, as a picklable description.

    Attributes:
        policy: The method's name.
        policy_dir: The run's folder (None for the baselines).
        scenario: The scenario.
        duration: Episode length (s).
        record_series: Keep the time series (:func:`compare_episode`).
        run: The run's name (None: the method's).
        handback: The correction 0 from the first onset on (:class:`HandbackPolicy`; a
            learned method only, batched, never with the series).
    """

    policy: str
    policy_dir: str | None
    scenario: Scenario
    duration: float
    record_series: bool = False
    run: str | None = None
    handback: bool = False

    def key(self) -> str:
        """A file-name key that changes with anything the episode depends on.

        ``<run>.<scenario>.<hash>``, the hash covering what defines the method
        (:func:`method_definition`: its name, the run's ``model.zip`` and ``config.json``,
        its shield's settings, the package's code), the run, the scenario's full
        description, the duration and ``record_series``: a stored result is reused only for
        the same episode of the same method.
        """
        description = {
            **method_definition(self.policy, self.policy_dir),
            "run": self.run,
            "scenario": self.scenario.to_dict(),
            "duration": self.duration,
            "record_series": self.record_series,
            "handback": self.handback,
        }
        digest = hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()
        name = re.sub(r"[^A-Za-z0-9_.=+-]", "_", f"{self.run or self.policy}.{self.scenario.name}")
        return f"{name[:150]}.{digest[:20]}"


@dataclasses.dataclass(frozen=True)
class ComparisonChunk:
    """Episodes of one run on a fixed chunk of scenarios, run side by side (one job).

    Attributes:
        policy: The method's name.
        policy_dir: The run's folder (None for the baselines).
        scenarios: The scenarios.
        duration: Episode length (s).
        run: The run's name (None: the method's).
        handback: The correction 0 from each scenario's first onset on (:class:`HandbackPolicy`).
    """

    policy: str
    policy_dir: str | None
    scenarios: tuple[Scenario, ...]
    duration: float
    run: str | None = None
    handback: bool = False

    def key(self) -> str:
        """A file-name key that changes with anything the episodes depend on.

        ``<run>.<first scenario>+<count>.<hash>``, the hash covering what defines the method
        (:func:`method_definition`), the run, every scenario's full description (in order)
        and the duration.
        """
        description = {
            **method_definition(self.policy, self.policy_dir),
            "run": self.run,
            "scenarios": [s.to_dict() for s in self.scenarios],
            "duration": self.duration,
            "handback": self.handback,
        }
        digest = hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()
        first = self.scenarios[0].name if self.scenarios else "none"
        name = f"{self.run or self.policy}.{first}+{len(self.scenarios)}"
        name += ".handback" if self.handback else ""
        name = re.sub(r"[^A-Za-z0-9_.=+-]", "_", name)
        return f"{name[:150]}.{digest[:20]}"


def comparison_units(
    jobs: Sequence[ComparisonJob], chunk_size: int = CHUNK_SIZE
) -> list[tuple[ComparisonJob | ComparisonChunk, list[int]]]:
    """The jobs as the units that run: chunks of one run's episodes, and the series episodes.

    The episodes of one (method, run, folder, duration) without a time series go in chunks
    of ``chunk_size`` scenarios in job order (the last one shorter); an episode whose time
    series is kept stays a :class:`ComparisonJob` (:func:`compare_episode`). The units
    depend on the jobs alone, not on the workers or the backend.

    Args:
        jobs: From :func:`comparison_jobs`.
        chunk_size: Scenarios per chunk, >= 1.

    Returns:
        (unit, the indices in ``jobs`` of its episodes), chunks first in the order of their
        first job, then the series episodes.

    Raises:
        ValueError: If ``chunk_size`` is not a positive int.
    """
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
    groups: dict[tuple[Any, ...], list[int]] = {}
    singles: list[tuple[ComparisonJob | ComparisonChunk, list[int]]] = []
    for index, job in enumerate(jobs):
        if job.record_series and not job.handback:
            singles.append((job, [index]))
        else:
            key = (job.policy, job.run, job.policy_dir, job.duration, job.handback)
            groups.setdefault(key, []).append(index)
    units: list[tuple[ComparisonJob | ComparisonChunk, list[int]]] = []
    for (policy, run, folder, duration, handback), indices in groups.items():
        for k in range(0, len(indices), chunk_size):
            part = indices[k : k + chunk_size]
            chunk = ComparisonChunk(
                policy, folder, tuple(jobs[i].scenario for i in part), duration, run, handback
            )
            units.append((chunk, part))
    return units + singles


def method_definition(policy: str, policy_dir: str | None) -> dict[str, Any]:
    """Everything that defines what a method does in an episode, for the job keys.

    A stored result may be reused (``flexarm-compare --resume``) only for the same method,
    and a method is more than its name: a shield suffix names settings that can change
    (:data:`flexarm_gym.agents.residual_policy.SHIELD_VARIANTS`), a run's folder can be
    retrained in place, and the baselines' laws, the simulator and the monitor are the
    package's code.

    Args:
        policy: The method's name, with its shield suffix if any (:func:`split_method`).
        policy_dir: The run's folder (None for the baselines).

    Returns:
        A JSON-serialisable dict: the name, the sha256 of the run's ``model.zip`` and
        ``config.json`` (None without a folder), the shield's settings (None without one)
        and the sha256 of the package's Python sources.

    Raises:
        ValueError: If the name's shield variant is unknown (:func:`split_method`).
    """
    _, shield = split_method(policy)
    return {
        "policy": policy,
        "files": None if policy_dir is None else _folder_digest(policy_dir),
        "shield": None if shield is None else dataclasses.asdict(shield),
        "code": _code_digest(),
    }


@functools.cache
def _code_digest() -> str:
    """sha256 of the Python sources of the core, the wrappers and the agents (as installed).

    The scripts are left out: they parse arguments and write files, and an episode's result
    does not depend on them.
    """
    import flexarm_gym.agents
    import flexarm_gym.wrappers

    # By module name: a wheel has the wrappers and agents inside flexarm_gym/, an editable
    # install has them in folders of their own; either way each module is hashed once.
    modules: dict[str, Path] = {}
    for package in (flexarm_gym, flexarm_gym.wrappers, flexarm_gym.agents):
        root = Path(package.__file__).parent
        for path in root.rglob("*.py"):
            module = ".".join((package.__name__, *path.relative_to(root).with_suffix("").parts))
            if not module.startswith("flexarm_gym.scripts"):
                modules[module] = path
    h = hashlib.sha256()
    for module in sorted(modules):
        h.update(module.encode())
        h.update(modules[module].read_bytes())
    return h.hexdigest()


@functools.cache
def _folder_digest(folder: str) -> str:
    """sha256 of a policy folder's model.zip and config.json."""
    h = hashlib.sha256()
    for name in ("model.zip", "config.json"):
        path = Path(folder) / name
        h.update(name.encode())
        h.update(path.read_bytes() if path.is_file() else b"")
    return h.hexdigest()


def comparison_jobs(
    suite: Iterable[Scenario],
    policies: Mapping[str, str | Path | None | Sequence[PolicyRun]],
    duration: float,
    series_for: Iterable[str] = (),
) -> list[ComparisonJob]:
    """Every run of every method on every scenario of the suite, scenario by scenario.

    Args:
        suite: The scenarios (e.g. :func:`build_suite`).
        policies: Method name -> its runs (as from :func:`available_methods`), or -> one
            folder (None for the baselines, as from :func:`available_policies`): a method
            with one run of its own name.
        duration: Episode length (s).
        series_for: Names of the scenarios whose time series are kept (for every run).

    Returns:
        The jobs, in (scenario, method, run) order.
    """
    keep = set(series_for)
    runs = {name: _runs_of(name, spec) for name, spec in policies.items()}
    return [
        ComparisonJob(
            policy=name,
            policy_dir=run.folder,
            scenario=scenario,
            duration=float(duration),
            record_series=scenario.name in keep,
            run=run.name,
        )
        for scenario in suite
        for name, method_runs in runs.items()
        for run in method_runs
    ]


def _runs_of(method: str, spec: str | Path | None | Sequence[PolicyRun]) -> list[PolicyRun]:
    if spec is None or isinstance(spec, str | Path):
        return [PolicyRun(method, None if spec is None else str(spec))]
    runs = list(spec)
    if not runs or not all(isinstance(r, PolicyRun) for r in runs):
        raise ValueError(f"method {method!r} needs a folder or a non-empty list of PolicyRun")
    return [r._replace(folder=None if r.folder is None else str(r.folder)) for r in runs]


def run_comparison_job(job: ComparisonJob) -> dict[str, Any]:
    """Worker entry: :func:`compare_episode` of one job."""
    return compare_episode(
        job.policy, job.scenario, job.duration, job.policy_dir,
        record_series=job.record_series, run=job.run,
    )  # fmt: skip


def run_comparison_unit(unit: ComparisonJob | ComparisonChunk) -> list[dict[str, Any]]:
    """Worker entry: the rows of one unit (:func:`comparison_units`)."""
    if isinstance(unit, ComparisonJob):
        return [run_comparison_job(unit)]
    return compare_chunk(
        unit.policy, unit.scenarios, unit.duration, unit.policy_dir, unit.run, unit.handback
    )


def init_worker(use_torch: bool) -> None:
    """Worker initializer: torch on one thread and seeded, so every worker computes alike.

    On one thread torch's reductions run in one fixed order, whatever the machine's core
    count (one thread is also the fastest for these small nets); the seed is fixed though a
    deterministic ``predict`` draws nothing. The monitor's numba kernels give the same
    numbers on any thread count, so their threads are left as they are.
    """
    if use_torch:
        import torch

        torch.set_num_threads(1)
        torch.manual_seed(0)


def run_comparison(
    jobs: Sequence[ComparisonJob],
    workers: int = 1,
    progress: bool = False,
    backend: str | None = None,
    store: str | Path | None = None,
    chunk_size: int = CHUNK_SIZE,
) -> list[dict[str, Any]]:
    """Run the episodes of a comparison, in this process, in ``workers`` processes or on Ray.

    The episodes run batched (:func:`comparison_units`): each job is one run on a chunk of
    :data:`CHUNK_SIZE` scenarios side by side in one vector env (:func:`compare_chunk`);
    only the episodes whose time series are kept run on their own (:func:`compare_episode`).
    The rows are the same whatever the backend and the number of workers (the chunks depend
    on ``jobs`` alone, and every worker is pinned to one thread, :func:`init_worker`), but
    for ``wall_time`` (a chunk's rows share its wall time over its scenarios).

    Args:
        jobs: From :func:`comparison_jobs`.
        workers: Worker processes (1: in this process) or Ray tasks in flight.
        progress: Show a progress bar (tqdm).
        backend: ``"process"``, ``"ray"`` or None (that of the enclosing
            :func:`flexarm_gym.agents.experiments.rollout.job_backend`).
        store: Folder keeping each finished job's rows (:meth:`ComparisonChunk.key`,
            :meth:`ComparisonJob.key`), so a killed comparison run again skips them (None:
            keep nothing).
        chunk_size: Scenarios per batched job (the rows do not depend on it).

    Returns:
        The rows of :func:`compare_episode`, in the order of ``jobs``.
    """
    use_torch = any(job.policy_dir is not None for job in jobs)
    units = comparison_units(jobs, chunk_size)
    results = run_jobs(
        run_comparison_unit, [unit for unit, _ in units], workers, initializer=init_worker,
        initargs=(use_torch,), progress=progress, desc="jobs", backend=backend, store=store,
        keys=None if store is None else [unit.key() for unit, _ in units],
    )  # fmt: skip
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    for (_, indices), unit_rows in zip(units, results, strict=True):
        for index, row in zip(indices, unit_rows, strict=True):
            rows[index] = row
    return rows  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------


def _values(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows if r[key] is not None]


def policy_summary(rows: list[dict[str, Any]], policy: str) -> dict[str, Any]:
    """Aggregate numbers of one policy (random suite unless said otherwise).

    Args:
        rows: All result rows.
        policy: The policy's name.

    Returns:
        ``post_rmse_median``, ``post_rmse_q25``, ``post_rmse_q75`` (over the rows of every
        run), ``fault_free_rmse`` (the ``fault_free`` scenario, mean over the runs),
        ``rms_torque`` and ``saturation`` (means), ``detected`` and ``with_events`` (counts
        of random scenarios with events detected without false alarm / in all),
        ``delay_median`` (s, those detected), ``isolation_correct`` and ``isolation_judged``
        (counts), ``false_alarms`` and ``terminated`` (counts), ``n``.
    """
    mine = [r for r in rows if r["policy"] == policy]
    rnd = [r for r in mine if r["scenario"].startswith("random_")]
    post = _values(rnd, "rmse_post_onset")
    q25, med, q75 = np.percentile(post, [25, 50, 75]).tolist() if post else [None] * 3
    free = [r for r in mine if r["scenario"] == "fault_free"]
    with_events = [r for r in rnd if r["onset_time"] is not None]
    detected = [r for r in with_events if r["detection_time"] is not None and not r["false_alarm"]]
    delays = [float(r["detection_delay"]) for r in detected]
    judged = [r for r in rnd if r["isolation_correct"] is not None]
    return {
        "n": len(rnd),
        "post_rmse_median": med,
        "post_rmse_q25": q25,
        "post_rmse_q75": q75,
        "fault_free_rmse": float(np.mean([r["rmse"] for r in free])) if free else None,
        "rms_torque": float(np.mean(_values(rnd, "rms_torque"))) if rnd else None,
        "saturation": float(np.mean(_values(rnd, "saturation_fraction"))) if rnd else None,
        "detected": len(detected),
        "with_events": len(with_events),
        "delay_median": float(np.median(delays)) if delays else None,
        "isolation_correct": sum(bool(r["isolation_correct"]) for r in judged),
        "isolation_judged": len(judged),
        "false_alarms": sum(bool(r["false_alarm"]) for r in rnd),
        "terminated": sum(bool(r["terminated"]) for r in rnd),
    }
