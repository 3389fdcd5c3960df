"""Tracking statistics of N episodes, accumulated at every control period.

One home for the comparison's metrics (:mod:`flexarm_gym.agents.experiments.evaluation` defines them
in its docstring): :class:`EpisodeMetrics` keeps the running sums of N envs side by side. The
vector env updates it at every control period when built with ``metrics=True`` (also inside
its two-rate ``inner_pd`` loop, where the outer step sees only every ``inner_steps``-th
period); the single env's :class:`flexarm_gym.agents.experiments.evaluation.ComparisonMetrics`
wrapper is the same class with N = 1, fed from the monitor's info. With e = theta_c,ref - theta_c
(rad) and u the commanded torque (N m), per env and episode:

* ``rmse`` sqrt(mean_t(e1^2 + e2^2)), ``rmse_post_onset`` the same over t >= the scenario's
  first onset (None without one), ``max_error`` max_t max_i |e_i|;
* ``rms_torque`` sqrt(mean_t(u1^2 + u2^2)), ``saturation_fraction`` the fraction of control
  periods with some |u_i| >= ``saturation_ratio`` x torque_limit_i;
* the detection (the monitor's first detection time after the last period), the isolation
  per control period against the ground truth (:func:`expected_isolation_label`), the
  control periods counted and the time of the last one.

A control period with a non-finite error or torque (the diverged last step of an episode
that terminates) is left out of the sums, but its time and detection are kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba as nb
import numpy as np

from flexarm_gym.monitor.residual import ISOLATION_BY_CODE, joints_raised
from flexarm_gym.validation import real_array

__all__ = [
    "SATURATION_RATIO",
    "EpisodeMetrics",
    "detection_time",
    "expected_isolation_codes",
    "expected_isolation_label",
]

#: A torque is saturated at this fraction of its limit or more.
SATURATION_RATIO = 0.999


def _expected_code(fault_active: Sequence[bool], contact_active: Sequence[bool]) -> int:
    raised: set[int] = set()
    for index in (1, 2):
        if fault_active[index - 1]:
            raised.update(joints_raised("fault", index))
        if contact_active[index - 1]:
            raised.update(joints_raised("contact", index))
    return int(1 in raised) + 2 * int(2 in raised)


#: The expected isolation code of every combination of active events, indexed by
#: fault_1 + 2 fault_2 + 4 contact_1 + 8 contact_2.
_EXPECTED_BY_EVENTS = np.array(
    [_expected_code((k & 1, k & 2), (k & 4, k & 8)) for k in range(16)], dtype=np.int64
)


def expected_isolation_label(fault_active: Sequence[bool], contact_active: Sequence[bool]) -> str:
    """The paper-rule isolation label for the events active now.

    Args:
        fault_active: (2,) whether motor 1 / motor 2 is faulty.
        contact_active: (2,) whether link 1 / link 2 is in contact.

    Returns:
        ``"none"``, ``"joint_1"``, ``"joint_2"`` or ``"joints_1_2"``: a motor-j fault raises
        r_j, a link-1 contact r_1, a link-2 contact r_1 and r_2
        (:func:`flexarm_gym.monitor.residual.joints_raised`).
    """
    return str(ISOLATION_BY_CODE[_expected_code(fault_active, contact_active)])


def expected_isolation_codes(fault_active: np.ndarray, contact_active: np.ndarray) -> np.ndarray:
    """:func:`expected_isolation_label` of N envs at once, as codes of ``ISOLATION_BY_CODE``.

    Args:
        fault_active: (N, 2) bool.
        contact_active: (N, 2) bool.

    Returns:
        (N,) int64 codes (0: ``"none"``, 1: ``"joint_1"``, 2: ``"joint_2"``, 3: both).
    """
    f = np.asarray(fault_active, dtype=bool)
    c = np.asarray(contact_active, dtype=bool)
    return _EXPECTED_BY_EVENTS[f[:, 0] + 2 * f[:, 1] + 4 * c[:, 0] + 8 * c[:, 1]]


def detection_time(value: Any) -> float | None:
    """A detection time as a float, or None for "no detection" (None, NaN or +-inf)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


