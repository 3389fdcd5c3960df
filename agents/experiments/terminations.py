"""Why episodes of the comparison terminate: the bound crossed, the faults, the locked torque.

The comparison's rows say *that* an episode terminated
(:mod:`flexarm_gym.agents.experiments.evaluation`); this module says *why*, for the scenarios where
some run terminated, by running those episodes again on one env with a trace of every control
period:

* :func:`crossed_bounds`: which of the env's divergence bounds
  (:data:`flexarm_gym.envs.flexarm_env.MAX_JOINT_RATE`,
  :data:`~flexarm_gym.envs.flexarm_env.MAX_JOINT_ANGLE`,
  :data:`~flexarm_gym.envs.flexarm_env.MAX_TIP_DEFLECTION`, a non-finite state) a final state is
  beyond. The env's compiled step decides termination; this only names the bound afterwards;
* :func:`trace_episode`: one (run, scenario) episode: terminated or not, the end time, the
  bounds crossed, the largest |theta_c| per joint, the faults acting at the end and the torque
  each stuck fault locked (what the motor delivered while it was stuck);
* :func:`locked_torque_sweep`: the same scenario with the stuck fault's locked torque set to
  each of several values (``ActuatorFault.value``), run batched by the comparison itself: how
  far the arm spins, and whether it terminates, as a function of the locked torque alone;
* :func:`termination_report`, :func:`termination_tables` (each table on its own, as the
  evaluation guide includes them) and :func:`termination_markdown` (the whole page).

``scripts/terminations.py`` (``flexarm-terminations``) runs it on the comparison's rows.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from flexarm_gym.agents.experiments.evaluation import (
    RESET_SEED,
    ComparisonJob,
    closed_loop,
    comparison_jobs,
    init_worker,
    run_comparison,
)
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode, run_jobs
from flexarm_gym.envs.flexarm_env import MAX_JOINT_ANGLE, MAX_JOINT_RATE, MAX_TIP_DEFLECTION
from flexarm_gym.scenario import Scenario
from flexarm_gym.validation import real_array

__all__ = [
    "BOUNDS",
    "crossed_bounds",
    "fault_timeline",
    "locked_torque_sweep",
    "locked_torques",
    "run_traces",
    "termination_jobs",
    "termination_markdown",
    "termination_report",
    "termination_tables",
    "trace_episode",
]

#: The names :func:`crossed_bounds` reports, in the order the env checks them.
BOUNDS = ("non_finite", "joint_rate", "joint_angle", "tip_deflection")

_TRACE_KEYS = ("time", "theta_c", "u_delivered")


def crossed_bounds(q: Any, qd: Any, y_tip: float) -> list[str]:
    """The divergence bounds a state is beyond, in :data:`BOUNDS` order (empty: none).

    Args:
        q: Generalized coordinates (the joint angles first, rad).
        qd: Their rates (rad/s).
        y_tip: Tip deflection (rad).
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    out = []
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and math.isfinite(y_tip)):
        out.append("non_finite")
    if np.any(np.abs(qd[:2]) > MAX_JOINT_RATE):
        out.append("joint_rate")
    if np.any(np.abs(q[:2]) > MAX_JOINT_ANGLE):
        out.append("joint_angle")
    if abs(y_tip) > MAX_TIP_DEFLECTION:
        out.append("tip_deflection")
    return out


def _active(fault: Any, t: float) -> bool:
    return fault.start <= t and (fault.end is None or t < fault.end)


def trace_episode(job: ComparisonJob) -> dict[str, Any]:
    """Run one comparison episode on one env and say how it ended.

    The episode is :func:`flexarm_gym.agents.experiments.evaluation.compare_episode`'s (the same env
    chain and reset seed), traced at every control period.

    Args:
        job: The run and the scenario (``record_series`` is ignored).

    Returns:
        ``policy``, ``run``, ``scenario``, ``terminated``, ``end_time`` (s), ``bounds`` (the
        :func:`crossed_bounds` of the final state: empty unless terminated),
        ``max_abs_theta`` (per joint, rad), ``faults_at_end`` (``"kind@joint"`` of the
        actuator faults acting at the end) and ``locked_torque``: per stuck fault of the
        scenario that had started, ``{"joint", "start", "torque"}`` with the torque (N m)
        the motor delivered at the last control period the fault acted.
    """
    trace: list[TraceRecorder] = []

    def wrap(monitor: Any) -> Any:
        trace.append(TraceRecorder(monitor, _TRACE_KEYS))
        return trace[-1]

    env, policy = closed_loop(job.policy, job.scenario, job.duration, job.policy_dir, wrap)
    try:
        episode = run_episode(env, policy, trace, seed=RESET_SEED)
    finally:
        env.close()
    series = episode.records[0]
    time, theta, u = series["time"], series["theta_c"], series["u_delivered"]
    end_time = float(time[-1])
    info = episode.info
    bounds = crossed_bounds(info["q"], info["qd"], float(info["y_tip"]))
    locked = []
    for fault in job.scenario.faults:
        if fault.kind != "stuck" or fault.start > end_time:
            continue
        # Row k's u_delivered is the torque of the last substep before time[k]: take the
        # control periods that lie wholly within the fault.
        acting = [
            k for k in range(1, len(time))
            if fault.start <= time[k - 1] and (fault.end is None or time[k] <= fault.end)
        ]  # fmt: skip
        if acting:
            torque = float(u[acting[-1], fault.joint - 1])
            locked.append({"joint": fault.joint, "start": fault.start, "torque": torque})
    return {
        "policy": job.policy,
        "run": job.run or job.policy,
        "scenario": job.scenario.name,
        "terminated": bool(episode.terminated),
        "end_time": end_time,
        "bounds": bounds,
        "max_abs_theta": np.max(np.abs(theta), axis=0).tolist(),
        "faults_at_end": [
            f"{f.kind}@{f.joint}" for f in job.scenario.faults if _active(f, end_time)
        ],
        "locked_torque": locked,
    }


