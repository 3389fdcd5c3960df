"""The benchmark's scores against hand-computed examples (flexarm_gym.fdi.protocol)."""

from types import SimpleNamespace

import numpy as np
import pytest

from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.data import DetectorTrace
from flexarm_gym.fdi.protocol import (
    average_precision,
    bootstrap_interval,
    bootstrap_rows,
    confusion_matrix,
    episode_outcomes,
    f1_scores,
    roc_auc,
    roc_curve,
    summarize,
)


def test_auroc_and_average_precision_of_a_hand_example():
    # Pairs (positive, negative): 0.35 beats 0.1, loses to 0.4; 0.8 beats both: 3 of 4.
    scores = np.array([0.1, 0.4, 0.35, 0.8])
    positive = np.array([False, False, True, True])
    assert roc_auc(scores, positive) == pytest.approx(0.75, abs=1e-15)
    # Thresholds 0.8 (P 1, R 1/2), 0.4 (P 1/2, R 1/2), 0.35 (P 2/3, R 1): 1/2 + 1/2 * 2/3.
    assert average_precision(scores, positive) == pytest.approx(5 / 6, abs=1e-15)
    fpr, tpr = roc_curve(scores, positive)
    np.testing.assert_allclose(fpr, [0, 0, 0.5, 0.5, 1])
    np.testing.assert_allclose(tpr, [0, 0.5, 0.5, 1, 1])


def test_ties_count_one_half_and_one_class_is_undefined():
    assert roc_auc(np.array([1.0, 1.0]), np.array([True, False])) == 0.5
    # All tied: one threshold, precision 1/2 at recall 1.
    assert average_precision(np.array([2.0, 2.0]), np.array([True, False])) == 0.5
    assert np.isnan(roc_auc(np.array([1.0, 2.0]), np.array([True, True])))
    assert np.isnan(average_precision(np.array([1.0, 2.0]), np.array([False, False])))


def test_auroc_equals_the_pair_count_on_random_scores():
    rng = np.random.default_rng(3)
    scores = rng.integers(0, 20, 300).astype(float)  # many ties
    positive = rng.random(300) < 0.3
    p, n = scores[positive], scores[~positive]
    pairs = (p[:, None] > n[None, :]).sum() + 0.5 * (p[:, None] == n[None, :]).sum()
    assert roc_auc(scores, positive) == pytest.approx(pairs / (len(p) * len(n)), abs=1e-12)


def test_confusion_and_f1_by_hand():
    true = np.array([0, 1, 1, 2, 3, 3])
    predicted = np.array([0, 1, 3, 2, 3, 0])
    c = confusion_matrix(true, predicted, 4)
    assert c.tolist() == [[1, 0, 0, 0], [0, 1, 0, 1], [0, 0, 1, 0], [1, 0, 0, 1]]
    f1 = f1_scores(c)
    # class 1: TP 1, FP 0, FN 1 -> 2/3; class 3: TP 1, FP 1, FN 1 -> 1/2; class 0: 2/3.
    np.testing.assert_allclose(f1, [2 / 3, 2 / 3, 1.0, 0.5])
    assert np.isnan(f1_scores(np.zeros((2, 2)))).all()


def test_bootstrap_of_a_constant_and_strata_keep_their_sizes():
    strata = np.array([0, 0, 0, 1, 1])
    assert bootstrap_interval(lambda rows: 4.0, strata, 50) == (4.0, 4.0)
    for rows in bootstrap_rows(strata, 20, seed=1):
        assert (strata[rows] == 0).sum() == 3 and (strata[rows] == 1).sum() == 2


def _toy():
    """Three 5-step episodes of 1 s steps (K = 1, dt = 1 s), by hand.

    0: fault-free, an alarm at 2 s (a false alarm), labelled actuator_1.
    1: actuator_2 from 1.5 s; alarm at 2.5 s (inside step 3, whose end is 3 s) labelled
       actuator_1, right (actuator_2) from the step ending at 4 s.
    2: contact_link_1 from 2 s, never detected.
    """
    t = np.tile(np.arange(1.0, 6.0), (3, 1))
    labels = np.zeros((3, 5, len(L.LABELS)), dtype=bool)
    labels[..., 0] = True
    labels[1, 1:, 0], labels[1, 1:, L.ACTUATOR_2] = False, True  # steps ending at 2..5 s
    labels[2, 1:, 0], labels[2, 1:, L.CONTACT_LINK_1] = False, True
    data = SimpleNamespace(
        t=t, onset=np.array([np.inf, 1.5, 2.0]), event_label=np.array([0, 2, 8]),
        length=np.array([5, 5, 5]), meta={"sim_dt": 1.0}, samples_per_step=1,
        n_steps=5, n_episodes=3, active=labels,
    )  # fmt: skip
    data.labels = np.where(labels[..., 1:].any(axis=2), data.event_label[:, None], 0)
    alarm = np.zeros((3, 5), dtype=bool)
    alarm[0, 1:] = True
    alarm[1, 2:] = True
    label = np.zeros((3, 5), dtype=np.int64)
    label[0, 1:] = L.ACTUATOR_1
    label[1, 2], label[1, 3:] = L.ACTUATOR_1, L.ACTUATOR_2
    alarm_time = t.copy()
    alarm_time[1, 2:] = 2.5
    score = np.zeros((3, 5))
    score[0] = [0, 2, 2, 2, 2]
    score[1] = [0, 1, 3, 3, 3]
    score[2] = [0, 0.5, 0.5, 0.5, 0.5]
    return data, DetectorTrace(alarm, label, score, alarm_time)


