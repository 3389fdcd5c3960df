"""The learned detectors of the FDI benchmark (flexarm_gym.agents.detectors, the fdi extra)."""

import sys

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("pyod")

from flexarm_gym.agents.detectors.learned import (  # noqa: E402
    HybridClassifier,
    PyODDetector,
    WindowClassifier,
)
from flexarm_gym.agents.experiments.fdi_benchmark import (  # noqa: E402
    _OBSERVER_MONITOR as OBSERVER_MONITOR,
)
from flexarm_gym.agents.experiments.fdi_benchmark import (  # noqa: E402
    LEARNED_DETECTORS,
    builtin_detector,
)
from flexarm_gym.fdi.data import EventRanges, event_scenarios, generate, run_detector  # noqa: E402
from flexarm_gym.fdi.protocol import episode_outcomes  # noqa: E402

# Short episodes with early events: the onsets inside 3 s episodes.
EARLY = EventRanges(onset=(1.0, 2.0))


def _data(split_base, n=8, env=None):
    seeds = list(range(split_base, split_base + n))
    return generate(event_scenarios(seeds, EARLY), seeds, env or {}, duration=3.0)


@pytest.fixture(scope="module")
def splits():
    return _data(100, 12), _data(200, 8)


def _small(kind, seed=0):
    if kind == "pyod":
        return PyODDetector("iforest", window=8, score_every=3, seed=seed)
    if kind == "cnn":
        return WindowClassifier(window=8, channels=4, epochs=1, stride=8, seed=seed)
    return HybridClassifier(OBSERVER_MONITOR, window=8, channels=4, epochs=1, stride=8,
                            seed=seed)  # fmt: skip


@pytest.mark.parametrize("kind", ["pyod", "cnn", "hybrid"])
def test_the_online_scores_are_the_training_windows_scores(kind, splits):
    """Training and calibration read the replayed step features through window_views in
    large batches; online, the ring buffer, one step at a time: both give the same windows,
    so the same scores, step by step (the forest's held between its scoring steps)."""
    train, validation = splits
    detector = _small(kind).fit(train, validation=validation)
    trace = run_detector(detector, validation)
    offline = detector.offline_scores(validation)  # the batched windows of window_views
    np.testing.assert_allclose(trace.score, offline, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("kind", ["pyod", "cnn"])
def test_a_seed_gives_the_same_detector_bit_for_bit(kind, splits):
    train, validation = splits
    a = run_detector(_small(kind, 1).fit(train, validation=validation), validation)
    b = run_detector(_small(kind, 1).fit(train, validation=validation), validation)
    c = run_detector(_small(kind, 2).fit(train, validation=validation), validation)
    assert np.array_equal(a.score, b.score) and np.array_equal(a.label, b.label)
    assert not np.array_equal(a.score, c.score)


@pytest.mark.parametrize("kind", ["pyod", "cnn"])
def test_the_threshold_leaves_no_false_alarm_on_the_validation_split(kind, splits):
    """The alarm threshold is the largest persistence-filtered fault-free validation score
    (margin 1): no validation episode alarms before its onset."""
    train, validation = splits
    detector = _small(kind).fit(train, validation=validation)
    out = episode_outcomes(validation, run_detector(detector, validation))
    assert not out.false_alarm.any()
    assert np.isfinite(detector.threshold)


def test_the_pyod_detector_is_fitted_on_fault_free_steps_only(splits, monkeypatch):
    train, _ = splits
    seen = {}
    detector = _small("pyod")
    learn = detector._learn

    def spy(windows, labels, negative):
        seen["labels"] = labels[negative]
        seen["n"] = int(negative.sum())
        return learn(windows, labels, negative)

    monkeypatch.setattr(detector, "_learn", spy)
    detector.fit(train)
    assert seen["n"] > 0 and (seen["labels"] == 0).all()
    before_onset = (train.t < train.onset[:, None]).sum()
    assert seen["n"] == before_onset


def test_learned_detectors_refuse_bad_arguments_and_no_data():
    with pytest.raises(ValueError, match="window"):
        WindowClassifier(window=1)
    with pytest.raises(ValueError, match="model"):
        PyODDetector("lof")
    with pytest.raises(ValueError, match="margin"):
        PyODDetector(margin=0)
    with pytest.raises(ValueError, match="training split"):
        WindowClassifier().fit(None)


def test_the_builtin_learned_detectors_are_seeded_factories():
    for name in LEARNED_DETECTORS:
        a, b = builtin_detector(name, 0), builtin_detector(name, 4)
        assert a.name == name and a.seed == 0 and b.seed == 4


def test_a_missing_fdi_extra_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    from flexarm_gym.scripts import fdi_benchmark

    # As without the extra: pyod does not import, and neither does the module of the
    # learned detectors, which imports it up front.
    for name in [m for m in sys.modules if m == "pyod" or m.startswith("pyod.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "flexarm_gym.agents.detectors.learned")
    import flexarm_gym.agents.detectors as package

    monkeypatch.delattr(package, "learned")
    monkeypatch.setattr(sys, "argv", ["flexarm-fdi-benchmark", "--out", str(tmp_path / "o"),
                                      "--detectors", "cnn_classifier"])  # fmt: skip
    with pytest.raises(SystemExit) as exit_:
        fdi_benchmark.cli()
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and len(err) == 1
    assert "pip install 'flexarm-gym[fdi]'" in err[0]
    assert not (tmp_path / "o").exists()


def test_the_feature_memo_catches_up_where_a_stream_leaves_it(splits):
    """A hybrid whose data set shares another's reset and first steps follows that data
    set's memo, then, where the steps differ, replays them through its own monitor: its
    features are exactly those computed with no memo (this path runs in training, where
    the detector has had no reset)."""
    import dataclasses

    from flexarm_gym.agents.detectors import learned

    train, _ = splits
    u = train.u.copy()
    u[:, 3] += 0.01
    other = dataclasses.replace(train, u=u)

    def trace(data, memo):
        detector = _small("hybrid")
        detector._prepare(data)
        if not memo:
            learned._MONITOR_FEATURES.clear()
        return learned.step_feature_trace(detector, data)

    learned._MONITOR_FEATURES.clear()
    trace(train, memo=True)  # the memo holds train's stream
    followed = trace(other, memo=True)  # 3 steps from the memo, then caught up
    np.testing.assert_array_equal(followed, trace(other, memo=False))
