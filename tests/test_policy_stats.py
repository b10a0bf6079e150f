"""Aggregates over seeds: the IQM against scipy, its bootstrap CI, normalised scores, probability of improvement."""

import math
import warnings

import numpy as np
import pytest
from scipy.stats import trim_mean

from ddt_lightning.checks import ConfigError
from ddt_lightning.policy.stats import bootstrap_ci, iqm, percent_of_true, probability_of_improvement

RNG = np.random.default_rng(0)


@pytest.mark.parametrize("x", [
    [3.0], [1.0, 5.0], [1.0, 2.0, 9.0],  # fewer than 4: nothing is trimmed
    [4.0, 1.0, 3.0, 2.0], [1.0, 2.0, 3.0, 4.0, 100.0], [0.0, 10.0, 1.0, 2.0, 3.0, -50.0, 7.0],
    RNG.normal(size=10).tolist(), RNG.normal(size=11).tolist(), RNG.exponential(size=13).tolist(),
])
def test_iqm_is_scipys_trim_mean_at_a_quarter(x):
    assert iqm(x) == pytest.approx(trim_mean(x, 0.25), rel=1e-12, abs=1e-12)


def test_iqm_drops_int_of_a_quarter_of_the_runs_from_each_end():
    # 7 runs: int(7 / 4) = 1 dropped from each end; sorted -50, 0, 1, 2, 3, 7, 10 keeps 0, 1, 2, 3, 7 -> 13 / 5.
    assert iqm([0.0, 10.0, 1.0, 2.0, 3.0, -50.0, 7.0]) == pytest.approx(13 / 5)
    # 8 runs: 2 from each end; sorted 1..8 keeps 3, 4, 5, 6.
    assert iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)


@pytest.mark.parametrize("x", [[0.1, 0.1, 0.1], [190.0] * 5, [7.25]])
def test_the_ci_of_a_constant_array_is_that_constant_without_warnings(x):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bootstrap_ci(x) == (x[0], x[0])


def test_the_bootstrap_ci_covers_the_iqm_and_is_seeded():
    returns = [200.0, 185.0, 12.0, 199.0, 160.0, 200.0, 140.0, 175.0]
    low, high = bootstrap_ci(returns, seed=3)
    # The interval lies inside the data's range, strictly around the point estimate, and is reproducible.
    assert min(returns) <= low < iqm(returns) < high <= max(returns)
    assert bootstrap_ci(returns, seed=3) == (low, high)
    assert bootstrap_ci(returns, seed=4) != (low, high)
    # A narrower confidence level gives a narrower interval.
    narrow = bootstrap_ci(returns, confidence=0.5, seed=3)
    assert low <= narrow[0] and narrow[1] <= high and narrow[1] - narrow[0] < high - low


def test_the_bootstrap_takes_any_statistic():
    returns = [1.0, 2.0, 3.0, 4.0, 10.0]
    low, high = bootstrap_ci(returns, statistic=np.max, seed=0)
    # Every resample's max is one of the data; with 2,000 resamples both 4 and 10 are reached.
    assert low in returns and high == 10.0


@pytest.mark.parametrize("x, message", [
    ([], "x must be a non-empty 1-D array of per-seed results but got (0,)."),
    ([[1.0, 2.0]], "x must be a non-empty 1-D array of per-seed results but got (1, 2)."),
    ([1.0, math.nan], "x must be finite numbers but got [1.0, nan]."),
])
def test_bad_seed_arrays_fail_with_one_line(x, message):
    with pytest.raises(ConfigError) as error:
        bootstrap_ci(x)
    assert str(error.value) == message


@pytest.mark.parametrize("value, true_value, random_value, expected", [
    (200.0, 200.0, 20.0, 100.0),  # the true-reward policy itself
    (20.0, 200.0, 20.0, 0.0),  # the random policy
    (110.0, 200.0, 20.0, 50.0),  # (110 - 20) / (200 - 20) = 90 / 180
    (10.0, 200.0, 20.0, -100 / 18),  # below random: (10 - 20) / 180 = -5.55...%
    (8.75, 172.4, 0.0, 100 * 8.75 / 172.4),  # a random floor of 0 reduces to a plain ratio
])
def test_percent_of_true_on_hand_numbers(value, true_value, random_value, expected):
    assert percent_of_true(value, true_value, random_value) == pytest.approx(expected)


def test_percent_of_true_is_nan_when_the_true_policy_is_no_better_than_random():
    assert math.isnan(percent_of_true(5.0, 3.0, 3.0))
    assert math.isnan(percent_of_true(2320.0, -1200.0, -1100.0))  # true below random: no scale, not 2320%


def test_probability_of_improvement_by_hand():
    # x = (1, 3, 5), y = (2, 3): of the 6 pairs x beats y in (3, 2), (5, 2), (5, 3) and ties in (3, 3):
    # (3 + 0.5) / 6.
    assert probability_of_improvement([1, 3, 5], [2, 3]) == pytest.approx(3.5 / 6)
    assert probability_of_improvement([2, 3], [1, 3, 5]) == pytest.approx(2.5 / 6)  # the complement
    assert probability_of_improvement([4, 4], [4]) == 0.5


def test_probability_of_improvement_is_the_mann_whitney_u_over_the_pairs():
    from scipy.stats import mannwhitneyu

    x, y = RNG.integers(0, 6, size=7).astype(float), RNG.integers(0, 6, size=5).astype(float)  # with ties
    assert probability_of_improvement(x, y) == pytest.approx(mannwhitneyu(x, y).statistic / (7 * 5))
