"""Bradley-Terry preference loss and preference metrics over summed snippet returns.

:func:`preference_loss` is the one training objective: ``DDTRewardModel.training_step`` and the plain-torch
benchmark baseline both call it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ddt_lightning.checks import require
from ddt_lightning.data.trajectories import order_free_sum
from ddt_lightning.reward_nets import RewardNet
from ddt_lightning.tree import SoftDecisionTree


def snippet_returns(step_rewards: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Sum per-step rewards over time, ignoring padded steps: ``[..., T] -> [...]``."""
    if mask is not None:
        step_rewards = step_rewards * mask
    return step_rewards.sum(dim=-1)


def bradley_terry_loss(
    returns_a: torch.Tensor, returns_b: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean cross-entropy of ``P(a > b) = sigmoid(R_a - R_b)`` against labels in [0, 1], all ``[B]``.

    A label is the probability that ``a`` is preferred, so 0.5 is a tie and soft
    labels work.  Computed from the return difference with ``logsigmoid`` (inside
    ``binary_cross_entropy_with_logits``) so large differences do not overflow.
    With per-pair ``weights`` (e.g. a bootstrap's resampling counts) it is the
    weighted mean ``sum(w * loss) / sum(w)``; all-zero weights give 0.
    """
    differences = returns_a - returns_b
    if weights is None:
        return F.binary_cross_entropy_with_logits(differences, labels.to(returns_a.dtype))
    losses = F.binary_cross_entropy_with_logits(differences, labels.to(returns_a.dtype), reduction="none")
    weights = weights.to(returns_a.dtype)
    # The floor keeps a batch whose pairs all weigh 0 at loss 0 (no gradient) rather than 0/0.
    return (weights * losses).sum() / weights.sum().clamp_min(torch.finfo(returns_a.dtype).tiny)


def require_tree_for_balance_penalty(reward_net: RewardNet, balance_penalty: float) -> None:
    """The balance penalty is a tree's: ``balance_penalty > 0`` needs a :class:`SoftDecisionTree`."""
    require(balance_penalty == 0 or isinstance(reward_net, SoftDecisionTree), "balance_penalty",
            f"0 for a reward_net that is not a SoftDecisionTree ({type(reward_net).__name__})", balance_penalty)


def pair_returns(reward_net: RewardNet, batch: dict[str, torch.Tensor], hard: bool = False) -> torch.Tensor:
    """Predicted returns ``[B, 2]`` of both snippets of a pair batch (``states [B, 2, L, *S]``, ``mask [B, 2, L]``).

    ``hard`` sums the network's hard reward instead of the soft one (only where ``reward_net.has_hard_reward``).
    """
    states = batch["states"].flatten(start_dim=3)
    if hard:
        # Order-free: two snippets of the same hard classes in another order are a predicted tie, not a rounding.
        return order_free_sum(reward_net.hard_reward(states) * batch["mask"])
    return snippet_returns(reward_net(states), batch["mask"])


def preference_loss(
    reward_net: RewardNet, batch: dict[str, torch.Tensor], balance_penalty: float = 0.0
) -> torch.Tensor:
    """The training loss of a pair batch: Bradley-Terry on the soft returns, weighted by ``batch["weights"]`` when
    present, plus ``balance_penalty`` times the tree's balance penalty over the batch's real (unpadded) states.

    Raises:
        ConfigError: for ``balance_penalty > 0`` with a network that is not a :class:`SoftDecisionTree`.
    """
    returns = pair_returns(reward_net, batch)
    loss = bradley_terry_loss(returns[:, 0], returns[:, 1], batch["labels"], batch.get("weights"))
    if balance_penalty > 0:
        require_tree_for_balance_penalty(reward_net, balance_penalty)
        states = batch["states"].flatten(start_dim=3)[batch["mask"]]
        loss = loss + balance_penalty * reward_net.balance_penalty(states)
    return loss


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
