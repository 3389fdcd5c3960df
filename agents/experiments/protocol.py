"""The evaluation protocol: aggregate the comparison's rows over runs and scenarios with rliable.

The comparison (:mod:`flexarm_gym.agents.experiments.evaluation`) scores every run (training seed)
of every method on every scenario of the held-out suite. This module turns those rows into what
a reader can judge, following Agarwal et al. (2021), "Deep RL at the edge of the statistical
precipice", through their ``rliable`` package (the ``eval`` extra):

* the score of a run on a scenario (:func:`scenario_score`) is its post-onset RMSE of theta_c
  (rad) on a scenario with events, its whole-episode RMSE on one without: lower is better
  (rliable's functions rank higher scores first, so they are given the negated scores where
  the direction matters);
* scores are (runs x scenarios) matrices per method (:func:`score_matrices`), over a group of
  scenarios (:func:`scenario_groups`: all, fault-free, faulted, each fault kind and contacts,
  each paper case);
* the interquartile mean (IQM) and the mean, with 95 % stratified-bootstrap confidence
  intervals (:func:`aggregate_intervals`): rliable resamples the runs of each scenario
  (``task_bootstrap=False``, the paper's recommendation), and, as a second interval,
  the runs and the scenarios (``task_bootstrap=True``);
* the probability of improvement P(X better than Y) of one method over another, averaged
  over scenarios, with its interval (:func:`improvement_probabilities`);
* performance profiles: the fraction of (run, scenario) scores at or below a threshold tau,
  with intervals (:func:`performance_profiles`);
* paired per-scenario differences of the run-mean scores (:func:`paired_differences`).

What the intervals show and what they do not. The run-bootstrap interval is the uncertainty
from the finite number of training seeds on this fixed suite: with one run per method it has
zero width, which says nothing about seed-to-seed variation, only that none was measured. The
scenario-bootstrap interval adds the uncertainty from the finite sample of scenarios. Neither
covers a different scenario distribution, other training budgets or hyperparameters, or the
variation between machines. :func:`evaluation_report` records the runs per method so every
table can say so.

Every bootstrap is seeded: rliable draws its resamples from numpy's global generator, so each
interval is computed with that generator seeded from ``seed`` (and restored afterwards), one
method at a time; the numbers do not depend on which other methods are in the report.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from flexarm_gym.agents.learned import FLAVOUR_SPECS
from flexarm_gym.scenario import Scenario

__all__ = [
    "CRITERIA",
    "DEFAULT_REPS",
    "criteria_markdown",
    "leaderboard",
    "leaderboard_markdown",
    "median_runs",
    "aggregate_intervals",
    "checks_markdown",
    "default_pairs",
    "duplicate_scenarios",
    "headline_checks",
    "handback_candidates",
    "headline_method",
    "provisional_headline",
    "regret_scenarios",
    "residual_methods",
    "safety_markdown",
    "counted_terminations",
    "terminations_per_run",
    "unavoidable_terminations",
    "evaluation_report",
    "improvement_probabilities",
    "improvement_probability",
    "iqm",
    "paired_differences",
    "performance_profiles",
    "report_markdown",
    "scenario_groups",
    "scenario_score",
    "score_matrices",
    "set_before_onset",
]

#: Bootstrap replications of every interval.
DEFAULT_REPS = 2000

#: Coverage of the intervals.
CONFIDENCE = 0.95

#: Prefix of the recovery scenarios' names (the evaluation's ``recovery_scenarios``): the
#: ``recovery`` group, in no other group.
RECOVERY_PREFIX = "recovery_"

#: The groups of the report's summary tables and figures, in order.
MAIN_GROUPS = ("all", "fault_free", "faulted")


def _rliable() -> tuple[Any, Any]:
    try:
        from rliable import library, metrics
    except ImportError as err:  # pragma: no cover - depends on the installed extras
        raise ImportError(
            "the evaluation protocol needs rliable: pip install 'flexarm-gym[eval]'"
        ) from err
    return library, metrics


@contextlib.contextmanager
def _global_seed(seed: int) -> Iterator[None]:
    """Seed numpy's global generator (rliable's resampling draws from it), then restore it."""
    state = np.random.get_state()  # noqa: NPY002  (rliable uses the legacy global generator)
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def iqm(scores: np.ndarray) -> float:
    """The IQM of rliable's ``metrics.aggregate_iqm``: scipy's 25 % trim_mean of all scores.

    The same arithmetic without scipy's per-call argument handling, which costs about a
    millisecond, a thousand times the sum itself: the bootstrap calls it thousands of times.
    """
    flat = np.sort(np.asarray(scores, dtype=float), axis=None)
    cut = int(0.25 * flat.size)
    return float(np.mean(flat[cut : flat.size - cut]))


def improvement_probability(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """The ``metrics.probability_of_improvement`` of rliable, of X over Y, vectorized.

    Per scenario the Mann-Whitney U of X's runs against Y's divided by the number of pairs
    (P(x > y) + P(x = y) / 2), averaged over scenarios: what rliable computes with one scipy
    call per scenario.
    """
    x = np.asarray(scores_x, dtype=float)[:, None, :]
    y = np.asarray(scores_y, dtype=float)[None, :, :]
    return float(np.mean(np.mean((x > y) + 0.5 * (x == y), axis=(0, 1))))


def _percentile_bounds(values: np.ndarray) -> tuple[float, float]:
    """The percentile interval of ``arch``'s ``conf_int`` (rliable's method), of one column.

    The percentiles are computed as ``arch`` computes them (100 times alpha and 1 - alpha,
    numpy's linear interpolation), so the bounds are the same floats.
    """
    alpha = (1.0 - CONFIDENCE) / 2.0
    low, high = np.percentile(values, [100 * alpha, 100 * (1.0 - alpha)])
    return float(low), float(high)


@functools.lru_cache(maxsize=32)
def _stratified_indices(
    shape: tuple[int, int], reps: int, seed: int, task_bootstrap: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The resamples of rliable's ``StratifiedBootstrap`` of a (runs x scenarios) matrix.

    The same draws in the same order as rliable's ``update_indices`` (one
    ``np.random.choice`` of the runs per replication, then, with ``task_bootstrap``, one of
    the scenarios) from numpy's global generator seeded with ``seed``: replication k picks
    ``matrix[runs[k], scenarios[k]]``. Without ``task_bootstrap`` every draw has the same
    bound, and one ``randint`` of all of them gives the same numbers as rliable's sequence
    of ``choice`` (the tests compare them). They depend on the shape alone, so every method
    of a group shares them (cached, read-only).

    Returns:
        (runs (reps, n_runs, n_scenarios), scenarios (reps, 1, n_scenarios)) index arrays.
    """
    n_runs, n_scenarios = shape
    scenarios = np.broadcast_to(np.arange(n_scenarios), (reps, 1, n_scenarios)).copy()
    with _global_seed(seed):
        if not task_bootstrap:
            runs = np.random.randint(0, n_runs, size=(reps, n_runs, n_scenarios))  # noqa: NPY002
        else:
            runs = np.empty((reps, n_runs, n_scenarios), dtype=np.intp)
            for k in range(reps):
                runs[k] = np.random.choice(n_runs, shape, replace=True)  # noqa: NPY002
                scenarios[k] = np.random.choice(n_scenarios, (1, n_scenarios))  # noqa: NPY002
    runs.flags.writeable = scenarios.flags.writeable = False
    return runs, scenarios


@functools.lru_cache(maxsize=32)
def _independent_indices(
    shapes: tuple[tuple[int, int], tuple[int, int]], reps: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The run resamples of rliable's ``StratifiedIndependentBootstrap`` of two matrices.

    Per replication one ``np.random.choice`` of X's runs, then one of Y's, as rliable draws
    them from numpy's global generator seeded with ``seed`` (with as many runs of X as of Y,
    one ``randint`` of them all: the same numbers). Cached, read-only.

    Returns:
        (X's run indices (reps, n_runs_x, n_scenarios), Y's (reps, n_runs_y, n_scenarios)).
    """
    (nx, s), (ny, _) = shapes
    with _global_seed(seed):
        if nx == ny:
            both = np.random.randint(0, nx, size=(reps, 2, nx, s))  # noqa: NPY002
            x, y = both[:, 0], both[:, 1]
        else:
            x = np.empty((reps, nx, s), dtype=np.intp)
            y = np.empty((reps, ny, s), dtype=np.intp)
            for k in range(reps):
                x[k] = np.random.choice(nx, (nx, s), replace=True)  # noqa: NPY002
                y[k] = np.random.choice(ny, (ny, s), replace=True)  # noqa: NPY002
    x.flags.writeable = y.flags.writeable = False
    return x, y


def _check_reps(reps: Any) -> int:
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 10:
        raise ValueError(f"reps must be an int >= 10, got {reps!r}")
    return reps


# --------------------------------------------------------------------------------------------
# Scores
# --------------------------------------------------------------------------------------------


def scenario_score(row: Mapping[str, Any]) -> float:
    """The protocol's score of one row (rad, lower is better).

    The post-onset RMSE on a scenario with events, the whole-episode RMSE on one without
    (and on an episode that ended before the first onset, as a short test run can). A
    terminated episode keeps the RMSE of the steps it ran (its termination is counted apart).

    Raises:
        ValueError: If the row has no finite score.
    """
    post = row["rmse_post_onset"]
    value = post if post is not None else row["rmse"]
    if value is None or not math.isfinite(float(value)):
        raise ValueError(
            f"row of {row['run']!r} on {row['scenario']!r} has no finite score ({value!r})"
        )
    return float(value)


def median_runs(rows: Sequence[Mapping[str, Any]], scenario: str) -> dict[str, str]:
    """Each method's median run by its score on one scenario: method -> run name.

    The run ranked ``(n - 1) // 2`` by :func:`scenario_score` (the lower median with an even
    number of runs; ties by run name), so a figure of one run per method shows a typical
    run, neither the best nor the worst seed.

    Args:
        rows: The comparison's rows.
        scenario: The scenario's name (methods without a row on it are left out).
    """
    scored: dict[str, list[tuple[float, str]]] = {}
    for r in rows:
        if r["scenario"] == scenario:
            scored.setdefault(str(r["policy"]), []).append((scenario_score(r), str(r["run"])))
    return {m: sorted(runs)[(len(runs) - 1) // 2][1] for m, runs in scored.items()}


def duplicate_scenarios(suite: Sequence[Scenario]) -> dict[str, str]:
    """The scenarios whose events repeat an earlier scenario's: name -> that one's name.

    Every episode of the comparison starts from the same reset, so two scenarios that differ
    only in name (the same faults, contacts and sensor faults) are the same episode with the
    same rows. The random draws that come out event-free repeat ``fault_free`` this way.
    Counting such a copy as a scenario of its own would weigh that episode twice and narrow
    the scenario bootstrap's intervals, so :func:`scenario_groups` leaves it out.

    Args:
        suite: The scenarios.
    """
    first: dict[str, str] = {}
    copies: dict[str, str] = {}
    for s in suite:
        events = {k: v for k, v in s.to_dict().items() if k != "name"}
        key = json.dumps(events, sort_keys=True)
        if key in first:
            copies[s.name] = first[key]
        else:
            first[key] = s.name
    return copies


def scenario_groups(suite: Sequence[Scenario]) -> dict[str, list[str]]:
    """The groups of scenarios the protocol reports on, by name.

    A scenario that repeats an earlier one's events (:func:`duplicate_scenarios`) is the
    same episode, and is in no group.

    Args:
        suite: The scenarios.

    Returns:
        ``all``; ``fault_free`` (no fault, no contact) and ``faulted`` (at least one); one
        ``kind:<kind>`` per fault kind present and ``kind:contact``, each holding the
        scenarios with at least one such event (a scenario with two kinds is in both); one
        group per paper case present (``paper_case_<k>``); ``recovery``, the scenarios named
        ``recovery_...`` (:func:`flexarm_gym.agents.experiments.evaluation.recovery_scenarios`),
        which are in no other group. Empty groups are left out.
    """
    names = [s.name for s in suite]
    if len(set(names)) != len(names):
        raise ValueError(f"the suite's scenario names must be unique, got {names}")
    copies = duplicate_scenarios(suite)
    suite = [s for s in suite if s.name not in copies]
    # The recovery scenarios are scored on their own: the other groups stay those of the
    # suite without them, so adding the group changes none of their scores.
    recovery = [s.name for s in suite if s.name.startswith(RECOVERY_PREFIX)]
    suite = [s for s in suite if not s.name.startswith(RECOVERY_PREFIX)]
    names = [s.name for s in suite]
    groups: dict[str, list[str]] = {"all": names}
    groups["fault_free"] = [s.name for s in suite if not s.faults and not s.contacts]
    groups["faulted"] = [s.name for s in suite if s.faults or s.contacts]
    kinds = sorted({f.kind for s in suite for f in s.faults})
    for kind in kinds:
        groups[f"kind:{kind}"] = [s.name for s in suite if any(f.kind == kind for f in s.faults)]
    groups["kind:contact"] = [s.name for s in suite if s.contacts]
    for s in suite:
        if s.name.startswith("paper_case_"):
            groups[s.name] = [s.name]
    groups["recovery"] = recovery
    return {name: members for name, members in groups.items() if members}


def score_matrices(
    rows: Sequence[Mapping[str, Any]], methods: Sequence[str], scenarios: Sequence[str]
) -> dict[str, np.ndarray]:
    """Scores per method as (runs x scenarios) matrices, runs sorted by name.

    Args:
        rows: The comparison's rows.
        methods: The methods (the rows' ``policy``).
        scenarios: The scenarios, in column order.

    Returns:
        method -> float array (n_runs, n_scenarios).

    Raises:
        ValueError: If a method has no rows, a run misses a scenario or has it twice.
    """
    out: dict[str, np.ndarray] = {}
    for method in methods:
        mine = [r for r in rows if r["policy"] == method]
        runs = sorted({str(r["run"]) for r in mine})
        if not runs:
            raise ValueError(f"no rows of method {method!r}")
        cell: dict[tuple[str, str], float] = {}
        for r in mine:
            key = (str(r["run"]), str(r["scenario"]))
            if key in cell:
                raise ValueError(f"two rows of run {key[0]!r} on scenario {key[1]!r}")
            cell[key] = scenario_score(r) if key[1] in scenarios else math.nan
        missing = [(run, s) for run in runs for s in scenarios if (run, s) not in cell]
        if missing:
            raise ValueError(f"method {method!r} has no rows for {missing[:3]}")
        out[method] = np.array([[cell[(run, s)] for s in scenarios] for run in runs])
    return out


# --------------------------------------------------------------------------------------------
# Aggregates
# --------------------------------------------------------------------------------------------


def _interval(point: float, bounds: Any) -> dict[str, float]:
    return {"point": float(point), "low": float(bounds[0]), "high": float(bounds[1])}


def aggregate_intervals(
    scores: Mapping[str, np.ndarray],
    reps: int = DEFAULT_REPS,
    seed: int = 0,
    task_bootstrap: bool = False,
) -> dict[str, dict[str, dict[str, float]]]:
    """IQM and mean of each method's scores with 95 % stratified-bootstrap intervals.

    rliable's ``get_interval_estimates`` (percentile method) computed in one pass: the same
    resamples (:func:`_stratified_indices`) and the same statistics on each, so the same
    intervals to the last bit (the tests compare them with rliable's), without rliable's
    Python loop over the replications.

    Args:
        scores: method -> (runs x scenarios) scores.
        reps: Bootstrap replications.
        seed: Seed of the resampling.
        task_bootstrap: Resample the scenarios too (rliable's ``task_bootstrap``).

    Returns:
        method -> {"iqm": {"point", "low", "high"}, "mean": {...}}.
    """
    _, metrics = _rliable()
    reps = _check_reps(reps)
    out = {}
    for method, matrix in scores.items():
        matrix = np.asarray(matrix, dtype=float)
        runs, columns = _stratified_indices(matrix.shape, reps, seed, task_bootstrap)
        resampled = np.ascontiguousarray(matrix[runs, columns])  # (reps, runs, scenarios)
        out[method] = {
            "iqm": _interval(
                metrics.aggregate_iqm(matrix), _percentile_bounds(_batched_iqm(resampled))
            ),
            "mean": _interval(
                metrics.aggregate_mean(matrix), _percentile_bounds(_batched_mean(resampled))
            ),
        }
    return out


def _batched_iqm(resampled: np.ndarray) -> np.ndarray:
    """:func:`iqm` of each replication of a (reps, runs, scenarios) array (the same floats)."""
    flat = np.sort(resampled.reshape(resampled.shape[0], -1), axis=1)
    cut = int(0.25 * flat.shape[1])
    return flat[:, cut : flat.shape[1] - cut].mean(axis=1)


def _batched_mean(resampled: np.ndarray) -> np.ndarray:
    """The ``aggregate_mean`` of rliable (mean over runs, then over scenarios) per replication.

    Summed in rliable's order (the runs of each scenario, then the scenarios' means), which
    is what makes the floats equal to rliable's: the mean of all the numbers at once rounds
    differently.
    """
    return resampled.mean(axis=1).mean(axis=1)


def improvement_probabilities(
    scores: Mapping[str, np.ndarray],
    pairs: Sequence[tuple[str, str]],
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """P(X scores better, i.e. lower, than Y) per pair, averaged over scenarios, with intervals.

    rliable's probability of improvement (the Mann-Whitney statistic of the runs of X and Y
    on each scenario, averaged over scenarios; a tie counts one half) on the negated scores,
    the interval by its stratified independent bootstrap of each method's runs: the same
    resamples (:func:`_independent_indices`) and the same statistic
    (:func:`improvement_probability`) on all of them at once, so rliable's interval to the
    last bit.

    Args:
        scores: method -> (runs x scenarios) scores.
        pairs: (X, Y) method pairs.
        reps: Bootstrap replications.
        seed: Seed of the resampling.

    Returns:
        ``"X>Y"`` -> {"point", "low", "high"}.
    """
    reps = _check_reps(reps)
    out = {}
    for x, y in pairs:
        data = [-np.asarray(scores[x], dtype=float), -np.asarray(scores[y], dtype=float)]
        rx, ry = _independent_indices((data[0].shape, data[1].shape), reps, seed)
        columns = np.arange(data[0].shape[1])
        values = _batched_improvement(data[0][rx, columns], data[1][ry, columns])
        # rliable's point estimate, vectorized (the same float: the tests compare them).
        point = improvement_probability(*data)
        out[f"{x}>{y}"] = _interval(point, _percentile_bounds(values))
    return out


def _batched_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`improvement_probability` of each replication of (reps, runs, scenarios) arrays.

    The per-scenario sums count halves, exact in any order; the divisions and the mean over
    scenarios are those of :func:`improvement_probability`, so the floats are the same.
    """
    a, b = x[:, :, None, :], y[:, None, :, :]
    per_scenario = np.mean((a > b) + 0.5 * (a == b), axis=(1, 2))
    return per_scenario.mean(axis=1)


def performance_profiles(
    scores: Mapping[str, np.ndarray],
    taus: Sequence[float],
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> dict[str, dict[str, list[float]]]:
    """Fraction of (run, scenario) scores at or below each tau, with 95 % intervals.

    rliable's ``create_performance_profile`` with the profile "score <= tau" (a score is an
    error, lower is better), resampling the runs of each scenario: the same resamples
    (:func:`_stratified_indices`) counted all at once, so rliable's intervals to the last bit.

    Args:
        scores: method -> (runs x scenarios) scores.
        taus: Thresholds (rad).
        reps: Bootstrap replications.
        seed: Seed of the resampling.

    Returns:
        method -> {"profile": [...], "low": [...], "high": [...]}, one entry per tau.
    """
    reps = _check_reps(reps)
    taus = np.asarray(taus, dtype=float)
    out = {}
    for method, matrix in scores.items():
        matrix = np.asarray(matrix, dtype=float)
        runs, columns = _stratified_indices(matrix.shape, reps, seed, False)
        flat = np.sort(matrix[runs, columns].reshape(reps, -1), axis=1)
        # The fraction at most tau: a count of booleans over runs x scenarios, exact in any
        # order, divided by their number as numpy's mean divides.
        counts = np.stack([np.searchsorted(row, taus, side="right") for row in flat])
        values = counts / flat.shape[1]
        bounds = [_percentile_bounds(values[:, i]) for i in range(taus.size)]
        profile = np.mean(matrix[..., None] <= taus[None, None, :], axis=(0, 1))
        out[method] = {
            "profile": [float(v) for v in profile],
            "low": [b[0] for b in bounds],
            "high": [b[1] for b in bounds],
        }
    return out


def paired_differences(
    scores: Mapping[str, np.ndarray],
    x: str,
    y: str,
    scenarios: Sequence[str],
    reps: int = DEFAULT_REPS,
    seed: int = 0,
) -> dict[str, Any]:
    """Per-scenario differences of X's and Y's run-mean scores (X - Y; < 0: X better).

    Args:
        scores: method -> (runs x scenarios) scores.
        x: Method X.
        y: Method Y.
        scenarios: The scenario names of the columns.
        reps: Bootstrap replications of the mean difference's interval.
        seed: Seed of the resampling.

    Returns:
        ``per_scenario`` (name -> difference, rad), ``mean`` with a 95 % percentile-bootstrap
        interval over the scenarios (paired: both methods resampled on the same scenarios),
        ``median``, ``x_better`` (fraction of scenarios with a negative difference) and
        ``n`` (scenarios).
    """
    reps = _check_reps(reps)
    d = np.mean(scores[x], axis=0) - np.mean(scores[y], axis=0)
    if d.shape != (len(scenarios),):
        raise ValueError(f"{len(scenarios)} scenario names for {d.shape[0]} columns")
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, size=(reps, d.size))].mean(axis=1)
    tail = 100.0 * (1.0 - CONFIDENCE) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return {
        "per_scenario": {name: float(v) for name, v in zip(scenarios, d, strict=True)},
        "mean": _interval(d.mean(), (low, high)),
        "median": float(np.median(d)),
        "x_better": float(np.mean(d < 0.0)),
        "n": int(d.size),
    }


# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------


#: The ablation pairs of flavours (X, Y), compared within one training group (algorithm and
#: budget, :func:`flexarm_gym.agents.experiments.evaluation.training_group`): what X adds to Y.
ABLATIONS: tuple[tuple[str, str], ...] = (
    ("compensated_fault_aware", "compensated"),  # observing r, on top of the compensation
    ("compensated_fault_aware", "fault_aware"),  # the compensation, on top of observing r
    ("gated_identified", "compensated_identified"),  # the gate
    ("gated_estimate", "gated_identified"),  # leaving r out of the observation
    ("gated_estimate", "compensated_estimate"),  # the gate, with the estimates observed
    ("gated_estimate", "compensated"),  # the gate and the observed estimates together
    ("compensated_estimate", "compensated"),  # observing the estimates, on the compensation
    ("compensated_identified", "compensated_estimate"),  # observing r beside the estimates
)


def default_pairs(flavours: Mapping[str, tuple[str, str]]) -> list[tuple[str, str]]:
    """The pairs the comparison exists for.

    Each method whose flavour uses the residual (:data:`flexarm_gym.agents.learned.FLAVOUR_SPECS`)
    against the blind method of its own training group (algorithm and budget) and against
    ``comp_pd``; each blind one against ``comp_pd``; and the ablations of :data:`ABLATIONS`
    within one group (e.g.
    ``compensated_fault_aware`` against ``compensated``: what observing r adds on top of the
    compensation). A group with several methods of one flavour pairs each of them.

    Args:
        flavours: learned method -> (training group, flavour): the algorithm and budget
            (:func:`flexarm_gym.agents.experiments.evaluation.training_group`), and the flavour.

    Returns:
        (X, Y) pairs.
    """
    # Several methods can share a group and a flavour (other hyperparameters, say): each
    # is paired, none silently dropped.
    by: dict[tuple[str, str], list[str]] = {}
    for m, v in flavours.items():
        by.setdefault(v, []).append(m)
    pairs: list[tuple[str, str]] = []
    for method, (algo, flavour) in flavours.items():
        spec = FLAVOUR_SPECS.get(flavour)
        if spec is not None and spec.uses_residual:
            pairs += [(method, blind) for blind in by.get((algo, "blind"), [])]
            pairs.append((method, "comp_pd"))
    pairs += [(m, "comp_pd") for m, (_, flavour) in flavours.items() if flavour == "blind"]
    for method, (algo, flavour) in flavours.items():
        pairs += [(method, y) for x, other in ABLATIONS if x == flavour
                  for y in by.get((algo, other), [])]  # fmt: skip
    return pairs


