"""The calibration's episodes: PD + ResidualMonitor runs whose residual traces it scores.

:func:`residual_traces` runs the paper's PD on
:class:`flexarm_gym.wrappers.ResidualMonitor` over a batch of (fault-free or given) scenarios
and records, per control step, the peak |r_theta| over the step's sensor samples
(``info["residual_peak"]``, so no 1 ms sample is missed) and sigma, the residual the monitor's
parameter uncertainty explains (``info["residual_uncertainty"]``, with
``monitor_kwargs={"uncertainty": ...}``). :func:`evaluate` runs scenarios and scores
thresholds on them. The statistics themselves (thresholds, evaluation tables, ROC) are the
core's, :mod:`flexarm_gym.calibration`, which takes the traces in.

Steps inside the monitor's ``blanking`` window are recorded as NaN (the statistics ignore
them), and so are the steps after an episode that terminated early.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from flexarm_gym.agents.pd import PDController
from flexarm_gym.agents.rollout import TraceRecorder, run_episode, run_jobs
from flexarm_gym.calibration import (
    ResidualTraces,
    _model_error,
    _nonnegative_int,
    _positive_float,
    _positive_int,
    _thresholds,
    calibrate_thresholds,
    episode_maxima,
    evaluate_traces,
    event_detections,
    event_table,
    faulty_maxima_after_onset,
    roc_curve,
)
from flexarm_gym.env import FlexarmEnv
from flexarm_gym.scenario import Scenario, ScenarioDistribution, paper_case
from flexarm_gym.wrappers.residual_monitor import ResidualMonitor

__all__ = [
    "PAPER_DURATION",
    "ROC_FACTORS",
    "CalibrationStudy",
    "TraceChunk",
    "calibration_study",
    "evaluate",
    "residual_traces",
]

#: Length of the paper-case episodes of :func:`calibration_study` (s): the paper's.
PAPER_DURATION = 30.0

#: The common factors on the thresholds along a ROC curve of :func:`calibration_study`.
ROC_FACTORS = np.logspace(-2.0, 2.0, 121)

#: The info entries a calibration episode records per control step.
TRACE_KEYS = ("residual_peak", "residual_uncertainty", "threshold", "u_delivered", "u_commanded",
              "time")  # fmt: skip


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
    """A job of :func:`residual_traces`: episodes that one worker runs in one env.

    Attributes:
        episodes: (index in the batch, scenario) pairs.
        seed: The batch's base seed (episode i resets with ``episode_seed(seed, i)``).
        duration: Episode length (s).
        model_error: Relative std of the plant's lumped constants (None: exact).
        gain: The monitor's Kr (1/s).
        env_kwargs: More FlexarmEnv arguments.
        monitor_kwargs: More ResidualMonitor arguments.
    """

    episodes: tuple[tuple[int, Scenario], ...]
    seed: int
    duration: float
    model_error: float | None
    gain: float
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    monitor_kwargs: dict[str, Any] = field(default_factory=dict)


def run_trace_chunk(
    chunk: TraceChunk,
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Run the episodes of a chunk; per episode (index, |r| peak, u_F, time, sigma) arrays."""
    # An unreachable threshold: the monitor only records; no isolation search runs.
    monitor = ResidualMonitor(
        FlexarmEnv(duration=chunk.duration, model_error=chunk.model_error, **chunk.env_kwargs),
        gain=chunk.gain,
        threshold=1e12,
        **chunk.monitor_kwargs,
    )
    env = TraceRecorder(monitor, TRACE_KEYS, include_reset=False)
    pd = PDController(env)
    base = env.unwrapped
    n_steps = int(round(chunk.duration / (base.sim_dt * base.action_repeat)))
    out = []
    try:
        for index, scenario in chunk.episodes:
            episode = run_episode(
                env, pd, [env], seed=episode_seed(chunk.seed, index),
                options={"scenario": scenario}, max_steps=n_steps,
            )  # fmt: skip
            trace = episode.records[0]
            k = episode.steps
            r = np.full((n_steps, 2), np.nan)
            sigma = np.full((n_steps, 2), np.nan)
            uf = np.full((n_steps, 2), np.nan)
            t = np.full(n_steps, np.nan)
            # inf thresholds: inside the blanking window
            live = np.all(np.isfinite(trace["threshold"].reshape(k, -1)), axis=1)
            r[:k][live] = trace["residual_peak"][live]
            sigma[:k][live] = trace["residual_uncertainty"][live]
            uf[:k] = trace["u_delivered"] - trace["u_commanded"]
            t[:k] = trace["time"]
            out.append((index, r, uf, t, sigma))
    finally:
        env.close()
    return out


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
    """Record |r_theta| of the PD + ResidualMonitor closed loop over a batch of episodes.

    Each episode resets with its own seed derived from ``(seed, i)``, so with ``model_error``
    each draws its own perturbed plant (the monitor keeps the nominal model). The episodes
    are dealt to ``workers`` chunks (episode i to chunk i mod workers), each run in one env
    by :func:`flexarm_gym.agents.rollout.run_jobs`.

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
        n_episodes = _positive_int("n_episodes", n_episodes)
    seed = _nonnegative_int("seed", seed)
    duration = _positive_float("duration", duration)
    model_error = _model_error(model_error)
    gain = _positive_float("gain", gain)
    workers = _positive_int("workers", workers)
    env_kwargs = dict(env_kwargs or {})
    clash = {"duration", "model_error"} & set(env_kwargs)
    if clash:
        raise ValueError(f"env_kwargs must not set {sorted(clash)}; use the arguments")
    monitor_kwargs = dict(monitor_kwargs or {})
    clash = {"gain", "threshold", "env"} & set(monitor_kwargs)
    if clash:
        raise ValueError(f"monitor_kwargs must not set {sorted(clash)}; use the arguments")
    scenarios = _scenario_list(scenario, n_episodes)
    if not scenarios:
        raise ValueError("residual_traces needs at least one scenario")
    episodes = list(enumerate(scenarios))
    n_chunks = 1 if len(episodes) == 1 else workers
    chunks = [
        TraceChunk(
            tuple(episodes[w::n_chunks]),
            seed,
            duration,
            model_error,
            gain,
            env_kwargs,
            monitor_kwargs,
        )  # fmt: skip
        for w in range(n_chunks)
        if episodes[w::n_chunks]
    ]
    parts = run_jobs(run_trace_chunk, chunks, workers=len(chunks))
    results = sorted((item for part in parts for item in part), key=lambda item: item[0])
    residual = np.stack([item[1] for item in results])
    fault_torque = np.stack([item[2] for item in results])
    times = np.stack([item[3] for item in results])
    uncertainty = np.stack([item[4] for item in results])
    time = np.nanmax(times, axis=0) if np.all(np.any(np.isfinite(times), axis=0)) else times[0]
    return ResidualTraces(residual, time, fault_torque, scenarios, uncertainty)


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

    The scoring is :func:`flexarm_gym.calibration.evaluate_traces` on the traces of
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
    th = _thresholds(thresholds)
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
            :func:`flexarm_gym.calibration.evaluate_traces`; ``paper_events``
            (:func:`flexarm_gym.calibration.event_detections`) and ``paper_event_table``
            (:func:`flexarm_gym.calibration.event_table`); ``constant_thresholds`` (the same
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
    paper_draws = _positive_int("paper_draws", paper_draws)
    n_random = _nonnegative_int("n_random", n_random)
    randoms = [
        s
        for s in ScenarioDistribution.for_duration(duration).sample_many(n_random, seed)
        if s.onset_time() is not None
    ]
    if not randoms:  # refused now, not after the calibration episodes
        raise ValueError(
            f"n_random={n_random} with seed {seed} draws no scenario with events: the random "
            "suite (ROC, detection rates) needs at least one"
        )
    # Episode 2 is case 3 on the first draw (the script's figure).
    papers = [paper_case(k) for _ in range(paper_draws) for k in (1, 2, 3, 4)]

    def traces(n: int | None, seed: int, duration: float, err: Any, scenario: Any = None):
        return residual_traces(
            n, seed, duration, err, scenario=scenario, gain=gain, workers=workers,
            env_kwargs=env_kwargs, monitor_kwargs=monitor_kwargs,
        )  # fmt: skip

    calib = traces(episodes, seed, duration, model_error)
    thresholds = calibrate_thresholds(calib, false_alarm_rate, margin=margin, scale=scale)
    constant = calibrate_thresholds(calib, false_alarm_rate, margin=margin)
    fresh = traces(episodes, seed + 1, duration, model_error)
    rand_tr = traces(None, seed + 2, duration, model_error, randoms)
    paper_tr = traces(None, seed + 3, PAPER_DURATION, model_error, papers)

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
    for err in roc_model_errors:
        err = float(err)
        ff_err = traces(episodes, seed + 1, duration, err)
        f_err = traces(None, seed + 2, duration, err, randoms)
        base = calibrate_thresholds(
            traces(episodes, seed, duration, err), false_alarm_rate, scale=scale
        )
        curves.append((f"model error {err:.0%}", scale, base, ff_err, f_err))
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
