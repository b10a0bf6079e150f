"""Correlation metrics between predicted and true values, in torch (no scipy needed)."""

from __future__ import annotations

import math

import torch


def finite_or_none(value: float) -> float | None:
    """``value``, or ``None`` when it is NaN or infinite (JSON has no NaN); -0.0 reads as 0.0."""
    return value + 0.0 if math.isfinite(value) else None


def rankdata(values: torch.Tensor) -> torch.Tensor:
    """Ranks starting at 1, with tied values given their average rank: ``[N] -> [N]``."""
    values = values.detach().double().flatten()
    order = torch.argsort(values)
    sorted_values = values[order]
    ranks = torch.empty_like(values)
    ranks[order] = torch.arange(1, values.numel() + 1, dtype=values.dtype)
    # Average the ranks within each run of equal values.
    _, inverse, counts = torch.unique_consecutive(sorted_values, return_inverse=True, return_counts=True)
    rank_sums = torch.zeros(counts.numel(), dtype=values.dtype).index_add_(0, inverse, ranks[order])
    ranks[order] = (rank_sums / counts)[inverse]
    return ranks


def pearson(x: torch.Tensor, y: torch.Tensor) -> float:
    """Pearson correlation of two equal-length vectors (NaN if either is constant)."""
    x, y = x.detach().double().flatten(), y.detach().double().flatten()
    x, y = x - x.mean(), y - y.mean()
    denominator = (x.square().sum() * y.square().sum()).sqrt()
    return float("nan") if float(denominator) == 0 else float((x * y).sum() / denominator)


def spearman(x: torch.Tensor, y: torch.Tensor) -> float:
    """Spearman rank correlation: Pearson correlation of the average ranks."""
    return pearson(rankdata(x), rankdata(y))


def kendall_tau(x: torch.Tensor, y: torch.Tensor) -> float:
    """Kendall's tau-b, with the tie correction, over all pairs (O(N^2) memory; meant for N up to a few thousand)."""
    x, y = x.detach().double().flatten(), y.detach().double().flatten()
    dx = torch.sign(x[:, None] - x[None, :])
    dy = torch.sign(y[:, None] - y[None, :])
    upper = torch.triu(torch.ones_like(dx, dtype=torch.bool), diagonal=1)
    concordance = (dx * dy)[upper].sum()
    untied_x, untied_y = (dx != 0)[upper].sum(), (dy != 0)[upper].sum()
    denominator = (untied_x * untied_y).double().sqrt()
    return float("nan") if float(denominator) == 0 else float(concordance / denominator)