def evaluation_report(
    rows: Sequence[Mapping[str, Any]],
    suite: Sequence[Scenario],
    methods: Sequence[str],
    pairs: Sequence[tuple[str, str]] = (),
    reps: int = DEFAULT_REPS,
    seed: int = 0,
    n_taus: int = 101,
    handback: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """Everything the protocol reports, JSON-serializable.

    Args:
        rows: The comparison's rows (every run of every method on every scenario of
            ``suite``).
        suite: The scenarios.
        methods: The methods, in report order.
        pairs: (X, Y) method pairs for the probabilities of improvement and the paired
            differences (pairs naming a method not in ``methods`` are left out).
        reps: Bootstrap replications of every interval.
        seed: Seed of every bootstrap.
        n_taus: Thresholds of the performance profiles (log-spaced over the scores' range).
        handback: Rows of the learned methods' runs handed back to their inner law at the
            first onset (:func:`flexarm_gym.agents.experiments.evaluation.handback_rows`):
            the terminations and regret they still show were set before any fault existed
            (:func:`set_before_onset`) and count for no criterion.

    Returns:
        ``runs`` (method -> run names), ``groups`` (group -> scenario names),
        ``duplicates`` (:func:`duplicate_scenarios`: the scenarios left out of every group),
        ``terminated`` (method -> group -> count of terminated episodes), ``aggregates`` and
        ``aggregates_scenario_bootstrap`` (group -> :func:`aggregate_intervals`),
        ``improvement`` (group -> :func:`improvement_probabilities`), ``profiles``
        (``taus`` and :func:`performance_profiles` over all scenarios), ``paired``
        (``"X-Y"`` -> :func:`paired_differences` over all scenarios), ``reps``, ``seed``,
        ``confidence``; ``terminated_by_scenario``, ``unavoidable_terminations``,
        ``set_before_onset`` (:func:`set_before_onset`, empty without ``handback``) and,
        with ``comp_pd``, ``regret`` (:func:`regret_scenarios`, those set before the onset
        left out).
    """
    reps = _check_reps(reps)
    methods = list(methods)
    pairs = [(x, y) for x, y in pairs if x in methods and y in methods]
    groups = scenario_groups(suite)
    # Every scored scenario: those of "all", then the recovery group's (in no other group).
    scored = list(dict.fromkeys(n for members in groups.values() for n in members))
    scored_scores = score_matrices(rows, methods, scored)
    runs = {m: sorted({str(r["run"]) for r in rows if r["policy"] == m}) for m in methods}
    column = {name: i for i, name in enumerate(scored)}

    def subset(members: list[str]) -> dict[str, np.ndarray]:
        idx = [column[n] for n in members]
        return {m: scored_scores[m][:, idx] for m in methods}

    # The profiles and the paired differences are over "all", the recovery group apart.
    all_scores = subset(groups["all"])

    report: dict[str, Any] = {
        "score": "post-onset RMSE of theta_c (rad) with events, episode RMSE without",
        "runs": runs,
        "groups": groups,
        "duplicates": duplicate_scenarios(suite),
        "reps": reps,
        "seed": seed,
        "confidence": CONFIDENCE,
        "terminated": {
            m: {
                g: sum(
                    bool(r["terminated"])
                    for r in rows
                    if r["policy"] == m and r["scenario"] in set(members)
                )
                for g, members in groups.items()
            }  # fmt: skip
            for m in methods
        },
        "aggregates": {},
        "aggregates_scenario_bootstrap": {},
        "improvement": {},
    }
    report["terminated_by_scenario"] = {
        m: {n: sum(bool(r["terminated"]) for r in rows if r["policy"] == m and r["scenario"] == n)
            for n in scored}
        for m in methods
    }  # fmt: skip
    report["unavoidable_terminations"] = unavoidable_terminations(
        [r for r in rows if r["policy"] in set(methods)], scored
    )
    report["set_before_onset"] = set_before_onset(rows, handback, scored)
    if "comp_pd" in methods:
        report["regret"] = {
            m: [
                e for e in regret_scenarios(rows, m, scored)
                if e["scenario"] not in report["set_before_onset"].get(m, {}).get("regret", [])
            ]
            for m in methods if m not in ("pd", "comp_pd")
        }  # fmt: skip
    for group, members in groups.items():
        scores = subset(members)
        report["aggregates"][group] = aggregate_intervals(scores, reps, seed)
        report["aggregates_scenario_bootstrap"][group] = aggregate_intervals(
            scores, reps, seed, task_bootstrap=True
        )
        if pairs:
            report["improvement"][group] = improvement_probabilities(scores, pairs, reps, seed)
    values = np.concatenate([m.ravel() for m in all_scores.values()])
    positive = values[values > 0]
    low, high = (positive.min(), positive.max()) if positive.size else (1e-3, 1.0)
    taus = np.geomspace(low * 0.9, high * 1.1, n_taus)
    report["profiles"] = {
        "taus": [float(t) for t in taus],
        "methods": performance_profiles(all_scores, taus, reps, seed),
    }
    report["paired"] = {
        f"{x}-{y}": paired_differences(all_scores, x, y, groups["all"], reps, seed)
        for x, y in pairs
    }
    return report


#: Smallest probability of improvement over the blind policy the headline claim needs.
HEADLINE_IMPROVEMENT = 0.75

#: The criteria of :func:`headline_checks` by name, with their short column titles.
CRITERIA = {
    "faulted_iqm": "faulted IQM CI below blind's and comp_pd's",
    "improvement": f"P(better than blind) >= {HEADLINE_IMPROVEMENT}",
    "paper_cases": "each paper case <= comp_pd",
    "terminations": "terminations per run <= comp_pd's",
    "no_regret": "no scenario above 1.5 x comp_pd + 0.1 rad",
    "fault_free": "fault-free IQM <= blind's",
}

#: The no-regret bound: a method's post-onset RMSE on a scenario may exceed the baseline's
#: by at most this factor ...
REGRET_FACTOR = 1.5
#: ... plus this margin (rad).
REGRET_MARGIN = 0.1


def unavoidable_terminations(
    rows: Sequence[Mapping[str, Any]], scenarios: Sequence[str]
) -> list[str]:
    """The scenarios on which every run of every method in ``rows`` terminated.

    Terminations that no controller avoids (e.g. a motor stuck before any residual exists)
    count for no method in the termination criterion.
    """
    out = []
    for name in scenarios:
        mine = [r for r in rows if r["scenario"] == name]
        if mine and all(bool(r["terminated"]) for r in mine):
            out.append(name)
    return out


def counted_terminations(report: Mapping[str, Any], method: str, group: str = "all") -> int:
    """The terminated episodes of ``method`` over ``group`` that the termination criterion counts.

    The one definition of that count (the criterion, the leaderboard's column and the safety
    table all read it): every terminated episode of the group's scenarios but those no
    controller avoids, i.e. on a scenario where every run of every method terminated
    (``unavoidable_terminations``) or repeated by the run handed back at the first onset
    (``set_before_onset``: set before any fault existed). From the report's
    ``terminated_by_scenario``.
    """
    skip = set(report["unavoidable_terminations"])
    by = report["terminated_by_scenario"][method]
    before = report.get("set_before_onset", {}).get(method, {}).get("terminations", {})
    members = set(report["groups"].get(group, ()))
    return sum(n - before.get(name, 0) for name, n in by.items() if name in members - skip)


def terminations_per_run(report: Mapping[str, Any], method: str, group: str = "all") -> float:
    """The termination criterion's figure: :func:`counted_terminations` per run of ``method``."""
    return counted_terminations(report, method, group) / max(1, len(report["runs"][method]))


def handback_candidates(
    rows: Sequence[Mapping[str, Any]],
    suite: Sequence[Scenario],
    methods: Sequence[str],
    baseline: str = "comp_pd",
) -> dict[str, list[str]]:
    """The scenarios to run handed back (:func:`set_before_onset`), per learned method.

    Those where a run of the method terminated or the method is above the no-regret bound
    (:func:`regret_scenarios`): the only ones the criteria could leave out.

    Args:
        rows: The comparison's rows.
        suite: The scenarios.
        methods: The methods (the baselines are skipped: they have no correction).
        baseline: The method of the no-regret bound.

    Returns:
        method -> scenario names in suite order, for the methods with any.
    """
    groups = scenario_groups(suite)
    scored = list(dict.fromkeys(n for members in groups.values() for n in members))
    out: dict[str, list[str]] = {}
    for method in methods:
        if method in ("pd", "comp_pd"):
            continue
        ended = {r["scenario"] for r in rows if r["policy"] == method and r["terminated"]}
        over = {e["scenario"] for e in regret_scenarios(rows, method, scored, baseline)}
        picked = [n for n in scored if n in ended | over]
        if picked:
            out[method] = picked
    return out


def set_before_onset(
    rows: Sequence[Mapping[str, Any]],
    handback: Sequence[Mapping[str, Any]],
    scenarios: Sequence[str],
    baseline: str = "comp_pd",
) -> dict[str, dict[str, Any]]:
    """What each learned method's runs did before any fault existed: no supervisor's to fix.

    ``handback`` holds the same episodes with the correction 0 from the first onset on
    (:class:`flexarm_gym.agents.experiments.evaluation.HandbackPolicy`): the loop handed to
    its inner law at the earliest moment any supervisor could act. A termination of a run
    that its handed-back episode repeats, and a scenario whose handed-back runs are still
    above the no-regret bound (:func:`regret_scenarios`) where the method's runs are, were set
    before the first onset (e.g. by the torque a motor stuck at its onset locked, before any
    residual existed): the issue's terminations "that no controller avoids", measured
    rather than listed by hand.

    Args:
        rows: The comparison's rows.
        handback: The handed-back rows (``policy``, ``run``, ``scenario`` as in ``rows``).
        scenarios: The scored scenarios.
        baseline: The method of the no-regret bound.

    Returns:
        method -> ``{"terminations": {scenario: runs}, "regret": [scenarios]}``, for the
        methods in ``handback``.
    """
    plain = {(r["policy"], str(r["run"]), r["scenario"]): bool(r["terminated"]) for r in rows}
    base = [r for r in rows if r["policy"] == baseline]
    out: dict[str, dict[str, Any]] = {}
    for method in dict.fromkeys(r["policy"] for r in handback):
        mine = [r for r in handback if r["policy"] == method and r["scenario"] in set(scenarios)]
        terminations: dict[str, int] = {}
        for r in mine:
            if r["terminated"] and plain.get((method, str(r["run"]), r["scenario"])):
                terminations[r["scenario"]] = terminations.get(r["scenario"], 0) + 1
        tried = list(dict.fromkeys(r["scenario"] for r in mine))
        over = {e["scenario"] for e in regret_scenarios(rows, method, tried, baseline)}
        still = regret_scenarios([*base, *mine], method, tried, baseline)
        out[method] = {
            "terminations": terminations,
            "regret": [e["scenario"] for e in still if e["scenario"] in over],
        }
    return out


def regret_scenarios(
    rows: Sequence[Mapping[str, Any]],
    method: str,
    scenarios: Sequence[str],
    baseline: str = "comp_pd",
) -> list[dict[str, Any]]:
    """The scenarios where ``method`` does much worse than ``baseline``: the no-regret check.

    A scenario fails when the method's score (:func:`scenario_score`, the mean over its runs)
    exceeds :data:`REGRET_FACTOR` x the baseline's + :data:`REGRET_MARGIN` rad.

    Returns:
        One dict per failing scenario, in ``scenarios`` order: ``scenario``, ``score`` (the
        mean over runs), ``worst`` (the worst run's), ``runs_over`` (runs above the bound),
        ``baseline`` (its score) and ``bound``.
    """
    out = []
    for name in scenarios:
        base = [
            scenario_score(r) for r in rows if r["policy"] == baseline and r["scenario"] == name
        ]
        mine = [scenario_score(r) for r in rows if r["policy"] == method and r["scenario"] == name]
        if not base or not mine:
            continue
        bound = REGRET_FACTOR * float(np.mean(base)) + REGRET_MARGIN
        score = float(np.mean(mine))
        if score > bound:
            out.append({
                "scenario": name, "score": score, "worst": float(max(mine)),
                "runs_over": sum(x > bound for x in mine), "baseline": float(np.mean(base)),
                "bound": bound,
            })  # fmt: skip
    return out


def headline_checks(
    report: Mapping[str, Any], method: str, blind: str, baseline: str = "comp_pd"
) -> list[dict[str, Any]]:
    """Whether ``method`` earns the headline claim "the residual helps the learner".

    The criteria, each checked on ``report`` (:func:`evaluation_report`):

    1. faulted IQM below ``baseline``'s and ``blind``'s, with 95 % intervals over runs that do
       not overlap (and, reported beside it, over runs + scenarios);
    2. probability of improvement over ``blind`` on the faulted scenarios at least
       :data:`HEADLINE_IMPROVEMENT`;
    3. on each paper case, a mean score over the runs at most ``baseline``'s;
    4. terminated episodes per run over the suite (the ``all`` group) at most ``baseline``'s,
       the scenarios on which every run of every method terminated left out
       (:func:`terminations_per_run`);
    5. no regret: on no scored scenario a mean score over the runs above
       :data:`REGRET_FACTOR` x ``baseline``'s + :data:`REGRET_MARGIN` (:func:`regret_scenarios`);
    6. fault-free IQM no worse than ``blind``'s.

    Args:
        report: The report (with ``method``, ``blind`` and ``baseline`` in it, and the pair
            (``method``, ``blind``) among its pairs).
        method: The fault-aware method.
        blind: Its algorithm's blind method.
        baseline: The non-learned method to beat.

    Returns:
        One dict per criterion: ``name`` (its key in :data:`CRITERIA`), ``criterion``
        (text), ``value`` (what was measured, text) and ``passed`` (bool).
    """
    runs_ci, both_ci = report["aggregates"], report["aggregates_scenario_bootstrap"]
    checks: list[dict[str, Any]] = []

    def add(name: str, criterion: str, value: str, passed: bool) -> None:
        checks.append(
            {"name": name, "criterion": criterion, "value": value, "passed": bool(passed)}
        )

    if "faulted" in runs_ci:
        m, b, c = (runs_ci["faulted"][x]["iqm"] for x in (method, blind, baseline))
        mb, bb, cb = (both_ci["faulted"][x]["iqm"] for x in (method, blind, baseline))
        add(
            "faulted_iqm",
            f"faulted IQM below {baseline}'s and {blind}'s, 95 % CIs over runs not overlapping",
            f"{method} {_ci(m)}, {blind} {_ci(b)}, {baseline} {_ci(c)} (over runs + scenarios: "
            f"{_ci(mb)}, {_ci(bb)}, {_ci(cb)})",
            m["high"] < b["low"] and m["high"] < c["low"],
        )
        improvement = report["improvement"].get("faulted", {}).get(f"{method}>{blind}")
        if improvement is not None:
            add(
                "improvement",
                f"P({method} better than {blind}) on the faulted scenarios >= "
                f"{HEADLINE_IMPROVEMENT}",
                _ci(improvement, 2),
                improvement["point"] >= HEADLINE_IMPROVEMENT,
            )
    cases = sorted(g for g in runs_ci if g.startswith("paper_case_"))
    if cases:
        values = [(g, runs_ci[g][method]["mean"]["point"], runs_ci[g][baseline]["mean"]["point"])
                  for g in cases]  # fmt: skip
        add(
            "paper_cases",
            f"on each paper case at most {baseline}'s score (mean over runs)",
            ", ".join(f"{g.removeprefix('paper_case_')}: {x:.3g} vs {y:.3g}" for g, x, y in values),
            all(x <= y for _, x, y in values),
        )
    if "terminated_by_scenario" in report and baseline in report["runs"]:
        mine, theirs = (terminations_per_run(report, x) for x in (method, baseline))
        skipped = report["unavoidable_terminations"]
        before = report.get("set_before_onset", {}).get(method, {}).get("terminations", {})
        add(
            "terminations",
            f"terminated episodes per run at most {baseline}'s (those no controller avoids "
            "left out)",
            f"{method} {mine:.2g}, {baseline} {theirs:.2g}"
            + (f" (left out: {', '.join(skipped)})" if skipped else "")
            + (
                " (set before the first onset, left out: "
                + ", ".join(f"{n} x{k}" for n, k in before.items()) + ")"
                if before else ""
            ),
            mine <= theirs,
        )  # fmt: skip
    if "regret" in report and method in report["regret"]:
        over = report["regret"][method]
        early = report.get("set_before_onset", {}).get(method, {}).get("regret", [])
        add(
            "no_regret",
            f"on no scenario a mean post-onset RMSE above {REGRET_FACTOR} x {baseline}'s + "
            f"{REGRET_MARGIN} rad",
            ("none" if not over else ", ".join(
                f"{e['scenario']} {e['score']:.3g} > {e['bound']:.3g}" for e in over
            )) + (f" (set before the first onset, left out: {', '.join(early)})" if early else ""),
            not over,
        )  # fmt: skip
    if "fault_free" in runs_ci:
        m, b = (runs_ci["fault_free"][x]["iqm"] for x in (method, blind))
        add(
            "fault_free",
            f"fault-free IQM no worse than {blind}'s",
            f"{method} {_ci(m)}, {blind} {_ci(b)}",
            m["point"] <= b["point"],
        )
    return checks


def residual_methods(
    report: Mapping[str, Any], flavours: Mapping[str, tuple[str, str]]
) -> list[tuple[str, str]]:
    """The report's learned methods that use the residual, each with its group's blind one.

    Those whose flavour uses the residual (:data:`FLAVOUR_SPECS`) and whose training group
    (algorithm and budget) has a blind method in the report, in the order of ``flavours``
    (one pair per blind method of the group, if it has several); none without a faulted
    group.

    Args:
        report: From :func:`evaluation_report`.
        flavours: learned method -> (training group, flavour): the algorithm and budget
            (:func:`flexarm_gym.agents.experiments.evaluation.training_group`), and the flavour.
    """
    faulted = report["aggregates"].get("faulted")
    if faulted is None:
        return []
    blind: dict[str, list[str]] = {}
    for m, (algo, flavour) in flavours.items():
        if flavour == "blind" and m in faulted:
            blind.setdefault(algo, []).append(m)
    return [
        (m, b)
        for m, (algo, flavour) in flavours.items()
        if m in faulted and flavour in FLAVOUR_SPECS and FLAVOUR_SPECS[flavour].uses_residual
        for b in blind.get(algo, [])
    ]  # fmt: skip


def headline_method(
    report: Mapping[str, Any], flavours: Mapping[str, tuple[str, str]]
) -> tuple[str, str] | None:
    """The best of :func:`residual_methods` and its blind method, or None.

    Best: the lowest faulted IQM (point estimate over runs).

    Args:
        report: From :func:`evaluation_report`.
        flavours: learned method -> (training group, flavour): the algorithm and budget
            (:func:`flexarm_gym.agents.experiments.evaluation.training_group`), and the flavour.
    """
    faulted = report["aggregates"].get("faulted")
    candidates = residual_methods(report, flavours)
    if not candidates:
        return None
    return min(candidates, key=lambda pair: (faulted[pair[0]]["iqm"]["point"], pair))


def provisional_headline(
    rows: Sequence[Mapping[str, Any]],
    suite: Sequence[Scenario],
    flavours: Mapping[str, tuple[str, str]],
) -> tuple[str, str] | None:
    """:func:`headline_method` from the rows alone: the faulted IQM point estimates, no bootstrap.

    The same pair :func:`headline_method` picks from :func:`evaluation_report`'s report of
    these rows (its point estimates are these IQMs), at no bootstrap's cost: the comparison
    uses it to add the headline's shielded variant once the other episodes have run.

    Args:
        rows: The comparison's rows.
        suite: The scenarios.
        flavours: learned method -> (training group, flavour), as for :func:`headline_method`.

    Returns:
        (the headline method, its blind method), or None (no candidate, or no faulted group).
    """
    faulted = scenario_groups(suite).get("faulted")
    present = {str(r["policy"]) for r in rows}
    methods = [m for m in flavours if m in present]
    if not faulted or not methods:
        return None
    matrices = score_matrices(rows, methods, faulted)
    report = {
        "aggregates": {"faulted": {m: {"iqm": {"point": iqm(x)}} for m, x in matrices.items()}}
    }
    return headline_method(report, flavours)


def checks_markdown(method: str, checks: Sequence[Mapping[str, Any]]) -> str:
    """The headline criteria of :func:`headline_checks` as a markdown table."""
    lines = [
        f"### The headline claim's criteria for {method}",
        "",
        "| criterion | measured | met |",
        "|---|---|---|",
    ]
    for c in checks:
        lines.append(f"| {c['criterion']} | {c['value']} | {'yes' if c['passed'] else '**no**'} |")
    return "\n".join(lines) + "\n"


def _ci(entry: Mapping[str, float], digits: int = 3) -> str:
    return f"{entry['point']:.{digits}g} [{entry['low']:.{digits}g}, {entry['high']:.{digits}g}]"


def report_markdown(report: Mapping[str, Any]) -> str:
    """The protocol's tables as markdown, with what the intervals do and do not show."""
    runs = report["runs"]
    methods = list(runs)
    groups = report["groups"]
    counts = ", ".join(f"{m} {len(r)}" for m, r in runs.items())
    single = [m for m, r in runs.items() if len(r) < 2]
    pct = round(100 * report["confidence"])
    lines = [
        "## Evaluation protocol (rliable)",
        "",
        f"Score: {report['score']}; lower is better. Runs (training seeds) per method: {counts}."
        f" Intervals: {pct} % stratified bootstrap, {report['reps']} replications, seed "
        f"{report['seed']}.",
        "",
        "What the intervals show: *runs* resamples the runs of each scenario (rliable's "
        "default): the uncertainty from the finite number of training seeds on this fixed "
        "suite. *runs + scenarios* also resamples the scenarios: the uncertainty from the "
        "finite sample of scenarios. Neither covers another scenario distribution, other "
        "training budgets or hyperparameters, or other machines.",
    ]
    copies = report.get("duplicates", {})
    if copies:
        lines += [
            "",
            "Scored once: "
            + ", ".join(f"{name} repeats {first}'s events" for name, first in copies.items())
            + " (the same episode, so it is in no group).",
        ]
    if single:
        lines += [
            "",
            f"**{len(single)} of {len(methods)} methods have a single run ({', '.join(single)})"
            ":** their *runs* intervals have zero width. That is not a precise estimate: "
            "seed-to-seed variation was not measured, and the probability of improvement "
            "between single runs is the fraction of scenarios one beats the other on.",
        ]
    kinds = (("runs", "aggregates"), ("runs + scenarios", "aggregates_scenario_bootstrap"))
    for title, key in kinds:
        for stat in ("iqm", "mean"):
            lines += [
                "",
                f"### {stat.upper()} score (rad) by group, {pct} % CI over {title}",
                "",
                "| group (scenarios) | " + " | ".join(methods) + " |",
                "|---|" + "---|" * len(methods),
            ]
            for group, members in groups.items():
                cells = [_ci(report[key][group][m][stat]) for m in methods]
                lines.append(f"| {group} ({len(members)}) | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Terminated episodes by group",
        "",
        "| group | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for group in groups:
        cells = [str(report["terminated"][m][group]) for m in methods]
        lines.append(f"| {group} | " + " | ".join(cells) + " |")
    if report["improvement"]:
        names = list(next(iter(report["improvement"].values())))
        lines += [
            "",
            f"### Probability of improvement P(X better than Y), {pct} % CI over runs",
            "",
            "| group | " + " | ".join(n.replace(">", " > ") for n in names) + " |",
            "|---|" + "---|" * len(names),
        ]
        for group, entries in report["improvement"].items():
            lines.append(f"| {group} | " + " | ".join(_ci(entries[n], 2) for n in names) + " |")
    if report["paired"]:
        lines += [
            "",
            "### Paired per-scenario differences X - Y of the run-mean scores (rad, all scenarios)",
            "",
            f"| X - Y | mean [{pct} % CI over scenarios] | median | X better on | scenarios |",
            "|---|---|---|---|---|",
        ]
        for name, p in report["paired"].items():
            lines.append(
                f"| {name.replace('-', ' - ', 1)} | {_ci(p['mean'])} | {p['median']:.3g} "
                f"| {100 * p['x_better']:.0f} % | {p['n']} |"
            )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# The leaderboard
# --------------------------------------------------------------------------------------------


#: The leaderboard's terminations column title: it is the termination criterion's count.
LEADERBOARD_TERMINATIONS = "terminations per run (as the criterion counts them)"


def leaderboard(
    report: Mapping[str, Any], flavours: Mapping[str, tuple[str, str]]
) -> list[dict[str, Any]]:
    """One row per method of the report, the lowest faulted IQM first: the main result.

    Every number is the report's own (the tests check it): the faulted IQM with its interval
    over runs, the probability of improvement over the method's blind partner (the first
    blind method of its training group, :func:`residual_methods`) on the faulted scenarios,
    the fault-free IQM, each paper case's mean score over the runs (what the headline
    criteria compare) and the terminated episodes per run that the termination criterion
    counts (:func:`counted_terminations`: the recovery group apart, those no controller
    avoids left out).

    Args:
        report: From :func:`evaluation_report`, with a ``faulted`` and a ``fault_free`` group.
        flavours: learned method -> (training group, flavour), as for :func:`default_pairs`.

    Returns:
        Dicts with ``method``, ``runs`` (count), ``faulted_iqm`` ({"point", "low", "high"}),
        ``blind`` (the partner or None), ``improvement`` ({"point", "low", "high"} or None),
        ``fault_free_iqm`` (float), ``paper_cases`` ({k: mean score}, the cases present),
        ``terminated`` (the criterion's count, :func:`counted_terminations`) and
        ``terminated_per_run`` (float).

    Raises:
        ValueError: If the report has no faulted or no fault-free group.
    """
    aggregates = report["aggregates"]
    missing = [g for g in ("faulted", "fault_free") if g not in aggregates]
    if missing:
        raise ValueError(f"the leaderboard needs the groups {missing}; the report has "
                         f"{sorted(aggregates)}")  # fmt: skip
    partner: dict[str, str] = {}
    for method, blind in residual_methods(report, flavours):
        partner.setdefault(method, blind)
    cases = sorted(
        (g for g in aggregates if g.startswith("paper_case_")),
        key=lambda g: int(g.removeprefix("paper_case_")),
    )
    rows = []
    for method, runs in report["runs"].items():
        blind = partner.get(method)
        improvement = None
        if blind is not None:
            improvement = report["improvement"].get("faulted", {}).get(f"{method}>{blind}")
        # The termination criterion's count, not every terminated episode: the column and
        # the criterion must not disagree on what a termination is.
        terminated = counted_terminations(report, method)
        rows.append({
            "method": method,
            "runs": len(runs),
            "faulted_iqm": dict(aggregates["faulted"][method]["iqm"]),
            "blind": blind,
            "improvement": None if improvement is None else dict(improvement),
            "fault_free_iqm": aggregates["fault_free"][method]["iqm"]["point"],
            "paper_cases": {int(g.removeprefix("paper_case_")):
                            aggregates[g][method]["mean"]["point"] for g in cases},
            "terminated": terminated,
            "terminated_per_run": terminated / len(runs),
        })  # fmt: skip
    return sorted(rows, key=lambda r: (r["faulted_iqm"]["point"], r["method"]))


def leaderboard_markdown(rows: Sequence[Mapping[str, Any]], caption: str) -> str:
    """The :func:`leaderboard` as a markdown table under a one-line caption.

    Args:
        rows: From :func:`leaderboard`.
        caption: The line above the table (what suite, seeds and runs it is of).
    """
    cases = sorted({k for r in rows for k in r["paper_cases"]})
    header = (
        "| method | runs | faulted IQM [95 % CI] | P(better than blind) [95 % CI] "
        "| fault-free IQM | "
        + "".join(f"case {k} | " for k in cases)
        + LEADERBOARD_TERMINATIONS
        + " |"
    )
    lines = [caption, "", header, "|---|---:|---|---|---:|" + "---:|" * len(cases) + "---:|"]
    for r in rows:
        p = r["improvement"]
        vs = "—" if p is None else f"{_ci(p, 2)} vs {r['blind']}"
        cells = [
            r["method"], str(r["runs"]), _ci(r["faulted_iqm"]), vs, f"{r['fault_free_iqm']:.3g}",
            *(f"{r['paper_cases'][k]:.3g}" if k in r["paper_cases"] else "n/a" for k in cases),
            f"{r['terminated_per_run']:.2g}",
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def criteria_markdown(headline_checks_by_method: Mapping[str, Sequence[Mapping[str, Any]]]) -> str:
    """The headline criteria of every method as one method x criterion table (met or not).

    Args:
        headline_checks_by_method: method -> its :func:`headline_checks`, in row order.
    """
    present = {c["name"] for checks in headline_checks_by_method.values() for c in checks}
    names = [n for n in CRITERIA if n in present]
    lines = [
        "| method | " + " | ".join(CRITERIA[n] for n in names) + " | all met |",
        "|---|" + ":---:|" * (len(names) + 1),
    ]
    for method, checks in headline_checks_by_method.items():
        by_name = {c["name"]: c["passed"] for c in checks}
        cells = ["n/a" if n not in by_name else ("yes" if by_name[n] else "no") for n in names]
        verdict = "**yes**" if checks and all(c["passed"] for c in checks) else "no"
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(lines) + "\n"


def safety_markdown(report: Mapping[str, Any]) -> str:
    """The recovery group's scores and the termination and no-regret checks, as markdown.

    Per method: the recovery group's IQM and mean with their 95 % intervals over runs and its
    terminations per run; over the rest of the suite (the ``all`` group) the terminations per
    run (:func:`terminations_per_run`); and the per-scenario no-regret list against
    ``comp_pd`` (:func:`regret_scenarios`). Empty if the report has neither.
    """
    runs = report["runs"]
    lines: list[str] = []
    recovery = report["aggregates"].get("recovery")
    if recovery is not None:
        n = len(report["groups"]["recovery"])
        lines += [
            "## Recovery group",
            "",
            f"{n} scenarios (a stuck or lost motor that recovers after a large error; in no "
            "other group). Score: post-onset RMSE of theta_c (rad), lower is better; 95 % "
            "stratified-bootstrap intervals over runs.",
            "",
            "| method | runs | IQM [95 % CI] | mean [95 % CI] | terminations per run |",
            "|---|---:|---|---|---:|",
        ]
        for m in runs:
            per_run = terminations_per_run(report, m, "recovery")
            lines.append(
                f"| {m} | {len(runs[m])} | {_ci(recovery[m]['iqm'])} | "
                f"{_ci(recovery[m]['mean'])} | {per_run:.2g} |"
            )
        lines.append("")
    if "regret" in report:
        skipped = report["unavoidable_terminations"]
        lines += [
            "## Terminations and no regret against comp_pd",
            "",
            "Terminated episodes per run over the suite (the recovery group apart)"
            + (f", leaving out {', '.join(skipped)} (every run terminated)" if skipped else "")
            + f"; scenarios (every group) where the mean post-onset RMSE over the runs exceeds "
            f"{REGRET_FACTOR} x comp_pd's + {REGRET_MARGIN} rad (score > bound, runs above it). "
            "Set before the first onset: the terminations and scenarios above the bound that the "
            "same runs repeat with their correction off from the scenario's first onset (the "
            "loop handed to its inner law when the first event begins), left out of both "
            "counts; '—': not run.",
            "",
            "| method | terminations per run | comp_pd's | scenarios above the bound "
            "| set before the first onset |",
            "|---|---:|---:|---|---|",
        ]
        base = terminations_per_run(report, "comp_pd") if "comp_pd" in runs else math.nan
        for m, over in report["regret"].items():
            listed = ", ".join(
                f"{e['scenario']} {e['score']:.3g} > {e['bound']:.3g} ({e['runs_over']}/"
                f"{len(runs[m])})"
                for e in over
            )
            early = report.get("set_before_onset", {}).get(m)
            early_text = "—" if early is None else ", ".join(
                [f"{n} (terminated x{k})" for n, k in early["terminations"].items()]
                + [f"{n} (above the bound)" for n in early["regret"]]
            ) or "none"  # fmt: skip
            lines.append(
                f"| {m} | {terminations_per_run(report, m):.2g} | {base:.2g} | {listed or 'none'} "
                f"| {early_text} |"
            )
        lines.append("")
    return "\n".join(lines)
