"""Few-seed statistics as the field reports them (rliable: Agarwal et al., NeurIPS 2021).

Scores are ``(runs, tasks)`` arrays (one task: a problem; one column); every function takes a dict of method ->
scores. Intervals are stratified bootstrap percentile intervals (rliable's default), so an interval of a score in
[0, 1] stays in [0, 1].

The bootstrap is rliable's (and arch's, under it); the statistic it recomputes on every resample is
:func:`iqm` / :func:`improvement`, which return exactly what rliable's ``aggregate_iqm`` and
``probability_of_improvement`` return (``tests/test_stats.py`` checks equality on random and tied scores) without
scipy's per-call argument handling, which took 0.5-1 ms of each of the 10,000 resamples.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics

#: Bootstrap resamples: rliable's default is 50,000; 10,000 gives the interval ends to about +-0.005 on 5 runs.
REPS = 10_000


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its 95% interval."""

    value: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.value:.3f} [{self.low:.3f}, {self.high:.3f}]"


def _scores(scores: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {}
    for name, value in scores.items():
        array = np.asarray(value, dtype=np.float64)
        if array.ndim == 1:
            array = array[:, None]
        if array.ndim != 2 or array.shape[0] == 0:
            raise ValueError(f"scores of {name!r} must be (runs,) or (runs, tasks) with at least one run, got "
                             f"shape {array.shape}")
        out[name] = array
    return out


@contextlib.contextmanager
def _global_seed(seed: int):
    """numpy's global generator seeded with ``seed`` inside, put back as it was after (rliable and arch draw from
    it; they take no generator)."""
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean (25% trimmed mean) of every entry of ``scores``, as ``scipy.stats.trim_mean(scores,
    0.25, axis=None)`` computes it (the same partition and mean, so the same bits): rliable's ``aggregate_iqm``."""
    a = np.asarray(scores).ravel()
    cut = int(0.25 * a.shape[0])
    return np.mean(np.partition(a, (cut, a.shape[0] - cut - 1))[cut:a.shape[0] - cut])


def improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """P(X > Y) of ``(runs_x, tasks)`` against ``(runs_y, tasks)`` scores, averaged over tasks: per task the share of
    run pairs where x is above y, ties counting half (the Mann-Whitney U over ``runs_x * runs_y``), and 0.5 for
    identical columns: rliable's ``probability_of_improvement``."""
    per_task = []
    for task in range(scores_x.shape[1]):  # tasks: one per problem, not a hot loop
        x, y = scores_x[:, task], scores_y[:, task]
        if np.array_equal(x, y):
            per_task.append(0.5)
            continue
        u = (x[:, None] > y[None, :]).sum() + 0.5 * (x[:, None] == y[None, :]).sum()
        per_task.append(u / (x.shape[0] * y.shape[0]))
    return np.mean(per_task)


def _interval_estimates(data, func, reps: int, seed: int):
    """rliable's stratified bootstrap, seeded. rliable 1.2 passes ``random_state`` to arch, which warns that it is
    deprecated and, for the independent bootstrap of two score sets (the probability of improvement), draws from
    numpy's global generator as well: both are seeded, and the global state is put back after."""
    with _global_seed(seed), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return rly.get_interval_estimates(data, func, reps=reps, random_state=np.random.RandomState(seed))


def iqm_and_mean(scores: Mapping[str, np.ndarray], *, seed: int = 0, reps: int = REPS) -> dict[str, dict[str, Estimate]]:
    """Per method ``{"iqm": Estimate, "mean": Estimate}``: interquartile mean and mean of its runs, with stratified
    bootstrap 95% intervals.

    Examples:
        >>> est = iqm_and_mean({"a": np.array([0.0, 0.25, 0.5, 0.75, 1.0])})
        >>> est["a"]["iqm"].value, est["a"]["mean"].value
        (0.5, 0.5)
        >>> 0.0 <= est["a"]["mean"].low <= est["a"]["mean"].high <= 1.0
        True
    """
    data = _scores(scores)

    def aggregate(x: np.ndarray) -> np.ndarray:
        return np.array([iqm(x), metrics.aggregate_mean(x)])

    points, intervals = _interval_estimates(data, aggregate, reps, seed)
    return {name: {stat: Estimate(float(points[name][k]), float(intervals[name][0, k]), float(intervals[name][1, k]))
                   for k, stat in enumerate(("iqm", "mean"))} for name in data}


def probability_of_improvement(x: np.ndarray, y: np.ndarray, *, seed: int = 0, reps: int = REPS) -> Estimate:
    """P(a run of x scores above a run of y), ties counting half (rliable's Mann-Whitney form), with its stratified
    bootstrap 95% interval.

    Examples:
        >>> probability_of_improvement(np.array([0.1, 0.5, 0.9]), np.array([0.1, 0.5, 0.9])).value
        0.5
        >>> probability_of_improvement(np.array([1.0, 1.0]), np.array([0.0, 0.2])).value
        1.0
    """
    data = _scores({"x": x, "y": y})
    pair = {"x,y": (data["x"], data["y"])}
    points, intervals = _interval_estimates(pair, improvement, reps, seed)
    low, high = np.asarray(intervals["x,y"]).reshape(-1)
    return Estimate(float(points["x,y"]), float(low), float(high))


def performance_profile(scores: Mapping[str, np.ndarray], taus: np.ndarray, *, reps: int = 2000,
                        seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per method, the fraction of runs scoring above each tau (rliable's score distribution), with its 95%
    bootstrap band: ``(profiles {name: (len(taus),)}, bands {name: (2, len(taus))})``."""
    data = _scores(scores)
    with _global_seed(seed):  # rliable's profile bootstrap draws from numpy's global generator
        return rly.create_performance_profile(data, taus, reps=reps)


__all__ = ["REPS", "Estimate", "improvement", "iqm", "iqm_and_mean", "performance_profile",
           "probability_of_improvement"]
