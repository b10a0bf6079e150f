"""Bradley-Terry preference loss and preference metrics over summed snippet returns."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def snippet_returns(step_rewards: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Sum per-step rewards over time, ignoring padded steps: ``[..., T] -> [...]``."""
    if mask is not None:
        step_rewards = step_rewards * mask
    return step_rewards.sum(dim=-1)


def bradley_terry_loss(returns_a: torch.Tensor, returns_b: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of ``P(a > b) = sigmoid(R_a - R_b)`` against labels in [0, 1].

    A label is the probability that ``a`` is preferred, so 0.5 is a tie and soft
    labels work.  Computed from the return difference with ``logsigmoid`` (inside
    ``binary_cross_entropy_with_logits``) so large differences do not overflow.
    """
    return F.binary_cross_entropy_with_logits(returns_a - returns_b, labels.to(returns_a.dtype))


def preference_scores(
    returns_a: torch.Tensor, returns_b: torch.Tensor, labels: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Summed correctness and count of the non-tied pairs, for accumulating accuracy over batches.

    Pairs labelled 0.5 carry no order and are left out; a predicted tie counts as
    half right, so a constant reward scores 0.5 rather than 0 or 1.
    """
    decided = (labels != 0.5).to(returns_a.dtype)
    predicted = torch.sign(returns_a - returns_b)
    wanted = torch.sign(labels.to(returns_a.dtype) - 0.5)
    score = torch.where(predicted == 0, 0.5, (predicted == wanted).to(returns_a.dtype))
    return (score * decided).sum(), decided.sum()


def preference_accuracy(returns_a: torch.Tensor, returns_b: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Fraction of non-tied pairs whose predicted order matches the label (NaN if all are ties)."""
    correct, count = preference_scores(returns_a, returns_b, labels)
    return correct / count
