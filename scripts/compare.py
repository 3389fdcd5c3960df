"""Fault-aware comparison of every policy over a suite of fault and contact scenarios.

Policies:

* ``pd``: the paper's PD (:class:`flexarm_gym.agents.pd.PDController`) acting every control period
  (2 ms) on ``ResidualMonitor(Flexarm-v0)``;
* ``comp_pd``: the PD minus the monitor's residual
  (:class:`flexarm_gym.agents.pd.ResidualCompensatingPD`) on
  ``ResidualMonitor(Flexarm-v0, observation="residual")``, every control period;
* every learned policy (the shipped ones of ``agents/policies`` and those of
  ``--policy-dirs``), named by its ``config.json`` ``name``: the SB3 model acts
  deterministically every policy step (``inner_steps`` control periods, 20 ms by default) on
  :func:`flexarm_gym.agents.learned.make_policy_env` of its flavour, the PD below it every control
  period.

Suite (:func:`build_suite`): ``paper_case_1`` .. ``paper_case_4``, ``fault_free`` (the paper's
trajectory with no event) and ``--random`` scenarios of
``ScenarioDistribution(duration=duration).sample_many(n, seed)``, renamed ``random_000``, ...
Every episode starts from ``reset(seed=0)`` and runs until truncated (``--duration``) or
terminated.

Metrics (one row per policy x scenario in ``results.json``) are computed from the env's info at
*every control period* for every policy (for a learned policy the recorder sits between its
:class:`flexarm_gym.agents.residual_policy.PDResidualAction` and the monitor), so all rows are
sampled alike. With e = theta_c,ref - theta_c (rad) and u the commanded torque (N m):

* ``rmse``: sqrt(mean_t(e1^2 + e2^2)) over the episode; ``rmse_post_onset``: the same over
  t >= the first fault or contact onset (None for a fault-free scenario);
  ``max_error``: max_t max_i |e_i|;
* ``rms_torque``: sqrt(mean_t(u1^2 + u2^2)); ``saturation_fraction``: fraction of control
  periods with some |u_i| >= 0.999 torque_limit_i;
* ``detection_time``: the monitor's ``first_detection_time`` (sensor resolution, s) or None;
  ``detection_delay`` = detection_time - onset (None if either is None); ``false_alarm``:
  detected before the first onset (any detection, for a fault-free scenario);
* ``isolation_correct`` (isolation rule, see below), ``isolation_detail``;
* ``terminated``, ``n_steps`` (control periods run), ``end_time`` (s), ``wall_time`` (s).

Isolation rule. At every control period the ground truth (the env's ``fault_active`` per joint
and ``contact_active`` per link) gives the joints whose residual the paper's rule expects above
threshold: a motor-j fault raises r_j, a contact on link 1 raises r_1, a contact on link 2
raises r_1 and r_2; their union maps to the expected label ({1} -> ``joint_1``, {2} ->
``joint_2``, {1, 2} -> ``joints_1_2``). The control periods are grouped by expected label (one
group per combination of simultaneously active events); in each group the most frequent
non-``"none"`` label of the monitor's ``isolation`` is the observed one
(``isolation_detail[expected] = observed``, None if the group saw only ``"none"``). The
isolation is correct when every group with an observed label matches its expected one; it is
None for a fault-free scenario and when the monitor never raised a label while an event was
active (a missed detection, which the detection rate counts).

Outputs in ``--out``: ``results.json`` (the rows), ``summary.md``, ``boxplot_post_fault_rmse.png``
(post-onset RMSE per policy over the random suite) and ``case1_<policy>.png`` (paper-style time
plots on paper case 1: theta_c vs reference, commanded vs delivered torque, residuals vs the
threshold; the time series are kept for case 1 only).

Usage::

    python scripts/compare.py [--out results/compare] [--random 50] [--seed 0]
        [--duration 30] [--jobs 2] [--policies pd comp_pd <learned names>...]
        [--policy-dirs DIR...] [--scenarios NAME...]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure
from tqdm import tqdm

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.learned import load_config, load_policy, make_policy_env, shipped_policies
from flexarm_gym.agents.pd import PDController, ResidualCompensatingPD
from flexarm_gym.agents.residual_policy import PDResidualAction
from flexarm_gym.residual import ISOLATION_BY_CODE, joints_raised
from flexarm_gym.scenario import Scenario, ScenarioDistribution, paper_case
from flexarm_gym.wrappers.residual_monitor import ResidualMonitor

#: The two baselines, which need no policy folder.
BASELINES = ("pd", "comp_pd")

#: A torque is saturated at this fraction of its limit or more.
SATURATION_RATIO = 0.999

#: Seed of every episode's reset.
RESET_SEED = 0

#: The scenario whose time series are kept and plotted.
PLOT_SCENARIO = "paper_case_1"

#: Sampling period of the plotted series (s).
PLOT_PERIOD = 0.01

#: Keys of every row of results.json, in order.
ROW_KEYS = (
    "policy",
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


def build_suite(n_random: int, seed: int, duration: float) -> list[Scenario]:
    """The comparison suite: the paper's cases, a fault-free run and seeded random scenarios.

    Args:
        n_random: Number of random scenarios, >= 0.
        seed: Seed of ``ScenarioDistribution.sample_many``.
        duration: Episode length (s); random onsets are drawn up to 0.8 of it.

    Returns:
        ``paper_case_1`` .. ``paper_case_4``, ``fault_free`` and ``random_000`` ..
        (zero-padded to at least three digits), in that order.
    """
    suite = [paper_case(k) for k in (1, 2, 3, 4)]
    suite.append(Scenario(name="fault_free"))
    randoms = ScenarioDistribution(duration=duration).sample_many(n_random, seed)
    width = max(3, len(str(max(n_random - 1, 0))))
    suite += [dataclasses.replace(s, name=f"random_{i:0{width}d}") for i, s in enumerate(randoms)]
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


@functools.cache
def _learned(policy_dir: str) -> tuple[Any, dict[str, Any]]:
    """The SB3 model and config of a policy folder, loaded once per process."""
    return load_policy(policy_dir)


def expected_isolation(fault_active: Sequence[bool], contact_active: Sequence[bool]) -> str:
    """The paper-rule isolation label for the events active now.

    Args:
        fault_active: (2,) whether motor 1 / motor 2 is faulty.
        contact_active: (2,) whether link 1 / link 2 is in contact.

    Returns:
        ``"none"``, ``"joint_1"``, ``"joint_2"`` or ``"joints_1_2"``: a motor-j fault raises
        r_j, a link-1 contact r_1, a link-2 contact r_1 and r_2.
    """
    raised: set[int] = set()  # called every control step: plain Python, no arrays
    for index in (1, 2):
        if fault_active[index - 1]:
            raised.update(joints_raised("fault", index))
        if contact_active[index - 1]:
            raised.update(joints_raised("contact", index))
    return str(ISOLATION_BY_CODE[int(1 in raised) + 2 * int(2 in raised)])


# --------------------------------------------------------------------------------------------
# Episodes
# --------------------------------------------------------------------------------------------


class _Recorder(gym.Wrapper):
    """Accumulate the comparison metrics from the monitor's info at every control period."""

    def __init__(self, env: gym.Env, onset: float | None, record_series: bool) -> None:
        super().__init__(env)
        self.onset = onset
        self.record_series = record_series
        self.limit = [float(x) * SATURATION_RATIO for x in env.unwrapped.torque_limit]
        self.threshold = float(getattr(env, "threshold", math.nan))
        self.n = 0
        self.sum_e2 = 0.0
        self.n_post = 0
        self.sum_e2_post = 0.0
        self.max_err = 0.0
        self.sum_u2 = 0.0
        self.n_sat = 0
        self.labels: dict[str, Counter[str]] = {}
        self.last_info: dict[str, Any] = {}
        self.series: dict[str, list[Any]] = {
            k: [] for k in ("time", "theta_c", "theta_c_ref", "u_commanded", "u_delivered",
                            "residual")
        }  # fmt: skip

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.last_info = info
        self._record(info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.last_info = info
        self._accumulate(info)
        self._record(info)
        return obs, reward, terminated, truncated, info

    def _record(self, info: dict[str, Any]) -> None:
        if self.record_series:
            for key, values in self.series.items():
                values.append(np.copy(info[key]))

    def _accumulate(self, info: dict[str, Any]) -> None:
        th, ref, u = info["theta_c"], info["theta_c_ref"], info["u_commanded"]
        e0, e1 = float(ref[0]) - float(th[0]), float(ref[1]) - float(th[1])
        u0, u1 = float(u[0]), float(u[1])
        e2 = e0 * e0 + e1 * e1
        if not (math.isfinite(e2) and math.isfinite(u0) and math.isfinite(u1)):
            return  # a diverged last step (the episode terminates): leave it out
        self.n += 1
        self.sum_e2 += e2
        self.max_err = max(self.max_err, abs(e0), abs(e1))
        self.sum_u2 += u0 * u0 + u1 * u1
        if abs(u0) >= self.limit[0] or abs(u1) >= self.limit[1]:
            self.n_sat += 1
        if self.onset is not None and float(info["time"]) >= self.onset:
            self.n_post += 1
            self.sum_e2_post += e2
        expected = expected_isolation(info["fault_active"], info["contact_active"])
        if expected != "none":
            self.labels.setdefault(expected, Counter())[str(info["isolation"])] += 1

    def isolation(self) -> tuple[bool | None, dict[str, str | None]]:
        """Whether the isolation is correct (module rule), and the observed label per group."""
        detail: dict[str, str | None] = {}
        for expected, counts in sorted(self.labels.items()):
            flagged = [(n, label) for label, n in counts.items() if label != "none"]
            # most frequent; ties broken by label for reproducibility
            detail[expected] = max(flagged)[1] if flagged else None
        judged = [(exp, obs) for exp, obs in detail.items() if obs is not None]
        if self.onset is None or not judged:
            return None, detail
        return all(exp == obs for exp, obs in judged), detail


def _build_env(
    policy_name: str, scenario: Scenario, duration: float, policy_dir: str | None
) -> tuple[gym.Env, Any, gym.Env]:
    """The closed loop of a policy: (outer env, object with predict, the monitor below it)."""
    if policy_name in BASELINES:
        observation = "residual" if policy_name == "comp_pd" else None
        monitor = ResidualMonitor(
            gym.make("Flexarm-v0", scenario=scenario, duration=duration), observation=observation
        )
        return monitor, None, monitor
    if policy_dir is None:
        policies = available_policies()
        if policy_name not in policies:
            raise ValueError(
                f"unknown policy {policy_name!r}; available: {sorted(policies)} "
                "(pass policy_dir for a policy that is not shipped)"
            )
        policy_dir = policies[policy_name]
    model, config = _learned(str(Path(policy_dir).resolve()))
    env = make_policy_env(
        config["flavour"],
        scenario,
        inner_steps=int(config["inner_steps"]),
        correction_limit=tuple(config["correction_limit"]),
        duration=duration,
    )
    if not isinstance(env, PDResidualAction):
        raise TypeError(f"make_policy_env returned {type(env).__name__}, not PDResidualAction")
    return env, model, env.env


def run_episode(
    policy_name: str,
    scenario: Scenario | dict[str, Any],
    duration: float,
    policy_dir: str | Path | None = None,
    record_series: bool = False,
) -> dict[str, Any]:
    """Run one policy on one scenario and compute the comparison metrics.

    Args:
        policy_name: ``"pd"``, ``"comp_pd"`` or a learned policy's name.
        scenario: The scenario (or its dict form).
        duration: Episode length (s).
        policy_dir: Folder of the learned policy (default: the shipped one of that name).
        record_series: Also return the time series (one row per control period, the reset
            included) under ``"series"``.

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
    onset = scenario.onset_time()
    env, model, monitor = _build_env(
        policy_name, scenario, duration, None if policy_dir is None else str(policy_dir)
    )
    recorder = _Recorder(monitor, onset, record_series)
    if model is None:
        env = recorder
        cls = ResidualCompensatingPD if policy_name == "comp_pd" else PDController
        model = cls(env)
    else:
        env.env = recorder  # between PDResidualAction and the monitor: every control period
    try:
        obs, _ = env.reset(seed=RESET_SEED)
        terminated = truncated = False
        while not (terminated or truncated):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
    finally:
        env.close()
    info = recorder.last_info
    n = max(recorder.n, 1)
    detection = info.get("first_detection_time")  # +inf until a detection
    detection = None if detection is None or not math.isfinite(detection) else float(detection)
    correct, detail = recorder.isolation()
    row: dict[str, Any] = {
        "policy": policy_name,
        "scenario": scenario.name,
        "onset_time": onset,
        "rmse": math.sqrt(recorder.sum_e2 / n),
        "rmse_post_onset": math.sqrt(recorder.sum_e2_post / recorder.n_post)
        if onset is not None and recorder.n_post
        else None,
        "max_error": recorder.max_err,
        "rms_torque": math.sqrt(recorder.sum_u2 / n),
        "saturation_fraction": recorder.n_sat / n,
        "detection_time": detection,
        "detection_delay": detection - onset
        if detection is not None and onset is not None
        else None,
        "false_alarm": detection is not None and (onset is None or detection < onset),
        "isolation_correct": correct,
        "isolation_detail": detail,
        "terminated": bool(terminated),
        "n_steps": recorder.n,
        "end_time": float(info.get("time", 0.0)),
        "wall_time": time.perf_counter() - start,
    }
    if record_series:
        series: dict[str, Any] = {k: np.asarray(v, dtype=float) for k, v in recorder.series.items()}
        series["threshold"] = recorder.threshold
        row["series"] = series
    return row


def _run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Worker entry: one episode of a job dict (scenario as a dict)."""
    return run_episode(
        job["policy"],
        Scenario.from_dict(job["scenario"]),
        job["duration"],
        policy_dir=job["policy_dir"],
        record_series=job["record_series"],
    )


def _init_worker(use_torch: bool) -> None:
    """Worker initializer: one thread per process (the machine has few cores)."""
    if use_torch:
        import torch

        torch.set_num_threads(1)


def run_jobs(
    jobs: list[dict[str, Any]], n_jobs: int, progress: bool = True
) -> list[dict[str, Any]]:
    """Run episodes, in-process (``n_jobs == 1``) or in a process pool, with a progress bar.

    Args:
        jobs: Job dicts with keys ``policy``, ``policy_dir``, ``scenario`` (dict),
            ``duration`` and ``record_series``.
        n_jobs: Worker processes (1: in this process).
        progress: Show a tqdm bar.

    Returns:
        The rows, in the order of ``jobs``.
    """
    use_torch = any(job["policy_dir"] is not None for job in jobs)
    bar = tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not progress)
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    try:
        if n_jobs <= 1:
            _init_worker(use_torch)
            for i, job in enumerate(jobs):
                results[i] = _run_job(job)
                bar.update()
        else:
            with ProcessPoolExecutor(
                max_workers=n_jobs, initializer=_init_worker, initargs=(use_torch,)
            ) as pool:
                futures = {pool.submit(_run_job, job): i for i, job in enumerate(jobs)}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    bar.update()
    finally:
        bar.close()
    return [r for r in results if r is not None]


