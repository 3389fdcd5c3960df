"""The calibration's episodes: PD + monitor runs on the vector env whose residual traces it scores.

:func:`residual_traces` runs the paper's PD (:class:`flexarm_gym.agents.PDController`, on the
env's observations: the noisy readings with ``observation_mode="outputs"``) on
:class:`flexarm_gym.envs.vector_env.FlexarmVectorEnv` with its batched monitor (the options of
:class:`flexarm_gym.wrappers.ResidualMonitor`, the same :mod:`flexarm_gym.monitor.core` core), all
episodes of a batch side by side, and records per control step the peak |r_theta| over the
step's sensor samples (``info["residual_peak"]``, so no 1 ms sample is missed) and sigma,
the residual the monitor's parameter uncertainty explains (``info["residual_uncertainty"]``,
with ``monitor_kwargs={"uncertainty": ...}``). The monitor holds sigma over a step (it is
computed at the step's end and applied to all its samples), so the step's peak |r| minus
``scale * sigma`` is the largest excess over its 1 ms samples: the traces are what the
statistics need, without a per-sample record. :func:`evaluate` runs scenarios and scores
thresholds on them. The statistics themselves (thresholds, evaluation tables, ROC) are the
core's, :mod:`flexarm_gym.monitor.calibration`, which takes the traces in.

Each episode draws what a single ``ResidualMonitor(FlexarmEnv(...))`` episode reset with the
same seed draws (its plant under ``model_error``, its sensor noise, its initial state; the
vector env seeds env i with the i-th seed of the list): ``tests/test_calibration.py`` holds
the two paths together episode by episode.

Steps inside the monitor's ``blanking`` window are recorded as NaN (the statistics ignore
them), and so are the steps after an episode that terminated early.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from flexarm_gym.agents.experiments.rollout import run_jobs, run_vector_episodes
from flexarm_gym.agents.pd import PDController
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.monitor.calibration import (
    ResidualTraces,
    calibrate_thresholds,
    episode_maxima,
    evaluate_traces,
    event_detections,
    event_table,
    faulty_maxima_after_onset,
    roc_curve,
)
from flexarm_gym.scenario import Scenario, ScenarioDistribution, paper_case
from flexarm_gym.sim.measurement import MAX_MODEL_ERROR
from flexarm_gym.validation import (
    nonnegative_int,
    optional_fraction,
    positive_int,
    positive_number,
    positive_pair,
)

__all__ = [
    "NOISY_OBSERVER",
    "NOISY_OBSERVER_THRESHOLDS",
    "PAPER_DURATION",
    "ROC_FACTORS",
    "CalibrationStudy",
    "StudySensing",
    "TraceChunk",
    "calibration_study",
    "episode_seed",
    "evaluate",
    "residual_traces",
    "run_trace_chunk",
]


@dataclass(frozen=True)
class StudySensing:
    """What a study senses and how its monitor reads it: the one source of its env and monitor.

    Attributes:
        noise: Std of the noise on the encoders (theta_c) and the tip sensor (y_tip) (rad);
            with noise (or ``rate_noise``) the env observes its outputs, so the PD acts on
            the noisy readings, as on the real arm.
        rate_noise: Std of the noise on the motor-rate reading the PD uses (rad/s).
        state_source: ``"measured"`` (the monitor reads the measured state) or
            ``"observer"`` (the disturbance-augmented EKF's estimate).
        disturbance_std: The observer's disturbance random-walk std (N m/s^0.5); None for
            its default.
        gain: The monitor's gain Kr (1/s).
        blanking: The monitor's start-up window (s).
        uncertainty: Relative model std behind sigma(t); None for a constant threshold.
        scale: The factor on sigma(t) in the threshold base + scale * sigma(t).
    """

    noise: float = 0.0
    rate_noise: float = 0.0
    state_source: str = "measured"
    disturbance_std: float | None = None
    gain: float = 100.0
    blanking: float = 0.0
    uncertainty: float | None = None
    scale: float = 3.0

    def env_kwargs(self) -> dict[str, Any]:
        """The env's sensing arguments (``gym.make`` / ``FlexarmEnv``; model error apart)."""
        if self.noise <= 0 and self.rate_noise <= 0:
            return {}
        noise = {"theta_c": self.noise, "y_tip": self.noise, "theta_c_rate": self.rate_noise}
        return {"sensor_noise": noise, "observation_mode": "outputs"}

    def monitor_kwargs(self) -> dict[str, Any]:
        """The monitor's arguments (``ResidualMonitor`` or the vector env's), gain apart."""
        kwargs: dict[str, Any] = {"blanking": self.blanking}
        if self.uncertainty is not None:
            kwargs.update(uncertainty=self.uncertainty, uncertainty_scale=self.scale)
        if self.state_source == "observer":
            observer: dict[str, Any] = {"disturbance": True}
            if self.disturbance_std is not None:
                observer["disturbance_std"] = self.disturbance_std
            if self.noise > 0:
                observer["measurement_noise"] = (self.noise, self.noise)
            kwargs.update(state_source="observer", observer=observer)
        return kwargs


#: The README's measured-output study (``flexarm-calibrate --preset noisy-observer``): 1e-3 rad
#: noise on the encoders and the tip sensor, 1e-2 rad/s on the rate the PD reads, the monitor
#: on the slow-disturbance EKF with Kr = 5, 1 s blanking and thresholds base + 3 sigma(t).
NOISY_OBSERVER = StudySensing(
    noise=1e-3, rate_noise=1e-2, state_source="observer", disturbance_std=0.3, gain=5.0,
    blanking=1.0, uncertainty=0.05, scale=3.0,
)  # fmt: skip

#: The bases (N m) that study calibrates with 5 % model error on 30 s episodes, margin 1.25:
#: its printed thresholds, kept here for runs that use the study's monitor without
#: re-running it (``tests/test_calibration.py`` holds them to a fresh study, slow-marked).
NOISY_OBSERVER_THRESHOLDS = (0.064, 0.018)


#: Length of the paper-case episodes of :func:`calibration_study` (s): the paper's.
PAPER_DURATION = 30.0

#: The common factors on the thresholds along a ROC curve of :func:`calibration_study`.
ROC_FACTORS = np.logspace(-2.0, 2.0, 121)

#: The info entries a calibration episode records per control step.
TRACE_KEYS = ("residual_peak", "residual_uncertainty", "threshold", "u_delivered", "u_commanded",
              "time")  # fmt: skip

#: The monitor's threshold during the calibration's episodes: unreachable, so the monitor only
#: records (no isolation search runs); the statistics apply the thresholds afterwards.
RECORDING_THRESHOLD = 1e12


def _scenario_list(scenario: Any, n_episodes: int | None) -> list[Scenario]:
    if scenario is None or (isinstance(scenario, str) and scenario in ("none", "fault_free")):
        if n_episodes is None:
            raise ValueError("n_episodes is needed with a fault-free scenario")
        return [Scenario(name="fault_free")] * n_episodes
    if isinstance(scenario, Scenario):
        if n_episodes is None:
            raise ValueError("n_episodes is needed with a single scenario")
        return [scenario] * n_episodes
    if isinstance(scenario, Sequence) and not isinstance(scenario, str):
        out = list(scenario)
        if not all(isinstance(s, Scenario) for s in out):
            raise ValueError(f"scenario must hold Scenario objects, got {scenario!r}")
        if n_episodes is not None and len(out) != n_episodes:
            raise ValueError(
                f"got {len(out)} scenarios for n_episodes={n_episodes}; they must match"
            )
        return out
    raise ValueError(
        f"scenario must be None, 'none', a Scenario or a sequence of Scenarios, got {scenario!r}"
    )


def episode_seed(seed: int, i: int) -> int:
    """An independent reset seed for episode ``i`` of the batch seeded ``seed``."""
    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0])