class EpisodeMetrics:
    """The running tracking statistics of N episodes (see the module docstring).

    Args:
        n_envs: N.
        torque_limit: (2,) the torque at action 1 (N m).
        saturation_ratio: A torque at this fraction of its limit or more is saturated, in
            (0, 1].

    Raises:
        ValueError: For N < 1, a torque limit that is not two positive numbers or a ratio
            outside (0, 1].
    """

    def __init__(
        self, n_envs: int, torque_limit: Any, saturation_ratio: float = SATURATION_RATIO
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        limit = real_array("torque_limit", torque_limit, (2,))
        if np.any(limit <= 0):
            raise ValueError(f"torque_limit must be two positive numbers, got {torque_limit!r}")
        ratio = float(saturation_ratio)
        if not 0.0 < ratio <= 1.0:
            raise ValueError(f"saturation_ratio must lie in (0, 1], got {saturation_ratio!r}")
        self.n_envs = n = int(n_envs)
        # The same products as float(limit_i) * ratio, so a row's saturation is decided alike.
        self.saturation_limit = np.array([float(x) * ratio for x in limit])
        self.onset = np.full(n, np.inf)  # +inf: no onset (the post-onset sums stay empty)
        #: (N, 9): the running sums of each env, in the compiled update's layout; the
        #: attributes below view its columns (counts as floats, exact below 2**53).
        self.state = st = np.zeros((n, _STATE_SIZE))
        self.n, self.sum_e2, self.n_post, self.sum_e2_post = st[:, 0], st[:, 1], st[:, 2], st[:, 3]
        self.max_error, self.sum_u2, self.n_saturated = st[:, 4], st[:, 5], st[:, 6]
        self.last_time, self.last_detection = st[:, 7], st[:, 8]
        #: (N, 4, 4): control periods per (expected, observed) isolation code.
        self.label_counts = np.zeros((n, 4, 4), dtype=np.int64)
        self._has_onset = np.zeros(n, dtype=bool)
        self._all = np.ones(n, dtype=bool)

    def reset(
        self,
        mask: np.ndarray,
        onsets: Sequence[float | None],
        time: np.ndarray | float = 0.0,
        first_detection_time: np.ndarray | float = np.inf,
    ) -> None:
        """Start afresh in the envs of ``mask``.

        Args:
            mask: (N,) bool, the envs that start a new episode.
            onsets: The first onset (s) of each of those envs' scenarios, in env order, None
                for a scenario without events.
            time: The time at the reset (s), (N,) or one for all.
            first_detection_time: The monitor's first detection time at the reset (s).
        """
        mask = np.asarray(mask, dtype=bool)
        rows = np.flatnonzero(mask)
        if len(onsets) != len(rows):
            raise ValueError(f"{len(onsets)} onsets for {len(rows)} envs that reset")
        onset = np.array([math.inf if o is None else float(o) for o in onsets])
        self.onset[rows] = onset
        self._has_onset[rows] = [o is not None for o in onsets]
        self.state[rows] = 0.0
        self.label_counts[rows] = 0
        self.last_time[rows] = np.broadcast_to(time, (self.n_envs,))[rows]
        self.last_detection[rows] = np.broadcast_to(first_detection_time, (self.n_envs,))[rows]

    def update(
        self,
        mask: np.ndarray | None,
        time: np.ndarray,
        theta_c: np.ndarray,
        theta_c_ref: np.ndarray,
        u_commanded: np.ndarray,
        fault_active: np.ndarray,
        contact_active: np.ndarray,
        isolation_codes: np.ndarray,
        first_detection_time: np.ndarray,
    ) -> None:
        """Add one control period of the envs of ``mask`` (None: all).

        Args:
            mask: (N,) bool, the envs that ran this control period, or None for all.
            time: (N,) the time after it (s).
            theta_c: (N, 2) the clamped joint angles (rad).
            theta_c_ref: (N, 2) their references (rad).
            u_commanded: (N, 2) the commanded torques (N m).
            fault_active: (N, 2) bool, the motors faulty now.
            contact_active: (N, 2) bool, the links in contact now.
            isolation_codes: (N,) int, the monitor's isolation label now, as a code of
                ``ISOLATION_BY_CODE``.
            first_detection_time: (N,) the monitor's first detection time (s), inf before.
        """
        c = np.ascontiguousarray
        period = (
            c(time, dtype=float),
            c(theta_c, dtype=float),
            c(theta_c_ref, dtype=float),
            c(u_commanded, dtype=float),
            c(fault_active, dtype=np.bool_),
            c(contact_active, dtype=np.bool_),
            c(isolation_codes, dtype=np.int64),
            c(first_detection_time, dtype=float),
        )
        _accumulate(
            self._all if mask is None else c(mask, dtype=np.bool_),
            period,
            (self.onset, self.saturation_limit, _EXPECTED_BY_EVENTS),
            self.state,
            self.label_counts,
        )

    def isolation(self, index: int) -> tuple[bool | None, dict[str, str | None]]:
        """Whether env ``index``'s isolation is correct, and the observed label per group.

        The control periods are grouped by expected label; a group's observed label is its
        most frequent one but ``"none"`` (ties: the larger label), None if it saw only
        ``"none"``. Correct when every group with an observed label matches its own; None
        without an onset or when no group has one.
        """
        detail: dict[str, str | None] = {}
        counts = self.label_counts[index]
        groups = [(str(ISOLATION_BY_CODE[e]), e) for e in range(1, 4) if counts[e].any()]
        for expected, code in sorted(groups):
            flagged = [(int(counts[code, o]), str(ISOLATION_BY_CODE[o]))
                       for o in range(1, 4) if counts[code, o]]  # fmt: skip
            detail[expected] = max(flagged)[1] if flagged else None
        judged = [(exp, obs) for exp, obs in detail.items() if obs is not None]
        if not self._has_onset[index] or not judged:
            return None, detail
        return all(exp == obs for exp, obs in judged), detail

    def result(self, index: int = 0) -> dict[str, Any]:
        """Env ``index``'s metrics since its last reset, JSON-serializable.

        Returns:
            ``onset_time``, ``rmse``, ``rmse_post_onset``, ``max_error``, ``rms_torque``,
            ``saturation_fraction``, ``detection_time``, ``detection_delay``,
            ``false_alarm``, ``isolation_correct``, ``isolation_detail``, ``n_steps`` and
            ``end_time`` (Python numbers, None where undefined).
        """
        i = int(index)
        onset = float(self.onset[i]) if self._has_onset[i] else None
        n_steps = int(self.n[i])
        n = max(n_steps, 1)
        n_post = int(self.n_post[i])
        detection = detection_time(self.last_detection[i])
        correct, detail = self.isolation(i)
        return {
            "onset_time": onset,
            "rmse": math.sqrt(float(self.sum_e2[i]) / n),
            "rmse_post_onset": math.sqrt(float(self.sum_e2_post[i]) / n_post)
            if onset is not None and n_post
            else None,
            "max_error": float(self.max_error[i]),
            "rms_torque": math.sqrt(float(self.sum_u2[i]) / n),
            "saturation_fraction": int(self.n_saturated[i]) / n,
            "detection_time": detection,
            "detection_delay": detection - onset
            if detection is not None and onset is not None
            else None,
            "false_alarm": detection is not None and (onset is None or detection < onset),
            "isolation_correct": correct,
            "isolation_detail": detail,
            "n_steps": n_steps,
            "end_time": float(self.last_time[i]),
        }


#: Columns of :attr:`EpisodeMetrics.state`: n, sum_e2, n_post, sum_e2_post, max_error, sum_u2,
#: n_saturated, last_time, last_detection.
_STATE_SIZE = 9


@nb.njit(cache=True)
def _accumulate(mask, period, consts, state, counts):
    """One control period of the envs of ``mask`` into ``state`` and ``counts`` (in place).

    ``period`` is the period's ``(time, theta_c, theta_c_ref, u, fault, contact, observed,
    detection)`` and ``consts`` the metrics' ``(onset, limit, expected_by_events)`` (see
    :meth:`EpisodeMetrics.update`). Per env the float64 operations of the scalar definition,
    in its order (no fast-math: no reassociation, no fused multiply-add).
    """
    time, theta_c, theta_c_ref, u, fault, contact, observed, detection = period
    onset, limit, expected_by_events = consts
    for i in range(mask.shape[0]):
        if not mask[i]:
            continue
        state[i, 7] = time[i]
        state[i, 8] = detection[i]
        e0 = theta_c_ref[i, 0] - theta_c[i, 0]
        e1 = theta_c_ref[i, 1] - theta_c[i, 1]
        u0 = u[i, 0]
        u1 = u[i, 1]
        e2 = e0 * e0 + e1 * e1
        if not (np.isfinite(e2) and np.isfinite(u0) and np.isfinite(u1)):
            continue  # a diverged last step (the episode terminates): left out
        state[i, 0] += 1.0
        state[i, 1] += e2
        largest = max(abs(e0), abs(e1))
        if largest > state[i, 4]:
            state[i, 4] = largest
        state[i, 5] += u0 * u0 + u1 * u1
        if abs(u0) >= limit[0] or abs(u1) >= limit[1]:
            state[i, 6] += 1.0
        if time[i] >= onset[i]:
            state[i, 2] += 1.0
            state[i, 3] += e2
        events = int(fault[i, 0]) + 2 * int(fault[i, 1]) + 4 * int(contact[i, 0])
        expected = expected_by_events[events + 8 * int(contact[i, 1])]
        if expected != 0:
            counts[i, expected, observed[i]] += 1
