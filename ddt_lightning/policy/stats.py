"""Aggregates over seeds: the interquartile mean, its bootstrap CI, normalised scores, probability of improvement.

Every function takes one result per seed (a 1-D array) and returns plain floats, as rliable's aggregates do
for a single task.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from ddt_lightning.checks import require

# The share of the runs that the IQM drops from each end, as in scipy.stats.trim_mean(x, 0.25).
_TRIM = 0.25


def _seeds(x: ArrayLike, arg: str = "x") -> np.ndarray:
    """``x`` as a non-empty 1-D float array of finite numbers."""
    values = np.asarray(x, dtype=np.float64)
    require(values.ndim == 1 and values.size >= 1, arg, "a non-empty 1-D array of per-seed results",
            values.shape)
    require(bool(np.isfinite(values).all()), arg, "finite numbers", values.tolist())
    return values


def _iqm_along(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean along ``axis``: sort, drop ``int(0.25 * n)`` from each end, average the rest."""
    count = values.shape[axis]
    cut = int(_TRIM * count)
    kept = np.sort(values, axis=axis).take(np.arange(cut, count - cut), axis=axis)
    return kept.mean(axis=axis)


def iqm(x: ArrayLike) -> float:
    """Interquartile mean of per-seed results ``[S]``: exactly ``scipy.stats.trim_mean(x, 0.25)``.

    ``int(0.25 * S)`` runs are dropped from each end, so for ``S < 4`` it is the plain mean.
    """
    return float(_iqm_along(_seeds(x)))


def bootstrap_ci(
    x: ArrayLike,
    statistic: Callable[[np.ndarray], float] = iqm,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap CI ``(low, high)`` of ``statistic`` over per-seed results ``[S]`` (scipy.stats.bootstrap).

    Resampling is over seeds, as rliable's stratified bootstrap with one task, and the interval is the percentile
    one, rliable's default; the same ``seed`` gives the same interval. One seed, or results that are all equal,
    give ``(x, x)``: every resample is the same array.
    """
    values = _seeds(x)
    require(isinstance(confidence, (int, float)) and 0 < confidence < 1, "confidence", "in (0, 1)", confidence)
    require(isinstance(resamples, int) and not isinstance(resamples, bool) and resamples >= 1, "resamples",
            "an integer >= 1", resamples)
    if np.all(values == values[0]):
        # scipy warns that the bootstrap distribution is degenerate; the answer is known exactly (and the IQM of
        # equal values is that value, without the mean's rounding).
        point = float(values[0]) if statistic is iqm else float(statistic(values))
        return point, point
    from scipy.stats import bootstrap

    if statistic is iqm:
        vectorised, batched = True, _iqm_along
    else:
        vectorised, batched = False, statistic
    result = bootstrap((values,), batched, vectorized=vectorised, n_resamples=resamples, confidence_level=confidence,
                       method="percentile", rng=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def percent_of_true(value: float, true_value: float, random_value: float) -> float:
    """``100 * (R - R_rand) / (R_true - R_rand)``: 0 for the random policy, 100 for the true-reward policy.

    NaN when ``true_value <= random_value``: the true-reward policy does no better than random, so there is no
    scale to measure on (a negative span would turn every ranking upside down).
    """
    span = true_value - random_value
    if span <= 0:
        return math.nan
    return 100.0 * (value - random_value) / span


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """``P(X > Y) + 0.5 P(X = Y)`` over every pair of a seed of ``x [S_x]`` and a seed of ``y [S_y]``.

    This is rliable's probability of improvement for one task (the Mann-Whitney U statistic over ``S_x * S_y``).
    """
    first, second = _seeds(x, "x")[:, None], _seeds(y, "y")[None, :]
    return float(np.mean((first > second) + 0.5 * (first == second)))