# --------------------------------------------------------------------------------------------
# Summary and figures
# --------------------------------------------------------------------------------------------


def _values(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows if r[key] is not None]


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}g}"


def _pct(num: int, den: int) -> str:
    return f"{100.0 * num / den:.0f} % ({num}/{den})" if den else "n/a"


def policy_summary(rows: list[dict[str, Any]], policy: str) -> dict[str, Any]:
    """Aggregate numbers of one policy (random suite unless said otherwise).

    Args:
        rows: All result rows.
        policy: The policy's name.

    Returns:
        ``post_rmse_median``, ``post_rmse_q25``, ``post_rmse_q75``, ``fault_free_rmse`` (the
        ``fault_free`` scenario), ``rms_torque`` and ``saturation`` (means), ``detected`` and
        ``with_events`` (counts of random scenarios with events detected without false alarm /
        in all), ``delay_median`` (s, those detected), ``isolation_correct`` and
        ``isolation_judged`` (counts), ``false_alarms`` and ``terminated`` (counts), ``n``.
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
        "fault_free_rmse": free[0]["rmse"] if free else None,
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


def summary_markdown(
    rows: list[dict[str, Any]], policies: Sequence[str], meta: dict[str, Any]
) -> str:
    """The markdown summary: per-policy aggregates and per-paper-case tables.

    Args:
        rows: All result rows.
        policies: Policy names, in table order.
        meta: Run parameters shown in the header (``duration``, ``seed``, ``n_random``,
            ``wall_time``, ``jobs``).

    Returns:
        The markdown text.
    """
    lines = [
        "# Policy comparison",
        "",
        f"Duration {meta['duration']:g} s per episode; random suite: {meta['n_random']} "
        f"scenarios of ScenarioDistribution(duration={meta['duration']:g}).sample_many("
        f"{meta['n_random']}, seed={meta['seed']}); {len(rows)} episodes in "
        f"{meta['wall_time']:.1f} s wall time with {meta['jobs']} job(s).",
        "",
        "## Per policy (random suite)",
        "",
        "Post-onset RMSE of theta_c (rad, sqrt(mean(e1^2 + e2^2)) after the first onset) over the "
        "random scenarios with events; fault-free RMSE on the paper's trajectory without events; "
        "torque and saturation averaged over the random suite; detection rate over the random "
        "scenarios with events (detected at or after the onset); isolation accuracy over those "
        "where the monitor raised a label while an event was active (paper rule, see "
        "scripts/compare.py).",
        "",
        "| policy | post-onset RMSE median | IQR [q25, q75] | fault-free RMSE | mean RMS torque "
        "(N m) | saturation | detection rate | median delay (ms) | isolation accuracy "
        "| false alarms | terminated |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for policy in policies:
        s = policy_summary(rows, policy)
        delay = None if s["delay_median"] is None else 1e3 * s["delay_median"]
        iqr = (
            f"{_fmt(s['post_rmse_q75'] - s['post_rmse_q25'], 3)} "
            f"[{_fmt(s['post_rmse_q25'], 3)}, {_fmt(s['post_rmse_q75'], 3)}]"
            if s["post_rmse_median"] is not None
            else "n/a"
        )
        saturation = "n/a" if s["saturation"] is None else f"{100.0 * s['saturation']:.2f} %"
        lines.append(
            f"| {policy} | {_fmt(s['post_rmse_median'])} | {iqr} | {_fmt(s['fault_free_rmse'])} "
            f"| {_fmt(s['rms_torque'], 3)} | {saturation} "
            f"| {_pct(s['detected'], s['with_events'])} | {_fmt(delay, 3)} "
            f"| {_pct(s['isolation_correct'], s['isolation_judged'])} | {s['false_alarms']} "
            f"| {s['terminated']}/{s['n']} |"
        )

    by_key = {(r["policy"], r["scenario"]): r for r in rows}
    cases = [f"paper_case_{k}" for k in (1, 2, 3, 4)]
    cases = [c for c in cases if any(r["scenario"] == c for r in rows)]
    if cases:
        header = "| policy | " + " | ".join(cases) + " |"
        rule = "|---|" + "---|" * len(cases)
        lines += ["", "## Paper cases: post-onset RMSE (rad)", "", header, rule]
        for policy in policies:
            cells = [_fmt(by_key[(policy, c)]["rmse_post_onset"]) if (policy, c) in by_key
                     else "n/a" for c in cases]  # fmt: skip
            lines.append(f"| {policy} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "## Paper cases: detection delay (ms) / isolation correct",
            "",
            header,
            rule,
        ]
        for policy in policies:
            cells = []
            for c in cases:
                r = by_key.get((policy, c))
                if r is None:
                    cells.append("n/a")
                    continue
                delay = None if r["detection_delay"] is None else 1e3 * r["detection_delay"]
                iso = {True: "yes", False: "no", None: "n/a"}[r["isolation_correct"]]
                cells.append(f"{_fmt(delay, 3)} / {iso}")
            lines.append(f"| {policy} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_boxplot(rows: list[dict[str, Any]], policies: Sequence[str], path: Path) -> None:
    """Box plots of the post-onset RMSE per policy over the random suite.

    Args:
        rows: All result rows.
        policies: Policy names, in plot order.
        path: PNG file written.
    """
    data = [
        _values(
            [r for r in rows if r["policy"] == p and r["scenario"].startswith("random_")],
            "rmse_post_onset",
        )
        for p in policies
    ]
    fig = Figure(figsize=(max(5.0, 1.3 * len(policies) + 2.0), 4.0))
    ax = fig.subplots()
    if any(data):
        ax.boxplot([d if d else [math.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(policies) + 1), list(policies))
        positive = [x for d in data for x in d if x > 0]
        if positive and max(positive) / min(positive) > 100:
            ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no random scenario with events", ha="center", transform=ax.transAxes)
    n = max((len(d) for d in data), default=0)
    ax.set_ylabel(r"post-onset RMSE of $\theta_c$ (rad)")
    ax.set_title(f"Post-onset RMSE, random suite ({n} scenarios with events)", fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_case1(row: dict[str, Any], path: Path) -> None:
    """Paper-style time plots of one policy on case 1.

    Args:
        row: A row of :func:`run_episode` with ``"series"``.
        path: PNG file written.
    """
    s = row["series"]
    t = s["time"]
    k = max(1, int(round(PLOT_PERIOD / float(np.median(np.diff(t)))))) if t.size > 1 else 1
    t = t[::k]
    fig = Figure(figsize=(11.0, 8.0))
    axes = fig.subplots(3, 2, sharex=True)
    for i in range(2):
        j = i + 1
        ax = axes[0, i]
        ax.plot(t, s["theta_c_ref"][::k, i], "k--", lw=1.0, label="reference")
        ax.plot(t, s["theta_c"][::k, i], color="tab:blue", lw=1.2, label=rf"$\theta_{{c{j}}}$")
        ax.set_ylabel(rf"$\theta_{{c{j}}}$ (rad)")
        ax = axes[1, i]
        ax.plot(t, s["u_commanded"][::k, i], color="tab:blue", lw=1.0, label="commanded")
        ax.plot(t, s["u_delivered"][::k, i], color="tab:red", lw=1.0, label="delivered")
        ax.set_ylabel(rf"$u_{j}$ (N m)")
        ax = axes[2, i]
        ax.plot(t, s["residual"][::k, i], color="tab:green", lw=1.0, label=rf"$r_{j}$")
        threshold = s["threshold"]
        if math.isfinite(threshold):
            for sign in (1.0, -1.0):
                ax.axhline(sign * threshold, color="k", ls=":", lw=1.0,
                           label="threshold" if sign > 0 else None)  # fmt: skip
        ax.set_ylabel(rf"$r_{j}$ (N m)")
        axes[2, i].set_xlabel("time (s)")
        for ax in axes[:, i]:
            if row["onset_time"] is not None:
                ax.axvline(row["onset_time"], color="0.5", lw=0.8)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(
        f"{row['policy']} on {row['scenario']}: post-onset RMSE {_fmt(row['rmse_post_onset'])}"
        f" rad, detection {_fmt(row['detection_time'])} s"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/compare"))
    parser.add_argument("--random", type=int, default=50, help="number of random scenarios")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random scenarios")
    parser.add_argument("--duration", type=float, default=30.0, help="episode length (s)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (1: in-process)")
    parser.add_argument(
        "--policies", nargs="+", default=None, help="policy names (default: all available)"
    )
    parser.add_argument(
        "--policy-dirs", nargs="+", default=[], type=Path,
        help="learned-policy folders (model.zip + config.json) beyond the shipped ones",
    )  # fmt: skip
    parser.add_argument(
        "--scenarios", nargs="+", default=None, help="run only these suite scenarios (by name)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)
    if args.random < 0:
        parser.error("--random must be >= 0")
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    if not args.duration > 0:
        parser.error("--duration must be > 0")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison and write results.json, summary.md and the figures.

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        Exit status, 0.
    """
    args = _parse(argv)
    available = available_policies(args.policy_dirs)
    policies = list(available) if args.policies is None else list(dict.fromkeys(args.policies))
    unknown = [p for p in policies if p not in available]
    if unknown:
        raise SystemExit(f"unknown policies {unknown}; available: {list(available)}")
    suite = build_suite(args.random, args.seed, args.duration)
    if args.scenarios is not None:
        names = {s.name for s in suite}
        missing = [n for n in args.scenarios if n not in names]
        if missing:
            raise SystemExit(f"unknown scenarios {missing}; the suite has {sorted(names)}")
        suite = [s for s in suite if s.name in set(args.scenarios)]
    jobs = [
        {
            "policy": policy,
            "policy_dir": available[policy],
            "scenario": scenario.to_dict(),
            "duration": args.duration,
            "record_series": scenario.name == PLOT_SCENARIO,
        }
        for scenario in suite
        for policy in policies
    ]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    n_jobs = min(args.jobs, max(1, len(jobs)))
    rows = run_jobs(jobs, n_jobs, progress=not args.no_progress)
    wall = time.perf_counter() - start

    for row in rows:
        if "series" in row:
            plot_case1(row, out / f"case1_{row['policy']}.png")
    table_rows = [{k: row[k] for k in ROW_KEYS} for row in rows]
    (out / "results.json").write_text(json.dumps(table_rows, indent=1, allow_nan=False) + "\n")
    meta = {
        "duration": args.duration,
        "seed": args.seed,
        "n_random": sum(s.name.startswith("random_") for s in suite),
        "wall_time": wall,
        "jobs": n_jobs,
    }
    summary = summary_markdown(table_rows, policies, meta)
    (out / "summary.md").write_text(summary)
    plot_boxplot(table_rows, policies, out / "boxplot_post_fault_rmse.png")
    print(summary)
    episode = np.mean([r["wall_time"] for r in rows]) if rows else math.nan
    print(
        f"{len(rows)} episodes in {wall:.1f} s wall time ({n_jobs} job(s), "
        f"{episode:.2f} s per episode in a worker); files in {out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