def run_traces(
    jobs: Sequence[ComparisonJob], workers: int = 1, progress: bool = False
) -> list[dict[str, Any]]:
    """:func:`trace_episode` of every job, in job order, in ``workers`` processes (or on Ray).

    The workers are pinned as the comparison's are
    (:func:`flexarm_gym.agents.experiments.evaluation.init_worker`), so the traces are the same with
    any number of them.
    """
    use_torch = any(job.policy_dir is not None for job in jobs)
    return run_jobs(trace_episode, list(jobs), workers, initializer=init_worker,
                    initargs=(use_torch,), progress=progress, desc="episodes")  # fmt: skip


def termination_jobs(
    rows: Sequence[Mapping[str, Any]],
    suite: Sequence[Scenario],
    run_folders: Mapping[str, str | None],
    duration: float,
) -> list[ComparisonJob]:
    """One job per run on every scenario where some row terminated.

    Args:
        rows: The comparison's rows.
        suite: The suite they were scored on.
        run_folders: run name -> its policy folder (None for the baselines).
        duration: Episode length (s).

    Raises:
        ValueError: If a row names a scenario not in ``suite`` or a run not in
            ``run_folders``.
    """
    by_name = {s.name: s for s in suite}
    names = sorted({r["scenario"] for r in rows if r["terminated"]})
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ValueError(f"rows name scenarios {missing} that are not in the suite")
    runs: dict[str, str] = {}
    for r in rows:
        if r["run"] not in run_folders:
            raise ValueError(f"rows name the run {r['run']!r}; known runs: {sorted(run_folders)}")
        runs.setdefault(r["run"], r["policy"])
    return [
        ComparisonJob(method, run_folders[run], by_name[name], duration, run=run)
        for name in names
        for run, method in runs.items()
    ]


def locked_torques(name: str, torques: Any) -> list[float]:
    """The sweep's locked torques (N m) as floats: finite numbers, at least one.

    Raises:
        ValueError: Naming ``name`` and the bad value.
    """
    values = real_array(name, list(torques) if not isinstance(torques, str) else torques)
    if values.ndim != 1 or not values.size:
        raise ValueError(f"{name} must be one or more numbers, got {torques!r}")
    return [float(v) for v in values]


def locked_torque_sweep(
    scenario: Scenario,
    torques: Sequence[float],
    duration: float,
    policy: str = "pd",
    policy_dir: str | None = None,
    workers: int = 1,
) -> list[dict[str, Any]]:
    """The scenario with its stuck fault locking each of ``torques`` (N m) instead.

    Args:
        scenario: A scenario with exactly one stuck fault.
        torques: The locked torques (N m, finite).
        duration: Episode length (s).
        policy: The method that runs it (default the paper's PD).
        policy_dir: Its folder, for a learned policy.
        workers: Worker processes of :func:`run_comparison`.

    Returns:
        Per torque: ``torque``, ``terminated``, ``end_time`` and ``max_error`` (the
        comparison's largest tracking error over the episode, rad).

    Raises:
        ValueError: If the scenario has not exactly one stuck fault, or a torque is not finite.
    """
    stuck = [i for i, f in enumerate(scenario.faults) if f.kind == "stuck"]
    if len(stuck) != 1:
        raise ValueError(f"{scenario.name!r} has {len(stuck)} stuck faults; one is needed")
    values = locked_torques("torques", torques)
    variants = []
    for k, value in enumerate(values):
        faults = list(scenario.faults)
        faults[stuck[0]] = dataclasses.replace(faults[stuck[0]], value=value)
        variants.append(dataclasses.replace(scenario, name=f"locked_{k:03d}", faults=faults))
    jobs = comparison_jobs(variants, {policy: policy_dir}, duration)
    rows = run_comparison(jobs, workers=workers)
    return [
        {"torque": v, "terminated": r["terminated"], "end_time": r["end_time"],
         "max_error": r["max_error"]}
        for v, r in zip(values, rows, strict=True)
    ]  # fmt: skip


