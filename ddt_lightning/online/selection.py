"""Which candidate pairs to ask about: a small :class:`QuerySelector` base and one class per rule.

Every rule ranks the same candidates (proposed without looking at any reward) from the current reward's
predicted snippet returns; ties in a rule's score fall in a seeded random order, so a rule that cannot tell
candidates apart is the random rule.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from ddt_lightning.checks import require, require_int_at_least


@dataclass(frozen=True)
class Predictions:
    """Predicted snippet returns of the candidates ``[M, 2]``: the round's tree, and each ensemble member ``[K, M, 2]``.

    Soft returns sum the soft reward; hard returns the hard one (a tree's most probable leaf's class), so equal hard
    returns are a tie the reward predicts.
    """

    tree_soft: torch.Tensor
    tree_hard: torch.Tensor
    members_soft: torch.Tensor | None = None
    members_hard: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.tree_soft.shape[0]


def preference_probability(returns: torch.Tensor) -> torch.Tensor:
    """Bradley-Terry ``P(side 0 preferred) = sigmoid(R_0 - R_1)``: ``[..., 2] -> [...]``."""
    return torch.sigmoid(returns[..., 0] - returns[..., 1])


def top_scores(scores: torch.Tensor, num: int, generator: torch.Generator) -> torch.Tensor:
    """Indices of the ``num`` highest ``scores``; equal scores in a random order drawn from ``generator``."""
    order = torch.randperm(scores.numel(), generator=generator)
    ranked = torch.sort(scores[order], descending=True, stable=True).indices
    return order[ranked[:num]]


class QuerySelector(ABC):
    """A selection rule: ``select(predictions, num, generator) -> indices [num]`` of the candidates to label.

    ``ensemble_size`` is the number of bootstrap trees the rule reads (0: none are fit).
    """

    ensemble_size: int = 0

    @abstractmethod
    def scores(self, predictions: Predictions) -> torch.Tensor:
        """Each candidate's score ``[M]``: higher is asked first."""

    def select(self, predictions: Predictions, num: int, generator: torch.Generator) -> torch.Tensor:
        """The ``num`` best-scored candidates (score ties in a seeded random order)."""
        require(num <= len(predictions), "the label budget", f"<= the {len(predictions)} candidates", num)
        return top_scores(self.scores(predictions), num, generator)


class RandomSelection(QuerySelector):
    """Every candidate alike: a seeded random choice (the baseline)."""

    def scores(self, predictions: Predictions) -> torch.Tensor:
        """Zeros: the order is the seeded random one."""
        return torch.zeros(len(predictions))


def decided_share(hard_returns: torch.Tensor) -> torch.Tensor:
    """Share of readings that do not predict a tie: ``[..., M, 2] -> [M]`` (over the leading dims, if any)."""
    decided = (hard_returns[..., 0] != hard_returns[..., 1]).float()
    return decided.reshape(-1, decided.shape[-1]).mean(0)


class UncertaintySelection(QuerySelector):
    """The pairs whose predicted preference ``sigmoid(R_0 - R_1)`` (the round's tree) is nearest 0.5.

    Args:
        discount_ties: rank the pairs the tree's hard reward predicts as ties last: an answer "equally good" teaches
            the order little, and the pairs nearest 0.5 are mostly such ties.
    """

    def __init__(self, discount_ties: bool = False) -> None:
        self.discount_ties = discount_ties

    def scores(self, predictions: Predictions) -> torch.Tensor:
        """``0.5 - |p - 0.5|``, times the predicted-decided share with ``discount_ties``."""
        score = 0.5 - (preference_probability(predictions.tree_soft) - 0.5).abs()
        if self.discount_ties:
            score = score * decided_share(predictions.tree_hard)
        return score


class DisagreementSelection(QuerySelector):
    """The pairs whose predicted preference varies most over an ensemble of trees fit on bootstraps of the labels.

    Args:
        ensemble_size: the number of bootstrap trees ``K >= 2`` (fit together as one batched model).
        discount_ties: weight each variance by the share of members whose hard reward does not predict a tie.
    """

    def __init__(self, ensemble_size: int = 5, discount_ties: bool = False) -> None:
        require_int_at_least(ensemble_size, "ensemble_size", 2)
        self.ensemble_size, self.discount_ties = ensemble_size, discount_ties

    def scores(self, predictions: Predictions) -> torch.Tensor:
        """The variance over members of ``sigmoid(R_0 - R_1)`` (times the decided share with ``discount_ties``)."""
        require(predictions.members_soft is not None, "predictions", "with ensemble members' returns", None)
        probability = preference_probability(predictions.members_soft)
        # Deviations from member 0, so identical members give exactly 0 (a plain var can round to tiny values).
        deviation = probability - probability[0]
        score = (deviation**2).mean(0) - deviation.mean(0) ** 2
        if self.discount_ties:
            score = score * decided_share(predictions.members_hard)
        return score


#: The ``--selection`` names.
SELECTORS: dict[str, type[QuerySelector]] = {
    "random": RandomSelection, "uncertainty": UncertaintySelection, "disagreement": DisagreementSelection,
}
