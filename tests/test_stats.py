"""The statistics the bootstrap recomputes on every resample (``compare.stats.iqm`` and ``improvement``) return
exactly what rliable's own functions return, bit for bit, so the intervals are rliable's."""

from __future__ import annotations

import numpy as np
from rliable import metrics

from daim_torchrl.compare.stats import improvement, iqm, iqm_and_mean, probability_of_improvement


def _draws(rng: np.random.Generator):
    """Score arrays as the tables hold them: 1-12 runs, 1-3 tasks, continuous or on a coarse grid (ties)."""
    for _ in range(300):
        shape = (int(rng.integers(1, 13)), int(rng.integers(1, 4)))
        coarse = rng.random() < 0.5
        x = rng.integers(0, 5, shape) / 4 if coarse else rng.random(shape)
        yield x


def test_iqm_is_rliables_aggregate_iqm_bit_for_bit():
    rng = np.random.default_rng(0)
    for x in _draws(rng):
        assert iqm(x) == metrics.aggregate_iqm(x)


def test_improvement_is_rliables_probability_of_improvement_bit_for_bit():
    rng = np.random.default_rng(1)
    draws = list(_draws(rng))
    for x, y in zip(draws[::2], draws[1::2], strict=True):
        y = np.resize(y, (y.shape[0], x.shape[1]))  # the same tasks, other run counts
        assert improvement(x, y) == metrics.probability_of_improvement(x, y)
        assert improvement(x, x) == metrics.probability_of_improvement(x, x) == 0.5


def test_the_bootstrap_intervals_are_those_of_rliables_own_statistics():
    """The intervals through the fast statistics equal those through rliable's, on the same seeded resamples."""
    from daim_torchrl.compare import stats

    x, y = np.array([0.1, 0.5, 0.5, 0.9, 0.25]), np.array([0.5, 0.5, 0.2, 0.0, 1.0, 0.75])
    fast = probability_of_improvement(x, y, reps=500)
    slow_points, slow_intervals = stats._interval_estimates(
        {"x,y": (x[:, None], y[:, None])}, metrics.probability_of_improvement, 500, 0)
    assert (fast.value, fast.low, fast.high) == (float(slow_points["x,y"]), *map(float, slow_intervals["x,y"].ravel()))
    est = iqm_and_mean({"x": x}, reps=500)["x"]["iqm"]
    points, intervals = stats._interval_estimates({"x": x[:, None]}, metrics.aggregate_iqm, 500, 0)
    assert (est.value, est.low, est.high) == (float(points["x"]), *map(float, intervals["x"].ravel()))