def _span(values: list[float]) -> list[float] | None:
    return [min(values), max(values)] if values else None


def fault_timeline(scenario: Scenario) -> list[str]:
    """The scenario's actuator faults as ``"kind@joint start-end"`` (s; ``"start-"``: to the end).

    Args:
        scenario: The scenario.
    """
    return [
        f"{f.kind}@{f.joint} {f.start:.3g}-{'' if f.end is None else f'{f.end:.3g}'}"
        for f in sorted(scenario.faults, key=lambda f: f.start)
    ]


def termination_report(
    rows: Sequence[Mapping[str, Any]],
    traces: Sequence[Mapping[str, Any]],
    suite: Sequence[Scenario] | None = None,
    scope: str | None = None,
) -> dict[str, Any]:
    """Per scenario with a termination: what ended the episodes, and what the survivors did.

    Args:
        rows: The comparison's rows (all scenarios).
        traces: :func:`trace_episode` of every run on those scenarios.
        suite: The suite the rows were scored on; with it each scenario's entry also has
            ``faults``, its :func:`fault_timeline`.
        scope: Which part of the comparison ``rows`` are, when not all of it (e.g. "outside
            the recovery group"): said in the tables' first line.

    Returns:
        ``scenarios``: per scenario name, ``runs`` and ``terminated`` (counts),
        ``terminated_by_method`` (method -> count), ``methods`` (method -> ``runs``,
        ``terminated`` and ``locked_torque``: [min |torque|, max] over its runs, N m, of the
        first stuck fault, or None), ``bounds`` (bound -> count over the
        terminated episodes), ``faults_at_end`` (over the terminated episodes),
        ``min_rmse_post_onset`` (the lowest over all runs, rad: how well the best run
        tracked; None for a scenario without events), ``max_abs_theta`` ([min, max] over
        runs of the larger joint's, rad) and
        ``locked_torque`` ({"terminated": [min |torque|, max], "survived": [...]}, N m, of
        the first stuck fault; None without one). ``total``: terminated and episodes over
        the whole suite.
    """
    by_name = {sc.name: sc for sc in suite or ()}
    scenarios: dict[str, Any] = {}
    for name in sorted({t["scenario"] for t in traces}):
        ts = [t for t in traces if t["scenario"] == name]
        ended = [t for t in ts if t["terminated"]]
        bounds = Counter(b for t in ended for b in t["bounds"])
        at_end = Counter(", ".join(t["faults_at_end"]) or "none" for t in ended)
        # |locked torque| of the first stuck fault, per trace (None without one).
        lock = [abs(t["locked_torque"][0]["torque"]) if t["locked_torque"] else None
                for t in ts]  # fmt: skip
        pairs = list(zip(lock, ts, strict=True))
        locked = None
        if all(x is not None for x in lock):
            locked = {
                "terminated": _span([x for x, t in pairs if t["terminated"]]),
                "survived": _span([x for x, t in pairs if not t["terminated"]]),
            }
        per_method: dict[str, Any] = {}
        for method in dict.fromkeys(t["policy"] for t in ts):
            mine = [(x, t) for x, t in pairs if t["policy"] == method]
            per_method[method] = {
                "runs": len(mine),
                "terminated": sum(bool(t["terminated"]) for _, t in mine),
                "locked_torque": _span([x for x, _ in mine if x is not None]),
            }
        by_method = {m: v["terminated"] for m, v in per_method.items() if v["terminated"]}
        rmse = [r["rmse_post_onset"] for r in rows if r["scenario"] == name]
        spin = [max(t["max_abs_theta"]) for t in ts]
        scenarios[name] = {
            "runs": len(ts),
            "terminated": len(ended),
            "terminated_by_method": by_method,
            "methods": per_method,
            "bounds": dict(bounds),
            "faults_at_end": dict(at_end),
            "min_rmse_post_onset": min((x for x in rmse if x is not None), default=None),
            "max_abs_theta": [min(spin), max(spin)],
            "locked_torque": locked,
        }
        if name in by_name:
            scenarios[name]["faults"] = fault_timeline(by_name[name])
    return {
        "scenarios": scenarios,
        "total": {
            "terminated": sum(bool(r["terminated"]) for r in rows),
            "episodes": len(rows),
            **({"scope": scope} if scope else {}),
        },
    }