def test_episode_outcomes_by_hand():
    data, trace = _toy()
    out = episode_outcomes(data, trace)
    assert out.false_alarm.tolist() == [True, False, False]
    assert out.detected.tolist() == [False, True, False]
    assert out.missed.tolist() == [False, False, True]
    np.testing.assert_allclose(out.delay[1], 1.0)  # 2.5 - 1.5
    assert np.isnan(out.delay[[0, 2]]).all()
    assert out.isolation.tolist() == [L.ACTUATOR_1, L.ACTUATOR_1, L.NONE]
    np.testing.assert_allclose(out.isolation_delay[1], 4.0 - 1.5)
    np.testing.assert_allclose(out.fault_free_time, [5.0, 1.5, 2.0])


def test_summary_by_hand():
    data, trace = _toy()
    s = summarize(data, trace, replications=0, score_stride=1)
    assert s["false_alarms"] == 1 and s["false_alarm_rate"] == pytest.approx(1 / 3)
    assert s["false_alarms_per_hour"] == pytest.approx(1 / 8.5 * 3600)
    assert s["detection_rate"] == 0.5 and s["missed_rate"] == 0.5
    assert s["median_time_to_detect"] == pytest.approx(1.0)
    # Classes (none, actuator, sensor, contact): true (0, 1, 3), isolated (1, 1, 0).
    assert s["class_confusion"] == [[0, 1, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0]]
    assert s["f1"]["actuator"] == pytest.approx(2 / 3)  # TP 1, FP 1, FN 0
    assert s["f1"]["contact"] == 0.0 and np.isnan(s["f1"]["sensor"])
    # Negatives: episode 0's 5 steps (scores 0, 2, 2, 2, 2) and the steps at 1 s of episodes
    # 1 and 2 (0, 0); positives: episode 1's steps at 2..5 s (1, 3, 3, 3), episode 2's at
    # 2..5 s (0.5 x 4). Pairs won: 1 beats 3 zeros; each 3 beats all 7; each 0.5 beats 3.
    assert s["auroc"] == pytest.approx((3 + 3 * 7 + 4 * 3) / (8 * 7))


def test_summary_intervals_hold_the_estimate_and_are_seeded():
    data, trace = _toy()
    a = summarize(data, trace, replications=40, seed=5, score_stride=1)
    b = summarize(data, trace, replications=40, seed=5, score_stride=1)
    np.testing.assert_equal(a["intervals"], b["intervals"])
    low, high = a["intervals"]["false_alarm_rate"]
    assert low <= a["false_alarm_rate"] <= high


def test_label_table_is_one_table():
    assert L.LABELS[0] == "none" and len(set(L.LABELS)) == len(L.LABELS) == 10
    assert [L.LABELS[c] for c in L.SENSOR_CODES] == [
        "sensor_theta_1", "sensor_theta_2", "sensor_theta_1_rate", "sensor_theta_2_rate",
        "sensor_y_tip",
    ]  # fmt: skip
    assert L.label_code("contact_link_2") == L.CONTACT_LINK_2 == 9
    assert L.label_class(np.arange(10)).tolist() == [0, 1, 1, 2, 2, 2, 2, 2, 3, 3]
    with pytest.raises(ValueError, match="'tip'"):
        L.label_code("tip")
    with pytest.raises(ValueError, match="0..9"):
        L.label_class(10)
    active = L.active_labels([[True, False]], [[False, True]], [[False] * 5])
    assert active.tolist() == [[False, True, False, False, False, False, False, False, False, True]]


def test_a_link_1_contact_read_as_motor_1_is_right_in_the_class_f1_only():
    """The toy's link-1 contact (episode 2) detected at 3 s and isolated as actuator_1: the
    label confusion matrix keeps it as read; the class F1 counts it as a right contact (the
    pair no residual tells apart, labels.SHARED_LABELS), the strict F1 as an actuator.

    Classes (true -> predicted): none -> actuator (the false alarm), actuator -> actuator,
    contact -> contact. Contact: TP 1 -> F1 1; actuator: TP 1, FP 1 (the fault-free
    episode's false alarm) -> 2/3. Strict: contact TP 0, FN 1 -> 0; actuator TP 1, FP 2 ->
    1/2.
    """
    data, trace = _toy()
    trace.alarm[2, 2:] = True
    trace.label[2, 2:] = L.ACTUATOR_1
    summary = summarize(data, trace, replications=0)
    assert summary["confusion"][L.CONTACT_LINK_1][L.ACTUATOR_1] == 1
    assert summary["class_confusion"][3] == [0, 0, 0, 1]
    assert summary["f1"]["contact"] == 1.0 and summary["f1"]["actuator"] == pytest.approx(2 / 3)
    assert summary["f1_strict"]["contact"] == 0.0
    assert summary["f1_strict"]["actuator"] == pytest.approx(0.5)
    # The other way round (a motor-1 fault read as a link-1 contact) is not shared.
    assert (L.ACTUATOR_1, L.CONTACT_LINK_1) not in L.SHARED_LABELS