@dataclass(frozen=True)
class TraceChunk:
    """A job of the calibration: episodes that one worker runs side by side in one vector env.

    Attributes:
        seeds: Each episode's reset seed (env i of the vector env is reset with seeds[i]).
        scenarios: Each episode's scenario.
        duration: Episode length (s).
        model_error: Relative std of the plant's lumped constants (None: exact).
        gain: The monitor's Kr (1/s).
        env_kwargs: More env arguments (those of FlexarmEnv).
        monitor_kwargs: More monitor arguments (those of ResidualMonitor).
    """

    seeds: tuple[int, ...]
    scenarios: tuple[Scenario, ...]
    duration: float
    model_error: float | None
    gain: float
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    monitor_kwargs: dict[str, Any] = field(default_factory=dict)


def run_trace_chunk(chunk: TraceChunk) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the episodes of a chunk side by side; their (|r| peak, u_F, time, sigma) arrays.

    Returns:
        ``residual`` (n, T, 2), ``fault_torque`` (n, T, 2), ``time`` (n, T) and
        ``uncertainty`` (n, T, 2), with n the chunk's episodes and T the control steps of
        ``duration``; NaN where :class:`~flexarm_gym.monitor.calibration.ResidualTraces` has NaN.
    """
    n = len(chunk.seeds)
    envs = FlexarmVectorEnv(
        num_envs=n,
        scenario=list(chunk.scenarios),
        monitor={"gain": chunk.gain, "threshold": RECORDING_THRESHOLD, **chunk.monitor_kwargs},
        duration=chunk.duration,
        model_error=chunk.model_error,
        **chunk.env_kwargs,
    )
    settings = envs.settings
    n_steps = int(round(chunk.duration / (settings.sim_dt * settings.action_repeat)))
    try:
        episodes = run_vector_episodes(
            envs, PDController(envs), TRACE_KEYS, seed=list(chunk.seeds), max_steps=n_steps
        )
    finally:
        envs.close()
    # NaN after each episode's end (and for steps no episode reached).
    rec = {
        key: np.pad(value, [(0, 0), (0, n_steps - value.shape[1])] + [(0, 0)] * (value.ndim - 2),
                    constant_values=np.nan)
        for key, value in episodes.records.items()
    }  # fmt: skip
    # inf thresholds: inside the blanking window
    live = np.all(np.isfinite(rec["threshold"]), axis=2)[..., None]
    residual = np.where(live, rec["residual_peak"], np.nan)
    sigma = np.where(live, rec["residual_uncertainty"], np.nan)
    return residual, rec["u_delivered"] - rec["u_commanded"], rec["time"], sigma


class _Batch(NamedTuple):
    """Checked arguments shared by the sets of episodes of one run."""

    duration: float
    model_error: float | None
    gain: float
    workers: int
    env_kwargs: dict[str, Any]
    monitor_kwargs: dict[str, Any]


def _batch(
    duration: Any,
    model_error: Any,
    gain: Any,
    workers: Any,
    env_kwargs: dict[str, Any] | None,
    monitor_kwargs: dict[str, Any] | None,
) -> _Batch:
    env_kwargs = dict(env_kwargs or {})
    clash = {"duration", "model_error", "num_envs", "scenario", "monitor"} & set(env_kwargs)
    if clash:
        raise ValueError(f"env_kwargs must not set {sorted(clash)}; use the arguments")
    monitor_kwargs = dict(monitor_kwargs or {})
    clash = {"gain", "threshold", "env"} & set(monitor_kwargs)
    if clash:
        raise ValueError(f"monitor_kwargs must not set {sorted(clash)}; use the arguments")
    return _Batch(
        positive_number("duration", duration),
        optional_fraction("model_error", model_error, MAX_MODEL_ERROR),
        positive_number("gain", gain),
        positive_int("workers", workers),
        env_kwargs,
        monitor_kwargs,
    )


def _set_traces(batch: _Batch, sets: Sequence[tuple[int, list[Scenario]]]) -> list[ResidualTraces]:
    """The traces of several sets of episodes (base seed, scenarios), run as one batch.

    All episodes of all sets run side by side (so a study's sets share the per-step cost of
    one vector env), dealt to ``batch.workers`` chunks (episode j of the joined list to chunk
    j mod workers), each one vector env in one process of
    :func:`flexarm_gym.agents.experiments.rollout.run_jobs`. Episode i of a set seeded s resets with
    ``episode_seed(s, i)`` whichever chunk runs it.
    """
    episodes = [
        (k, i, episode_seed(seed, i), scenario)
        for k, (seed, scenarios) in enumerate(sets)
        for i, scenario in enumerate(scenarios)
    ]
    if any(not scenarios for _, scenarios in sets):
        raise ValueError("residual_traces needs at least one scenario")
    n_chunks = min(batch.workers, len(episodes))
    dealt = [episodes[w::n_chunks] for w in range(n_chunks)]
    chunks = [
        TraceChunk(
            tuple(e[2] for e in part),
            tuple(e[3] for e in part),
            batch.duration,
            batch.model_error,
            batch.gain,
            batch.env_kwargs,
            batch.monitor_kwargs,
        )  # fmt: skip
        for part in dealt
    ]
    # One numba thread per worker process: the processes share the cores (the episodes are
    # independent, and the Python of each step runs in parallel too); in this process the
    # monitor's filter uses all of numba's threads.
    parallel = n_chunks > 1
    parts = run_jobs(
        run_trace_chunk, chunks, workers=n_chunks,
        initializer=_one_numba_thread if parallel else None,
    )  # fmt: skip
    n_steps = parts[0][0].shape[1]
    out = []
    for k, (_, scenarios) in enumerate(sets):
        arrays = [np.empty((len(scenarios), n_steps, 2)) for _ in range(3)]
        times = np.empty((len(scenarios), n_steps))
        for part, (residual, fault_torque, time, sigma) in zip(dealt, parts, strict=True):
            for row, (set_index, i, _, _) in enumerate(part):
                if set_index == k:
                    arrays[0][i], arrays[1][i], arrays[2][i] = (
                        residual[row],
                        fault_torque[row],
                        sigma[row],
                    )
                    times[i] = time[row]
        complete = np.all(np.any(np.isfinite(times), axis=0))
        time = np.nanmax(times, axis=0) if complete else times[0]
        out.append(ResidualTraces(arrays[0], time, arrays[1], list(scenarios), arrays[2]))
    return out


def _one_numba_thread() -> None:
    import numba

    numba.set_num_threads(1)


def residual_traces(
    n_episodes: int | None,
    seed: int,
    duration: float,
    model_error: float | None,
    scenario: Any = None,
    gain: float = 100.0,
    workers: int = 1,
    env_kwargs: dict[str, Any] | None = None,
    monitor_kwargs: dict[str, Any] | None = None,
) -> ResidualTraces:
    """Record |r_theta| of the PD + monitor closed loop over a batch of episodes.

    Each episode resets with its own seed derived from ``(seed, i)``, so with ``model_error``
    each draws its own perturbed plant (the monitor keeps the nominal model). The episodes
    run side by side on the vector env, dealt to ``workers`` chunks (episode i to chunk
    i mod workers), each one vector env in a process of
    :func:`flexarm_gym.agents.experiments.rollout.run_jobs`; the result does not depend on
    ``workers``.

    Args:
        n_episodes: Number of episodes (None: one per scenario of a sequence ``scenario``).
        seed: Non-negative base seed.
        duration: Episode length (s).
        model_error: Relative std of the plant's lumped constants (None or 0: exact model).
        scenario: None or ``"none"`` (fault-free), a Scenario for every episode, or a sequence
            of Scenarios (one per episode).
        gain: The monitor's Kr (1/s).
        workers: Processes to run the episodes in (1: in this process).
        env_kwargs: More FlexarmEnv arguments (not ``duration`` or ``model_error``), e.g.
            ``sensor_noise`` and ``observation_mode="outputs"`` (the PD then acts on the
            noisy readings).
        monitor_kwargs: More ResidualMonitor arguments (not ``gain`` or ``threshold``), e.g.
            ``state_source="observer"``, ``observer``, ``blanking``, ``uncertainty``.

    Returns:
        The traces; ``residual[i, k]`` is |r| at ``time[k]`` of episode i.

    Raises:
        ValueError: If an argument is invalid; the message names it and its value.
    """
    if n_episodes is not None:
        n_episodes = positive_int("n_episodes", n_episodes)
    seed = nonnegative_int("seed", seed)
    batch = _batch(duration, model_error, gain, workers, env_kwargs, monitor_kwargs)
    scenarios = _scenario_list(scenario, n_episodes)
    return _set_traces(batch, [(seed, scenarios)])[0]


def evaluate(
    thresholds: Any,
    scenarios: Sequence[Scenario] | Scenario,
    model_error: float | None,
    seed: int,
    duration: float,
    gain: float = 100.0,
    workers: int = 1,
    env_kwargs: dict[str, Any] | None = None,
    monitor_kwargs: dict[str, Any] | None = None,
    scale: float = 0.0,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run the scenarios in closed loop and score the thresholds.

    The scoring is :func:`flexarm_gym.monitor.calibration.evaluate_traces` on the traces of
    :func:`residual_traces`.

    Args:
        thresholds: (2,) thresholds (N m).
        scenarios: The scenarios, one episode each.
        model_error: Relative std of the plant's lumped constants (None or 0: exact).
        seed: Base seed of the episodes.
        duration: Episode length (s).
        gain: The monitor's Kr (1/s).
        workers: Processes to use.
        env_kwargs: As for :func:`residual_traces`.
        monitor_kwargs: As for :func:`residual_traces`.
        scale: The factor on sigma (needs ``monitor_kwargs["uncertainty"]``).

    Returns:
        (per-scenario dicts, summary dict).

    Raises:
        ValueError: If an argument is invalid; the message names it and its value.
    """
    th = positive_pair("thresholds", thresholds)
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios]
    traces = residual_traces(
        None, seed, duration, model_error, scenario=list(scenarios), gain=gain,
        workers=workers, env_kwargs=env_kwargs, monitor_kwargs=monitor_kwargs,
    )  # fmt: skip
    return evaluate_traces(th, traces, scale)