def _fmt_span(span: Sequence[float] | None) -> str:
    return "-" if span is None else f"{span[0]:.3g}-{span[1]:.3g}"


def termination_tables(
    report: Mapping[str, Any], sweeps: Mapping[str, Sequence[Mapping[str, Any]]] | None = None
) -> dict[str, str]:
    """The report's markdown tables, each on its own (the guide includes them one by one).

    Args:
        report: :func:`termination_report`.
        sweeps: scenario -> :func:`locked_torque_sweep` rows.

    Returns:
        ``scenarios``: the count of terminated episodes, then one row per scenario with a
        termination (empty of rows without one); ``methods``: terminated / runs per method
        and scenario (empty without a termination); ``sweeps``: one table per swept
        scenario, each under a bold line naming it (empty without sweeps).
    """
    total = report["total"]
    scope = f" ({total['scope']})" if total.get("scope") else ""
    lead = (
        f"{total['terminated']} of {total['episodes']} episodes of the comparison{scope} "
        "terminated."
    )
    if not report["scenarios"]:
        return {"scenarios": lead + "\n", "methods": "", "sweeps": ""}
    timeline = any("faults" in s for s in report["scenarios"].values())
    lines = [
        lead,
        "",
        "| scenario | "
        + ("actuator faults (s) | " if timeline else "")
        + "terminated / runs | bounds crossed | faults acting at the end "
        "| lowest post-onset RMSE of any run (rad) | largest \\|theta\\| over runs (rad) "
        "| \\|locked torque\\| terminated / survived (N m) |",
        "|---|" + ("---|" if timeline else "") + "---|---|---|---|---|---|",
    ]
    for name, s in report["scenarios"].items():
        locked = s["locked_torque"]
        locked_text = (
            "no stuck fault"
            if locked is None
            else f"{_fmt_span(locked['terminated'])} / {_fmt_span(locked['survived'])}"
        )
        rmse = s["min_rmse_post_onset"]
        faults = f"| {'; '.join(s.get('faults', [])) or '-'} " if timeline else ""
        lines.append(
            f"| {name} {faults}| {s['terminated']} / {s['runs']} "
            f"| {', '.join(f'{k} {v}' for k, v in s['bounds'].items()) or '-'} "
            f"| {'; '.join(f'{k} ({v})' for k, v in s['faults_at_end'].items()) or '-'} "
            f"| {'-' if rmse is None else f'{rmse:.3g}'} | {_fmt_span(s['max_abs_theta'])} "
            f"| {locked_text} |"
        )
    names = list(report["scenarios"])
    methods = list(dict.fromkeys(m for s in report["scenarios"].values() for m in s["methods"]))
    rows = [
        "Per method: terminated / runs, and the |locked torque| of the stuck fault over its runs"
        " (N m):",
        "",
        "| method | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for method in methods:
        cells = []
        for name in names:
            m = report["scenarios"][name]["methods"].get(method)
            if m is None:
                cells.append("-")
                continue
            lock = "" if m["locked_torque"] is None else f", {_fmt_span(m['locked_torque'])}"
            cells.append(f"{m['terminated']} / {m['runs']}{lock}")
        rows.append(f"| {method} | " + " | ".join(cells) + " |")
    swept = []
    for name, sweep in (sweeps or {}).items():
        swept += [
            f"**{name} with the stuck fault's locked torque set**",
            "",
            "| locked torque (N m) | largest tracking error (rad) | terminated | end (s) |",
            "|---|---|---|---|",
        ]
        swept += [
            f"| {r['torque']:+.3g} | {r['max_error']:.3g} | {'yes' if r['terminated'] else 'no'} "
            f"| {r['end_time']:.2f} |"
            for r in sweep
        ]
        swept.append("")
    return {
        "scenarios": "\n".join(lines) + "\n",
        "methods": "\n".join(rows) + "\n",
        "sweeps": "\n".join(swept[:-1]) + "\n" if swept else "",
    }


def termination_markdown(
    report: Mapping[str, Any], sweeps: Mapping[str, Sequence[Mapping[str, Any]]] | None = None
) -> str:
    """The report (and the locked-torque sweeps, scenario -> rows) as one markdown page.

    The tables of :func:`termination_tables` under a title, the per-method one and the
    sweeps after the scenarios'.
    """
    tables = termination_tables(report, sweeps)
    parts = ["# Terminated episodes", "", tables["scenarios"].rstrip("\n")]
    if tables["methods"]:
        parts += ["", tables["methods"].rstrip("\n")]
    if tables["sweeps"]:
        parts += ["", tables["sweeps"].rstrip("\n")]
    return "\n".join(parts) + "\n"
