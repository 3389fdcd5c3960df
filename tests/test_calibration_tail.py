"""The Gumbel-tail calibration (flexarm_gym.monitor.calibration.extreme_value_thresholds)."""

import math

import numpy as np
import pytest

from flexarm_gym.monitor.calibration import extreme_value_thresholds


def _blocks_with_maxima(maxima: np.ndarray, block: int, rng: np.random.Generator) -> np.ndarray:
    """(n, blocks * block, 2) traces whose block maxima are ``maxima`` (n, blocks, 2)."""
    n, blocks, _ = maxima.shape
    below = maxima[:, :, None, :] * rng.uniform(0.0, 1.0, (n, blocks, block, 2))
    at = rng.integers(0, block, (n, blocks, 2))
    idx = np.arange(block)[None, None, :, None]
    traces = np.where(idx == at[:, :, None, :], maxima[:, :, None, :], below)
    return traces.reshape(n, blocks * block, 2)


def test_the_threshold_is_the_moment_fitted_gumbels_quantile_over_the_exposure():
    """Against scipy's Gumbel law: with its location and scale from the block maxima's
    moments, the maximum of k independent blocks stays below x with probability
    F(x)^k = 1 - alpha/2 (the other route to the same quantile: F's inverse at
    (1 - alpha/2)^(1/k)); equal to round-off."""
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(7)
    maxima = rng.gumbel([1.0, 0.5], [0.1, 0.03], (6, 4, 2))
    traces = _blocks_with_maxima(maxima, 50, rng)
    traces[0, :10] = np.nan  # a blanked start: its block is dropped
    kept = np.concatenate([maxima[0, 1:], maxima[1:].reshape(-1, 2)])
    alpha, k = 0.01, 9
    got = extreme_value_thresholds(traces, alpha, 50, k * 50)
    for j in range(2):
        scale = kept[:, j].std(ddof=1) * math.sqrt(6.0) / math.pi
        loc = kept[:, j].mean() - np.euler_gamma * scale
        expected = stats.gumbel_r.ppf((1.0 - alpha / 2.0) ** (1.0 / k), loc, scale)
        np.testing.assert_allclose(got[j], expected, rtol=1e-12)


def test_fresh_episodes_exceed_it_at_about_the_target_rate():
    """On independent Gumbel blocks, fresh episodes of k blocks exceed each joint's threshold
    in about alpha/2 of them, though the calibration's episodes are shorter (4 blocks, as
    episodes observed until an onset). The tolerance is the fit's: from 4000 blocks the
    scale's moment estimate is off by about sqrt(1.1 / 4000) = 1.7 % (the Gumbel's
    kurtosis 5.4), which at the 7.5-scale quantile moves the tail probability by a factor
    exp(+-3 x 7.5 x 0.017) = 0.68..1.47; with 40000 fresh episodes the count's own error is
    about 6 % of it."""
    rng = np.random.default_rng(11)
    alpha, k, block = 0.02, 9, 20
    traces = _blocks_with_maxima(rng.gumbel(1.0, 0.1, (1000, 4, 2)), block, rng)
    threshold = extreme_value_thresholds(traces, alpha, block, k * block)
    fresh = rng.gumbel(1.0, 0.1, (40000, k, 2)).max(axis=1)
    rate = (fresh >= threshold).mean(axis=0)
    assert np.all((0.6 * alpha / 2 < rate) & (rate < 1.6 * alpha / 2)), rate


def test_it_is_never_below_what_the_calibration_saw_and_refuses_bad_input():
    rng = np.random.default_rng(3)
    traces = _blocks_with_maxima(rng.gumbel(1.0, 0.1, (2, 3, 2)), 10, rng)
    traces[1, 5, 0] = 50.0  # one outlier: the threshold covers it
    got = extreme_value_thresholds(traces, 0.5, 10, 10)
    assert got[0] > 50.0
    for kwargs, match in (
        ({"false_alarm_rate": 1.0}, "false_alarm_rate"),
        ({"block_steps": 0}, "block_steps"),
        ({"block_steps": 2.5}, "block_steps"),
        ({"exposure_steps": 5}, "exposure_steps"),
        ({"block_steps": 60, "exposure_steps": 60}, "at least 2"),
    ):
        args = {"false_alarm_rate": 0.01, "block_steps": 10, "exposure_steps": 90, **kwargs}
        with pytest.raises(ValueError, match=match):
            extreme_value_thresholds(traces, **args)
    with pytest.raises(ValueError, match="shape"):
        extreme_value_thresholds(np.zeros((2, 3)), 0.01, 1, 1)