class CalibrationStudy(NamedTuple):
    """What :func:`calibration_study` returns.

    Attributes:
        thresholds: The calibrated thresholds (N m): ``base`` of ``base + scale * sigma(t)``,
            or constant ones when ``scale`` is 0.
        constant: Constant thresholds calibrated on the same episodes, for comparison.
        scale: The factor on sigma (0: constant thresholds).
        results: JSON-serializable tables: per set (``calibration``, ``fresh_fault_free``,
            ``random``, ``paper``) ``{"summary", "episodes"}`` of
            :func:`flexarm_gym.monitor.calibration.evaluate_traces`; ``paper_events``
            (:func:`flexarm_gym.monitor.calibration.event_detections`) and ``paper_event_table``
            (:func:`flexarm_gym.monitor.calibration.event_table`); ``constant_thresholds`` (the same
            with the constant thresholds: summaries of the fresh and random sets, paper events
            and their table).
        roc: Per curve label ``{"base_thresholds", "scale", "threshold_factors",
            "false_alarm_rate", "detection_rate"}`` (fresh fault-free set against the random
            suite, the thresholds scaled by each of :data:`ROC_FACTORS`).
        paper_scenarios: The paper-case episodes' scenarios (cases 1-4, once per draw).
        paper_traces: Their traces (e.g. to draw episode 2, case 3 on the first draw).
    """

    thresholds: np.ndarray
    constant: np.ndarray
    scale: float
    results: dict[str, Any]
    roc: dict[str, Any]
    paper_scenarios: list[Scenario]
    paper_traces: ResidualTraces


