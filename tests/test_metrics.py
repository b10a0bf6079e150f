"""Correlation metrics against scipy's independent implementations."""

import pytest
import scipy.stats
import torch

from ddt_lightning.metrics import kendall_tau, pearson, rankdata, spearman


def test_rankdata_averages_ties():
    assert rankdata(torch.tensor([10.0, 20.0, 10.0, 5.0])).tolist() == [2.5, 4.0, 2.5, 1.0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_correlations_match_scipy(seed):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randint(0, 6, (50,), generator=generator).double()  # many ties
    y = x + torch.randn(50, generator=generator, dtype=torch.float64)
    assert pearson(x, y) == pytest.approx(scipy.stats.pearsonr(x, y).statistic, abs=1e-10)
    assert spearman(x, y) == pytest.approx(scipy.stats.spearmanr(x, y).statistic, abs=1e-10)
    assert kendall_tau(x, y) == pytest.approx(scipy.stats.kendalltau(x, y).statistic, abs=1e-10)


def test_constant_input_gives_nan():
    assert torch.isnan(torch.tensor(pearson(torch.ones(5), torch.arange(5.0))))