def calibration_study(
    episodes: int = 100,
    model_error: float | None = 0.05,
    duration: float = 10.0,
    seed: int = 0,
    false_alarm_rate: float = 0.01,
    margin: float = 1.0,
    n_random: int = 40,
    paper_draws: int = 1,
    gain: float = 100.0,
    scale: float = 0.0,
    env_kwargs: dict[str, Any] | None = None,
    monitor_kwargs: dict[str, Any] | None = None,
    roc_model_errors: Sequence[float] = (),
    workers: int = 1,
) -> CalibrationStudy:
    """Calibrate thresholds on fault-free episodes and evaluate them (the script's study).

    Seeds: calibration ``seed``, a fresh fault-free set ``seed + 1``, the random suite
    ``seed + 2``, the paper cases ``seed + 3`` (each derived per episode, see
    :func:`residual_traces`). The random suite is the scenarios with events among
    ``ScenarioDistribution.for_duration(duration).sample_many(n_random, seed)``; the paper cases
    run for :data:`PAPER_DURATION` on ``paper_draws`` plants each (cases 1-4, then again).

    Args:
        episodes: Fault-free calibration episodes (and as many fresh ones).
        model_error: Relative std of the plant's lumped constants (None or 0: exact).
        duration: Episode length (s) of the fault-free sets and the random suite.
        seed: Base seed.
        false_alarm_rate: Target episode false-alarm rate.
        margin: Factor on the calibrated thresholds.
        n_random: Random scenarios drawn (those without events are left out).
        paper_draws: Plants drawn per paper case.
        gain: The monitor's Kr (1/s).
        scale: The factor on sigma of state-dependent thresholds (0: constant ones; > 0
            needs ``monitor_kwargs["uncertainty"]``).
        env_kwargs: As for :func:`residual_traces`.
        monitor_kwargs: As for :func:`residual_traces`.
        roc_model_errors: More model errors to draw ROC curves at (each recalibrated, no
            margin).
        workers: Processes to run the episodes in.

    Returns:
        The study.

    Raises:
        ValueError: If an argument is invalid; the message names it and its value.
    """
    episodes = positive_int("episodes", episodes)
    seed = nonnegative_int("seed", seed)
    paper_draws = positive_int("paper_draws", paper_draws)
    n_random = nonnegative_int("n_random", n_random)
    positive_number("margin", margin)
    batch = _batch(duration, model_error, gain, workers, env_kwargs, monitor_kwargs)
    roc_errors = [
        optional_fraction("roc_model_errors entry", err, MAX_MODEL_ERROR)
        for err in roc_model_errors
    ]
    randoms = [
        s
        for s in ScenarioDistribution.for_duration(batch.duration).sample_many(n_random, seed)
        if s.onset_time() is not None
    ]
    if not randoms:
        raise ValueError(
            f"n_random={n_random} drew no scenario with events; the random suite needs one"
        )
    # Episode 2 is case 3 on the first draw (the script's figure).
    papers = [paper_case(k) for _ in range(paper_draws) for k in (1, 2, 3, 4)]
    fault_free = [Scenario(name="fault_free")] * episodes

    # Every set of the study, (name, duration, model error, base seed, scenarios). The sets of
    # one duration and model error run as one batch, side by side on the vector env.
    sets = [
        ("calibration", batch.duration, batch.model_error, seed, fault_free),
        ("fresh", batch.duration, batch.model_error, seed + 1, fault_free),
        ("random", batch.duration, batch.model_error, seed + 2, randoms),
        ("paper", PAPER_DURATION, batch.model_error, seed + 3, papers),
    ]
    for j, err in enumerate(roc_errors):
        sets += [
            (f"roc {j} calibration", batch.duration, err, seed, fault_free),
            (f"roc {j} fresh", batch.duration, err, seed + 1, fault_free),
            (f"roc {j} random", batch.duration, err, seed + 2, randoms),
        ]
    traces: dict[str, ResidualTraces] = {}
    for key in dict.fromkeys((d, err) for _, d, err, _, _ in sets):
        group = [(name, s, scenarios) for name, d, err, s, scenarios in sets if (d, err) == key]
        run = batch._replace(duration=key[0], model_error=key[1])
        for (name, _, _), tr in zip(
            group, _set_traces(run, [(s, scenarios) for _, s, scenarios in group]), strict=True
        ):
            traces[name] = tr
    calib, fresh, rand_tr, paper_tr = (
        traces[k] for k in ("calibration", "fresh", "random", "paper")
    )
    thresholds = calibrate_thresholds(calib, false_alarm_rate, margin=margin, scale=scale)
    constant = calibrate_thresholds(calib, false_alarm_rate, margin=margin)

    results: dict[str, Any] = {}
    for name, tr in (
        ("calibration", calib),
        ("fresh_fault_free", fresh),
        ("random", rand_tr),
        ("paper", paper_tr),
    ):
        rows, summary = evaluate_traces(thresholds, tr, scale)
        results[name] = {"summary": summary, "episodes": rows}
    results["paper_events"] = event_detections(thresholds, paper_tr, scale)
    # The same study with constant thresholds, for comparison.
    constant_events = event_detections(constant, paper_tr)
    results["constant_thresholds"] = {
        "thresholds": constant.tolist(),
        "fresh_fault_free": evaluate_traces(constant, fresh)[1],
        "random": evaluate_traces(constant, rand_tr)[1],
        "paper_events": constant_events,
    }
    results["paper_event_table"] = event_table(
        papers, results["paper_events"], results["paper"]["episodes"]
    )
    results["constant_thresholds"]["paper_event_table"] = event_table(papers, constant_events)

    # ROC: the thresholds (constant, and state-dependent if calibrated) scaled together.
    curves = [("constant", 0.0, constant, fresh, rand_tr)]
    if scale:
        curves.append((f"base + {scale:g} sigma", scale, thresholds, fresh, rand_tr))
    for j, err in enumerate(roc_errors):
        base = calibrate_thresholds(traces[f"roc {j} calibration"], false_alarm_rate, scale=scale)
        curves.append(
            (f"model error {err or 0.0:.0%}", scale, base, traces[f"roc {j} fresh"],
             traces[f"roc {j} random"])
        )  # fmt: skip
    roc: dict[str, Any] = {}
    for label, sc, base, ff_tr, f_tr in curves:
        fa_rate, det_rate = roc_curve(
            episode_maxima(ff_tr.excess(sc)),
            faulty_maxima_after_onset(f_tr, sc),
            ROC_FACTORS[:, None] * base,
        )
        roc[label] = {
            "base_thresholds": base.tolist(),
            "scale": sc,
            "threshold_factors": ROC_FACTORS.tolist(),
            "false_alarm_rate": fa_rate.tolist(),
            "detection_rate": det_rate.tolist(),
        }
    return CalibrationStudy(thresholds, constant, scale, results, roc, papers, paper_tr)
